"""Exact refinement with OpenSubdiv's sharp features: boundaries, creases, corners, holes, options.

References: OpenSubdiv's Hbr refinements of its regression shapes (float32,
``hbr_baseline``), OpenSubdiv's Far library itself where Debian's libosd-dev
is installed (``references.far_refinement``), and masks worked out by hand
from ``sdc/crease.cpp``, ``sdc/scheme.h`` and the schemes' rules.
"""

from __future__ import annotations

from collections import Counter
from fractions import Fraction

import numpy as np
import pytest
from conftest import SHARED
from references import far_refinement, lattice_torus, read_obj, read_shape_features
from scipy.spatial import cKDTree

from subdiv_jax.exact.fields import FieldElement
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import face_point_index, refine, sharpened_edge_instances, sharpened_features
from subdiv_jax.rules import sharpness as sdc
from subdiv_jax.rules.sharpness import (
    INFINITELY_SHARP,
    NO_FEATURES,
    BoundaryInterpolation,
    CreaseMethod,
    SharpFeatures,
    SubdivisionOptions,
    TriangleSubdivision,
)

OPENSUBDIV = SHARED / "data" / "opensubdiv"
SCHEME_OF_PREFIX = {"catmark": "catmull-clark", "loop": "loop", "bilinear": "bilinear"}
HBR_SHAPES = sorted(p.name[: -len("_sub1.obj")] for p in (OPENSUBDIV / "hbr_baseline").glob("*_sub1.obj"))
# Hbr's Chaikin rule is not Far's (hbr/subdivision.h SubdivideCreaseWeight averages in infinitely
# sharp edges and takes 3/4 s - 1 for a lone edge; hbr/vertex.h GetFractionalMask blends by edges
# with s < 1): from level 2 on these follow Far, checked against the library below.
HBR_CHAIKIN = {"catmark_chaikin1", "loop_chaikin1"}
# Non-manifold input: an edge of three faces, edges of two faces of the same winding, degenerate edges,
# an edge twice in one face, and (Loop) two faces sharing two edges at a vertex, whose children are
# parallel edges (each kept apart, as OpenSubdiv's Vtr does).
NON_MANIFOLD = {"catmark_fan", "catmark_nonman_edges", "loop_nonman_edges", "loop_val2_interior"}
ALL_SHAPES = sorted(p.stem for p in (OPENSUBDIV / "shapes").glob("*.obj"))


def _apply(rows, points: np.ndarray) -> np.ndarray:
    def value(w) -> float:
        return float(w.to_float()) if isinstance(w, FieldElement) else float(w)

    return np.array([sum(value(w) * points[v] for v, w in row.items()) for row in rows])


def _levels(shape: str, levels: int):
    """(mesh, points, refinement) of levels 1..levels of a regression shape, features from its tags."""
    vertices, faces = read_obj(OPENSUBDIV / "shapes" / f"{shape}.obj")
    features = read_shape_features(OPENSUBDIV / "shapes" / f"{shape}.obj")
    scheme = SCHEME_OF_PREFIX[shape.split("_")[0]]
    mesh = PolygonMesh.from_faces(faces, len(vertices), manifold=shape not in NON_MANIFOLD)
    points = np.array(vertices)
    for _ in range(levels):
        step = refine(mesh, scheme, features=features)
        mesh, points, features = step.mesh, _apply(step.rows, points), step.features
        yield step, points


def _canonical(face) -> tuple[int, ...]:
    return min(tuple(face[i:]) + tuple(face[:i]) for i in range(len(face)))


def _assert_same_surface(step, points, expected, expected_faces, tolerance, expected_holes=None):
    """The same points within tolerance, and the same faces (and holes) through them.

    Points are matched up to coincidence: points within tolerance of each other (a degenerate edge's
    point and its vertex, where the edge is sharp) form one class, matched as a multiset.
    """
    assert len(points) == len(expected)
    tree = cKDTree(expected)
    distance, match = tree.query(points)
    assert distance.max() < tolerance, distance.max()
    cls = list(range(len(expected)))  # union-find of coincident expected points

    def root(i):
        while cls[i] != i:
            i = cls[i]
        return i

    for i, j in tree.query_pairs(tolerance):
        cls[root(i)] = root(j)
    mine = [root(int(match[v])) for v in range(len(points))]
    theirs = [root(u) for u in range(len(expected))]
    assert Counter(mine) == Counter(theirs)

    def faces(faces, name):
        return Counter(_canonical([name[v] for v in face]) for face in faces)

    assert faces(step.mesh.faces, mine) == faces(expected_faces, theirs)
    if expected_holes is not None:
        holes = faces([step.mesh.faces[f] for f in step.features.holes], mine)
        assert holes == faces([expected_faces[f] for f in expected_holes], theirs)


def test_all_hbr_shapes_are_tested():
    assert len(HBR_SHAPES) == 33


@pytest.mark.parametrize("shape", HBR_SHAPES)
def test_refinement_matches_opensubdiv_hbr(shape):
    """Levels 1-3 against Hbr's float32 refinements (printed to 9 digits): a bijection of points, the same faces.

    Hbr computed in float32: a few units in the last place of the largest coordinate (seen: 2e-7 of it).
    """
    magnitude = np.abs(np.array(read_obj(OPENSUBDIV / "shapes" / f"{shape}.obj")[0])).max()
    for level, (step, points) in enumerate(_levels(shape, 3), start=1):
        expected, expected_faces = read_obj(OPENSUBDIV / "hbr_baseline" / f"{shape}_sub{level}.obj")
        if shape in HBR_CHAIKIN and level > 1:
            # Not a tolerance: Hbr's rule moves points by about 1% of the shape (Far agrees with us).
            assert cKDTree(np.array(expected)).query(points)[0].max() > 1e-3 * magnitude
            continue
        _assert_same_surface(step, points, np.array(expected), expected_faces, 1e-6 * magnitude)


def _float32_exact(features: SharpFeatures) -> bool:
    """Whether Far (float sharpness, float transition arithmetic) sees exactly our sharpness values."""
    values = list(features.edges.values()) + list(features.vertices.values())
    return all(s == int(s) for s in values)


@pytest.fixture(scope="module")
def far_build(tmp_path_factory):
    return tmp_path_factory.mktemp("far")


@pytest.mark.parametrize("shape", ALL_SHAPES)
def test_refinement_matches_opensubdiv_far(shape, far_build):
    """Every regression shape against OpenSubdiv's Far library (float64 positions): holes,
    VTX_BOUNDARY_NONE, Chaikin, smooth triangles, bow-tie vertices, degenerate and repeated edges and
    parallel edges included."""
    vertices, faces = read_obj(OPENSUBDIV / "shapes" / f"{shape}.obj")
    features = read_shape_features(OPENSUBDIV / "shapes" / f"{shape}.obj")
    levels = 3 if len(faces) < 200 else 1
    far = far_refinement(vertices, faces, features, SCHEME_OF_PREFIX[shape.split("_")[0]], levels, far_build)
    if far is None:
        pytest.skip("OpenSubdiv's Far library (libosd-dev) or g++ is not installed")
    scale = np.ptp(np.array(vertices), axis=0).max()
    # Far keeps sharpness as float: fractional decimals (0.7) differ from ours (7/10) by float rounding.
    tolerance = (1e-12 if _float32_exact(features) else 1e-6) * scale
    for (step, points), (expected, expected_faces, holes) in zip(_levels(shape, levels), far):
        _assert_same_surface(step, points, expected, expected_faces, tolerance, holes)


def test_non_manifold_input_needs_the_flag():
    _, faces = read_obj(OPENSUBDIV / "shapes" / "catmark_fan.obj")
    with pytest.raises(ValueError, match="non-manifold"):
        PolygonMesh.from_faces(faces)


# ---------------------------------------------------------------------------
# Exact masks, worked out by hand.
# ---------------------------------------------------------------------------

SIZE = 6


def _torus(triangles: bool = False):
    """A regular torus; ``vid(i, j)`` its vertex at lattice point (i, j)."""
    faces, position = lattice_torus(SIZE, triangles)
    return PolygonMesh.from_faces(faces), {p: v for v, p in position.items()}


def _loop_edges(vid, j: int = 0):
    """The closed lattice line j = const as vertex pairs."""
    return [(vid[(i, j)], vid[((i + 1) % SIZE, j)]) for i in range(SIZE)]


def _features(edges=(), s=INFINITELY_SHARP, vertices=None, **options):
    return SharpFeatures({e: s for e in edges}, vertices or {}, options=SubdivisionOptions(**options))


def _face_point(mesh, f) -> dict:
    return {v: Fraction(1, len(mesh.faces[f])) for v in mesh.faces[f]}


def _combination(*parts) -> dict:
    """sum of weight * row, rows given as dicts or single vertices."""
    row: dict = {}
    for weight, part in parts:
        for v, w in (part.items() if isinstance(part, dict) else [(part, Fraction(1))]):
            row[v] = row.get(v, Fraction(0)) + weight * w
    return {v: w for v, w in row.items() if w}


def _edge_faces(mesh, a, b):
    return mesh.face_across(b, a), mesh.face_across(a, b)


@pytest.mark.parametrize("scheme", ["catmull-clark", "loop", "loop-warren"])
def test_infinitely_sharp_crease_line(scheme):
    mesh, vid = _torus(triangles=scheme != "catmull-clark")
    crease = _loop_edges(vid)
    step = refine(mesh, scheme, features=_features(crease))
    for i in range(SIZE):
        v, left, right = vid[(i, 0)], vid[((i - 1) % SIZE, 0)], vid[((i + 1) % SIZE, 0)]
        assert step.rows[v] == {v: Fraction(3, 4), left: Fraction(1, 8), right: Fraction(1, 8)}
    for a, b in crease:
        assert step.rows[step.edge_point(a, b)] == {a: Fraction(1, 2), b: Fraction(1, 2)}
    # The children of the crease are the infinitely sharp edges of the next level.
    assert set(step.features.edges.values()) == {INFINITELY_SHARP} and len(step.features.edges) == 2 * SIZE


def test_corner_stays_put_and_dart_is_smooth():
    mesh, vid = _torus()
    v, w = vid[(2, 2)], vid[(3, 2)]
    smooth = refine(mesh, "catmull-clark")
    corner = refine(mesh, "catmull-clark", features=_features(vertices={v: INFINITELY_SHARP}))
    assert corner.rows[v] == {v: 1}
    assert corner.features.vertices == {v: INFINITELY_SHARP}
    dart = refine(mesh, "catmull-clark", features=_features([(v, w)]))
    # Both ends have one sharp edge: darts, whose vertex rule is the smooth one; the edge is a crease.
    assert dart.rows[v] == smooth.rows[v] and dart.rows[w] == smooth.rows[w]
    assert dart.rows[dart.edge_point(v, w)] == {v: Fraction(1, 2), w: Fraction(1, 2)}


def _chain(mesh, scheme, features, levels):
    steps = []
    for _ in range(levels):
        steps.append(refine(mesh, scheme, features=features))
        mesh, features = steps[-1].mesh, steps[-1].features
    return steps


@pytest.mark.parametrize("scheme", ["catmull-clark", "loop"])
def test_sharpness_two_is_two_crease_steps_then_smooth(scheme):
    mesh, vid = _torus(triangles=scheme == "loop")
    crease = _loop_edges(vid)
    two = _chain(mesh, scheme, _features(crease, 2), 3)
    sharp = _chain(mesh, scheme, _features(crease), 2)
    assert two[0].rows == sharp[0].rows and two[1].rows == sharp[1].rows
    assert set(two[0].features.edges.values()) == {1} and not two[1].features.edges
    assert two[2].rows == refine(two[2].coarse, scheme).rows


def test_fractional_sharpness_blends_by_hand():
    """s = 1/2: edge ends 1/2 * 1/2 + 1/2 * 1/4, face points 1/2 * 1/4; the crease vertex
    1/2 crease + 1/2 smooth (t = avg of the decaying edges = 1/2)."""
    mesh, vid = _torus()
    crease = _loop_edges(vid)
    step = refine(mesh, "catmull-clark", features=_features(crease, Fraction(1, 2)))
    a, b = crease[2]
    f, g = _edge_faces(mesh, a, b)
    eighth = Fraction(1, 8)
    assert step.rows[step.edge_point(a, b)] == _combination(
        (Fraction(3, 8), a), (Fraction(3, 8), b), (eighth, _face_point(mesh, f)), (eighth, _face_point(mesh, g))
    )
    v = vid[(2, 0)]
    ring = mesh.ring(v)
    along = {vid[(1, 0)], vid[(3, 0)]}
    parts = [(Fraction(5, 8), v)]  # 1/2 * 3/4 + 1/2 * (4 - 2)/4
    parts += [(Fraction(3, 32) if w in along else Fraction(1, 32), w) for w in ring.neighbours]  # 1/2 (1/8) + 1/2 (1/16)
    parts += [(Fraction(1, 32), _face_point(mesh, f)) for f in ring.faces]
    assert step.rows[v] == _combination(*parts)
    assert not step.features.edges  # 1/2 decays to 0


def test_sharpness_thirteen_fifths_blends_at_the_third_level():
    """13/5 -> 8/5 -> 3/5: two crease levels, then the blend with t = 3/5."""
    mesh, vid = _torus()
    crease = _loop_edges(vid)
    steps = _chain(mesh, "catmull-clark", _features(crease, Fraction(13, 5)), 3)
    assert set(steps[0].features.edges.values()) == {Fraction(8, 5)}
    assert set(steps[1].features.edges.values()) == {Fraction(3, 5)}
    third, coarse = steps[2], steps[2].coarse
    (a, b), s = next(iter(steps[1].features.edges.items()))
    f, g = _edge_faces(coarse, a, b)
    assert third.rows[third.edge_point(a, b)] == _combination(
        (Fraction(2, 5), a), (Fraction(2, 5), b),  # 3/5 * 1/2 + 2/5 * 1/4
        (Fraction(1, 10), _face_point(coarse, f)), (Fraction(1, 10), _face_point(coarse, g)),  # 2/5 * 1/4
    )
    v = vid[(2, 0)]  # a vertex of the cage keeps its index on every level
    ring = coarse.ring(v)
    along = {w for w in ring.neighbours if (min(v, w), max(v, w)) in steps[1].features.edges}
    assert len(along) == 2
    parts = [(Fraction(13, 20), v)]  # 3/5 * 3/4 + 2/5 * 1/2
    parts += [(Fraction(1, 10) if w in along else Fraction(1, 40), w) for w in ring.neighbours]
    parts += [(Fraction(1, 40), _face_point(coarse, f)) for f in ring.faces]
    assert third.rows[v] == _combination(*parts)


def test_fractional_vertex_sharpness():
    """A vertex of sharpness 1/2: 1/2 corner + 1/2 smooth."""
    mesh, vid = _torus()
    v = vid[(2, 2)]
    step = refine(mesh, "catmull-clark", features=_features(vertices={v: Fraction(1, 2)}))
    ring = mesh.ring(v)
    parts = [(Fraction(3, 4), v)] + [(Fraction(1, 32), w) for w in ring.neighbours]
    parts += [(Fraction(1, 32), _face_point(mesh, f)) for f in ring.faces]
    assert step.rows[v] == _combination(*parts)
    assert not step.features.vertices


def test_chaikin_decay_by_hand():
    """Edges of sharpness 1, 2, 3 and an infinite one at a vertex: s' = 3/4 s + 1/4 avg(other semi-sharp) - 1."""
    assert sdc.child_edge_sharpness(Fraction(2), [Fraction(1), Fraction(2), Fraction(3), INFINITELY_SHARP, Fraction(0)],
                                    CreaseMethod.CHAIKIN) == 1
    assert sdc.child_edge_sharpness(Fraction(1), [Fraction(1), Fraction(2), Fraction(3)], CreaseMethod.CHAIKIN) == Fraction(3, 8)
    assert sdc.child_edge_sharpness(Fraction(3), [Fraction(1), Fraction(2), Fraction(3)], CreaseMethod.CHAIKIN) == Fraction(13, 8)
    assert sdc.child_edge_sharpness(Fraction(3), [Fraction(3), Fraction(0)], CreaseMethod.CHAIKIN) == 2  # alone: s - 1
    assert sdc.child_edge_sharpness(Fraction(3), [Fraction(1), Fraction(3)], CreaseMethod.UNIFORM) == 2
    # Through refine: the child edges at v carry those values, the ones at the far ends s - 1.
    mesh, vid = _torus()
    v = vid[(2, 2)]
    others = [vid[(3, 2)], vid[(2, 3)], vid[(1, 2)]]
    edges = {(min(v, w), max(v, w)): Fraction(s) for w, s in zip(others, (1, 2, 3))}
    step = refine(mesh, "catmull-clark", features=SharpFeatures(edges, options=SubdivisionOptions(crease_method=CreaseMethod.CHAIKIN)))
    got = {}
    for w, s in zip(others, (1, 2, 3)):
        m = step.edge_point(v, w)
        got[s] = (step.features.edge(v, m), step.features.edge(m, w))
    assert got == {1: (Fraction(3, 8), 0), 2: (1, 1), 3: (Fraction(13, 8), 2)}
    assert step.rows[v] == {v: 1}  # three sharp edges: a corner


def test_smooth_triangles_use_47_100():
    vertices, faces = read_obj(OPENSUBDIV / "shapes" / "catmark_smoothtris1.obj")
    features = read_shape_features(OPENSUBDIV / "shapes" / "catmark_smoothtris1.obj")
    assert features.options.triangles is TriangleSubdivision.SMOOTH
    mesh = PolygonMesh.from_faces(faces, len(vertices))
    step = refine(mesh, "catmull-clark", features=features)
    a, b = mesh.edges[0]
    f, g = _edge_faces(mesh, a, b)
    face = Fraction(47, 100)
    assert step.rows[step.edge_point(a, b)] == _combination(
        (Fraction(3, 100), a), (Fraction(3, 100), b), (face, _face_point(mesh, f)), (face, _face_point(mesh, g))
    )
    plain = refine(mesh, "catmull-clark")
    assert plain.rows[plain.edge_point(a, b)] == _combination(
        (Fraction(1, 4), a), (Fraction(1, 4), b), (Fraction(1, 4), _face_point(mesh, f)), (Fraction(1, 4), _face_point(mesh, g))
    )


def _grid(n: int):
    """An open n x n grid of quads; ``vid(i, j)``, 0 <= i, j <= n."""
    def vid(i, j):
        return i * (n + 1) + j

    faces = [(vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)) for i in range(n) for j in range(n)]
    return PolygonMesh.from_faces(faces), vid


@pytest.mark.parametrize("scheme", ["catmull-clark", "loop"])
def test_boundary_interpolation_options(scheme):
    mesh, vid = _grid(3)
    if scheme == "loop":
        mesh = PolygonMesh.from_faces([t for a, b, c, d in mesh.faces for t in ((a, b, c), (a, c, d))])
    corner, side = vid(0, 0), vid(0, 1)
    edge_only = refine(mesh, scheme)  # EDGE_ONLY is the default
    assert edge_only.rows[side] == {side: Fraction(3, 4), vid(0, 0): Fraction(1, 8), vid(0, 2): Fraction(1, 8)}
    assert edge_only.rows[edge_only.edge_point(corner, side)] == {corner: Fraction(1, 2), side: Fraction(1, 2)}
    # A vertex of one face (and two edges) gets the crease rule along its two boundary edges.
    one_face = [v for v in range(mesh.num_vertices) if len(mesh.vertex_faces[v]) == 1]
    assert len(one_face) == (4 if scheme == "catmull-clark" else 2)
    for v in one_face:
        u, w = (sum(mesh.edges[e]) - v for e in mesh.vertex_edges[v])
        assert edge_only.rows[v] == {v: Fraction(3, 4), u: Fraction(1, 8), w: Fraction(1, 8)}
    with_corners = refine(mesh, scheme, features=_features(boundary=BoundaryInterpolation.EDGE_AND_CORNER))
    assert all(with_corners.rows[v] == {v: 1} for v in one_face)
    assert all(with_corners.features.vertex(v) == INFINITELY_SHARP for v in one_face)
    assert not edge_only.features.vertices and not edge_only.features.holes


def test_boundary_none_makes_holes_where_the_boundary_was_not_tagged():
    """VTX_BOUNDARY_NONE: every face at a boundary vertex with an untagged boundary edge is a hole
    (far/topologyRefinerFactory.cpp); tagging the whole boundary infinitely sharp keeps every face."""
    mesh, vid = _grid(3)
    none = SubdivisionOptions(boundary=BoundaryInterpolation.NONE)
    step = refine(mesh, "catmull-clark", features=SharpFeatures(options=none))
    boundary = {f for v in mesh.boundary_vertices for f in mesh.vertex_faces[v]}
    assert boundary == set(range(9)) - {4}
    assert step.features.holes == {c for f in boundary for c in step.children[f]}
    assert step.rows == refine(mesh, "catmull-clark").rows  # holes change no mask
    ring = {(a, b) for a, b in mesh.edges if mesh.face_across(a, b) is None or mesh.face_across(b, a) is None}
    tagged = refine(mesh, "catmull-clark", features=SharpFeatures({e: INFINITELY_SHARP for e in ring}, options=none))
    assert not tagged.features.holes
    # One untagged boundary edge makes holes of the faces at its two ends only.
    a, b = vid(0, 1), vid(0, 2)
    partly = refine(mesh, "catmull-clark", features=SharpFeatures(
        {e: INFINITELY_SHARP for e in ring if e != (a, b)}, options=none))
    assert partly.features.holes == {c for f in set(mesh.vertex_faces[a]) | set(mesh.vertex_faces[b]) for c in partly.children[f]}
    # The next level makes no new holes: the children of boundary edges are now tagged.
    again = refine(step.mesh, "catmull-clark", features=step.features)
    assert again.features.holes == {c for f in step.features.holes for c in again.children[f]}


def test_holes_are_refined_and_change_no_mask():
    mesh, _ = _torus()
    step = refine(mesh, "catmull-clark", features=SharpFeatures(holes={3}))
    assert step.rows == refine(mesh, "catmull-clark").rows
    assert step.features.holes == set(step.children[3])


def test_local_patches_treat_the_cut_as_unknown_not_as_a_boundary():
    mesh, vid = _torus()
    keep = [f for f, face in enumerate(mesh.faces) if all(v in {vid[(i, j)] for i in range(4) for j in range(4)} for v in face)]
    patch = PolygonMesh.from_faces([mesh.faces[f] for f in keep], mesh.num_vertices)
    full, local = refine(mesh, "catmull-clark"), refine(patch, "catmull-clark", local=True)
    inner = vid[(1, 1)]
    assert local.rows[inner] == full.rows[inner]
    cut = vid[(0, 1)]
    assert local.rows[cut] is None and local.rows[local.edge_point(vid[(0, 1)], vid[(0, 2)])] is None
    assert not local.features.edges  # the cut is not made sharp


def test_bad_features_are_refused():
    mesh, vid = _torus()
    with pytest.raises(ValueError, match="not an edge of the mesh"):
        refine(mesh, "catmull-clark", features=SharpFeatures({(vid[(0, 0)], vid[(2, 2)]): 1}))
    with pytest.raises(ValueError, match="vertex 999"):
        refine(mesh, "catmull-clark", features=SharpFeatures(vertices={999: 1}))
    with pytest.raises(ValueError, match="face 999"):
        refine(mesh, "catmull-clark", features=SharpFeatures(holes={999}))
    with pytest.raises(ValueError, match="no rules for sharp features"):
        refine(PolygonMesh.from_faces(lattice_torus(SIZE, True)[0]), "butterfly", features=SharpFeatures(vertices={0: 1}))
    assert refine(mesh, "kobbelt", features=NO_FEATURES).rows  # untagged features are fine for every scheme


def test_rule_helpers():
    assert sdc.vertex_rule(Fraction(0), 0) is sdc.VertexRule.SMOOTH
    assert sdc.vertex_rule(Fraction(0), 1) is sdc.VertexRule.DART
    assert sdc.vertex_rule(Fraction(0), 2) is sdc.VertexRule.CREASE
    assert sdc.vertex_rule(Fraction(0), 3) is sdc.VertexRule.CORNER
    assert sdc.vertex_rule(Fraction(1, 10), 0) is sdc.VertexRule.CORNER
    assert [sdc.decay(Fraction(s)) for s in (0, Fraction(1, 2), 1, Fraction(13, 5), 10, 12)] == [0, 0, 0, Fraction(8, 5), 10, 10]
    # Uniform: edges with 0 < s <= 1 decay; Chaikin: those sharp in the parent and smooth in the child.
    assert sdc.transition_fraction(Fraction(0), Fraction(0), [Fraction(1, 2), Fraction(1, 4), INFINITELY_SHARP],
                                   [0, 0, INFINITELY_SHARP], CreaseMethod.UNIFORM) == Fraction(3, 8)
    assert sdc.transition_fraction(Fraction(3, 2), Fraction(1, 2), [Fraction(2)], [1], CreaseMethod.UNIFORM) == 0
    assert sdc.transition_fraction(Fraction(1, 2), Fraction(0), [Fraction(3, 2)], [0], CreaseMethod.CHAIKIN) == 1


def test_loop_blend_in_the_cosine_field():
    """A valence-5 vertex of sharpness 1/2 under Loop: 1/2 corner + 1/2 Loop's smooth rule, in Q(cos 2pi/5)."""
    _, faces = read_obj(OPENSUBDIV / "shapes" / "loop_icosahedron.obj")
    mesh = PolygonMesh.from_faces(faces)
    v = 0
    smooth = refine(mesh, "loop").rows[v]
    assert any(isinstance(w, FieldElement) for w in smooth.values())
    blended = refine(mesh, "loop", features=SharpFeatures(vertices={v: Fraction(1, 2)})).rows[v]
    half = Fraction(1, 2)
    assert blended == {w: (half if w == v else 0) + half * weight for w, weight in smooth.items()}


def test_refine_part_carries_the_features():
    from subdiv_jax.exact.refinement import refine_part

    mesh, vid = _torus()
    features = _features(_loop_edges(vid), 3)
    whole = refine(mesh, "catmull-clark", features=features)
    part = refine_part(mesh, "catmull-clark", {vid[(2, 0)]}, features=features)
    assert part.rows[vid[(2, 0)]] == whole.rows[vid[(2, 0)]]
    assert dict(part.features.edges) == dict(whole.features.edges)


def test_non_manifold_sharpening_happens_on_the_base_level_only():
    """A vertex new on a misoriented edge (two faces running 0 -> 1) is a crease on the next level, not a
    corner: OpenSubdiv sharpens non-manifold vertices on level 0 only (prepareComponentTagsAndSharpness)."""
    faces = [(0, 1, 2, 3), (0, 1, 5, 4), (1, 6, 7, 2)]
    first = refine(PolygonMesh.from_faces(faces, manifold=False), "catmull-clark")
    assert first.features.sharpened and first.features.vertex(0) == INFINITELY_SHARP
    m = first.edge_point(0, 1)
    assert first.rows[m] == {0: Fraction(1, 2), 1: Fraction(1, 2)}
    second = refine(first.mesh, "catmull-clark", features=first.features)
    assert second.rows[m] == {m: Fraction(3, 4), 0: Fraction(1, 8), 1: Fraction(1, 8)}
    unsharpened = SharpFeatures(first.features.edges, first.features.vertices, options=first.features.options)
    assert refine(first.mesh, "catmull-clark", features=unsharpened).rows[m] == {m: 1}  # as a base level


def test_chaikin_edge_above_one_whose_children_decay_extrapolates(far_build):
    """Chaikin, edges 5/4 and 1/4 alternating on a crease loop: the 5/4 edge's children are
    3/4 (5/4) + 1/4 (1/4) - 1 = 0, so its new vertex is smooth and OpenSubdiv blends with s = 5/4
    unclamped (far/primvarRefiner.h passes both rules to Scheme::ComputeEdgeVertexMask):
    ends 5/8 - 1/4 (1/4) = 9/16, face points -1/4 (1/4) = -1/16. Far agrees."""
    mesh, vid = _torus()
    crease = _loop_edges(vid)
    edges = {(min(a, b), max(a, b)): Fraction(5, 4) if i % 2 == 0 else Fraction(1, 4) for i, (a, b) in enumerate(crease)}
    features = SharpFeatures(edges, options=SubdivisionOptions(crease_method=CreaseMethod.CHAIKIN))
    step = refine(mesh, "catmull-clark", features=features)
    a, b = crease[0]
    f, g = _edge_faces(mesh, a, b)
    assert step.rows[step.edge_point(a, b)] == _combination(
        (Fraction(9, 16), a), (Fraction(9, 16), b), (Fraction(-1, 16), _face_point(mesh, f)), (Fraction(-1, 16), _face_point(mesh, g))
    )
    position = {v: p for p, v in vid.items()}
    angle = 2 * np.pi / SIZE
    vertices = [[(2 + np.cos(angle * j)) * np.cos(angle * i), (2 + np.cos(angle * j)) * np.sin(angle * i), np.sin(angle * j)]
                for i, j in (position[v] for v in range(mesh.num_vertices))]
    far = far_refinement(vertices, mesh.faces, features, "catmull-clark", 2, far_build)
    if far is None:
        pytest.skip("OpenSubdiv's Far library (libosd-dev) or g++ is not installed")
    points, level = np.array(vertices), features
    for (expected, expected_faces, _) in far:
        step = refine(mesh, "catmull-clark", features=level)
        mesh, points, level = step.mesh, _apply(step.rows, points), step.features
        _assert_same_surface(step, points, expected, expected_faces, 1e-12)


def test_a_face_that_repeats_a_vertex_counts_it_once_per_corner(far_build):
    """Non-manifold input: the hexagon (0, 1, 2, 0, 3, 4) meets itself at vertex 0. Its face point is the
    centroid of its six corners (vertex 0 twice, 1/3), every row sums to 1, and one step agrees with Far."""
    vertices = [(0.0, 0.0, 0.0), (1.0, -0.5, 0.1), (1.2, 0.6, 0.0), (-1.1, 0.5, 0.2), (-0.9, -0.7, 0.0)]
    faces = [(0, 1, 2, 0, 3, 4)]
    mesh = PolygonMesh.from_faces(faces, manifold=False)
    step = refine(mesh, "catmull-clark")
    assert step.rows[face_point_index(mesh, 0)] == {0: Fraction(1, 3), 1: Fraction(1, 6), 2: Fraction(1, 6),
                                                   3: Fraction(1, 6), 4: Fraction(1, 6)}
    assert all(sum(row.values()) == 1 for row in step.rows)
    far = far_refinement(vertices, faces, NO_FEATURES, "catmull-clark", 1, far_build)
    if far is None:
        pytest.skip("OpenSubdiv's Far library (libosd-dev) or g++ is not installed")
    expected, expected_faces, _ = far[0]
    _assert_same_surface(step, _apply(step.rows, np.array(vertices)), expected, expected_faces, 1e-12)
    # A quad across the edge (1, 2): that edge's point reads the hexagon's face point.
    vertices += [(1.9, -0.6, 0.3), (2.1, 0.7, -0.2)]
    faces.append((2, 1, 5, 6))
    step = refine(PolygonMesh.from_faces(faces, manifold=False), "catmull-clark")
    assert all(sum(row.values()) == 1 for row in step.rows)
    expected, expected_faces, _ = far_refinement(vertices, faces, NO_FEATURES, "catmull-clark", 1, far_build)[0]
    _assert_same_surface(step, _apply(step.rows, np.array(vertices)), expected, expected_faces, 1e-12)


def test_edge_instances_follow_vtr():
    """Faces that repeat a vertex get OpenSubdiv's edges (``Vtr::Level::completeTopologyFromFaceVertices``):
    a side whose first edge this face already has is a new edge, as is every degenerate side; a later
    face takes the pair's first edge. Worked out by hand from Vtr's loop; a pair of several edges has no
    ``edge_id``, and a mesh without such faces has none of this."""
    faces = [(0, 1, 0, 2), (1, 0, 3), (4, 4, 5)]
    mesh = PolygonMesh.from_faces(faces, manifold=False)
    assert mesh.has_edge_instances
    assert mesh.face_edges == ((0, 1, 2, 3), (0, 4, 5), (6, 7, 8))
    assert mesh.edges == ((0, 1), (0, 1), (0, 2), (0, 2), (0, 3), (1, 3), (4, 4), (4, 5), (4, 5))
    assert mesh.edges_between(1, 0) == (0, 1) and mesh.edges_between(0, 3) == (4,) and mesh.edges_between(2, 3) == ()
    with pytest.raises(ValueError, match="ends of 2 edges"):
        mesh.edge_id(0, 1)
    assert mesh.edge_id(3, 0) == 4
    assert mesh.edge_sides == (((0, 0), (1, 0)), ((0, 1),), ((0, 2),), ((0, 3),), ((1, 1),), ((1, 2),), ((2, 0),),
                               ((2, 1),), ((2, 2),))
    # Both edges of each pair a face meets twice ((0, 1) and (0, 2) in face 0, (4, 5) in face 2), and the loop.
    assert mesh.non_manifold_edges == {0, 1, 2, 3, 6, 7, 8}
    plain = PolygonMesh.from_faces([(0, 1, 2), (0, 2, 3), (0, 1, 3)], manifold=False)  # two edges of faces alike wound
    assert not plain.has_edge_instances and plain.face_edges == ((0, 1, 2), (2, 3, 4), (0, 5, 4))
    assert plain.non_manifold_edges == {0, 4}
    given = PolygonMesh.from_faces(faces, manifold=False, face_edges=mesh.face_edges)
    assert given.edges == mesh.edges and given.face_edges == mesh.face_edges
    with pytest.raises(ValueError, match="also joins"):
        PolygonMesh.from_faces(faces, manifold=False, face_edges=((0, 1, 0, 3), (0, 4, 5), (6, 7, 8)))
    with pytest.raises(ValueError, match="number the edges"):
        PolygonMesh.from_faces(faces, manifold=False, face_edges=((0, 1, 2, 3), (0, 4, 5), (6, 7, 9)))
    with pytest.raises(ValueError, match="manifold=False"):
        PolygonMesh.from_faces([(0, 1, 2)], face_edges=((0, 1, 2),))


def test_sharpened_edge_instances_give_each_edge_its_own():
    """Where a vertex pair names several edges (``face_edges`` given), each has its own sharpness: (0, 1)
    is an interior edge of two faces of opposite winding (smooth) and, apart, a boundary edge of a third
    face (infinitely sharp); the pair-keyed features hold one value for both. A crease on the pair is on
    every edge it names."""
    mesh = PolygonMesh.from_faces([(0, 1, 2), (1, 0, 3), (0, 1, 4)], manifold=False,
                                  face_edges=[(0, 1, 2), (0, 3, 4), (5, 6, 7)])
    assert mesh.edges_between(0, 1) == (0, 5) and mesh.non_manifold_edges == set()
    features, sharpness = sharpened_edge_instances(mesh, "catmull-clark")
    assert sharpness == (0,) + (INFINITELY_SHARP,) * 7
    assert features == sharpened_features(mesh, "catmull-clark") and features.edge(0, 1) == INFINITELY_SHARP
    crease = SharpFeatures({(0, 1): Fraction(2)})
    assert sharpened_edge_instances(mesh, "bilinear", crease) == (crease, (2, 0, 0, 0, 0, 2, 0, 0))  # no sharpening
    assert sharpened_edge_instances(mesh, "loop", crease)[1] == (2,) + (INFINITELY_SHARP,) * 7


def _loop_beta(valence: int) -> Fraction:
    """Loop's beta(K) = (5/8 - (3/8 + cos(2 pi / K) / 4)^2) / K, at the two valences whose cosine is rational."""
    cosine = {2: Fraction(-1), 6: Fraction(1, 2)}[valence]
    return (Fraction(5, 8) - (Fraction(3, 8) + cosine / 4) ** 2) / valence


def test_loop_pillow_keeps_its_parallel_edges_apart(far_build):
    """Two triangles glued along all three edges, a sphere (V - E + F = 3 - 3 + 2 = 2). One Loop step:
    8 faces, 3 + 3 vertices, 2 * 3 + 3 * 2 edges, V - E + F = 2 again: the two inner triangles have the
    same three vertices, and their edges are distinct (parallel edges), each with two faces of opposite
    winding. Rows: beta(2) = 39/128 at the valence-2 vertices (OpenSubdiv's), the smooth edge rule, and at
    the next step the edge points have valence 6 (each parallel edge counted, beta(6) = 1/16). With a fin
    at vertex 2 that vertex is non-manifold: a corner."""
    mesh = PolygonMesh.from_faces([(0, 1, 2), (1, 0, 2)])
    assert mesh.num_vertices - len(mesh.edges) + len(mesh.faces) == 2
    step = refine(mesh, "loop")
    fine = step.mesh
    assert (fine.num_vertices, len(fine.edges), len(fine.faces)) == (6, 12, 8)
    ab, bc, ca = step.edge_point(0, 1), step.edge_point(1, 2), step.edge_point(2, 0)
    assert {pair for pair in set(fine.edges) if len(fine.edges_between(*pair)) > 1} == {
        tuple(sorted(pair)) for pair in ((ab, bc), (bc, ca), (ca, ab))}
    sides: dict = {}
    for face, ids in zip(fine.faces, fine.face_edges):
        for e, a, b in zip(ids, face, face[1:] + face[:1]):
            sides.setdefault(e, []).append((a, b))
    assert len(sides) == 12 and all(len(x) == 2 and x[0] == x[1][::-1] for x in sides.values())
    b2, b6 = _loop_beta(2), _loop_beta(6)
    assert b2 == Fraction(39, 128) and b6 == Fraction(1, 16)
    assert step.rows[0] == {0: 1 - 2 * b2, 1: b2, 2: b2}
    assert step.rows[ab] == {0: Fraction(3, 8), 1: Fraction(3, 8), 2: Fraction(1, 4)}
    second = refine(fine, "loop", features=step.features)
    assert second.mesh.num_vertices - len(second.mesh.edges) + len(second.mesh.faces) == 18 - 48 + 32 == 2
    assert second.rows[ab] == {ab: 1 - 6 * b6, 0: b6, 1: b6, bc: 2 * b6, ca: 2 * b6}
    assert second.rows[0] == {0: 1 - 2 * b2, ab: b2, ca: b2}
    vertices = [(0.0, 0.0, 0.0), (1.0, 0.1, 0.0), (0.4, 0.9, 0.3)]
    far = far_refinement(vertices, mesh.faces, NO_FEATURES, "loop", 2, far_build)
    if far is None:
        pytest.skip("OpenSubdiv's Far library (libosd-dev) or g++ is not installed")
    points = _apply(step.rows, np.array(vertices))
    _assert_same_surface(step, points, *far[0][:2], 1e-12)
    _assert_same_surface(second, _apply(second.rows, points), *far[1][:2], 1e-12)
    fin = refine(PolygonMesh.from_faces([(0, 1, 2), (1, 0, 2), (2, 3, 4)], manifold=False), "loop")
    assert fin.rows[2] == {2: 1} and fin.rows[0] == {0: 1 - 2 * b2, 1: b2, 2: b2}


def test_an_edge_twice_in_one_face_is_non_manifold_for_its_other_faces_too(far_build):
    """The pentagon (0, 1, 2, 1, 3) runs along the pair (1, 2) twice (two edges, Vtr's second a new one);
    the triangle (2, 1, 4) joins the first with the opposite winding, which would be an ordinary
    interior edge, but Vtr tags both edges of the pair non-manifold: infinitely sharp, so its point is
    the midpoint. One step agrees with Far."""
    vertices = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.1), (1.5, 1.0, 0.0), (0.2, 1.2, -0.1), (2.3, 0.2, 0.3)]
    faces = [(0, 1, 2, 1, 3), (2, 1, 4)]
    mesh = PolygonMesh.from_faces(faces, manifold=False)
    first, second = mesh.edges_between(1, 2)
    assert mesh.face_edges[1][0] == first
    step = refine(mesh, "catmull-clark")
    half = Fraction(1, 2)
    assert step.rows[mesh.num_vertices + first] == step.rows[mesh.num_vertices + second] == {1: half, 2: half}
    far = far_refinement(vertices, faces, NO_FEATURES, "catmull-clark", 2, far_build)
    if far is None:
        pytest.skip("OpenSubdiv's Far library (libosd-dev) or g++ is not installed")
    points = _apply(step.rows, np.array(vertices))
    _assert_same_surface(step, points, *far[0][:2], 1e-12)
    second_step = refine(step.mesh, "catmull-clark", features=step.features)
    _assert_same_surface(second_step, _apply(second_step.rows, points), *far[1][:2], 1e-12)
