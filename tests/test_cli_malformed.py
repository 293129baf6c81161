"""The CLI on malformed cages and options (issue 21, "Bad input"): a one-line refusal or a finite result.

The corpus lives in tests/data/malformed/ (see its README.md); each case below says which outcome is
right for it and why.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from subdiv_jax import cli

DATA = Path(__file__).parent / "data" / "malformed"
REFUSE, EVALUATE = "refuse", "evaluate"

# (cage, scheme, n, outcome, what the refusal must name)
CASES = {
    # no vertices: nothing to evaluate
    "empty": ("empty.obj", "loop", "1", REFUSE, "empty.obj: vertices must have shape (V, 3) with V >= 1"),
    # not text: the reader cannot decode it, and the message names the file
    "binary": ("binary.obj", "loop", "1", REFUSE, "binary.obj is not a text cage file"),
    # the last face line is cut after two indices: a face needs three
    "truncated": ("truncated.obj", "loop", "1", REFUSE, "face 3 has 2 vertices"),
    # face 2 names vertex 9 of 4
    "out of range": ("out_of_range.obj", "loop", "1", REFUSE, "outside 0..3"),
    # non-finite control points would make every sample they touch NaN
    "nan": ("nan.obj", "loop", "1", REFUSE, "non-finite coordinate"),
    "inf": ("inf.obj", "loop", "1", REFUSE, "non-finite coordinate"),
    "two-vertex face": ("two_vertex_face.obj", "loop", "1", REFUSE, "face 4 has 2 vertices"),
    # a face whose points are collinear has no normal and no parametrisation worth sampling
    "degenerate face": ("degenerate.obj", "loop", "1", REFUSE, "degenerate (no area)"),
    # the repeated face makes its three edges non-manifold: loop evaluates it through the manifold cover
    "duplicated face": ("duplicated_face.obj", "loop", "1", EVALUATE, None),
    # a flipped face next to good ones: its edges are non-manifold (two half-edges one way); loop
    # evaluates the cover, butterfly (no non-manifold rules) refuses and says which schemes do
    "flipped face, loop": ("flipped.obj", "loop", "1", EVALUATE, None),
    "flipped face, butterfly": ("flipped.obj", "butterfly", "1", REFUSE, "non-manifold"),
    # an edge of three faces: evaluated through the cover (loop has non-manifold rules)
    "non-manifold edge": ("nonmanifold_edge.obj", "loop", "1", EVALUATE, None),
    # quads for a triangle scheme: refused, saying what to do instead
    "quads to loop": ("cube.obj", "loop", "1", REFUSE, "use catmull-clark"),
    # kobbelt takes any polygons (a triangle is split into quads first): evaluated
    "triangles to kobbelt": ("tetrahedron.obj", "kobbelt", "1", EVALUATE, None),
    # two valence-40 poles of a double cone: the exact EV tables take any valence
    "valence 40": ("valence40.obj", "loop", "1", EVALUATE, None),
    # n counts samples per edge: 0 and negative counts are refused by the library, non-integers by argparse
    "n = 0": ("tetrahedron.obj", "loop", "0", REFUSE, "n must be an integer >= 1"),
    "n = -3": ("tetrahedron.obj", "loop", "-3", REFUSE, "n must be an integer >= 1"),
    "n = 1.5": ("tetrahedron.obj", "loop", "1.5", REFUSE, "invalid int value: '1.5'"),
    "unknown scheme": ("tetrahedron.obj", "no-such-scheme", "1", REFUSE, "unknown surface scheme 'no-such-scheme'"),
    # a missing cage is the user's to fix: the library's ValueError, exit 2
    "missing file": ("no_such_cage.obj", "loop", "1", REFUSE, "no such file"),
}


def _main(argv, capsys):
    """``cli.main(argv)`` in-process: its exit status (argparse's SystemExit included) and stderr."""
    try:
        code = cli.main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


def _assert_one_line_refusal(code, err, names):
    lines = [line for line in err.splitlines() if line.strip()]
    assert code not in (0, None), err
    assert len(lines) == 1 and lines[0].startswith("subdiv-jax: error:"), err
    assert "Traceback" not in err and names in lines[0], err


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_malformed_cage_or_option(case, tmp_path, capsys, x64):  # x64: the CLI enables float64; restore it
    cage, scheme, n, outcome, names = CASES[case]
    output = tmp_path / "out.npz"
    code, err = _main(["evaluate", str(DATA / cage), "--scheme", scheme, "--n", n, "-o", str(output)], capsys)
    if outcome is REFUSE:
        _assert_one_line_refusal(code, err, names)
        assert not output.exists()
        return
    assert code == 0, err
    with np.load(output) as data:
        points = data["points"]
        assert len(points) > 0 and np.isfinite(points).all()
        assert np.isfinite(data["normals"]).all()


def test_exit_codes_are_usage_2_and_failure_1(tmp_path, capsys, x64):
    """2 for what the user must change (argparse's code); 1 for a failure of the work itself."""
    cage = str(DATA / "tetrahedron.obj")
    assert _main(["evaluate", cage, "--scheme", "loop", "--n", "0", "-o", str(tmp_path / "a.npz")], capsys)[0] == 2
    assert _main(["evaluate", cage, "--scheme", "nope", "--n", "1", "-o", str(tmp_path / "a.npz")], capsys)[0] == 2
    # the output's folder does not exist: writing fails with an OSError after the work (so after the
    # tables' progress bar, which is not an error line)
    code, err = _main(["evaluate", cage, "--scheme", "loop", "--n", "1", "-o", str(tmp_path / "no" / "a.npz")], capsys)
    errors = [line for line in err.splitlines() if "error" in line]
    assert code == 1 and "Traceback" not in err and len(errors) == 1
    assert err.endswith("\n") and err.splitlines()[-1].startswith("subdiv-jax: error: [Errno 2] No such file")


def _demo_raises(monkeypatch, error):
    """``subdiv-jax demo`` raising ``error`` from its handler."""
    def fail(args):
        raise error

    monkeypatch.setattr(cli, "_demo", fail)


def test_multi_line_messages_fold_to_one_line(monkeypatch, capsys):
    _demo_raises(monkeypatch, ValueError("first line\n\n   second line\n"))
    code, err = _main(["demo"], capsys)
    assert code == 2 and err == "subdiv-jax: error: first line; second line\n"


def test_unexpected_errors_are_one_line_and_debug_shows_the_traceback(monkeypatch, capsys):
    _demo_raises(monkeypatch, KeyError("boom"))
    code, err = _main(["demo"], capsys)
    assert code == 1 and err == "subdiv-jax: error: internal error (KeyError: 'boom'); --debug shows the traceback\n"
    for argv in (["--debug", "demo"], ["demo", "--debug"]):  # global, before or after the command
        with pytest.raises(KeyError, match="boom"):
            cli.main(argv)


def test_interrupt_exits_130_quietly(monkeypatch, capsys):
    _demo_raises(monkeypatch, KeyboardInterrupt())
    assert _main(["demo"], capsys) == (130, "")


@pytest.mark.parametrize("argv, names", [
    (["evaluate", "{data}/binary.obj", "--scheme", "loop", "--n", "1", "-o", "{tmp}/a.npz"], "not a text cage file"),
    (["evaluate", "{data}/tetrahedron.obj", "--scheme", "loop", "--n", "1.5", "-o", "{tmp}/a.npz"], "invalid int"),
], ids=["library refusal", "argparse refusal"])
def test_no_traceback_reaches_a_real_process(argv, names, tmp_path):
    argv = [a.format(data=DATA, tmp=tmp_path) for a in argv]
    result = subprocess.run([sys.executable, "-m", "subdiv_jax.cli", *argv], capture_output=True, text=True)
    _assert_one_line_refusal(result.returncode, result.stderr, names)
    assert result.returncode == 2
