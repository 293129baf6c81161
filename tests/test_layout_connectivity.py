"""Layout plumbing built with arrays (issue 20): the cage's fans and half-edges against a face-by-face
walk, nothing sharpened on closed manifold cages, int32 triangles, and the tables of the array matches
computed ahead by the table pool."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SHARED

from subdiv_jax.exact.refinement import refine, sharpened_features
from subdiv_jax.rules.sharpness import NO_FEATURES
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.tables import parallel, surfaces
from subdiv_jax.tables.surfaces import TableRequest, clear_memory_caches
from subdiv_jax.topology.cage import Cage, closed_manifold, corner_fans, half_edges, load_cage
from subdiv_jax.topology.layout import surface_layout
from subdiv_jax.topology.patches import sharpened

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
NAMES = ["catmark_nonman_edges", "catmark_nonman_verts", "loop_nonman_edges", "catmark_val2_interior",
         "catmark_fan", "catmark_torus", "catmark_hole_test1", "catmark_edgenone", "loop_cube", "catmark_flap2",
         "catmark_nonquads", "loop_triangle_edgecorner"]


def _walked_fans(mesh):
    """Per corner, its fan number at its vertex, and each vertex's fan count: corners joined across each
    edge of exactly two sides that is not non-manifold, numbered in the order first met face by face."""
    corner = {}
    for f, face in enumerate(mesh.faces):
        for c in range(len(face)):
            corner[(f, c)] = len(corner)
    parent = list(range(len(corner)))

    def root(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for e, sides in enumerate(mesh.edge_sides):
        if len(sides) == 2 and e not in mesh.non_manifold_edges:
            (f, c), (g, d) = sides
            nf, ng = len(mesh.faces[f]), len(mesh.faces[g])
            for x, y in (((f, c), (g, (d + 1) % ng)), ((f, (c + 1) % nf), (g, d))):
                parent[root(corner[x])] = root(corner[y])
    count, numbers, number = [0] * mesh.num_vertices, {}, []
    for f, face in enumerate(mesh.faces):
        for c, v in enumerate(face):
            r = root(corner[(f, c)])
            if r not in numbers:
                numbers[r] = count[v]
                count[v] += 1
            number.append(numbers[r])
    return number, count


@pytest.mark.parametrize("name", NAMES)
def test_fans_and_half_edges_match_a_walk(name):
    mesh = load_cage(SHAPES / f"{name}.obj").mesh
    number, count = _walked_fans(mesh)
    fans = corner_fans(mesh)
    assert fans.number.tolist() == number and fans.count.tolist() == count
    arrays = half_edges(mesh)
    sides = [(a, b) for face in mesh.faces for a, b in zip(face, face[1:] + face[:1])]
    assert arrays.vertex.tolist() == [a for a, _ in sides]
    assert [sides[k][0] for k in arrays.following.tolist()] == [b for _, b in sides]
    assert arrays.duplicated == (len(set(sides)) < len(sides))
    for k, t in enumerate(arrays.twin.tolist()):
        assert (t >= 0) == ((sides[k][1], sides[k][0]) in set(sides))
        assert t < 0 or sides[t] == (sides[k][1], sides[k][0])


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("scheme", ["catmull-clark", "loop"])
def test_closed_manifold_cages_sharpen_as_refinement_does(name, scheme):
    cage = load_cage(SHAPES / f"{name}.obj")
    scheme = surface_scheme(scheme)
    if scheme.lattice.triangular and cage.mesh.has_non_quads:
        return
    mesh = cage.mesh
    try:
        uncut = cage.manifold_cover(scheme) is None
    except ValueError:  # a cut that would change a rule
        uncut = False
    assert closed_manifold(mesh) == (all(len(x) == 2 for x in mesh.edge_sides) and not mesh.non_manifold_edges and uncut)
    for features in (cage.features, NO_FEATURES):
        assert sharpened(mesh, scheme, features) == sharpened_features(mesh, scheme, features)


@pytest.mark.parametrize("name, scheme", [("catmark_val2_interior", "kobbelt")])
def test_checks_on_the_array_path_refuse_what_the_rings_do(name, scheme):
    cage = load_cage(SHAPES / f"{name}.obj").without_features()
    with pytest.raises(ValueError, match="interior vertex of 2 faces"):
        cage.check(scheme)


def test_triangles_are_int32_with_the_int64_values():
    cage = load_cage(SHAPES / "catmark_torus.obj")
    layout = surface_layout(cage, "catmull-clark", 3, progress=False)
    assert layout.triangles.dtype == np.int32 and layout.triangles.max() < layout.num_points
    # Every triangle's corners are its patch's samples' points, in the patch's order.
    sample = np.flatnonzero(layout.sample_patch == 0)
    assert set(layout.triangles[layout.triangle_patch == 0].ravel().tolist()) == set(
        layout.sample_point[sample].tolist())


def test_the_array_matches_tables_are_computed_by_the_pool(tmp_path, monkeypatch):
    """Butterfly's faces beside an EV are grouped by ArrayMatches.at, whose tables the look-ahead hands to
    the pool with the others: none is computed outside it."""
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path))
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "1")
    clear_memory_caches()
    base = load_cage(SHAPES / "loop_icosahedron.obj")
    step = refine(base.mesh, "loop")
    points = np.array([sum(float(w) * base.vertices[v] for v, w in row.items()) for row in step.rows])
    cage = Cage.from_arrays(points, step.mesh.faces)  # twelve EVs of valence 5, apart
    pooled, computed = [], []
    compute, table = parallel.TablePool.compute, surfaces._compute_ev_face_table

    def recorded_compute(self, requests):
        pooled.extend(requests)
        return compute(self, requests)

    def recorded_table(scheme, valence, n, corners, kind):
        computed.append(TableRequest(scheme, valence, n, corners, kind))
        return table(scheme, valence, n, corners, kind)

    monkeypatch.setattr(parallel.TablePool, "compute", recorded_compute)
    monkeypatch.setattr(surfaces, "_compute_ev_face_table", recorded_table)
    try:
        surface_layout(cage, "butterfly", 1, progress=False)
    finally:
        clear_memory_caches()
    assert any(r.valence == 5 for r in computed)  # the EVs' tables (turned faces share their corner-0 source)
    assert computed and all(r in pooled for r in computed)
