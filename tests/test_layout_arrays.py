"""Layouts built with arrays (plain grids, bundled pieces, faces matched by half-edge walks) against the
face-by-face path: the same layout, array for array."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import SHARED

from subdiv_jax.exact.refinement import refine
from subdiv_jax.rules.sharpness import SharpFeatures
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.topology import layout, patches
from subdiv_jax.topology.cage import Cage, load_cage
from subdiv_jax.topology.patches import array_matches, face_tiles, sharpened

DATA = SHARED / "data"


def _torus(rows: int, columns: int) -> Cage:
    """A regular quad torus of rows x columns faces."""
    u, v = np.meshgrid(np.arange(rows), np.arange(columns), indexing="ij")
    a, b = 2 * np.pi * u / rows, 2 * np.pi * v / columns
    points = np.stack([(2 + np.cos(b)) * np.cos(a), (2 + np.cos(b)) * np.sin(a), np.sin(b)], -1).reshape(-1, 3)
    at = lambda i, j: (i % rows) * columns + j % columns  # noqa: E731
    return Cage.from_arrays(points, [(at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1))
                                     for i in range(rows) for j in range(columns)])


def _spot(features: bool) -> Cage:
    cage = load_cage(DATA / "cages" / "spot_control_mesh.obj")
    if not features:
        return cage
    # An infinitely sharp and a semi-sharp edge, and a hole: crease tables, refinement and a face with no samples.
    edges = [tuple(sorted(e)) for e in cage.mesh.edges[:: len(cage.mesh.edges) // 3][:2]]
    return Cage.from_arrays(cage.vertices, cage.faces,
                            features=SharpFeatures({edges[0]: 10, edges[1]: 2}, holes=frozenset({17})))


def _split(cage: Cage, scheme: str = "bilinear") -> Cage:
    """The cage refined once (bilinear: split at edge midpoints, quads everywhere)."""
    step = refine(cage.mesh, scheme)
    points = np.array([sum(float(w.to_float() if hasattr(w, "to_float") else w) * cage.vertices[v]
                           for v, w in row.items()) for row in step.rows])
    return Cage.from_arrays(points, step.mesh.faces)


def _opened(cage: Cage, faces: list[int]) -> Cage:
    """The cage without some faces: holes with boundaries."""
    return Cage.from_arrays(cage.vertices, [face for f, face in enumerate(cage.faces) if f not in faces])


def _remesh() -> Cage:
    """The low-resolution Spot remesh: closed triangles, valences 3 to 8."""
    return load_cage(DATA / "targets" / "spot_remeshed_tri_lowres.obj")


def _flipped_cube() -> Cage:
    """The triangle cube on the unit sphere with two edges flipped: closed, valences 3 to 8, as the Spot
    remesh's but on 48 faces instead of 1654 (split once, its faces match with arrays at level 0)."""
    cube = load_cage(DATA / "cages" / "cube_tri_odedstein.obj")
    faces = [list(face) for face in cube.faces]
    for a, b in ((5, 9), (8, 9)):
        (i, f), (j, g) = [(k, face) for k, face in enumerate(faces) if a in face and b in face]
        c, d = (next(v for v in face if v not in (a, b)) for face in (f, g))
        first, second = (a, b) if f[(f.index(a) + 1) % 3] == b else (b, a)  # f runs first -> second
        faces[i], faces[j] = [first, d, c], [d, second, c]
    vertices = cube.vertices - cube.vertices.mean(axis=0)
    cage = Cage.from_arrays(vertices / np.linalg.norm(vertices, axis=1)[:, None], faces)
    assert set(np.bincount(np.ravel(cage.mesh.edges))) == set(range(3, 9)) and not cage.mesh.boundary_vertices
    return cage


def _open_cube() -> Cage:
    """The triangle cube refined once with Loop, three faces taken out: boundaries, valences 4 to 6."""
    return _opened(_split(load_cage(DATA / "cages" / "cube_tri_odedstein.obj"), "loop"), [0, 50, 51])


def _book() -> Cage:
    """Three quads on one edge (non-manifold: built through the manifold cover)."""
    vertices = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1], [0, 1, 0], [0, 1, 1], [-1, -1, 0], [-1, -1, 1.0]])
    return Cage.from_arrays(vertices, [(0, 2, 3, 1), (1, 5, 4, 0), (0, 6, 7, 1)])


def _same(a, b, where: str = "layout") -> None:
    """Every field of two layouts equal: arrays in dtype, shape and every bit, tables the same objects."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where
    elif dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            if f.name == "_stacked":
                continue  # a cache filled on use
            if f.name == "table":
                assert getattr(a, f.name) is getattr(b, f.name), f"{where}.table"
            else:
                _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{k}]")
    else:
        assert a == b, where


class _NoMatches:
    groups: list = []
    matched: frozenset = frozenset()

    @staticmethod
    def match(f, n):
        return False  # every face by its own match


def _one_by_one(lattice, samples, s, batches, owned_work, repeated_work, rows_of_table):
    """The bundles' pieces added patch by patch, as the face-by-face loop adds the others."""
    count = len(layout._grid_template(lattice, s)[0])
    for tile, ranks, members, columns in batches:
        lookup = layout._sample_rows(tile, count, rows_of_table)
        for rank, p, support in zip(ranks.tolist(), members.tolist(), columns):
            pieces = [piece for piece in samples.pieces(p) if piece[0] == s]
            for owned, work in ((True, owned_work), (False, repeated_work)):
                if work is None:
                    continue
                parts = [(lookup[rows][lookup[rows] >= 0], chosen[lookup[rows] >= 0])
                         for _, is_owned, chosen, rows in pieces if is_owned == owned and (lookup[rows] >= 0).any()]
                if parts:
                    work.add_piece(tile.table, parts, p, support, None, rank * layout._TILES)


CASES = [  # name, cage, scheme, n, whether some faces are matched with arrays
    ("spot with a crease, a semi-sharp edge and a hole", lambda: _spot(True), "catmull-clark", 2, True),
    ("spot, adaptive", lambda: _spot(False), "catmull-clark", np.random.default_rng(1).integers(1, 4, 180), True),
    ("cube", lambda: load_cage(DATA / "cages" / "cube_tri_odedstein.obj"), "loop", 3, True),
    ("book", _book, "catmull-clark", 2, False),
    ("flipped cube split once", lambda: _split(_flipped_cube(), "loop"), "butterfly", 2, True),
    ("spot split once", lambda: _split(load_cage(DATA / "cages" / "spot_control_mesh.obj")), "kobbelt", 2, True),
    ("open cube", _open_cube, "butterfly", 2, True),
    ("open spot split once", lambda: _split(load_cage(DATA / "cages" / "spot_open_control_mesh.obj")), "kobbelt", 2,
     True),
]


@pytest.mark.parametrize("name, make, scheme, n, some", CASES, ids=[case[0] for case in CASES])
def test_layouts_built_with_arrays_are_those_built_face_by_face(monkeypatch, name, make, scheme, n, some):
    fast = make()
    built = layout.surface_layout(fast, scheme, n, progress=False)
    cover = fast.manifold_cover(scheme)
    mesh = (fast if cover is None else cover.cage).mesh
    matches = array_matches(mesh, surface_scheme(scheme), sharpened(mesh, surface_scheme(scheme),
                                                                    (fast if cover is None else cover.cage).features))
    assert bool(matches.groups) == some
    monkeypatch.setattr(layout, "array_matches", lambda *args: _NoMatches())
    monkeypatch.setattr(patches, "array_matches", lambda *args: _NoMatches())
    monkeypatch.setattr(layout, "_add_bundles", _one_by_one)
    _same(built, layout.surface_layout(make(), scheme, n, progress=False))


@pytest.mark.parametrize("make, scheme", [(lambda: _spot(False), "catmull-clark"),
                                          (lambda: load_cage(DATA / "cages" / "cube_tri_odedstein.obj"), "loop"),
                                          (lambda: load_cage(DATA / "cages" / "torus_quad_cgal.off"), "catmull-clark"),
                                          (lambda: _torus(3, 6), "catmull-clark")],
                         ids=["spot", "cube", "5x5 torus", "3x6 torus"])
def test_array_matches_are_the_faces_level_zero_tables(make, scheme):
    """Each face matched with arrays has the one level-0 table of its group's first face over the columns
    its walks reach, and on these smooth cages every face with one level-0 table is matched (the 3x6
    torus's faces reach around it: refined, and none matched)."""
    cage = make()
    scheme = surface_scheme(scheme)
    matches = array_matches(cage.mesh, scheme, sharpened(cage.mesh, scheme, cage.features))
    matched = set()
    for group in matches.groups:
        first = face_tiles(cage.mesh, scheme, int(group[0][0]), 2)[0][0]
        for face, columns in zip(group[0].tolist(), matches.columns(group, first)):
            tiles, count = face_tiles(cage.mesh, scheme, face, 2)
            assert len(tiles) == 1 and tiles[0].level == 0 and tiles[0].table is first.table
            assert tiles[0].columns == tuple(columns.tolist()) and len(tiles[0].items) == count
            matched.add(face)
    level_zero = {f for f in range(len(cage.faces)) if len(cage.faces[f]) == scheme.face_size
                  and [t.level for t in face_tiles(cage.mesh, scheme, f, 2)[0]] == [0]}
    assert matched == level_zero
    assert bool(matched) == (cage.mesh.num_vertices > 18)


def test_a_surface_checks_and_plans_its_cage_once(monkeypatch):
    """The sample count (for the memory check) and the layout share one plan: one check, one patch list."""
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.topology import layout as layout_module
    from subdiv_jax.topology.cage import Cage, load_cage

    calls = {"check": 0, "patches": 0}
    check, patches = Cage.check, layout_module._patches

    def counted_check(self, scheme):
        calls["check"] += 1
        return check(self, scheme)

    def counted_patches(*args):
        calls["patches"] += 1
        return patches(*args)

    monkeypatch.setattr(Cage, "check", counted_check)
    monkeypatch.setattr(layout_module, "_patches", counted_patches)
    cage = load_cage(DATA / "cages" / "torus_quad_cgal.off")
    Surface(cage, "catmull-clark", 2, progress=False)
    assert calls == {"check": 1, "patches": 1}
    Surface(cage, "catmull-clark", 3, progress=False)  # another count plans again
    assert calls == {"check": 2, "patches": 2}


@pytest.mark.parametrize("make, scheme, n", [(_remesh, "butterfly", 2), (_remesh, "butterfly", 1),
                                             (_open_cube, "butterfly", 2),
                                             (lambda: _split(load_cage(DATA / "cages" / "spot_control_mesh.obj")),
                                              "kobbelt", 2),
                                             (lambda: _split(load_cage(DATA / "cages" / "spot_open_control_mesh.obj")),
                                              "kobbelt", 1)],
                         ids=["remesh", "remesh n=1", "open cube", "spot split once", "open spot split once"])
def test_interpolatory_array_matches_decide_as_each_face_does(make, scheme, n):
    """Butterfly and Kobbelt: the faces that :meth:`ArrayMatches.at` matches at n are exactly those without a
    boundary corner that the face's own match (:func:`patches._match_smooth`) gives a level-0 table, the table of the
    group's first face over the columns the group's walks reach (n = 1: supports smaller than at larger n)."""
    cage = make()
    scheme = surface_scheme(scheme)
    mesh = cage.mesh
    matches = array_matches(mesh, scheme, sharpened(mesh, scheme, cage.features))
    found = {}
    for group in matches.groups:
        ok, matched = matches.at(group, n)
        assert len(ok) == len(group[0]) and len(matched[0]) == ok.sum()
        if not ok.any():
            continue
        table, mapping = patches._match_smooth(mesh, scheme, mesh.faces[int(matched[0][0])], n)
        tile = patches.Tile(0, table, tuple(mapping[c] for c in table.support), None, ())
        for face, columns in zip(matched[0].tolist(), matches.columns(matched, tile)):
            assert face not in found
            found[face] = (table, tuple(columns.tolist()))
    expected = {}
    for f, face in enumerate(mesh.faces):
        if mesh.boundary_vertices & set(face):
            continue
        own = patches._match_smooth(mesh, scheme, face, n)
        if own is not None:
            expected[f] = (own[0], tuple(own[1][c] for c in own[0].support))
    assert found.keys() == expected.keys()
    assert all(found[f][0] is expected[f][0] and found[f][1] == expected[f][1] for f in found)
    assert 0 < len(found) < len(mesh.faces)


def test_refined_levels_match_faces_near_irregular_vertices_with_arrays():
    """A refined level's faces near its irregular vertices (where refinement asks) are decided with arrays as
    each face's own match decides them; faces farther out are left to it."""
    scheme = surface_scheme("butterfly")
    mesh = refine(_remesh().mesh, scheme).mesh
    matches = array_matches(mesh, scheme, sharpened(mesh, scheme, SharpFeatures()), patches._ARRAY_RINGS)
    decided = 0
    for f, face in enumerate(mesh.faces):
        found = matches.match(f, 2)
        if found is False:
            continue
        decided += 1
        own = patches._match_smooth(mesh, scheme, face, 2)
        assert (found is None) == (own is None)
        if own is not None:
            assert found[0] is own[0] and found[1] == {c: own[1][c] for c in own[0].support}
    assert len(mesh.faces) > decided > len(mesh.faces) // 2
