"""The demo: Spot's limit surfaces under four schemes, a fit and the curve figure, as PNGs, through the CLI."""

from __future__ import annotations

import io
import re
import tempfile
from contextlib import redirect_stderr, redirect_stdout
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from subdiv_jax import cli, demo
from subdiv_jax.demo import ATTRIBUTION, FIGURE_INCHES, DemoOptions
from subdiv_jax.exact import curve_basis
from subdiv_jax.topology.cage import load_cage

REDUCED = ["--n", "1", "--iterations", "3"]  # the suite's settings: a few seconds of CPU per stage


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One reduced ``subdiv-jax demo -o DIR`` in this process: exit code, folder, stdout, stderr, and the
    :class:`~subdiv_jax.demo.DemoResult` that ``run_demo`` returned to the command."""
    import jax

    folder = tmp_path_factory.mktemp("demo")
    results, run_demo = [], demo.run_demo
    stdout, stderr = io.StringIO(), io.StringIO()
    previous = jax.config.jax_enable_x64  # the command turns float64 on for the process
    with pytest.MonkeyPatch.context() as patch, redirect_stdout(stdout), redirect_stderr(stderr):
        patch.setattr(demo, "run_demo", lambda options: results.append(run_demo(options)) or results[-1])
        code = cli.main(["demo", "-o", str(folder), *REDUCED])
    jax.config.update("jax_enable_x64", previous)
    return code, folder, stdout.getvalue(), stderr.getvalue(), results[0] if results else None


def test_the_command_writes_the_four_figures_and_prints_their_paths_and_the_summary(run):
    code, folder, out, err, result = run
    assert code == 0, err[-2000:]
    assert set(result.figures) == set(FIGURE_INCHES)
    for name, path in result.figures.items():
        assert path == folder / f"{name}.png" and path.is_file()
        assert f"wrote {path}" in out.splitlines()
    assert out.splitlines()[-1] == result.summary
    assert err.count(ATTRIBUTION) == 1
    # a step line per stage, each with its time
    assert [line.split(":")[0].strip() for line in err.splitlines() if re.match(r"    \S+: [\d.]+ s \(CPU", line)] == [
        "load", "catmull-clark", "kobbelt", "loop", "butterfly", "target", "fit", "figures"]


def test_the_figures_are_valid_pngs_of_their_size_with_something_drawn(run):
    from PIL import Image

    result, dpi = run[4], DemoOptions().dpi
    for name, path in result.figures.items():
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        with Image.open(path) as image:
            image.verify()
        with Image.open(path) as image:
            width, height = FIGURE_INCHES[name]
            assert image.size == (round(width * dpi), round(height * dpi))
            pixels = np.asarray(image.convert("L"))
        assert (pixels < 200).mean() > 0.03, f"{name} is nearly blank"


def test_the_surfaces_are_closed_limit_surfaces_of_spot_and_its_triangulation(run):
    import trimesh
    from scipy.spatial import cKDTree

    result = run[4]
    spot = load_cage(demo.example_path("spot"))
    assert [s.scheme for s in result.surfaces] == list(demo.SURFACE_SCHEMES)
    for surface in result.surfaces:
        np.testing.assert_array_equal(surface.cage.vertices, spot.vertices)
        if surface.scheme in demo.TRIANGLE_SCHEMES:  # every polygon split into len - 2 triangles
            assert {len(f) for f in surface.cage.faces} == {3}
            assert len(surface.cage.faces) == sum(len(f) - 2 for f in spot.faces)
        else:
            assert surface.cage.faces == spot.faces
        mesh = trimesh.Trimesh(surface.points, surface.triangles, process=False)
        assert mesh.is_watertight and mesh.euler_number == 2  # Spot is a sphere
        assert np.allclose(np.linalg.norm(surface.normals, axis=1), 1)
        # Interpolating schemes pass through every cage vertex, Kobbelt's through its midpoint split's
        # (edge midpoints and face centroids too: its rules take quads only); approximating ones do not.
        V = spot.vertices
        split = [V, [(V[a] + V[b]) / 2 for a, b in spot.mesh.edges], [V[list(f)].mean(axis=0) for f in spot.faces]]
        nearest = [cKDTree(surface.points).query(np.asarray(points))[0] for points in split]
        if surface.scheme == "kobbelt":
            assert max(d.max() for d in nearest) < 1e-9
        elif surface.scheme == "butterfly":
            assert nearest[0].max() < 1e-9 and np.median(nearest[1]) > 1e-3
        else:
            assert np.median(nearest[0]) > 1e-3


def test_the_fit_brings_the_perturbed_cage_closer_to_the_target(run):
    result = run[4]
    report = result.fit.report
    first, last = report.history[0], report.final
    assert last.rms_percent < first.rms_percent / 2 and last.max_percent < first.max_percent
    assert np.sqrt(np.mean(result.after**2)) < np.sqrt(np.mean(result.before**2)) / 2
    assert result.after.max() < result.before.max()
    assert len(result.before) == len(result.after) == result.fit.surface.layout.num_points


def test_the_summary_states_the_result_s_numbers(run):
    result = run[4]
    report = result.fit.report
    fit = re.search(r"RMS ([\d.]+)% -> ([\d.]+)%, max ([\d.]+)% -> ([\d.]+)%", result.summary)
    expected = (report.history[0].rms_percent, report.final.rms_percent,
                report.history[0].max_percent, report.final.max_percent)
    assert fit and [float(x) for x in fit.groups()] == [round(x, 3) for x in expected]
    for surface in result.surfaces:
        counts = re.search(rf"{surface.scheme} at n = (\d+) \((\d+) points, ([\d.]+) s\)", result.summary)
        assert counts and (int(counts[1]), int(counts[2])) == (surface.n, len(surface.points))
        assert float(counts[3]) == round(result.seconds[surface.scheme], 1)
    assert f"the {len(result.target.points)} points of the original's catmull-clark limit surface" in result.summary
    assert f"in {report.iterations} outer iterations, {result.seconds['fit']:.1f} s" in result.summary
    t = Fraction(1, DemoOptions().curve_samples)
    assert f"N({t}) = {curve_basis('four-point', n=t.denominator)[t]})" in result.summary
    assert result.summary.endswith(f"Total {sum(result.seconds.values()):.1f} s.")


def test_the_default_folder_is_the_temporary_folder_and_bad_options_are_refused(capsys, x64):
    assert DemoOptions().output.parent == Path(tempfile.gettempdir())
    with pytest.raises(ValueError, match="n, fit_iterations"):
        DemoOptions(n=0)
    assert cli.main(["demo", "--iterations", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("subdiv-jax: error: the demo needs") and len(err.splitlines()) == 1
