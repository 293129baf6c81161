"""Exact limit tangent masks at extraordinary vertices, against OpenSubdiv's closed forms and exact samples."""

from __future__ import annotations

from fractions import Fraction
from math import isqrt

import mpmath
import numpy as np
import pytest
from conftest import SHARED

from subdiv_jax.exact.extraordinary import ev_disk
from subdiv_jax.exact.extension import ExtensionElement
from subdiv_jax.exact.fields import FieldElement, field, field_nullspace
from subdiv_jax.exact.quadratic import QuadraticElement, QuadraticField
from subdiv_jax.tables.surfaces import ev_face_table
from subdiv_jax.tables.tangents import (ev_tangent_masks, exact_crease_tangent_masks, exact_ev_tangent_masks,
                                       sector_tangent_masks)

VALENCES = range(3, 13)
SHAPES = SHARED / "data" / "opensubdiv" / "shapes"


def _reference_float(x) -> np.float64:
    """The float nearest to an exact weight, from mpmath at 300 digits (independent of arb)."""
    with mpmath.workdps(300):
        c = mpmath.cos(2 * mpmath.pi / x.field.base.K if isinstance(x, QuadraticElement) else 2 * mpmath.pi / x.field.K)

        def value(element):
            return sum(mpmath.mpf(a.numerator) / a.denominator * c**k for k, a in enumerate(element.coefficients()))

        if isinstance(x, QuadraticElement):
            big = value(x.a) + value(x.b) * mpmath.sqrt(value(x.field.d))
        else:
            big = value(x)
        negative, mantissa, exponent, _ = mpmath.mpf(big)._mpf_
    return np.float64(float((-1) ** negative * Fraction(int(mantissa)) * Fraction(2) ** int(exponent)))


# ----------------------------------------------------------------- the quadratic extension


def test_quadratic_extension_arithmetic_is_exact():
    F = field(7)
    c = F.generator
    L = QuadraticField(F, (1 + c) * (9 + c))
    x, y = L(c / 3 - 1, 2 * c * c + Fraction(1, 5)), L(Fraction(-7, 4), c - 2)
    assert (x * y) / y == x and x * x.inverse() == L.one and (x + y) - y == x
    assert x * x.conjugate() == L(x.a * x.a - x.b * x.b * L.d)  # the norm lies in F
    assert L.root * L.root == L.d and L.root > 0 and -L.root < 0
    for value in (x, y, x * y, x - y, L.root):
        assert value.to_float() == _reference_float(value)
        assert value.sign() == (1 if _reference_float(value) > 0 else -1)
    assert not (x - x) and (x - x).to_float() == 0


def test_quadratic_extension_of_a_square_radicand():
    # sqrt(9/4) = 3/2 lies in Q: the zero test, sign and inverse must not assume an irrational root.
    L = QuadraticField(field(4), Fraction(9, 4))
    assert L(Fraction(-3, 2), 1).is_zero() and not L(Fraction(3, 2), 1).is_zero()
    assert L(Fraction(3, 2), 1).inverse() == L(Fraction(1, 3)) and L(1, -1).sign() == -1
    assert L(1, 1).to_float() == np.float64(2.5)
    with pytest.raises(ZeroDivisionError):
        L(Fraction(-3, 2), 1).inverse()
    with pytest.raises(ValueError, match="positive"):
        QuadraticField(field(5), -field(5).generator)


# ----------------------------------------------------------------- the masks


def _rank(rows, in_field) -> int:
    """Exact rank of a few rows (lists of field elements) over ``in_field``."""
    return len(rows[0]) - len(field_nullspace(rows, in_field))


def _times_step(disk, coordinates, vector):
    """``u S`` over the disk's coordinates, from the exact rows of S."""
    index = [disk.index[c] for c in coordinates]
    position = {v: k for k, v in enumerate(index)}
    result = [0] * len(index)
    for k, v in enumerate(index):
        for u, w in disk.step[v].items():
            result[position[u]] = result[position[u]] + vector[k] * w
    return result


@pytest.mark.parametrize("scheme", ["catmull-clark", "loop", "butterfly"])
@pytest.mark.parametrize("valence", VALENCES)
def test_masks_are_exact_left_eigenvectors_rounded_correctly(scheme, valence):
    found = exact_ev_tangent_masks(scheme, valence)
    assert found is not None
    coordinates, lam, masks = found
    disk = ev_disk(scheme, valence)
    for u in masks:
        assert _times_step(disk, coordinates, u) == [lam * x for x in u]
    assert any(masks[0][k] * masks[1][m] != masks[0][m] * masks[1][k]
               for k in range(len(coordinates)) for m in range(k))  # independent
    # The subdominant eigenvalue: the float eigenvalues of S below 1 are at most lambda.
    eigenvalues = np.abs(np.linalg.eigvals(_float_matrix(disk, coordinates)))
    assert np.sort(eigenvalues)[-3] <= float(lam) + 1e-12 < 1
    floats = ev_tangent_masks(scheme, valence)
    assert floats[0] == coordinates
    expected = np.array([[_reference_float(x) if isinstance(x, (FieldElement, QuadraticElement)) else float(x)
                          for x in u] for u in masks])
    assert floats[1].tobytes() == expected.tobytes()


def _float_matrix(disk, coordinates):
    index = {disk.index[c]: k for k, c in enumerate(coordinates)}
    matrix = np.zeros((len(index), len(index)))
    for v, k in index.items():
        for u, w in disk.step[v].items():
            matrix[k, index[u]] = float(w)
    return matrix


@pytest.mark.parametrize("valence", VALENCES)
def test_catmull_clark_masks_span_opensubdivs_closed_form(valence):
    # sdc/catmarkScheme.h, assignSmoothLimitTangentMasks: tan1 has 4 cos(i theta) on edge i and
    # (cos(i theta) + cos((i + 1) theta)) / (4 lambda - 1) on face i (between edges i and i + 1),
    # lambda = 5/16 + (cos theta + cos(theta/2) sqrt(2 (9 + cos theta))) / 16; tan2 is tan1 turned by one.
    # Exact in Q(cos(theta/2))(sqrt(18 + 2 cos theta)).
    coordinates, lam, masks = exact_ev_tangent_masks("catmull-clark", valence)
    F2 = field(2 * valence)
    cos_theta, cos_half = F2.cos(2), F2.cos(1)
    L2 = QuadraticField(F2, 2 * (9 + cos_theta))
    half_root = L2(0, cos_half)  # cos(theta/2) sqrt(18 + 2 cos theta) = sqrt((1 + cos theta)(9 + cos theta))
    lam_osd = Fraction(5, 16) + (cos_theta + half_root) / 16

    def embed(x):
        if isinstance(x, QuadraticElement):
            # Our radicand is (1 + c)(9 + c) times a rational square t: sqrt(d) = sqrt(t) * half_root.
            t = (x.field.d.lift(F2) / (half_root * half_root).a)
            assert t.is_rational()
            t = t.as_fraction()
            root = Fraction(isqrt(t.numerator), isqrt(t.denominator))
            assert root * root == t
            return L2(x.a) + L2(x.b) * root * half_root
        return L2(x)

    assert embed(lam) == lam_osd
    tan1 = []
    for s, i, j in coordinates:
        if (i, j) == (0, 0):
            tan1.append(L2(0))
        elif (i, j) == (1, 0):
            tan1.append(L2(4 * F2.cos(2 * s)))
        else:
            assert (i, j) == (1, 1)
            tan1.append((F2.cos(2 * s) + F2.cos(2 * s + 2)) / (4 * lam_osd - 1))
    turned = {(s, i, j): ((s + 1) % valence, i, j) for s, i, j in coordinates}
    tan2 = [None] * len(coordinates)
    for k, c in enumerate(coordinates):
        tan2[coordinates.index(turned[c]) if c != (0, 0, 0) else k] = tan1[k]
    ours = [[embed(x) for x in u] for u in masks]
    assert _rank(ours, L2) == _rank([tan1, tan2], L2) == 2
    assert _rank(ours + [tan1, tan2], L2) == 2


@pytest.mark.parametrize("valence", VALENCES)
def test_loop_masks_span_opensubdivs_closed_form(valence):
    # sdc/loopScheme.h, assignSmoothLimitTangentMasks: cos(i alpha) and sin(i alpha) on edge i, 0 at the
    # vertex (K = 6: the same values written out). sin(i alpha) = cos(2 pi (4 i - K) / 4K): exact in Q(cos 2 pi / 4K).
    coordinates, lam, masks = exact_ev_tangent_masks("loop", valence)
    F4 = field(4 * valence)

    def lifted(x):
        return x.lift(F4) if isinstance(x, FieldElement) else F4.element(x)

    assert lifted(lam) == Fraction(3, 8) + F4.cos(4) / 4
    tan1 = [F4.zero if c == (0, 0, 0) else F4.cos(4 * c[0]) for c in coordinates]
    tan2 = [F4.zero if c == (0, 0, 0) else F4.cos(4 * c[0] - valence) for c in coordinates]
    assert {c[1:] for c in coordinates} == {(0, 0), (1, 0)}
    ours = [[lifted(x) for x in u] for u in masks]
    assert _rank(ours, F4) == _rank([tan1, tan2], F4) == 2
    assert _rank(ours + [tan1, tan2], F4) == 2


@pytest.mark.parametrize("scheme, faces", [("catmull-clark", 2), ("catmull-clark", 3), ("loop", 2), ("loop", 3),
                                           ("loop", 4), ("loop", 5)])
def test_crease_cross_tangents_are_exact_left_eigenvectors_rounded_correctly(scheme, faces):
    coordinates, lam, u = exact_crease_tangent_masks(scheme, faces)
    disk = ev_disk(scheme, faces, kind="crease")
    assert _times_step(disk, coordinates, u) == [lam * x for x in u]
    eigenvalues = np.sort(np.abs(np.linalg.eigvals(_float_matrix(disk, coordinates))))
    assert min(abs(eigenvalues[-3:-1] - float(lam))) < 1e-12  # one of the two largest below 1
    found = sector_tangent_masks(scheme, "crease", faces)
    assert found[0] == coordinates
    expected = [_reference_float(x) if isinstance(x, (FieldElement, QuadraticElement)) else float(x) for x in u]
    assert found[1][1].tobytes() == np.array(expected).tobytes()
    # The first row is the crease tangent e_k - e_0, and the two are independent.
    assert np.linalg.matrix_rank(found[1]) == 2


def test_regular_catmull_clark_crease_plane_holds_opensubdivs_cross_tangent():
    # sdc/catmarkScheme.h, assignCreaseLimitTangentMasks, one interior edge (the regular boundary): the
    # uniform B-spline cross tangent -4/6 at the vertex, -1/6, 4/6, -1/6 on the edges, 1/6 on both faces.
    coordinates, lam, u = exact_crease_tangent_masks("catmull-clark", 2)
    osd = {(0, 0, 0): Fraction(-4, 6), (0, 1, 0): Fraction(-1, 6), (1, 1, 0): Fraction(4, 6),
           (2, 1, 0): Fraction(-1, 6), (0, 1, 1): Fraction(1, 6), (1, 1, 1): Fraction(1, 6)}
    assert set(coordinates) == set(osd)
    along = [{(2, 1, 0): 1, (0, 1, 0): -1}.get(c, 0) for c in coordinates]
    Q = field(1)
    rows = [[Q.element(x) for x in row] for row in (along, u, [osd[c] for c in coordinates])]
    assert _rank(rows[:2], Q) == 2 and _rank(rows, Q) == 2


def test_kobbelt_masks_are_exact_in_the_extension_by_lambda():
    # Kobbelt's lambda is a root of a sextic over Q(cos 2 pi / K) (K != 4): masks in F(lambda), rounded; checked by residual.
    assert isinstance(exact_ev_tangent_masks("kobbelt", 5)[1], ExtensionElement)
    coordinates, masks = ev_tangent_masks("kobbelt", 5)
    assert exact_ev_tangent_masks("kobbelt", 4) is not None  # the regular valence: lambda = 1/2
    disk = ev_disk("kobbelt", 5)
    matrix = _float_matrix(disk, coordinates)
    lam = np.sort(np.abs(np.linalg.eigvals(matrix)))[-2]
    assert np.abs(masks @ matrix - lam * masks).max() < 1e-12


@pytest.mark.parametrize("scheme, valence, resolutions, rate", [
    ("butterfly", 3, (4, 8, 16, 32), 0.6), ("butterfly", 5, (4, 8, 16, 32), 0.6), ("butterfly", 9, (8, 16, 32), 0.6),
    ("kobbelt", 3, (8, 16, 32), 0.85), ("kobbelt", 6, (8, 16, 32), 0.85)])
def test_interpolatory_masks_are_the_limit_of_the_exact_sample_normals(scheme, valence, resolutions, rate):
    """The masks' normal against ``du x dv`` of the exact table at (1/n, 0): the angle shrinks geometrically
    (Butterfly: halving, lambda_3 / lambda = 1/2; Kobbelt: about lambda_3 / lambda, 0.57 at K = 3, 0.81 at
    K = 6); a wrong tangent plane would leave it at a constant."""
    coordinates, masks = ev_tangent_masks(scheme, valence)
    rng = np.random.default_rng(valence)
    directions = 2 * np.pi * np.arange(valence) / valence
    rays = np.stack([np.cos(directions), np.sin(directions), np.zeros(valence)], axis=1)
    points = {}

    def control(c):
        if c not in points:  # the lattice's own layout, lifted at random
            s, i, j = c
            points[c] = i * rays[s % valence] + j * rays[(s + 1) % valence] + [0, 0, 0.3 * rng.normal()]
        return points[c]

    normal = np.cross(*(masks @ np.array([control(c) for c in coordinates])))
    normal /= np.linalg.norm(normal)
    angles = []
    for n in resolutions:
        table = ev_face_table(scheme, valence, n)
        P = np.array([control(c) for c in table.support])
        row = table.samples.index((1, 0))
        sample = np.cross(table.array("du")[row] @ P, table.array("dv")[row] @ P)
        angles.append(np.arccos(min(1.0, abs(sample @ normal) / np.linalg.norm(sample))))
    ratios = np.array(angles[1:]) / np.array(angles[:-1])
    assert np.all(ratios < 0.9) and np.all(ratios[-2:] < rate), (angles, ratios)


def test_butterfly_surface_normals_at_evs_are_the_limit_of_nearby_normals(x64):
    import jax.numpy as jnp

    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(SHAPES / "loop_icosahedron.obj")  # twelve EVs of valence 5
    control = jnp.asarray(cage.vertices + np.random.default_rng(5).normal(scale=0.1, size=cage.vertices.shape))

    def corner_points(surface, samples):
        """Cage vertex -> global point of the sample next to it (or at it), for the corners named by ``samples``."""
        layout = surface.layout
        found = {}
        for s, ij in enumerate(layout.sample_ij):
            corner = samples.get(tuple(int(x) for x in ij))
            if corner is not None:
                found[cage.faces[int(layout.patch_face[layout.sample_patch[s]])][corner]] = int(layout.sample_point[s])
        return found

    coarse = Surface(cage, "butterfly", 1, progress=False)
    assert coarse.layout.tangent_rows is not None and len(coarse.layout.tangent_rows) == len(coarse.layout.undefined) == 12
    at_ev = np.asarray(coarse.normals(control))
    evs = corner_points(coarse, {(0, 0): 0, (1, 0): 1, (0, 1): 2})
    gaps = []
    for n in (4, 16):
        fine = Surface(cage, "butterfly", n, progress=False)
        normals = np.asarray(fine.normals(control))
        # One step from each corner along the face's edges: derivatives exist there.
        near = corner_points(fine, {(1, 0): 0, (n - 1, 1): 1, (0, n - 1): 2})
        gaps.append(max(np.arccos(np.clip(at_ev[evs[v]] @ normals[near[v]], -1, 1)) for v in evs))
    assert gaps[1] < gaps[0] / 2.5 and gaps[1] < 0.15, gaps  # two halvings: about a quarter


# ----------------------------------------------------------------- masks of refined levels, in layouts

SPOT = SHARED / "data" / "cages" / "spot_control_mesh.obj"


def _named_points(layout, cage):
    """Global point -> ("vertex", v) or ("centre", f), from each point's owner sample."""
    named = {}
    for point, s in enumerate(layout.point_source.tolist()):
        p, n = int(layout.sample_patch[s]), int(layout.sample_n[s])
        face, c, ij = cage.faces[int(layout.patch_face[p])], int(layout.patch_subface[p]), tuple(layout.sample_ij[s].tolist())
        if c >= 0:
            named[point] = ("centre", int(layout.patch_face[p])) if ij == (n, n) else ("vertex", face[c]) if ij == (0, 0) else None
        else:
            corners = {(0, 0): 0, (n, 0): 1, (0, n): 2} if len(face) == 3 else {(0, 0): 0, (n, 0): 1, (n, n): 2, (0, n): 3}
            named[point] = ("vertex", face[corners[ij]]) if ij in corners else None
    return named


def _layout_masks(layout):
    """Global point -> two {cage vertex: float64 weight} rows, for the points with tangent masks."""
    found = {}
    for k, row in enumerate(layout.tangent_rows.tolist()):
        found[int(layout.undefined[row])] = [{int(v): float(w) for v, w in zip(layout.tangent_gather[k], weights) if w}
                                             for weights in layout.tangent_weights[k]]
    return found


def _refined_masks(scheme, refinement, w, mapping=None):
    """The exact masks at vertex w of ``refinement.mesh`` composed with its exact rows, each sum rounded
    by mpmath: two {coarse vertex: float64} rows (an independent path: one whole refinement step)."""
    from subdiv_jax.topology.patches import ev_neighbourhood

    coordinates, _, masks = exact_ev_tangent_masks(scheme, len(refinement.mesh.vertex_faces[w]))
    mapping = mapping or ev_neighbourhood(refinement.mesh, scheme, w)
    rows = []
    for u in masks:
        sums = {}
        for c, x in zip(coordinates, u):
            for t, y in refinement.rows[mapping[c]].items():
                sums[t] = sums.get(t, 0) + x * y
        rows.append({t: _reference_float(x) if isinstance(x, (FieldElement, QuadraticElement)) else float(x)
                     for t, x in sums.items() if x})
    return rows


def test_catmull_clark_masks_at_split_centres_and_next_to_non_quads_are_the_refined_cages(x64):
    """Spot (triangles and pentagons): every point without du x dv has masks; at the faces' centres and at
    the EVs next to non-quads they are the refined cage's masks at its EV times its exact rows, rounded
    once, and the normals are theirs."""
    import jax.numpy as jnp

    from subdiv_jax import refine
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(SPOT)
    mesh = cage.mesh
    surface = Surface(cage, "catmull-clark", 1, progress=False)
    layout = surface.layout
    masks = _layout_masks(layout)
    assert len(masks) == len(layout.undefined) == 100  # no area-weighted estimate left
    refinement = refine(mesh, "catmull-clark")
    named = _named_points(layout, cage)
    control = cage.vertices + np.random.default_rng(7).normal(scale=0.02, size=cage.vertices.shape)
    normals = np.asarray(surface.normals(jnp.asarray(control)))
    fine = np.array([sum(w * control[t] for t, w in row.items()) for row in refinement.rows])
    checked = {"centre": 0, "vertex": 0}
    for point in layout.undefined.tolist():
        kind, at = named[point]
        if kind == "vertex" and all(len(mesh.faces[f]) == 4 for f in mesh.vertex_faces[at]):
            continue  # matched at level 0 (the tests above)
        w = refinement.face_point(at) if kind == "centre" else at  # vertex points keep their index
        assert masks[point] == _refined_masks("catmull-clark", refinement, w)
        coordinates, float_masks = ev_tangent_masks("catmull-clark", len(refinement.mesh.vertex_faces[w]))
        from subdiv_jax.topology.patches import ev_neighbourhood

        mapping = ev_neighbourhood(refinement.mesh, "catmull-clark", w)
        reference = np.cross(*(float_masks @ fine[[mapping[c] for c in coordinates]]))
        assert abs(normals[point] @ reference) / np.linalg.norm(reference) > 1 - 1e-12
        checked[kind] += 1
    assert checked == {"centre": 20, "vertex": 20}, checked


def test_butterfly_masks_next_to_other_evs_are_one_steps(x64):
    """Butterfly's edge stencils change next to every EV: at an EV whose neighbours are EVs too (the
    icosahedron's twelve) the level-0 disk's matrix is not the mesh's, and the masks are those of the
    vertex after one step (its ring then regular) times the step's exact rows."""
    from subdiv_jax import refine
    from subdiv_jax.topology.cage import load_cage
    from subdiv_jax.topology.layout import surface_layout

    cage = load_cage(SHAPES / "loop_icosahedron.obj")
    layout = surface_layout(cage, "butterfly", 1, progress=False)
    masks, named = _layout_masks(layout), _named_points(layout, cage)
    refinement = refine(cage.mesh, "butterfly")
    assert len(masks) == 12
    level_zero = ev_tangent_masks("butterfly", 5)[1]
    for point, rows in masks.items():
        _, v = named[point]
        assert rows == _refined_masks("butterfly", refinement, v)
        assert max(len(row) for row in rows) > len(level_zero[0])  # wider than the cage's own ring


def _angles_near(cage, scheme, control, resolutions, point_of, near):
    """Per n: the largest angle between the limit normal at a named point and the normals of the samples
    ``near(n)`` (patch (i, j) next to it), over the patches around it."""
    import jax.numpy as jnp

    from subdiv_jax.evaluation.surface import Surface

    coarse = Surface(cage, scheme, resolutions[0], progress=False)
    named = _named_points(coarse.layout, cage)
    at = np.asarray(coarse.normals(jnp.asarray(control)))[[p for p, name in named.items() if name == point_of][0]]
    angles = []
    for n in resolutions:
        surface = Surface(cage, scheme, n, progress=False)
        layout = surface.layout
        normals = np.asarray(surface.normals(jnp.asarray(control)))
        found = []
        for s in range(len(layout.sample_point)):
            p = int(layout.sample_patch[s])
            ij = tuple(layout.sample_ij[s].tolist())
            if near(cage, layout, p, ij, int(layout.sample_n[s]), point_of):
                found.append(np.arccos(min(1.0, abs(normals[layout.sample_point[s]] @ at))))
        assert found
        angles.append(max(found))
    return np.array(angles)


def _next_to_centre(cage, layout, p, ij, n, point_of):
    return int(layout.patch_subface[p]) >= 0 and int(layout.patch_face[p]) == point_of[1] and ij == (n - 1, n - 1)


def _next_to_vertex(cage, layout, p, ij, n, point_of):
    face, c = cage.faces[int(layout.patch_face[p])], int(layout.patch_subface[p])
    if c >= 0:
        return face[c] == point_of[1] and ij == (1, 1)
    if len(face) != 4 or point_of[1] not in face:
        return False
    return ij == ((1, 1), (n - 1, 1), (n - 1, n - 1), (1, n - 1))[face.index(point_of[1])]


@pytest.mark.parametrize("scheme, point_of, near, resolutions, rate", [
    # Catmull-Clark: about halving (lambda_3 / lambda); Kobbelt: slower, its rate not reached yet at n = 32.
    ("catmull-clark", ("centre", 1), _next_to_centre, (2, 4, 8, 16), 0.7),  # a triangle's: valence 3 after one step
    ("catmull-clark", ("vertex", 0), _next_to_vertex, (2, 4, 8, 16), 0.7),  # the apex: four triangles around it
    ("catmull-clark", ("vertex", 4), _next_to_vertex, (2, 4, 8, 16), 0.7),  # a base corner: two triangles, the quad
    ("kobbelt", ("centre", 1), _next_to_centre, (4, 8, 16), 0.8),
    ("kobbelt", ("vertex", 0), _next_to_vertex, (4, 8, 16, 32), 0.8),
    ("kobbelt", ("vertex", 4), _next_to_vertex, (4, 8, 16, 32), 0.8),
])
def test_masks_of_refined_levels_are_the_limit_of_the_exact_sample_normals(x64, scheme, point_of, near, resolutions,
                                                                           rate):
    """On OpenSubdiv's pyramid (four triangles, one quad): the angle between the mask normal at a point
    whose masks come from a refined level (Kobbelt: every point, its net being the midpoint split) and
    the exact samples' normals one step (1/n) away shrinks geometrically as n doubles (a wrong plane
    would leave it at a constant)."""
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(SHAPES / "catmark_pyramid.obj")
    control = cage.vertices + np.random.default_rng(11).normal(scale=0.05, size=cage.vertices.shape)
    angles = _angles_near(cage, scheme, control, resolutions, point_of, near)
    ratios = angles[1:] / angles[:-1]
    assert np.all(ratios < 0.95) and ratios[-1] < rate, (angles, ratios)


@pytest.mark.parametrize("scheme", ["loop", "butterfly", "kobbelt"])
def test_spot_has_no_area_weighted_normals_left(scheme):
    """Every point of Spot's surfaces without du x dv gets limit tangent masks (Loop and Butterfly on a
    triangulated copy; Kobbelt on its midpoint split, every EV's masks from a refined level)."""
    from trimesh.geometry import triangulate_quads

    from subdiv_jax.topology.cage import Cage, load_cage
    from subdiv_jax.topology.layout import surface_layout

    cage = load_cage(SPOT)
    if scheme != "kobbelt":
        cage = Cage.from_arrays(cage.vertices, triangulate_quads(cage.faces))
    layout = surface_layout(cage, scheme, 1, progress=False)
    evs = sum(len(cage.mesh.vertex_faces[v]) != (6 if scheme != "kobbelt" else 4) for v in range(len(cage.vertices)))
    centres = 0 if scheme != "kobbelt" else sum(len(face) != 4 for face in cage.faces)
    assert len(layout.undefined) == evs + centres and len(layout.tangent_rows) == len(layout.undefined)


def test_masks_at_semi_sharp_vertices_are_those_of_the_level_where_their_sharpness_is_gone():
    """catmark_cubes_semisharp: vertices of sharpness 1.4 and 3 and the ends of creases of sharpness 2 are
    smooth EVs after 2, 3 and 2 steps; their masks are the masks there times the exact rows of the steps
    (whole refinements with the cage's features, composed exactly, rounded once by mpmath)."""
    from subdiv_jax import refine
    from subdiv_jax.topology.cage import load_cage
    from subdiv_jax.topology.layout import surface_layout

    cage = load_cage(SHAPES / "catmark_cubes_semisharp.obj")
    layout = surface_layout(cage, "catmull-clark", 2, progress=False)
    masks, named = _layout_masks(layout), _named_points(layout, cage)
    steps = [refine(cage.mesh, "catmull-clark", features=cage.features)]
    for _ in range(2):
        steps.append(refine(steps[-1].mesh, "catmull-clark", features=steps[-1].features))
    point_of = {name[1]: point for point, name in named.items() if name and name[0] == "vertex"}
    for v, level in ((0, 2), (16, 3), (8, 2)):
        step = steps[level - 1]
        assert step.features.vertex(v) == 0 and not any(
            step.features.edge(*step.mesh.edges[e]) for e in step.mesh.vertex_edges[v])  # smooth there
        if level > 1:  # and not one level earlier
            before = steps[level - 2].features
            assert before.vertex(v) or any(before.edge(*steps[level - 2].mesh.edges[e])
                                           for e in steps[level - 2].mesh.vertex_edges[v])
        composed = steps[0]
        for finer in steps[1:level]:  # rows of level-`level` vertices over the cage's
            rows = tuple(None if row is None else _times_rows(row, composed.rows) for row in finer.rows)
            composed = type(finer)(cage.mesh, finer.mesh, rows, finer.children, finer.features)
        assert masks[point_of[v]] == _refined_masks("catmull-clark", composed, v)


def _times_rows(row, rows):
    """``row`` (over a level's vertices) times ``rows`` (those vertices over the cage's), exactly."""
    result = {}
    for u, w in row.items():
        for t, x in rows[u].items():
            result[t] = result.get(t, 0) + w * x
    return {t: x for t, x in result.items() if x}


# ----------------------------------------------------------------- sector centres: planes and conventions


def _sector(scheme, kind, k):
    from subdiv_jax.tables.tangents import sector_normal_masks

    return sector_normal_masks(scheme, kind, k)


def _exact_moduli(disk, coordinates):
    """``(m, a)``: the multiplicity of the eigenvalue 1/2 of the exact S on ``coordinates`` and the number
    of its other eigenvalues (with multiplicity) of modulus in (1/2, 1), from the exact characteristic
    polynomial (python-flint: factored over Q, each factor's roots certified by arb balls)."""
    import flint

    index = {disk.index[c]: k for k, c in enumerate(coordinates)}
    entries = [flint.fmpq(0)] * (len(index) ** 2)
    for v, k in index.items():
        for u, w in disk.step[v].items():
            entries[k * len(index) + index[u]] = flint.fmpq(w.numerator, w.denominator)
    poly = flint.fmpq_mat(len(index), len(index), entries).charpoly()
    half, above = 0, 0
    for factor, power in poly.factor()[1]:
        if factor == flint.fmpq_poly([-1, 2]):
            half += power
            continue
        for root, multiplicity in factor.complex_roots():
            modulus = abs(root)
            assert modulus > 1 or modulus < 1 or factor == flint.fmpq_poly([-1, 1])  # decided
            assert modulus > flint.arb(0.5) or modulus < flint.arb(0.5)
            if modulus < 1 and modulus > flint.arb(0.5):
                above += power * multiplicity
    return half, above


OSD_SCHEMES = ["catmull-clark", "loop", "loop-warren"]


@pytest.mark.parametrize("scheme", OSD_SCHEMES)
def test_which_sectors_have_a_tangent_plane_and_why_the_others_have_none(scheme):
    """The exact eigenvalue structure that rules a plane in or out. The crease (or ray) tangents have the
    eigenvalue 1/2; the plane is the two top modes' only when at most one other eigenvalue has modulus at
    least 1/2 (with multiplicity: 1/2 itself twice counts two). A crease sector of k faces acts like half an EV of
    valence 2k: its frequency-2 mode has Loop's or Catmull-Clark's lambda(k) (0.55 at k = 5 for
    Catmull-Clark), which ties (k = 4) or beats (k >= 5) the crease tangent's 1/2, so at least three
    eigenvalues have modulus >= 1/2 and no plane holds the crease tangent (the normal inside the sector
    tends to one limit, on the crease to another); corners alike. Those take OpenSubdiv's masks."""
    quad = scheme == "catmull-clark"
    sources = {}
    for kind, sizes in (("crease", range(2, 9)), ("corner", range(1, 7))):
        for k in sizes:
            coordinates, _, source = _sector(scheme, kind, k)
            sources[(kind, k)] = source
            half, above = _exact_moduli(ev_disk(scheme, k, kind=kind), coordinates)
            if source == "eigenvectors":
                assert half + above <= 2 and half >= 1, (kind, k, half, above)
            elif (kind, k) != ("corner", 1):
                assert source == "opensubdiv" and half + above >= 3 and half >= 1, (kind, k, half, above)
    planes = {("crease", 2), ("crease", 3), ("corner", 1)} if quad else {
        ("crease", 2), ("crease", 3), ("crease", 4), ("crease", 5), ("corner", 2)}
    assert {key for key, source in sources.items() if source == "eigenvectors"} == planes
    if not quad:  # Loop's corner of one face: S has 1, 1/2, 1/2 only, the rays' plane (no third to compare)
        assert _exact_moduli(ev_disk(scheme, 1, kind="corner"), _sector(scheme, "corner", 1)[0]) == (2, 0)


def _osd_crease(quad: bool, k: int):
    """OpenSubdiv's ``assignCreaseLimitTangentMasks`` written out as in the C++ (the loop over i with
    ``sinThetaI``, ``sinThetaIplus1``), with creaseEnds = (0, k): ``(vertex weight, edge weights, face
    weights)`` of tan1 and tan2, exact in Q(cos 2 pi / 4k). sin is built by the recurrence
    ``sin((i+1) theta) = 2 cos(theta) sin(i theta) - sin((i-1) theta)`` from sin(theta) = cos(pi/2 - theta)."""
    F = field(4 * k)
    cos_theta, sin_theta = F.cos(2), F.cos(k - 2)
    sines = [F.zero, sin_theta]
    while len(sines) <= k + 1:
        sines.append(2 * cos_theta * sines[-1] - sines[-2])
    edges, faces = [F.zero] * (k + 1), [F.zero] * k
    tan1 = [F.zero, list(edges), list(faces)]
    tan1[1][0], tan1[1][k] = (F.element(Fraction(3, 2)), F.element(Fraction(-3, 2))) if not quad else (
        F.element(Fraction(1, 2)), F.element(Fraction(-1, 2)))
    vertex, edges = F.zero, list(edges)
    interior = k - 1
    if quad and interior == 1:
        vertex, edges[0], edges[1], edges[2] = F.element(Fraction(-4, 6)), Fraction(-1, 6), Fraction(4, 6), Fraction(-1, 6)
        faces = [F.element(Fraction(1, 6))] * 2
    elif quad and interior > 1:
        common = 1 / (k * (3 + cos_theta))
        R = (cos_theta + 1) / sin_theta
        vertex = 4 * R * (cos_theta - 1) * common
        edges[0] = edges[k] = -R * (1 + 2 * cos_theta) * common
        faces[0] = sin_theta * common
        for i in range(1, k):
            edges[i] = 4 * sines[i] * common
            faces[i] = (sines[i] + sines[i + 1]) * common
    elif not quad and interior == 2:
        root3 = F.cos(1) * 2
        assert root3 * root3 == 3 and root3 > 0
        vertex, edges = -root3, [-root3 / 2, root3, root3, -root3 / 2]
    elif not quad and interior > 2:
        edges[0] = edges[k] = -3 * sin_theta
        for i in range(1, interior + 1):
            edges[i] = -3 * 2 * (cos_theta - 1) * sines[i]
    elif not quad and interior == 1:
        vertex, edges[1] = F.element(-3), F.element(3)
    else:
        vertex, edges[0], edges[1] = F.element(-6), F.element(3), F.element(3)
    return tan1, [vertex, edges, faces if quad else []]


def _over_coordinates(mask, coordinates):
    """An OpenSubdiv mask (vertex, edge i, face i) over disk coordinates: edge i is ray i, face i the
    vertex (i, 1, 1) across face i from the centre (``SetFaceWeightsForFaceCenters(false)``)."""
    vertex, edges, faces = mask
    found = {(0, 0, 0): vertex, **{(i, 1, 0): w for i, w in enumerate(edges)},
             **{(i, 1, 1): w for i, w in enumerate(faces)}}
    assert set(c for c, w in found.items() if w) <= set(coordinates)
    return [found.get(c, 0) for c in coordinates]


@pytest.mark.parametrize("scheme, k", [("catmull-clark", k) for k in range(4, 9)]
                         + [(s, k) for s in ("loop", "loop-warren") for k in (6, 7, 8)])
def test_crease_sectors_without_a_plane_take_opensubdivs_masks_exactly(scheme, k):
    coordinates, masks, source = _sector(scheme, "crease", k)
    assert source == "opensubdiv"
    from subdiv_jax.tables.tangents import exact_tangent_rows

    rows = exact_tangent_rows(scheme, k, "crease")[1]
    expected = [_over_coordinates(mask, coordinates) for mask in _osd_crease(scheme == "catmull-clark", k)]
    for row, want in zip(rows, expected):
        assert [x == y for x, y in zip(row, want)] == [True] * len(want)
    rounded = np.array([[_reference_float(x) if isinstance(x, FieldElement) else float(x) for x in row] for row in rows])
    assert masks.tobytes() == rounded.tobytes()  # each weight correctly rounded


@pytest.mark.parametrize("scheme", OSD_SCHEMES)
def test_corner_masks_are_the_two_ray_tangents(scheme):
    """``assignCornerLimitTangentMasks``: ``e_0 - v`` and ``e_1 - v`` (times 3 for Loop); at a corner of
    one face those are the sector's two sharp rays, as ours. For more faces OpenSubdiv keeps edges 0 and 1
    (its vertex masks), ours the sector's own sharp rays 0 and k: the curves' end tangents, in the plane
    whenever one exists."""
    for k in range(1, 7):
        coordinates, masks, _ = _sector(scheme, "corner", k)
        rays = [[{(0, 0, 0): -1, (ray, 1, 0): 1}.get(c, 0) for c in coordinates] for ray in (0, k)]
        assert masks.tolist() == rays
        if k == 1:
            scale = 3 if scheme != "catmull-clark" else 1
            osd = [[{(0, 0, 0): -scale, (edge, 1, 0): scale}.get(c, 0) for c in coordinates] for edge in (0, 1)]
            assert (scale * masks).tolist() == osd


def _times_exact(u, disk, coordinates):
    return _times_step(disk, coordinates, u)


@pytest.mark.parametrize("scheme, k, agree", [
    ("catmull-clark", 1, True), ("catmull-clark", 2, True), ("catmull-clark", 3, False),
    ("loop", 1, True), ("loop", 2, True), ("loop", 3, True), ("loop", 4, False), ("loop", 5, False),
    ("loop-warren", 4, False)])
def test_where_our_crease_planes_and_opensubdivs_agree(scheme, k, agree):
    """Where the sector has a limit plane we keep ours. OpenSubdiv's cross tangent lies in it for the
    regular crease, the one-face crease and Loop's crease of three faces; Biermann's closed form (k >= 3
    Catmull-Clark, k >= 4 Loop) is not an eigenvector of these crease rules and leaves the plane:
    ``[a, t, t S]`` has rank 3, so no S-invariant plane holds a and t."""
    from subdiv_jax.tables.tangents import exact_tangent_rows

    coordinates, rows = exact_tangent_rows(scheme, k, "crease")
    F = field(4 * k)
    osd = _over_coordinates(_osd_crease(scheme == "catmull-clark", k)[1], coordinates)
    disk = ev_disk(scheme, k, kind="crease")
    if agree:
        assert all(isinstance(x, Fraction) for row in rows for x in row)  # ours rational here
        assert _rank([list(rows[0]), list(rows[1]), osd], F) == 2
    else:
        assert _rank([list(rows[0]), osd, _times_exact(osd, disk, coordinates)], F) == 3


@pytest.mark.parametrize("scheme", OSD_SCHEMES)
def test_one_face_crease_plane_is_the_curves_osculating_plane(scheme):
    """A crease sector of one face: S's eigenvalues below 1 are 1/2 (the curve tangent a = e_1 - e_0) and
    1/4 with one left eigenvector only, the curve's second difference D = e_0 + e_1 - 2 c (Catmull-Clark:
    1/4 is double and defective, its right eigenvector the face's far vertex alone; the interior mode's
    coefficient grows like n 4^-n D). So the normal tends to a x D, and the masks are a and D (OpenSubdiv's
    one-face masks span the same plane: (e_0 - e_1)/2 and 3 D)."""
    coordinates, masks, source = _sector(scheme, "crease", 1)
    assert source == "curve"
    disk = ev_disk(scheme, 1, kind="crease")
    Q = field(1)
    D = [{(0, 0, 0): -2, (0, 1, 0): 1, (1, 1, 0): 1}.get(c, 0) for c in coordinates]
    a = [{(0, 1, 0): -1, (1, 1, 0): 1}.get(c, 0) for c in coordinates]
    assert masks.tolist() == [a, D]
    assert _times_step(disk, coordinates, D) == [Fraction(x, 4) for x in D]
    assert _times_step(disk, coordinates, a) == [Fraction(x, 2) for x in a]
    index = {disk.index[c]: i for i, c in enumerate(coordinates)}
    S = [[Fraction(0)] * len(index) for _ in index]
    for v, i in index.items():
        for u, w in disk.step[v].items():
            S[i][index[u]] = Fraction(w)
    quarter = [[S[i][j] - (Fraction(1, 4) if i == j else 0) for i in range(len(S))] for j in range(len(S))]
    assert len(field_nullspace(quarter, Q)) == 1  # one left eigenvector for 1/4: D
    half, above = _exact_moduli(disk, coordinates)
    assert (half, above) == (1, 0)
    if scheme == "catmull-clark":
        right = field_nullspace([[S[i][j] - (Fraction(1, 4) if i == j else 0) for j in range(len(S))]
                                 for i in range(len(S))], Q)
        assert len(right) == 1 and [bool(x) for x in right[0]] == [c == (0, 1, 1) for c in coordinates]


def _sector_control(k, seed):
    """A random lift of the sector's own layout (ray t at angle pi t / k)."""
    rng = np.random.default_rng(seed)
    points = {}

    def control(c):
        if c not in points:
            s, i, j = c
            angles = np.pi * np.array([s, s + 1]) / k
            rays = np.stack([np.cos(angles), np.sin(angles), np.zeros(2)], axis=1)
            points[c] = i * rays[0] + j * rays[1] + [0, 0, 0.3 * rng.normal()] + 0.1 * rng.normal(size=3)
        return points[c]

    return control


def _sector_angles(scheme, k, resolutions, sample=(1, 1), seed=3):
    """Degrees between the masks' normal and ``du x dv`` of the exact crease-sector table at sample / n."""
    coordinates, masks, _ = _sector(scheme, "crease", k)
    control = _sector_control(k, seed)
    tangents = masks @ np.array([control(c) for c in coordinates])
    normal = np.cross(*tangents)
    normal /= np.linalg.norm(normal)
    assert abs(normal @ tangents[0]) < 1e-12 * np.linalg.norm(tangents[0])  # perpendicular to the crease
    angles = []
    for n in resolutions:
        table = ev_face_table(scheme, k, n, kind="crease")
        P = np.array([control(c) for c in table.support])
        row = table.samples.index(sample)
        cross = np.cross(table.array("du")[row] @ P, table.array("dv")[row] @ P)
        angles.append(np.degrees(np.arccos(min(1.0, abs(cross @ normal) / np.linalg.norm(cross)))))
    return np.array(angles)


def test_one_face_crease_normals_are_the_limit_of_the_exact_samples():
    """Loop: the angle halves (1/8 over 1/4). Catmull-Clark: the Jordan chain makes it shrink like
    1/level (angle times log2 n about constant, from 8 to 64); the interior mode's plane instead would
    leave a constant angle (angle times log2 n doubling)."""
    loop = _sector_angles("loop", 1, (4, 8, 16, 32))
    assert np.all(loop[1:] / loop[:-1] < 0.6), loop
    resolutions = (8, 16, 32, 64)
    quad = _sector_angles("catmull-clark", 1, resolutions, sample=(1, 0))
    scaled = quad * np.log2(resolutions)
    assert np.all(np.diff(quad) < 0) and scaled.max() < 1.15 * scaled.min(), (quad, scaled)


@pytest.mark.parametrize("scheme, k", [("butterfly", 1), ("butterfly", 3), ("kobbelt", 1), ("kobbelt", 2),
                                       ("kobbelt", 5)])
def test_boundary_curve_tangent_is_the_four_point_schemes(scheme, k):
    """Butterfly's and Kobbelt's boundary is the four-point curve: its limit tangent at a vertex is the
    left eigenvector for 1/2 of the four-point rule's local matrix on p_-2 .. p_2, over the first two
    vertices of each boundary ray (here built from ``rules.curves.four_point``'s mask, exactly); at
    Kobbelt's one-face boundary vertex the two rays end there (two tangents, one per ray)."""
    from subdiv_jax.rules.curves import four_point
    from subdiv_jax.tables.tangents import curve_tangent_mask

    curve = four_point()
    odd = [curve.coefficient(i) for i in (-3, -1, 1, 3)]  # weights of p_-1, p_0, p_1, p_2 at the midpoint
    assert odd == [Fraction(-1, 16), Fraction(9, 16), Fraction(9, 16), Fraction(-1, 16)] or sum(odd) == 1
    # S on (p_-2, p_-1, p_0, p_1, p_2): even points stay, odd ones take the rule.
    S = [[Fraction(0)] * 5 for _ in range(5)]
    S[0][1] = S[2][2] = S[4][3] = Fraction(1)
    for row, first in ((1, 0), (3, 1)):
        for j, w in enumerate(odd):
            S[row][first + j] = w
    left = field_nullspace([[S[i][j] - (Fraction(1, 2) if i == j else 0) for i in range(5)] for j in range(5)], field(1))
    assert len(left) == 1
    t = [x.as_fraction() / left[0][3].as_fraction() for x in left[0]]  # 1 on p_1
    assert t == [Fraction(1, 8), -1, 0, 1, Fraction(-1, 8)]
    coordinates, masks, source = _sector(scheme, "crease", k)
    if (scheme, k) == ("kobbelt", 1):
        assert curve_tangent_mask(scheme, k) is None  # two tangents, one per ray
        return
    want = {(0, 2, 0): t[0], (0, 1, 0): t[1], (k, 1, 0): t[3], (k, 2, 0): t[4]}  # ray 0 is p_-1, p_-2
    assert curve_tangent_mask(scheme, k) == (coordinates, tuple(want.get(c, 0) for c in coordinates))
    assert masks[0].tolist() == [float(want.get(c, 0)) for c in coordinates]


def test_butterfly_and_kobbelt_boundary_sources():
    """Which boundary sectors have a plane: the cross mode must be frequency one (one sign over the
    interior rays); Butterfly's sectors of 4 faces or more have a higher-frequency mode among the top two
    (0.469 at k = 4, 0.507 at k = 5), and take the frequency-one cross as convention."""
    found = {(s, k): _sector(s, "crease", k)[2] for s in ("butterfly", "kobbelt") for k in range(1, 9)}
    assert found == {**{("butterfly", 1): "curve", ("butterfly", 2): "eigenvectors", ("butterfly", 3): "eigenvectors"},
                     **{("butterfly", k): "frequency-one" for k in range(4, 9)},
                     **{("kobbelt", k): "eigenvectors" for k in range(1, 9)}}


@pytest.mark.parametrize("scheme, k", [("butterfly", 2), ("butterfly", 3), ("kobbelt", 1), ("kobbelt", 3)])
def test_boundary_masks_are_the_limit_of_the_exact_sample_normals(scheme, k):
    """The boundary sector's plane against ``du x dv`` of the exact tables at (1, 1) / n: the angle shrinks
    as n doubles (slowly where the next eigenvalue is close: Butterfly 0.469/0.5 at k = 2, Kobbelt
    0.41/0.5); a wrong plane (``e_k - e_0`` as the curve tangent) would keep it."""
    angles = _sector_angles(scheme, k, (4, 8, 16))
    assert np.all(angles[1:] / angles[:-1] < 0.9), angles


@pytest.mark.parametrize("name, scheme", [("catmark_xord_boundary", "catmull-clark"), ("loop_xord_boundary", "loop"),
                                          ("loop_xord_boundary", "butterfly")])
def test_cage_normals_at_sector_centres_are_mask_normals(x64, name, scheme):
    """Every point without ``du x dv`` has masks (no area-weighted estimate left): OpenSubdiv's masks at
    the creases of 4 to 8 faces and Loop's corners, Butterfly's boundary sectors; the normals are finite
    and unit, and at crease vertices perpendicular to the crease tangent (Catmull-Clark, Loop:
    ``P_b - P_a``). (A cage with one-face creases, catmark_tent, costs minutes of tables on an empty
    cache: those are checked on their tables above.)"""
    import jax.numpy as jnp

    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(SHAPES / f"{name}.obj")
    surface = Surface(cage, scheme, 1, progress=False)
    layout = surface.layout
    assert layout.tangent_rows is not None and len(layout.tangent_rows) == len(layout.undefined)
    control = cage.vertices + np.random.default_rng(2).normal(scale=0.05, size=cage.vertices.shape)
    normals = np.asarray(surface.normals(jnp.asarray(control)))
    assert np.isfinite(normals).all() and np.allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-12)
    if scheme == "butterfly":
        return
    named = _named_points(layout, cage)
    mesh = cage.mesh
    checked = 0
    for point in layout.undefined.tolist():
        _, v = named[point]
        if v in mesh.boundary_vertices and len(mesh.vertex_faces[v]) > 1:
            ends = [w for e in mesh.vertex_edges[v] for w in mesh.edges[e] if w != v and
                    sum(1 for f in mesh.vertex_faces[v] if w in mesh.faces[f]) == 1]
            tangent = control[ends[1]] - control[ends[0]]
            assert abs(tangent @ normals[point]) < 1e-12 * np.linalg.norm(tangent)
            checked += 1
    assert checked


# ----------------------------------------------------------------- one-face boundary vertices of Butterfly and Kobbelt


def _boundary_face_step(scheme):
    """``(support, S)``: the n = 4 table of the one-face boundary sector and the exact S (flint) on its
    support, which S maps into itself (the face's limit near the centre is a function of those points)."""
    import flint

    from subdiv_jax.exact.interpolatory_boundary import BOUNDARY_RINGS

    table = ev_face_table(scheme, 1, 4, kind="crease")
    disk = ev_disk(scheme, 1, BOUNDARY_RINGS, kind="crease")  # the table's own disk
    index = [disk.index[c] for c in table.support]
    assert all(set(disk.step[v]) <= set(index) for v in index)
    m = len(index)
    S = flint.fmpq_mat(m, m)
    for i, v in enumerate(index):
        for u, w in disk.step[v].items():
            S[i, index.index(u)] = flint.fmpq(w.numerator, w.denominator)
    return table, S


def _factor_powers(S):
    """``{root: power}`` for the rational roots of S's characteristic polynomial, and the largest modulus
    of its other roots (an arb ball's upper bound)."""
    import flint

    rational, other = {}, flint.arb(0)
    for factor, power in S.charpoly().factor()[1]:
        if factor.degree() == 1:
            rational[Fraction(-int(factor[0].p) * int(factor[1].q), int(factor[0].q) * int(factor[1].p))] = power
        else:
            other = max([other] + [abs(root) for root, _ in factor.complex_roots()], key=lambda x: x.upper())
    return rational, other


def _pushed_normals(table, S, control, sample, levels):
    """The exact ``du x dv`` (Fractions) at ``sample / (4 2^L)`` for L in ``levels``: the face's corner
    child is the face again at half the parameter, so ``du_2n = 2 du_n S`` (the factor 2 dropped: only
    the direction is used)."""
    import flint

    k = table.samples.index(sample)
    du, dv = (flint.fmpq_mat(1, len(table.support), [flint.fmpq(x.numerator, x.denominator) for x in rows[k]])
              for rows in (table.du, table.dv))
    P = flint.fmpq_mat(len(table.support), 3, [flint.fmpq(*Fraction(x).as_integer_ratio())
                                               for c in table.support for x in control(c)])
    normals = {}
    for level in range(max(levels) + 1):
        if level in levels:
            a, b = ([Fraction(int(x.p), int(x.q)) for x in (row * P).entries()] for row in (du, dv))
            normals[level] = _exact_cross(a, b)
        du, dv = du * S, dv * S
    return normals


def _exact_cross(a, b):
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def _angle_to(normal, exact):
    """Degrees between a float unit normal and an exact vector (rounded after normalising exactly)."""
    scale = max(abs(x) for x in exact)
    vector = np.array([float(x / scale) for x in exact])
    return np.degrees(np.arccos(min(1.0, abs(vector @ normal) / np.linalg.norm(vector))))


def test_butterfly_one_face_boundary_normal_is_the_jordan_chains():
    """Butterfly's boundary vertex of one triangle. On the face's support (10 points, closed under S) S has
    eigenvalues 1, 1/2, 1/4 twice with one left eigenvector (a Jordan chain: the four-point curve's own
    1/4 is defective), then 1/8 and below. The left vectors are the curve's: the tangent a (1/2) and the
    second difference D (1/4), the masks. Writing P_L = S^L P in the right Jordan basis, the generalised
    vector's limit function grows like 4 log2(1/|p|) times the eigenvector's, f_r, so the normal is
    a x D + O(1 / log n) wherever f_r is not a function of the tangent's f_h: J(f_h, f_r) has one sign on
    the whole face but the centre. So one limit from every direction, reached like 1/log2 n (as
    Catmull-Clark's): 1/angle grows by the same amount per level, from n = 2^12 to 2^42. (With the
    sector control of seed 3 the angle at (0, 1) stays near 0.10 degrees from n = 16 to 64, 0.017 at
    2^42.)"""
    import flint

    table, S = _boundary_face_step("butterfly")
    m = S.nrows()
    rational, other = _factor_powers(S)
    assert {x: p for x, p in rational.items() if abs(x) >= Fraction(1, 4)} == {
        Fraction(1): 1, Fraction(1, 2): 1, Fraction(1, 4): 2}
    assert other.upper() < 0.25 and max(abs(x) for x in rational if abs(x) < Fraction(1, 4)) < Fraction(1, 4)
    identity = flint.fmpq_mat(m, m, [int(i == j) for i in range(m) for j in range(m)])
    quarter = S - identity * flint.fmpq(1, 4)
    assert (quarter.rank(), (quarter * quarter).rank()) == (m - 1, m - 2)  # one chain of length 2
    from subdiv_jax.tables.tangents import exact_tangent_rows

    coordinates, rows = exact_tangent_rows("butterfly", 1, "crease")
    assert _sector("butterfly", "crease", 1)[2] == "curve"
    a, D = ([flint.fmpq(*Fraction(dict(zip(coordinates, row)).get(c, 0)).as_integer_ratio()) for c in table.support]
            for row in rows)
    for vector, eigenvalue in ((a, flint.fmpq(1, 2)), (D, flint.fmpq(1, 4))):
        u = flint.fmpq_mat(1, m, vector)
        assert u * S == u * eigenvalue and any(vector)
    Q = field(1)
    entries = [[Fraction(int(S[i, j].p), int(S[i, j].q)) for j in range(m)] for i in range(m)]
    right = {x: field_nullspace([[entries[i][j] - (x if i == j else 0) for j in range(m)] for i in range(m)], Q)
             for x in (Fraction(1, 2), Fraction(1, 4))}
    assert [len(v) for v in right.values()] == [1, 1]
    f_h, f_r = ([x.as_fraction() for x in right[x][0]] for x in right)
    du, dv = table.du, table.dv
    jacobians = []
    for k, sample in enumerate(table.samples):
        if du[k] is None:
            continue  # the centre
        gradient = [[sum(w * x for w, x in zip(rows[k], f)) for rows in (du, dv)] for f in (f_h, f_r)]
        jacobians.append(gradient[0][0] * gradient[1][1] - gradient[0][1] * gradient[1][0])
    assert all(j > 0 for j in jacobians) or all(j < 0 for j in jacobians)

    control = _sector_control(1, 3)
    coordinates, masks, _ = _sector("butterfly", "crease", 1)
    tangents = masks @ np.array([control(c) for c in coordinates])
    normal = np.cross(*tangents) / np.linalg.norm(np.cross(*tangents))
    levels = (2, 10, 20, 30, 40)
    for sample in ((1, 0), (0, 1), (1, 1)):
        pushed = _pushed_normals(table, S, control, sample, levels)
        angles = np.array([_angle_to(normal, pushed[level]) for level in levels])
        steps = np.diff(1 / angles[1:])  # per 10 levels
        assert np.all(steps > 0) and steps.max() < 1.02 * steps.min(), (sample, angles, steps)
        assert angles[-1] < angles[0] / 4, (sample, angles)


def test_pushed_sample_normals_are_the_tables():
    """``du_2n = 2 du_n S`` at the corner samples: the exact tables at n = 8, 16 are the n = 4 rows pushed."""
    for scheme in ("butterfly", "kobbelt"):
        table, S = _boundary_face_step(scheme)
        control = _sector_control(1, 3)
        for sample in ((1, 0), (0, 1), (1, 1)):
            pushed = _pushed_normals(table, S, control, sample, (1, 2))
            for level, n in ((1, 8), (2, 16)):
                finer = ev_face_table(scheme, 1, n, kind="crease")
                k = finer.samples.index(sample)
                P = [[Fraction(x) for x in control(c)] for c in finer.support]
                a, b = ([sum(w * p[d] for w, p in zip(rows[k], P)) for d in range(3)] for rows in (finer.du, finer.dv))
                cross = _exact_cross(a, b)
                ratio = next(x / y for x, y in zip(cross, pushed[level]) if y)
                assert ratio > 0 and all(x == ratio * y for x, y in zip(cross, pushed[level])), (scheme, sample, n)


def test_kobbelt_one_face_boundary_normal_is_the_two_ray_tangents():
    """Kobbelt's boundary vertex of one quad ends both rays' curves: on the face's support (16 points,
    closed under S) S is diagonalisable with 1, 1/2 twice (the two rays' tangents, the masks) and then
    1/4: the normal tends to the rays' plane from every direction, the angle about halving per level."""
    import flint

    table, S = _boundary_face_step("kobbelt")
    m = S.nrows()
    rational, other = _factor_powers(S)
    assert {x: p for x, p in rational.items() if abs(x) >= Fraction(1, 4)} == {
        Fraction(1): 1, Fraction(1, 2): 2, Fraction(1, 4): 1}
    assert other.upper() < 0.25
    identity = flint.fmpq_mat(m, m, [int(i == j) for i in range(m) for j in range(m)])
    assert (S - identity * flint.fmpq(1, 2)).rank() == m - 2  # semisimple
    coordinates, masks, source = _sector("kobbelt", "crease", 1)
    assert source == "eigenvectors"
    control = _sector_control(1, 3)
    tangents = masks @ np.array([control(c) for c in coordinates])
    normal = np.cross(*tangents) / np.linalg.norm(np.cross(*tangents))
    levels = tuple(range(4, 13, 2))
    for sample in ((1, 0), (0, 1), (1, 1)):
        pushed = _pushed_normals(table, S, control, sample, levels)
        angles = np.array([_angle_to(normal, pushed[level]) for level in levels])
        assert np.all(angles[1:] / angles[:-1] < 0.3) and angles[-1] < 1e-2, (sample, angles)
