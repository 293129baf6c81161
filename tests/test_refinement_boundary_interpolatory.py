"""Exact refinement of open meshes with the interpolatory schemes: the modified Butterfly and Kobbelt.

References: OpenMesh's ``ModifiedButterflyT`` itself where Debian's libopenmesh-dev is installed
(``references.openmesh_butterfly``), the four-point curve scheme along boundaries, polynomial
reproduction on the regular lattices cut to a half-plane, and the tensor product of the
one-dimensional four-point rule (with its linearly extrapolated end) on open quad nets.
"""

from __future__ import annotations

import random
from fractions import Fraction

import numpy as np
import pytest
from conftest import SHARED
from references import openmesh_butterfly, read_obj
from scipy.spatial import cKDTree

from subdiv_jax.exact.fields import FieldElement
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import refine
from subdiv_jax.rules.sharpness import BoundaryInterpolation, SharpFeatures, SubdivisionOptions

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
OPENMESH_SHAPES = ["loop_triangle_edgeonly", "loop_saddle_edgeonly", "loop_xord_boundary", "loop_pole8",
                   "loop_xord_interior"]
INTERPOLATORY = ["butterfly", "kobbelt"]
FOUR_POINT = (Fraction(-1, 16), Fraction(9, 16), Fraction(9, 16), Fraction(-1, 16))


def _apply(rows, points: np.ndarray) -> np.ndarray:
    def value(w) -> float:
        return float(w.to_float()) if isinstance(w, FieldElement) else float(w)

    return np.array([sum(value(w) * points[v] for v, w in row.items()) for row in rows])


def _boundary_loop_neighbours(mesh: PolygonMesh) -> dict[int, set[int]]:
    """Each boundary vertex's neighbours along the boundary (independent of the library's helper)."""
    out: dict[int, set[int]] = {}
    for (a, b) in mesh.halfedges:
        if (b, a) not in mesh.halfedges:
            out.setdefault(a, set()).add(b)
            out.setdefault(b, set()).add(a)
    return out


def _lattice(width: int, height: int, triangles: bool):
    """The rectangle [0, width] x [0, height] of the triangle lattice (diagonal (1, 1)) or the quad lattice."""
    vid = {(i, j): j * (width + 1) + i for j in range(height + 1) for i in range(width + 1)}
    faces = []
    for j in range(height):
        for i in range(width):
            a, b, c, d = vid[(i, j)], vid[(i + 1, j)], vid[(i + 1, j + 1)], vid[(i, j + 1)]
            faces += [(a, b, c), (a, c, d)] if triangles else [(a, b, c, d)]
    return PolygonMesh.from_faces(faces), {v: p for p, v in vid.items()}


def _fine_positions(step, position) -> dict[int, tuple[Fraction, Fraction]]:
    """Lattice positions (coarse units) of the fine vertices: vertices, edge midpoints, face centres."""
    coarse = step.coarse
    fine = {v: tuple(map(Fraction, position[v])) for v in range(coarse.num_vertices)}
    for a, b in coarse.edges:
        fine[step.edge_point(a, b)] = tuple(Fraction(position[a][k] + position[b][k], 2) for k in range(2))
    if len(step.rows) > coarse.num_vertices + len(coarse.edges):
        for f, face in enumerate(coarse.faces):
            fine[step.face_point(f)] = tuple(sum(Fraction(position[v][k]) for v in face) / len(face) for k in range(2))
    return fine


def _reproduces(row, position, x, monomial) -> bool:
    p, q = monomial
    return sum(w * Fraction(position[v][0]) ** p * Fraction(position[v][1]) ** q for v, w in row.items()) == x[0] ** p * x[1] ** q


MONOMIALS = [(p, q) for p in range(4) for q in range(4) if p + q <= 3]


# ---------------------------------------------------------------------------
# The modified Butterfly
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape", OPENMESH_SHAPES)
def test_butterfly_boundary_edges_take_the_four_point_rule_and_vertices_stay(shape):
    _, faces = read_obj(SHAPES / f"{shape}.obj")
    mesh = PolygonMesh.from_faces(faces)
    step = refine(mesh, "butterfly")
    along = _boundary_loop_neighbours(mesh)
    assert along, "an open mesh"
    assert all(step.rows[v] == {v: 1} for v in range(mesh.num_vertices))
    for a, b in mesh.edges:
        if (a, b) in mesh.halfedges and (b, a) in mesh.halfedges:
            continue
        (x,), (y,) = along[a] - {b}, along[b] - {a}
        want: dict = {}
        for v, w in zip((x, a, b, y), FOUR_POINT):
            want[v] = want.get(v, 0) + w
        assert step.rows[step.edge_point(a, b)] == want
    assert all(sum(row.values()) == 1 for row in step.rows)


def test_butterfly_on_a_single_triangle():
    step = refine(PolygonMesh.from_faces([(0, 1, 2)]), "butterfly")
    assert step.rows[step.edge_point(0, 1)] == {0: Fraction(9, 16), 1: Fraction(9, 16), 2: Fraction(-1, 8)}


@pytest.fixture(scope="module")
def openmesh_build(tmp_path_factory):
    return tmp_path_factory.mktemp("openmesh")


@pytest.mark.parametrize("shape", OPENMESH_SHAPES)
def test_butterfly_matches_openmesh(shape, openmesh_build):
    """Two levels against OpenMesh's ModifiedButterflyT (float64): the same point sets, a bijection."""
    vertices, faces = read_obj(SHAPES / f"{shape}.obj")
    levels = 2
    expected = openmesh_butterfly(vertices, faces, levels, openmesh_build)
    if expected is None:
        pytest.skip("OpenMesh (libopenmesh-dev) or g++ is not installed")
    mesh, points = PolygonMesh.from_faces(faces, len(vertices)), np.array(vertices)
    scale = np.ptp(points, axis=0).max()
    for level in range(levels):
        step = refine(mesh, "butterfly")
        mesh, points = step.mesh, _apply(step.rows, points)
        assert len(points) == len(expected[level])
        distance, match = cKDTree(expected[level]).query(points)
        assert distance.max() < 1e-12 * scale, (level, distance.max())
        assert len(set(match.tolist())) == len(points)


def _four_point_curve(values: dict[Fraction, Fraction], levels: int) -> dict[Fraction, Fraction]:
    """The four-point scheme on a line, where all four points are known (open ends shrink)."""
    for level in range(levels):
        h = Fraction(1, 2 ** (level + 1))
        refined = dict(values)
        for x in values:
            points = [x - 2 * h, x, x + 2 * h, x + 4 * h]
            if all(p in values for p in points):
                refined[x + h] = sum(w * values[p] for w, p in zip(FOUR_POINT, points))
        values = refined
    return values


@pytest.mark.parametrize("scheme", INTERPOLATORY)
def test_boundary_curve_is_the_four_point_curve_of_the_boundary_polygon(scheme):
    """Two levels on a lattice rectangle: the bottom boundary's fine points are the four-point scheme of
    the bottom boundary's coarse values alone (interior values are random and do not matter)."""
    width, height = 10, 5
    mesh, position = _lattice(width, height, scheme == "butterfly")
    rng = random.Random(7)
    values = {v: Fraction(rng.randint(-99, 99), rng.randint(1, 9)) for v in range(mesh.num_vertices)}
    curve = _four_point_curve({Fraction(p[0]): values[v] for v, p in position.items() if p[1] == 0}, 2)
    for _ in range(2):
        step = refine(mesh, scheme)
        position = _fine_positions(step, position)
        values = {f: sum(w * values[v] for v, w in row.items()) for f, row in enumerate(step.rows)}
        mesh = step.mesh
    got = {p[0]: values[v] for v, p in position.items() if p[1] == 0}
    checked = [x for x in curve if 1 < x < width - 1]
    assert len(checked) == 29  # quarter steps in (1, 9) where the truncated curve is known
    assert all(got[x] == curve[x] for x in checked)


def test_butterfly_polynomial_reproduction_on_the_half_plane():
    """Triangle lattice cut along j = 0. Rows whose stencil stays inside reproduce cubics (the regular
    scheme); boundary rows reproduce cubics (the four-point rule; every polynomial vanishing at j = 0 is
    reproduced by it trivially); the interior edges at the boundary, whose wings are reflected, reproduce
    linear polynomials (and i^2, i^3, j^3) but not j^2, i j, i j^2, i^2 j: their degree of polynomial
    reproduction is exactly 1 (lattice coordinates (i, j), j = 0 the boundary)."""
    width, height = 12, 8
    mesh, position = _lattice(width, height, True)
    step = refine(mesh, "butterfly")
    fine = _fine_positions(step, position)
    seen = {"boundary": 0, "next to it": 0, "inside": 0}
    for a, b in mesh.edges:
        (ia, ja), (ib, jb) = position[a], position[b]
        if min(ia, ib) < 4 or max(ia, ib) > width - 4 or max(ja, jb) > height - 4:
            continue  # far from the other sides and their corners
        e = step.edge_point(a, b)
        failing = {m for m in MONOMIALS if not _reproduces(step.rows[e], position, fine[e], m)}
        if ja == jb == 0:
            seen["boundary"] += 1
            assert not failing
        elif min(ja, jb) == 0:
            seen["next to it"] += 1
            assert failing == {(0, 2), (1, 1), (1, 2), (2, 1)}, (position[a], position[b])
        else:
            seen["inside"] += 1
            assert not failing
    assert min(seen.values()) > 0, seen


def test_butterfly_rows_next_to_the_boundary_by_hand():
    """The vertical edge from a boundary vertex (valence 4: the valence of a boundary vertex is not read)
    to an interior regular vertex: the 8-point stencil with the two wings below the boundary reflected."""
    mesh, position = _lattice(8, 6, True)
    vid = {p: v for v, p in position.items()}
    step = refine(mesh, "butterfly")
    row = step.rows[step.edge_point(vid[(4, 0)], vid[(4, 1)])]
    # Ends (4,0), (4,1); opposite (5,1), (3,0); wings (5,2), (3,1) inside, (5,0) and (3,-1) outside:
    # (3,-1) = (4,0) + (3,0) - (4,1) reflected across the boundary edge (3,0)-(4,0); (5,0) is inside.
    want = {(4, 0): Fraction(1, 2), (4, 1): Fraction(1, 2), (5, 1): Fraction(1, 8), (3, 0): Fraction(1, 8),
            (5, 2): Fraction(-1, 16), (3, 1): Fraction(-1, 16), (5, 0): Fraction(-1, 16)}
    for p, w in {(4, 0): -1, (3, 0): -1, (4, 1): 1}.items():
        want[p] += Fraction(w, 16)
    assert {position[v]: w for v, w in row.items()} == {p: w for p, w in want.items() if w}


@pytest.mark.parametrize("valence", [3, 4, 5, 7])
def test_butterfly_irregular_interior_end_next_to_the_boundary_takes_its_one_sided_stencil(valence):
    """The centre of a fan of K triangles (every neighbour on the boundary): its edges take its own
    stencil alone (a boundary end has none), as OpenMesh does; the rim edges the four-point rule."""
    from subdiv_jax.exact.refinement import exact_weight
    from subdiv_jax.rules import butterfly

    k = valence
    mesh = PolygonMesh.from_faces([(0, 1 + j, 1 + (j + 1) % k) for j in range(k)])
    step = refine(mesh, "butterfly")
    weights = [exact_weight(s) for s in butterfly.extraordinary_weights(k)]
    for j in range(k):
        want: dict = {0: Fraction(3, 4)}
        for m in range(k):  # neighbour 1 + (j + m) % k gets s_m (s_m = s_(K-m): either direction)
            want[1 + (j + m) % k] = want.get(1 + (j + m) % k, 0) + weights[m]
        assert step.rows[step.edge_point(0, 1 + j)] == {v: w for v, w in want.items() if w != 0}


@pytest.mark.parametrize("scheme", INTERPOLATORY)
def test_local_patches_still_leave_rows_at_the_cut_unknown(scheme):
    """``local=True``: the patch's boundary is a cut, not a boundary; rows that need what it removes are None,
    the others equal the rows of the whole mesh."""
    triangles = scheme == "butterfly"
    mesh, position = _lattice(10, 10, triangles)
    vid = {p: v for v, p in position.items()}
    full = refine(mesh, scheme)
    keep = [f for f, face in enumerate(mesh.faces) if all(2 <= position[v][0] <= 8 and 2 <= position[v][1] <= 8 for v in face)]
    used = sorted({v for f in keep for v in mesh.faces[f]})
    new = {v: i for i, v in enumerate(used)}
    patch = PolygonMesh.from_faces([tuple(new[v] for v in mesh.faces[f]) for f in keep])
    local = refine(patch, scheme, local=True)
    cut_edge = local.edge_point(new[vid[(2, 2)]], new[vid[(3, 2)]])
    assert local.rows[cut_edge] is None
    inside = (new[vid[(5, 5)]], new[vid[(6, 5)]])
    old = {u: v for v, u in new.items()}
    assert {old[u]: w for u, w in local.rows[local.edge_point(*inside)].items()} == full.rows[full.edge_point(vid[(5, 5)], vid[(6, 5)])]
    assert all(row == {v: 1} for v, row in enumerate(local.rows[: patch.num_vertices]))


@pytest.mark.parametrize("scheme", INTERPOLATORY)
def test_sharp_features_are_refused_by_name(scheme):
    mesh, _ = _lattice(3, 3, scheme == "butterfly")
    with pytest.raises(ValueError, match=rf"scheme '{scheme}' has no rules for sharp features \(edge \(0, 1\) has sharpness 2\)"):
        refine(mesh, scheme, features=SharpFeatures({(0, 1): 2}))
    with pytest.raises(ValueError, match=r"\(vertex 5 has sharpness 10\)"):
        refine(mesh, scheme, features=SharpFeatures(vertices={5: 10}))
    with pytest.raises(ValueError, match=r"\(face 1 is a hole\)"):
        refine(mesh, scheme, features=SharpFeatures(holes={1}))
    with pytest.raises(ValueError, match="boundary interpolation NONE"):
        refine(mesh, scheme, features=SharpFeatures(options=SubdivisionOptions(BoundaryInterpolation.NONE)))
    corner = SharpFeatures(options=SubdivisionOptions(BoundaryInterpolation.EDGE_AND_CORNER))
    assert refine(mesh, scheme, features=corner).rows == refine(mesh, scheme).rows


# ---------------------------------------------------------------------------
# Kobbelt's scheme
# ---------------------------------------------------------------------------

KOBBELT_SHAPES = ["catmark_edgeonly", "catmark_xord_boundary", "catmark_dart_edgeonly", "catmark_quadstrips",
                  "catmark_helmet", "catmark_flap", "catmark_tent", "catmark_gregory_test1"]


def _open_four_point(n: int) -> list[dict[int, Fraction]]:
    """The four-point rule on the open polygon 0..n with the virtual end points 2 p_0 - p_1, 2 p_n - p_(n-1):
    rows of the fine points 0..2n (the one-dimensional rule of the boundary and of the half-plane)."""
    def point(i: int) -> dict[int, Fraction]:
        if i < 0:
            return {0: Fraction(2), 1: Fraction(-1)}
        if i > n:
            return {n: Fraction(2), n - 1: Fraction(-1)}
        return {i: Fraction(1)}

    rows = []
    for m in range(2 * n + 1):
        if m % 2 == 0:
            rows.append({m // 2: Fraction(1)})
            continue
        i = m // 2
        row: dict[int, Fraction] = {}
        for p, w in zip((i - 1, i, i + 1, i + 2), FOUR_POINT):
            for v, x in point(p).items():
                row[v] = row.get(v, 0) + w * x
        rows.append({v: w for v, w in row.items() if w})
    return rows


@pytest.mark.parametrize("width, height", [(6, 5), (3, 3), (4, 2), (5, 1), (1, 1)])
def test_kobbelt_on_a_lattice_rectangle_is_the_tensor_product_of_the_open_four_point_rule(width, height):
    """Every row (boundary, corner, one-quad strips and the lone quad included) is S_x (x) S_y, S the four-point
    rule with linearly extrapolated ends: the half-plane and quadrant structure of the regular rules."""
    mesh, position = _lattice(width, height, False)
    step = refine(mesh, "kobbelt")
    fine = _fine_positions(step, position)
    sx, sy = _open_four_point(width), _open_four_point(height)
    vid = {p: v for v, p in position.items()}
    for f, row in enumerate(step.rows):
        mx, my = (int(2 * c) for c in fine[f])
        want = {vid[(i, j)]: wx * wy for i, wx in sx[mx].items() for j, wy in sy[my].items()}
        assert row == {v: w for v, w in want.items() if w}, fine[f]


@pytest.mark.parametrize("shape", KOBBELT_SHAPES)
def test_kobbelt_boundary_edges_take_the_four_point_rule_along_the_boundary(shape):
    _, faces = read_obj(SHAPES / f"{shape}.obj")
    mesh = PolygonMesh.from_faces(faces)
    step = refine(mesh, "kobbelt")
    along = _boundary_loop_neighbours(mesh)
    assert all(step.rows[v] == {v: 1} for v in range(mesh.num_vertices))
    assert all(sum(row.values()) == 1 for row in step.rows)  # affine combinations: affine invariance
    checked = 0
    for a, b in mesh.edges:
        if (a, b) in mesh.halfedges and (b, a) in mesh.halfedges:
            continue
        want: dict = {a: FOUR_POINT[1], b: FOUR_POINT[2]}
        for v, u, w in ((a, b, FOUR_POINT[0]), (b, a, FOUR_POINT[3])):
            behind = {v: 2, u: -1} if len(mesh.vertex_faces[v]) == 1 else {next(iter(along[v] - {u})): 1}
            for x, y in behind.items():
                want[x] = want.get(x, 0) + w * y
        assert step.rows[step.edge_point(a, b)] == {v: w for v, w in want.items() if w}
        checked += 1
    assert checked == len([v for v in along])  # one boundary edge per boundary vertex on closed loops


def _rows_by_name(step):
    """Rows keyed by what they refine: ('v', v), ('e', a, b) with a < b, ('f', frozenset of the face)."""
    coarse = step.coarse
    out = {("v", v): step.rows[v] for v in range(coarse.num_vertices)}
    out.update({("e", a, b): step.rows[step.edge_point(a, b)] for a, b in coarse.edges})
    out.update({("f", frozenset(face)): step.rows[step.face_point(f)] for f, face in enumerate(coarse.faces)})
    return out


@pytest.mark.parametrize("shape", KOBBELT_SHAPES)
def test_kobbelt_boundary_rules_do_not_depend_on_orientation_or_face_start(shape):
    """Mirroring the net (every face reversed) and starting each face at another corner change no row."""
    _, faces = read_obj(SHAPES / f"{shape}.obj")
    reference = _rows_by_name(refine(PolygonMesh.from_faces(faces), "kobbelt"))
    mirrored = [tuple(reversed(face)) for face in faces]
    rotated = [tuple(face[(k + f) % len(face):] + face[:(k + f) % len(face)]) for f, face in enumerate(faces) for k in [1]]
    for variant in (mirrored, rotated):
        assert _rows_by_name(refine(PolygonMesh.from_faces(variant), "kobbelt")) == reference


def test_kobbelt_boundary_rules_are_affine_invariant_on_points():
    """Refining an affine image of the points gives the affine image of the refined points (exactly)."""
    _, faces = read_obj(SHAPES / "catmark_xord_boundary.obj")
    mesh = PolygonMesh.from_faces(faces)
    rng = random.Random(3)
    points = [tuple(Fraction(rng.randint(-50, 50), 7) for _ in range(3)) for _ in range(mesh.num_vertices)]
    matrix = [[Fraction(rng.randint(-5, 5), 3) for _ in range(3)] for _ in range(3)]
    shift = [Fraction(rng.randint(-9, 9), 2) for _ in range(3)]

    def affine(p):
        return tuple(sum(matrix[r][c] * p[c] for c in range(3)) + shift[r] for r in range(3))

    step = refine(mesh, "kobbelt")

    def refined(pts):
        return [tuple(sum(w * pts[v][k] for v, w in row.items()) for k in range(3)) for row in step.rows]

    assert refined([affine(p) for p in points]) == [affine(p) for p in refined(points)]


def test_kobbelt_boundary_virtual_points_by_hand():
    """A boundary vertex with three faces (two interior edges): behind it 2 b - mean of their far ends."""
    # A 2 x 2 block of quads with the top-right one removed: vertex (1, 1) is on the boundary with 3 faces.
    mesh, position = _lattice(2, 2, False)
    vid = {p: v for v, p in position.items()}
    keep = [f for f, face in enumerate(mesh.faces) if vid[(2, 2)] not in face]
    net = PolygonMesh.from_faces([mesh.faces[f] for f in keep], mesh.num_vertices)
    step = refine(net, "kobbelt")
    b = vid[(1, 1)]
    row = step.rows[step.edge_point(vid[(1, 0)], b)]
    # Edge (1,0)-(1,1): behind (1,0) (two faces) 2 (1,0) - (1,1); behind (1,1): 2 (1,1) - ((1,0) + (0,1))/2.
    want = {vid[(1, 0)]: Fraction(9, 16) - Fraction(2, 16), b: Fraction(9, 16) + Fraction(1, 16) - Fraction(2, 16)}
    want[vid[(1, 0)]] += Fraction(1, 32)
    want[vid[(0, 1)]] = Fraction(1, 32)
    assert row == want


def test_kobbelt_polynomial_reproduction_on_the_half_plane():
    """Quad lattice cut along j = 0. The regular rows reproduce every x^p y^q with p, q <= 3 (the tensor
    four-point rule); the rows at j = 1/2, whose virtual points 2 p_0 - p_1 mirror p_1 in the boundary,
    all but those with q = 2 (the mirror keeps functions odd about j = 0: y and y^3, not y^2), so their
    degree of reproduction is exactly 1; every other row (boundary rows included) all of them."""
    width, height = 12, 8
    mesh, position = _lattice(width, height, False)
    step = refine(mesh, "kobbelt")
    fine = _fine_positions(step, position)
    monomials = [(p, q) for p in range(4) for q in range(4)]
    seen = set()
    for f, row in enumerate(step.rows):
        x, y = fine[f]
        if not (4 <= x <= width - 4 and y <= height - 4):
            continue  # far from the other sides and their corners
        failing = {m for m in monomials if not _reproduces(row, position, fine[f], m)}
        assert failing == ({m for m in monomials if m[1] == 2} if y == Fraction(1, 2) else set()), fine[f]
        seen.add(y)
    assert {Fraction(0), Fraction(1, 2), Fraction(1), Fraction(3, 2)} <= seen
