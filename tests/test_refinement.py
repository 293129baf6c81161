"""Exact mesh refinement: OpenSubdiv's reference refinements and the regular masks."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from conftest import SHARED
from references import lattice_torus, read_obj
from scipy.spatial import cKDTree

from subdiv_jax.exact.fields import FieldElement
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import refine
from subdiv_jax.rules.surfaces import SURFACE_SCHEMES, surface_scheme

OPENSUBDIV = SHARED / "data" / "opensubdiv"
SCHEME_OF_PREFIX = {"catmark": "catmull-clark", "loop": "loop", "bilinear": "bilinear"}


def _apply(rows, points: np.ndarray) -> np.ndarray:
    def value(w) -> float:
        return float(w.to_float()) if isinstance(w, FieldElement) else float(w)

    return np.array([sum(value(w) * points[v] for v, w in row.items()) for row in rows])


@pytest.mark.parametrize("shape", ["catmark_cube", "catmark_pyramid", "bilinear_cube", "loop_cube", "loop_icosahedron"])
def test_refinement_matches_opensubdiv_hbr(shape):
    scheme = SCHEME_OF_PREFIX[shape.split("_")[0]]
    vertices, faces = read_obj(OPENSUBDIV / "shapes" / f"{shape}.obj")
    mesh, points = PolygonMesh.from_faces(faces), np.array(vertices)
    scale = np.ptp(points, axis=0).max()
    for level in (1, 2, 3):
        step = refine(mesh, scheme)
        mesh, points = step.mesh, _apply(step.rows, points)
        expected, _ = read_obj(OPENSUBDIV / "hbr_baseline" / f"{shape}_sub{level}.obj")
        expected = np.array(expected)
        assert len(points) == len(expected), level
        distance, match = cKDTree(expected).query(points)
        assert distance.max() < 1e-5 * scale, (level, distance.max())
        assert len(set(match)) == len(points)  # a bijection, not many points on one


def _triangle_offset(torus_size: int, p: tuple[int, int], q: tuple[int, int]) -> tuple[int, int]:
    """q - 2p on the fine torus, folded into the fundamental domain around 0."""
    m = 2 * torus_size
    return tuple(((q[k] - 2 * p[k] + m // 2) % m) - m // 2 for k in range(2))


@pytest.mark.parametrize("scheme", list(SURFACE_SCHEMES))
def test_rules_on_a_regular_mesh_give_the_regular_mask(scheme):
    """Refining a regular torus must reproduce the hand-written lattice mask exactly."""
    triangular = surface_scheme(scheme).lattice.name == "triangle"
    size = 8
    faces, position = lattice_torus(size, triangular)
    mesh = PolygonMesh.from_faces(faces)
    step = refine(mesh, scheme)
    fine_position = {v: (2 * i, 2 * j) for v, (i, j) in position.items()}
    for (a, b) in mesh.edges:
        pa, pb = position[a], position[b]
        delta = [((pb[k] - pa[k] + size // 2) % size) - size // 2 for k in range(2)]
        fine_position[step.edge_point(a, b)] = ((2 * pa[0] + delta[0]) % (2 * size), (2 * pa[1] + delta[1]) % (2 * size))
    if not triangular:
        for f, face in enumerate(mesh.faces):
            i, j = position[face[0]]
            fine_position[step.face_point(f)] = ((2 * i + 1) % (2 * size), (2 * j + 1) % (2 * size))
    mask = surface_scheme(scheme).rules.regular_mask()
    for fine, row in enumerate(step.rows):
        q = fine_position[fine]
        got = {_triangle_offset(size, position[v], q): w for v, w in row.items()}
        want = {offset: s for offset, s in mask.items()
                if all((q[k] - offset[k]) % 2 == 0 for k in range(2))}
        assert got == want, (fine, q)


@pytest.mark.parametrize("scheme", list(SURFACE_SCHEMES))
def test_rows_are_affine_combinations(scheme):
    """Every refined vertex is an affine combination (weights sum to exactly 1), irrational weights included."""
    if surface_scheme(scheme).lattice.name == "triangle":
        _, faces = read_obj(OPENSUBDIV / "shapes" / "loop_icosahedron.obj")  # valence 5: Q(cos 2pi/5)
    else:
        _, faces = read_obj(OPENSUBDIV / "shapes" / "catmark_cube.obj")
    step = refine(PolygonMesh.from_faces(faces), scheme)
    for row in step.rows:
        assert sum(row.values(), Fraction(0)) == 1
    irrational = any(isinstance(w, FieldElement) for row in step.rows for w in row.values())
    assert irrational == (scheme in ("loop", "butterfly") and surface_scheme(scheme).lattice.name == "triangle")


def test_interpolatory_schemes_keep_vertices():
    _, faces = read_obj(OPENSUBDIV / "shapes" / "loop_icosahedron.obj")
    step = refine(PolygonMesh.from_faces(faces), "butterfly")
    assert all(step.rows[v] == {v: 1} for v in range(12))


def test_loop_beta_matches_the_closed_form():
    from subdiv_jax.exact.refinement import exact_weight
    from subdiv_jax.rules import loop, loop_warren

    assert exact_weight(loop.beta(6)) == Fraction(1, 16) and exact_weight(loop.beta(3)) == Fraction(3, 16)
    assert exact_weight(loop.beta(4)) == Fraction(31, 256)
    import math

    for k in range(3, 13):
        assert abs(float(exact_weight(loop.beta(k))) - (5 / 8 - (3 / 8 + math.cos(2 * math.pi / k) / 4) ** 2) / k) < 1e-15
        assert loop_warren.beta(k) == (Fraction(3, 16) if k == 3 else Fraction(3, 8 * k))


def test_bad_meshes_are_refused():
    with pytest.raises(ValueError, match="needs a triangle mesh"):
        refine(PolygonMesh.from_faces([(0, 1, 2, 3), (3, 2, 1, 0)]), "loop")
    with pytest.raises(ValueError, match="repeats a vertex"):
        PolygonMesh.from_faces([(0, 1, 1)])
    with pytest.raises(ValueError, match="non-manifold or inconsistently oriented"):
        PolygonMesh.from_faces([(0, 1, 2), (0, 1, 3)])
    with pytest.raises(ValueError, match="vertex 0 has 4 boundary edges"):  # a bow-tie: the boundary touches itself
        refine(PolygonMesh.from_faces([(0, 1, 2), (0, 3, 4)]), "butterfly")
    with pytest.raises(ValueError, match="unknown surface scheme"):
        refine(PolygonMesh.from_faces([(0, 1, 2)]), "sqrt5")


def test_kobbelt_on_a_mixed_cage_splits_non_quads_first():
    _, faces = read_obj(SHARED / "data" / "cages" / "spot_control_mesh.obj")
    mesh = PolygonMesh.from_faces(faces)
    assert {len(f) for f in mesh.faces} == {3, 4, 5}
    first = refine(mesh, "kobbelt")
    assert all(len(f) == 4 for f in first.mesh.faces)
    assert all(first.rows[v] == {v: 1} for v in range(mesh.num_vertices))  # interpolates the cage
    a, b = mesh.edges[0]
    assert first.rows[first.edge_point(a, b)] == {a: Fraction(1, 2), b: Fraction(1, 2)}
    second = refine(first.mesh, "kobbelt")  # now a quad net: Kobbelt's own rules
    a, b = first.mesh.edges[0]
    assert len(second.rows[second.edge_point(a, b)]) > 2
    assert all(sum(row.values()) == 1 for row in second.rows)


@pytest.mark.parametrize("valence", range(3, 13))
def test_kobbelt_virtual_points_are_mirror_symmetric_affine_and_regular_at_valence_4(valence):
    """The reflection through the line v-q_i maps q_(i+j) to q_(i-j) and d_(i+j) (between q_(i+j), q_(i+j+1))
    to d_(i-1-j): a rule behind q_i that is not invariant under it would depend on the orientation of the net."""
    from subdiv_jax.rules.kobbelt import virtual_point_weights

    neighbours, diagonals = virtual_point_weights(valence)
    k = valence
    assert all(neighbours[j] == neighbours[-j % k] for j in range(k))
    assert all(diagonals[j] == diagonals[(-1 - j) % k] for j in range(k))
    assert sum(neighbours.values()) + sum(diagonals.values()) == 1
    if valence == 4:
        assert {j: w for j, w in neighbours.items() if w} == {2: 1} and not any(diagonals.values())
