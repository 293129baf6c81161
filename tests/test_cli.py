"""The command line: exact tables as text and JSON, refusals, evaluate, tessellate, fit (the demo: test_demo.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from fractions import Fraction

import pytest

from subdiv_jax.cli import main
from subdiv_jax.exact import curve_basis


def test_curve_text(capsys):
    assert main(["curve", "--mask", "four-point", "--n", "3"]) == 0
    out = capsys.readouterr().out
    assert "certified C^1" in out
    assert any(line.split()[:2] == ["1/3", "4240/5589"] for line in out.splitlines())


def test_curve_json_roundtrips_exact_values(capsys):
    assert main(["curve", "--mask", "six-point", "--n", "5", "--derivative", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    values = {Fraction(t): Fraction(v) for t, v in data["values"].items()}
    assert values == curve_basis("six-point", n=5, derivative=1)
    assert data["certified_smoothness"] == 2 and data["arity"] == 2 and data["support"] == ["-5", "5"]


def test_curve_explicit_mask(capsys):
    assert main(["curve", "--mask", "1/2,1,1/2", "--start", "-1", "--n", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["values"] == {"-1/2": "1/2", "0": "1", "1/2": "1/2"}


def test_curve_refusal_is_a_clear_error(capsys):
    assert main(["curve", "--mask", "four-point", "--n", "3", "--derivative", "2"]) == 2
    assert "highest certified order is 1" in capsys.readouterr().err


def _run(*args):
    return subprocess.run([sys.executable, "-m", "subdiv_jax.cli", *args], capture_output=True, text=True, check=True)


def test_evaluate_writes_the_conventions_arrays(tmp_path, x64):
    import numpy as np

    from conftest import SHARED

    out = tmp_path / "samples.npz"
    _run("evaluate", str(SHARED / "data" / "opensubdiv" / "shapes" / "catmark_pyramid.obj"), "--scheme", "catmull-clark",
         "--n", "2", "-o", str(out))
    data = np.load(out)
    dtypes = {"face": "int64", "subface": "int64", "ij": "int64", "n": "int64", "points": "float64", "du": "float64",
              "dv": "float64", "normals": "float64"}
    assert {k: str(data[k].dtype) for k in data.files} == dtypes
    # 4 triangles -> 3 sub-faces at n = 2 (9 samples each); the quad at 2n = 4 (25 samples).
    assert len(data["points"]) == 4 * 3 * 9 + 25
    assert set(data["n"][data["subface"] < 0]) == {4} and set(data["n"][data["subface"] >= 0]) == {2}
    # Every sample has a unit normal: du x dv normalised where it has a direction, else (the EV corners)
    # the normal of the sample's side.
    normals, cross = data["normals"], np.cross(data["du"], data["dv"])
    defined = np.isfinite(cross).all(axis=1)
    assert np.isfinite(normals).all() and np.allclose(np.linalg.norm(normals, axis=1), 1)
    assert 0 < (~defined).sum() < len(defined)
    np.testing.assert_allclose(normals[defined], cross[defined] / np.linalg.norm(cross[defined], axis=1)[:, None], atol=1e-12)
    from subdiv_jax.cli import _sample_sides
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(SHARED / "data" / "opensubdiv" / "shapes" / "catmark_pyramid.obj")
    surface = Surface(cage, "catmull-clark", 2, progress=False)
    sides = np.asarray(surface.side_normals(cage.vertices))[_sample_sides(surface.layout)]
    assert np.array_equal(normals[~defined], sides[~defined])
    assert np.allclose(np.einsum("ij,ij->i", normals, sides), 1, atol=1e-6)  # one side per point: C^1, the same plane


def test_tessellate_and_bench(tmp_path):
    import json as _json

    import trimesh

    from conftest import SHARED

    cage = str(SHARED / "data" / "cages" / "torus_quad_cgal.off")
    out = tmp_path / "torus.ply"
    said = _run("tessellate", cage, "--scheme", "kobbelt", "--n", "3", "-o", str(out)).stdout
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and mesh.euler_number == 0 and len(mesh.faces) == 25 * 9 * 2
    assert "closed (watertight)" in said
    # An open 3 x 3 grid of quads: its 12 boundary edges, 3 segments each, are the tessellation's rim.
    tent = str(SHARED / "data" / "opensubdiv" / "shapes" / "catmark_tent.obj")
    said = _run("tessellate", tent, "--scheme", "catmull-clark", "--n", "3", "-o", str(out)).stdout
    mesh = trimesh.load(out, process=False)
    assert "open, 36 boundary edges" in said and mesh.euler_number == 1 and len(mesh.faces) == 9 * 9 * 2
    line = _run("bench", cage, "--scheme", "catmull-clark", "--n", "4", "--repeats", "5").stdout.strip().splitlines()[-1]
    result = _json.loads(line)
    assert {"triangles_per_second", "points_per_second", "faces", "n", "threads"} <= set(result)
    assert result["faces"] == 25 and result["n"] == 4 and result["triangles_per_second"] > 0
    if result["products"] == "fused":  # (XLA's where no compiler is)
        assert result["cpu_target"] in ("native", "x86-64-v2", "x86-64-v3", "x86-64-v4")
        assert result["vector_bytes"] in (16, 32, 64)
    assert result["cpu"] and result["layout_seconds"] > 0 and result["compile_seconds"] > 0
    assert 50 < result["peak_rss_mib"] < 1e5  # a Python process with jax, in MiB (not KiB or bytes)


def test_fit_writes_polygon_cage_report_and_surface(tmp_path):
    import json as _json

    import numpy as np
    import trimesh

    from conftest import SHARED
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.fitting import write_cage
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(SHARED / "data" / "cages" / "torus_quad_cgal.off")
    target = tmp_path / "target.ply"
    Surface(cage, "catmull-clark", 2, progress=False).to_trimesh(cage.vertices).export(target)
    moved = cage.vertices + np.random.default_rng(0).normal(scale=0.02, size=cage.vertices.shape)
    start = tmp_path / "start.obj"
    write_cage(start, moved, cage.faces)
    fitted, report, surface = tmp_path / "fitted.obj", tmp_path / "report.json", tmp_path / "surface.ply"
    result = _run("fit", str(start), str(target), "--scheme", "catmull-clark", "--n", "2", "-o", str(fitted),
                  "--report", str(report), "--surface", str(surface), "--stiffness", "0.5")
    assert "iter   0  energy" in result.stderr and "fit catmull-clark (gauss-newton, n = 2)" in result.stderr
    assert "stiffness 0.5" in result.stderr
    assert "wrote" in result.stdout and "polygons kept" in result.stdout
    again = load_cage(fitted)
    assert again.faces == cage.faces  # quads written as quads
    assert np.abs(again.vertices - cage.vertices).max() < np.abs(moved - cage.vertices).max() / 10
    data = _json.loads(report.read_text())
    assert data["scheme"] == "catmull-clark" and data["history"][0]["rms_percent"] > data["rms_percent"]
    assert data["weights"]["stiffness"] == [0.5 * 0.5**k for k in range(12)] and data["history"][0]["stiffness"] == 0.5
    assert trimesh.load(surface, process=False).is_watertight


def test_fit_refusals_and_scale_warning(tmp_path):
    from conftest import SHARED

    cage = str(SHARED / "data" / "cages" / "torus_quad_cgal.off")
    empty = tmp_path / "empty.off"
    empty.write_text("OFF\n0 0 0\n")
    result = subprocess.run([sys.executable, "-m", "subdiv_jax.cli", "fit", cage, str(empty), "--scheme", "catmull-clark",
                             "-o", str(tmp_path / "out.obj")], capture_output=True, text=True)
    assert result.returncode == 2 and "subdiv-jax: error: the target has no points" in result.stderr
    kitten = SHARED / "data" / "targets" / "kitten_points_cgal.off"  # a point set (no faces)
    result = subprocess.run([sys.executable, "-m", "subdiv_jax.cli", "fit", cage, str(kitten), "--scheme", "loop",
                             "-o", str(tmp_path / "out.obj")], capture_output=True, text=True)
    assert result.returncode == 2 and "needs a triangle mesh" in result.stderr
    lines = kitten.read_text().splitlines()
    header, count = lines[1].split(), int(lines[1].split()[0])
    points = [" ".join(str(100 * float(x)) for x in line.split()) for line in lines[2:] if line.strip()][:count]
    huge = tmp_path / "kitten_in_centimetres.off"  # 100 times the torus' size
    huge.write_text("OFF\n" + " ".join(header) + "\n" + "\n".join(points) + "\n")
    result = _run("fit", cage, str(huge), "--scheme", "catmull-clark", "--n", "1", "--iterations", "1", "--quiet",
                  "-o", str(tmp_path / "out.off"))
    assert "(point cloud)" in result.stderr and "warning: the cage and the target are at wildly different scales" in result.stderr
    assert "fit catmull-clark" in result.stdout


def test_fit_keeps_the_cages_tags_and_refuses_to_drop_them_silently(tmp_path):
    import numpy as np

    from conftest import SHARED
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.fitting import write_cage
    from subdiv_jax.topology.cage import load_cage
    from subdiv_jax.topology.features import sharp_features

    torus = load_cage(SHARED / "data" / "cages" / "torus_quad_cgal.off")
    target = tmp_path / "target.ply"
    Surface(torus, "catmull-clark", 1, progress=False).to_trimesh(torus.vertices).export(target)
    options = sharp_features(boundary="edge-and-corner", crease_method="chaikin")  # no effect on a closed cage
    start = tmp_path / "start.obj"
    write_cage(start, torus.with_features(options))
    fitted = tmp_path / "fitted.obj"
    _run("fit", str(start), str(target), "--scheme", "catmull-clark", "--n", "1", "--iterations", "1", "--quiet",
         "-o", str(fitted))
    assert "t creasemethod 0/0/1 chaikin" in fitted.read_text()
    assert load_cage(fitted).features == options

    def fails(*args):
        result = subprocess.run([sys.executable, "-m", "subdiv_jax.cli", *args], capture_output=True, text=True)
        assert result.returncode == 2, result.stderr
        return result.stderr

    assert "OFF cannot store the cage's sharp features" in fails(
        "fit", str(start), str(target), "--scheme", "catmull-clark", "-o", str(tmp_path / "out.off"))
    creased = tmp_path / "creased.obj"
    pairs = np.array([(f[0], f[1]) for f in torus.faces[:3]])
    write_cage(creased, torus.with_features(sharp_features(pairs, 2.6)))
    assert "carries 3 creases" in fails("fit", str(creased), str(target), "--scheme", "kobbelt",
                                        "-o", str(tmp_path / "out.obj"))
    assert "carries 3 creases" in fails("evaluate", str(creased), "--scheme", "kobbelt", "--n", "1",
                                        "-o", str(tmp_path / "out.npz"))
    _run("fit", str(creased), str(target), "--scheme", "catmull-clark", "--n", "1", "--iterations", "1", "--quiet",
         "--drop-features", "-o", str(tmp_path / "smooth.off"))
    assert load_cage(tmp_path / "smooth.off").faces == torus.faces


def test_tables_precomputes_sector_kinds():
    from subdiv_jax.tables.surfaces import ev_face_table

    result = _run("tables", "--scheme", "catmull-clark", "--kind", "crease", "--valence", "1-2", "--n", "2")
    assert "catmull-clark crease tables" in result.stdout
    assert [line.split()[:2] for line in result.stdout.splitlines() if "samples" in line] == [["faces", "1"], ["faces", "2"]]
    # The crease sector of 2 faces at its centre sample: the crease limit mask, centre 2/3.
    table = ev_face_table("catmull-clark", 2, 2, kind="crease")
    assert max(table.values[0]) == Fraction(2, 3)


def test_evaluate_and_tessellate_refuse_what_cannot_fit(tmp_path):
    from conftest import SHARED

    cube = str(SHARED / "data" / "opensubdiv" / "shapes" / "catmark_cube.obj")
    for command in ("evaluate", "tessellate"):
        out = tmp_path / ("samples.npz" if command == "evaluate" else "mesh.ply")
        for extra in ([], ["--memory-limit", "1e-4"]):
            n = "100000000" if not extra else "40"
            result = subprocess.run([sys.executable, "-m", "subdiv_jax.cli", command, cube, "--scheme", "catmull-clark",
                                     "--n", n, "-o", str(out), *extra], capture_output=True, text=True)
            assert result.returncode != 0 and not out.exists()
            lines = [line for line in result.stderr.splitlines() if "refused" in line]
            assert len(lines) == 1 and "GiB" in lines[0] and "to lay out" in lines[0] and "Traceback" not in result.stderr
        # 6 * 41^2 = 10086 samples need about 7.4 MiB: a raised limit lets them through
        _run(command, cube, "--scheme", "catmull-clark", "--n", "40", "-o", str(out), "--memory-limit", "0.01")
        assert out.exists()


def test_memory_limit_option_reads_gib_or_a_unit_as_the_environment_does(monkeypatch, capsys):
    """--memory-limit: a bare number is GiB, a suffix names its unit (the parser of SUBDIV_JAX_MEMORY_LIMIT)."""
    from subdiv_jax.cli import build_parser
    from subdiv_jax.topology import memory

    def parsed(*extra):
        return build_parser().parse_args(["evaluate", "cage.obj", "--scheme", "loop", "--n", "2", "-o", "x.npz",
                                          *extra]).memory_limit

    assert parsed() == "auto" and parsed("--memory-limit", "none") is None
    assert parsed("--memory-limit", "0.5") == 2**29 and parsed("--memory-limit", "512 MiB") == 512 * 2**20
    for text in ("2GiB", "4096 B", "none"):
        monkeypatch.setenv("SUBDIV_JAX_MEMORY_LIMIT", text)
        assert parsed("--memory-limit", text) == memory.memory_limit()
    for text in ("0", "lots", "1 TB"):
        with pytest.raises(SystemExit):
            parsed("--memory-limit", text)
        assert "--memory-limit" in capsys.readouterr().err
