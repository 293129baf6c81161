"""Exact face rows on whole meshes: dyadic refinement, shared edges, mixed faces."""

from __future__ import annotations

from fractions import Fraction

import pytest
from conftest import SHARED
from references import child_sample, limit_stencil, read_obj

from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import refine
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.topology.patches import mesh_face_rows

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"


def _mesh(name: str) -> PolygonMesh:
    return PolygonMesh.from_faces(read_obj(SHAPES / f"{name}.obj")[1])


@pytest.mark.parametrize("shape, scheme", [("catmark_cube", "catmull-clark"), ("catmark_pyramid", "catmull-clark"),
                                           ("loop_icosahedron", "loop"), ("loop_cube", "loop-warren"),
                                           ("loop_icosahedron", "butterfly"), ("catmark_cube", "kobbelt"),
                                           ("catmark_pyramid", "kobbelt"), ("catmark_pyramid", "bilinear")])
def test_dyadic_samples_equal_refinement_on_whole_meshes(shape, scheme):
    mesh = _mesh(shape)
    _assert_rows_equal_refinement(mesh, scheme, range(min(4, len(mesh.faces))))


@pytest.mark.parametrize("shape, scheme", [("catmark_cube", "catmull-clark"), ("loop_icosahedron", "loop")])
def test_faces_with_regular_corners_are_regular_whatever_lies_further_out(shape, scheme):
    """Loop and Catmull-Clark: only a vertex's own vertex rule sees its valence, so a face whose corners are
    regular is a regular patch (one level-0 table over its 1-ring) even with an EV elsewhere in that ring."""
    from subdiv_jax.topology.patches import face_tiles

    mesh = _mesh(shape)
    for _ in range(2):
        mesh = refine(mesh, scheme).mesh
    regular = 4 if scheme == "catmull-clark" else 6
    valence = [len(faces) for faces in mesh.vertex_faces]
    chosen = [f for f, face in enumerate(mesh.faces)
              if all(valence[v] == regular for v in face)
              and any(valence[u] != regular for v in face for g in mesh.vertex_faces[v] for u in mesh.faces[g])]
    assert chosen
    for f in chosen[:3]:
        tiles, _ = face_tiles(mesh, scheme, f, 4)
        assert len(tiles) == 1 and tiles[0].level == 0 and tiles[0].table.valence == regular
    _assert_rows_equal_refinement(mesh, scheme, chosen[:3])


@pytest.mark.parametrize("shape, scheme", [("catmark_cube", "kobbelt"), ("loop_icosahedron", "butterfly")])
def test_faces_that_see_an_ev_off_their_corners_are_refined_onto_shared_tables(monkeypatch, shape, scheme):
    """Butterfly and Kobbelt: a face whose support reaches an EV that is not one of its corners is
    refined until its pieces are regular or have the EV at a corner; no table of another place in
    an EV's disk is built, and the rows stay exact."""
    import subdiv_jax.topology.patches as patches

    asked = []

    def spy(scheme, valence, n, use_cache=True, corners=None):
        asked.append((valence, corners))
        return table(scheme, valence, n, use_cache, corners)

    table = patches.ev_face_table
    monkeypatch.setattr(patches, "ev_face_table", spy)
    mesh = _mesh(shape)
    for _ in range(2 if scheme == "kobbelt" else 1):  # faces with no EV corner, an EV next to them
        mesh = refine(mesh, scheme).mesh
    regular = 4 if scheme == "kobbelt" else 6
    valence = [len(faces) for faces in mesh.vertex_faces]
    ring = [{u for g in mesh.vertex_faces[v] for u in mesh.faces[g]} for v in range(mesh.num_vertices)]
    chosen = [f for f, face in enumerate(mesh.faces)
              if all(valence[v] == regular for v in face) and any(valence[u] != regular for v in face for u in ring[v])]
    assert chosen
    for f in chosen[:3]:
        tiles, _ = patches.face_tiles(mesh, scheme, f, 4)
        assert min(tile.level for tile in tiles) >= 1
    assert asked
    for valence_asked, corners in asked:  # an EV table's face has the EV, (0, 0, 0), at a corner
        assert valence_asked == regular or corners is None or (0, 0, 0) in corners, corners
    _assert_rows_equal_refinement(mesh, scheme, chosen[:2])


def _assert_rows_equal_refinement(mesh: PolygonMesh, scheme: str, faces) -> None:
    """Dyadic samples (n = 4) of the faces: exact rows equal 2 refinement steps and the limit stencil."""
    lattice = surface_scheme(scheme).lattice.name
    size = 3 if lattice == "triangle" else 4
    levels, n = 2, 4
    extra = 1 if (scheme == "kobbelt" and any(len(f) != 4 for f in mesh.faces)) else 0
    meshes, steps = [mesh], []
    for _ in range(levels + 1 + extra):
        steps.append(refine(meshes[-1], scheme))
        meshes.append(steps[-1].mesh)
    for f in faces:
        face = mesh.faces[f]
        subfaces = [None] if len(face) == size else list(range(len(face)))
        for subface in subfaces:
            rows = mesh_face_rows(mesh, scheme, f, n, subface=subface)
            for (a, b), expected in zip(rows.samples, rows.values):
                level, index = 0, f
                if subface is not None:
                    level, index = 1, steps[0].children[f][subface]
                elif extra:
                    child, a, b = child_sample(lattice, n, a, b)
                    level, index = 1, steps[0].children[f][child]
                size_n = n
                for _ in range(levels):
                    child, a, b = child_sample(lattice, size_n, a, b)
                    index = steps[level].children[index][child]
                    level += 1
                final = meshes[level].faces[index]
                corners = {(0, 0): 0, (size_n, 0): 1}
                corners.update({(0, size_n): 2} if lattice == "triangle" else {(size_n, size_n): 2, (0, size_n): 3})
                vertex = final[corners[(a, b)]]
                row = limit_stencil(scheme, meshes[level], vertex)
                for step in reversed(steps[:level]):
                    expanded = {}
                    for v, w in row.items():
                        for u, x in step.rows[v].items():
                            expanded[u] = expanded.get(u, Fraction(0)) + w * x
                    row = expanded
                assert {v: w for v, w in row.items() if w != 0} == expected, (scheme, f, subface)


@pytest.mark.parametrize("shape, scheme", [("catmark_cube", "catmull-clark"), ("loop_icosahedron", "loop"),
                                           ("loop_cube", "butterfly"), ("catmark_cube", "kobbelt")])
@pytest.mark.parametrize("n", [3, 5])
def test_shared_edges_agree_exactly_between_faces(shape, scheme, n):
    """The two faces of an edge give identical exact rows for its samples, at non-dyadic n too."""
    mesh = _mesh(shape)
    lattice = surface_scheme(scheme).lattice.name
    rows = {f: mesh_face_rows(mesh, scheme, f, n) for f in range(len(mesh.faces))}

    def edge_rows(f, a, b):
        """Rows along the directed edge a -> b of face f, from a to b."""
        face = mesh.faces[f]
        c = face.index(a)
        table = dict(zip(rows[f].samples, rows[f].values))
        if lattice == "triangle":
            path = {0: [(t, 0) for t in range(n + 1)], 1: [(n - t, t) for t in range(n + 1)], 2: [(0, n - t) for t in range(n + 1)]}[c]
        else:
            path = {0: [(t, 0) for t in range(n + 1)], 1: [(n, t) for t in range(n + 1)],
                    2: [(n - t, n) for t in range(n + 1)], 3: [(0, n - t) for t in range(n + 1)]}[c]
        return [table[p] for p in path]

    checked = 0
    for a, b in mesh.edges:
        f, g = mesh.halfedges[(a, b)][0], mesh.halfedges[(b, a)][0]
        assert edge_rows(f, a, b) == list(reversed(edge_rows(g, b, a)))
        checked += 1
    assert checked == len(mesh.edges)


def test_bad_faces_are_refused():
    mesh = _mesh("catmark_pyramid")
    quad = next(f for f, face in enumerate(mesh.faces) if len(face) == 4)
    triangle = next(f for f, face in enumerate(mesh.faces) if len(face) == 3)
    with pytest.raises(ValueError, match="choose its corner sub-face"):
        mesh_face_rows(mesh, "catmull-clark", triangle, 2)
    with pytest.raises(ValueError, match="has no sub-faces"):
        mesh_face_rows(mesh, "catmull-clark", quad, 2, subface=0)
    with pytest.raises(ValueError, match="needs a triangle mesh"):
        mesh_face_rows(mesh, "loop", triangle, 2)


@pytest.mark.parametrize("shape, scheme, steps", [("loop_icosahedron", "butterfly", 2), ("catmark_cube", "kobbelt", 2)])
def test_interpolatory_layout_refinement_covers_the_pending_faces_only(shape, scheme, steps):
    """Butterfly and Kobbelt on a closed mesh, for a layout's resolutions: each level refines the faces that
    match no table at their resolutions and a few rings around them, and the rows are those of refining
    every face."""
    from subdiv_jax.topology.patches import _hierarchy, face_tiles

    mesh = _mesh(shape)
    for _ in range(steps):  # EVs a few rings apart: faces that see one off their corners
        mesh = refine(mesh, scheme).mesh
    resolutions = frozenset({3})
    hierarchy = _hierarchy(mesh, surface_scheme(scheme), resolutions=resolutions)
    refined = [f for f in range(len(mesh.faces))
               if min(tile.level for tile in face_tiles(mesh, scheme, f, 3, resolutions=resolutions)[0]) > 0]
    assert refined and hierarchy.sparse
    assert any(step.vertices is not None for step in hierarchy.steps)  # a level refined in part
    for f in refined[:: max(1, len(refined) // 4)]:
        assert mesh_face_rows(mesh, scheme, f, 3, resolutions=resolutions) == mesh_face_rows(mesh, scheme, f, 3)
