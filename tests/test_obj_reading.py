"""OBJ records: face index forms, relative indices, comments, continuations, ignored and unknown records."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from subdiv_jax.topology.cage import load_cage

SQUARE = ["v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0"]
CORNERS = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]


def _load(tmp_path, *lines: str):
    path = tmp_path / "cage.obj"
    path.write_text("\n".join(lines) + "\n")
    return load_cage(path)


def _faces(cage) -> list[list[int]]:
    return [list(map(int, face)) for face in cage.mesh.faces]


@pytest.mark.parametrize(
    "face",
    ["f 1 2 3 4", "f 1/1 2/2 3/3 4/4", "f 1/1/1 2/2/1 3/3/1 4/4/1", "f 1//1 2//1 3//1 4//1", "f -4 -3 -2 -1",
     "f -4/-4/-1 -3//-1 3 -1/1", "f 1 2 \\\n 3 4", "f 1 2 3 4 # the square", "f 1 2 3 4#"],
)
def test_face_forms(tmp_path, face):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cage = _load(tmp_path, *SQUARE, "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "vn 0 0 1", face)
    np.testing.assert_array_equal(cage.vertices, CORNERS)
    assert _faces(cage) == [[0, 1, 2, 3]]


def test_relative_indices_count_back_from_the_vertices_read_so_far(tmp_path):
    cage = _load(tmp_path, "v 0 0 0", "v 1 0 0", "v 1 1 0", "f -3 -2 -1", "v 0 1 0", "f -4 -2 -1")
    assert _faces(cage) == [[0, 1, 2], [0, 2, 3]]


def test_records_without_cage_data_are_ignored_silently(tmp_path):
    lines = ["# a comment", "mtllib cage.mtl", "o square", "g group one", "s 1", "usemtl red",
             "v 0 0 0 # trailing", "v 1 0 0 1.0", "vp 0.5", "v 1 1 0", "s off", "v 0 1 0", "vn 0 0 1",
             "l 1 2", "  ", "f 1 2 3 4"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cage = _load(tmp_path, *lines)
    np.testing.assert_array_equal(cage.vertices, CORNERS)
    assert _faces(cage) == [[0, 1, 2, 3]]


def test_unknown_records_warn_once_per_type_with_the_first_line(tmp_path):
    with pytest.warns(UserWarning) as caught:
        cage = _load(tmp_path, *SQUARE, "cstype bspline", "curv 0 1 1 2", "cstype rat bspline", "f 1 2 3 4")
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 2
    assert "cage.obj:5: unknown OBJ record type 'cstype'" in messages[0]
    assert "cage.obj:6: unknown OBJ record type 'curv'" in messages[1]
    assert _faces(cage) == [[0, 1, 2, 3]]


def test_continued_lines_keep_the_line_number_of_their_first_line(tmp_path):
    with pytest.raises(ValueError, match=r"cage.obj:5: cannot read 'f 1 2 x 4'"):
        _load(tmp_path, *SQUARE, "f 1 2 \\", "x 4")


@pytest.mark.parametrize(
    "line, message",
    [("f 0 1 2", r"cage.obj:5: .*indices start at 1"), ("v 1 2", r"cage.obj:5: .*three coordinates"),
     ("f 1/x 2 3", None), ("f a 2 3", r"cage.obj:5: cannot read 'f a 2 3'")],
)
def test_malformed_records_name_their_line(tmp_path, line, message):
    if message is None:  # only the vertex index of a token is read
        assert _faces(_load(tmp_path, *SQUARE, line)) == [[0, 1, 2]]
        return
    with pytest.raises(ValueError, match=message):
        _load(tmp_path, *SQUARE, line)


def test_relative_indices_before_their_vertices_are_refused(tmp_path):
    with pytest.raises(ValueError):
        _load(tmp_path, "v 0 0 0", "v 1 0 0", "f -3 -2 -1", "v 1 1 0")
