"""Non-manifold cages: evaluated through their manifold cover (Cage.manifold_cover), exactly as OpenSubdiv refines them."""

from __future__ import annotations

from collections import Counter
from fractions import Fraction

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from jax.test_util import check_grads
from references import far_refinement
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.exact.refinement import edge_point_index, face_point_index, refine, sharpened_features
from subdiv_jax.rules.sharpness import BoundaryInterpolation, CreaseMethod, SharpFeatures, SubdivisionOptions
from subdiv_jax.topology.cage import Cage, load_cage
from subdiv_jax.topology.layout import surface_layout

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"


def _book(pages: int = 3, triangles: bool = False) -> Cage:
    """``pages`` open sheets of 2 x 2 quads hinged on one line of two edges (edges of ``pages`` faces),
    and a pyramid touching the last sheet's free corner at its apex (a bow-tie vertex)."""
    spine = [(0.0, 0.0, float(z)) for z in range(3)]
    vertices, faces = list(spine), []
    for p in range(pages):
        angle = 2 * np.pi * p / pages
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        ring = {}
        for i in (1, 2):
            for z in range(3):
                ring[(i, z)] = len(vertices)
                vertices.append(tuple(i * direction + [0.1 * p * (i - 1), 0, z + 0.2 * (i == 2) * (z == 1)]))
        column = {0: [0, 1, 2], 1: [ring[(1, z)] for z in range(3)], 2: [ring[(2, z)] for z in range(3)]}
        for i in range(2):
            for z in range(2):
                quad = (column[i][z], column[i + 1][z], column[i + 1][z + 1], column[i][z + 1])
                faces.append(quad if p % 2 == 0 else quad[::-1])
    apex = faces[-1][2]
    base = len(vertices)
    tip = np.array(vertices[apex])
    vertices += [tuple(tip + offset) for offset in ([1, 0, 1], [0, 1, 1], [-1, 0, 1], [0, -1, 1])]
    faces += [(apex, base + k, base + (k + 1) % 4) for k in range(4)]
    faces.append((base + 3, base + 2, base + 1, base))
    if triangles:
        faces = [t for face in faces for t in ([face] if len(face) == 3 else [face[:3], (face[0], face[2], face[3])])]
    return Cage.from_arrays(vertices, faces)


def _cage_edges(faces) -> dict:
    """Face sides per edge of the complex, edges as OpenSubdiv makes them: a degenerate side (v, v) is an
    edge of its own (a loop at v), so is a side on an edge its face has already, else a side joins the
    first edge between its two vertices."""
    count: dict = {}
    first: dict = {}  # vertex pair -> its first edge
    for f, face in enumerate(faces):
        mine: set = set()  # this face's edges so far
        for c, (a, b) in enumerate(zip(face, face[1:] + face[:1])):
            key = first.setdefault(frozenset((a, b)), (f, c)) if a != b else (f, c)
            if key in mine:
                key = (f, c)
            mine.add(key)
            count[key] = count.get(key, 0) + 1
    return count


@pytest.mark.parametrize("name", ["catmark_fan", "catmark_nonman_verts", "book", "book_loop", "catmark_nonman_edges",
                                  "loop_nonman_edges"])
def test_tessellations_have_the_cages_topology(name):
    """The triangles of n = 2 form the cage's complex: the same Euler characteristic, each of the cage's
    edges of k faces becomes edges of k triangles, and no other edge is in more than two. A degenerate
    edge (v, v) is a loop at v in one face, and a face's second side on one edge an edge of its own:
    their samples are their own, not folded onto each other (Loop at n = 4: at 2 segments both halves
    of a loop would join the same two points)."""
    scheme = "loop" if "loop" in name else "catmull-clark"
    cage = _book(triangles=scheme == "loop") if name.startswith("book") else load_cage(SHAPES / f"{name}.obj")
    n = 4 if name == "loop_nonman_edges" else 2
    layout = surface_layout(cage, scheme, n, progress=False)
    cage_edges = _cage_edges(cage.faces)
    used = {v for face in cage.faces for v in face}
    euler = len(used) - len(cage_edges) + len(cage.faces)
    triangles = [tuple(int(v) for v in t) for t in layout.triangles]
    edges = _cage_edges(triangles)
    assert layout.num_points - len(edges) + len(triangles) == euler
    segments = 2 * n if cage.mesh.has_non_quads and scheme == "catmull-clark" else n
    for k in range(3, 9):
        assert sum(c == k for c in edges.values()) == segments * sum(c == k for c in cage_edges.values())
    assert max(cage_edges.values()) >= 3 or name == "catmark_nonman_verts"
    assert all(len(set(t)) == 3 for t in triangles)


def _assert_the_covers_rows_are_the_cages(cage: Cage, scheme: str, levels: int = 2) -> None:
    """Exact refinement steps of the non-manifold cage itself (OpenSubdiv's rules, refine()) equal those
    of its cover: at every level each point of the cover, as a combination of the cage's vertices
    (through ``origin``), is the cage's point at the same corner of the same face. Points are matched
    by face corners, not by vertex pairs, which edge instances repeat, nor one to one: where the cover
    joins two of the cage's edges (two degenerate edges (v, v) of faces of one fan) one point of the
    cover is two of the cage's, at one place."""
    cover = cage.manifold_cover(scheme)
    assert len(cover.origin) > len(cage.vertices)
    for f, face in enumerate(cover.cage.faces):
        assert [int(cover.origin[v]) for v in face] == list(cage.faces[f])
    mesh, cut, given, cut_features = cage.mesh, cover.cage.mesh, cage.features, cover.cage.features
    theirs_total = [{v: Fraction(1)} for v in range(mesh.num_vertices)]  # each point over the cage's vertices
    ours_total = [{int(v): Fraction(1)} for v in cover.origin]

    def compose(rows, total):
        result = []
        for row in rows:
            point: dict[int, Fraction] = {}
            for u, w in row.items():
                for v, x in total[u].items():
                    point[v] = point.get(v, Fraction(0)) + w * x
            result.append({v: x for v, x in point.items() if x})
        return result

    for _ in range(levels):
        ours, theirs = refine(cut, scheme, features=cut_features), refine(mesh, scheme, features=given)
        ours_total, theirs_total = compose(ours.rows, ours_total), compose(theirs.rows, theirs_total)
        assert len(ours.mesh.faces) == len(theirs.mesh.faces)
        for f, (face, other) in enumerate(zip(ours.mesh.faces, theirs.mesh.faces)):
            for x, y in zip(face, other, strict=True):
                assert ours_total[x] == theirs_total[y], (f, x, y)
        mesh, cut, given, cut_features = theirs.mesh, ours.mesh, theirs.features, ours.features


@pytest.mark.parametrize("scheme", ["catmull-clark", "loop"])
def test_a_cut_changes_no_rule(scheme):
    features = SharpFeatures(edges={(1, 2): Fraction(3, 2)})  # a semi-sharp edge beside the cuts
    _assert_the_covers_rows_are_the_cages(_book(triangles=scheme == "loop").with_features(features), scheme)


@pytest.mark.parametrize("name, scheme", [("catmark_fan", "catmull-clark"), ("catmark_nonman_verts", "catmull-clark"),
                                          ("catmark_nonman_edges", "catmull-clark"), ("loop_nonman_edges", "loop")])
def test_the_covers_refinement_is_the_cages(name, scheme):
    """OpenSubdiv's shapes, faces that repeat a vertex included (refine() takes the cage itself: its
    edge instances are Vtr's)."""
    cage = load_cage(SHAPES / f"{name}.obj")
    assert cage.mesh.has_edge_instances == ("nonman_edges" in name)
    _assert_the_covers_rows_are_the_cages(cage, scheme)


def test_points_are_linear_in_the_cages_vertices_and_skip_unused_ones(x64):
    cage = load_cage(SHAPES / "catmark_nonman_verts.obj")
    unused = sorted(set(range(len(cage.vertices))) - {v for face in cage.faces for v in face})
    assert unused
    surface = Surface(cage, "catmull-clark", 3, progress=False)
    control = jnp.asarray(cage.vertices)
    check_grads(lambda p: surface.points(p), (control,), order=1, modes=("fwd", "rev"))
    gradient = np.asarray(jnp.zeros_like(control).at[:].add(
        __import__("jax").grad(lambda p: surface.points(p).sum())(control)))
    assert np.all(gradient[unused] == 0) and np.all(gradient[[v for v in range(len(gradient)) if v not in unused]] != 0)


def test_corners_and_crease_vertices_of_the_cuts_have_their_limit_positions(x64):
    """A bow-tie vertex is a corner (interpolated); a vertex inside the hinge is on its crease curve,
    (1/6, 2/3, 1/6) of the hinge's vertices."""
    cage = _book()
    surface = Surface(cage, "catmull-clark", 2, progress=False)
    points = np.asarray(surface.points(cage.vertices))
    apex = cage.faces[-2][0]
    assert np.array_equal(points[np.argmin(np.linalg.norm(points - cage.vertices[apex], axis=1))], cage.vertices[apex])
    hinge = cage.vertices[0] / 6 + 2 * cage.vertices[1] / 3 + cage.vertices[2] / 6
    assert np.abs(points - hinge).sum(axis=1).min() < 1e-15


@pytest.mark.parametrize(
    "features, message",
    [
        (SharpFeatures(edges={(1, 4): Fraction(2)}), "would change its rule"),
        (SharpFeatures(edges={(1, 4): Fraction(2)}, options=SubdivisionOptions(crease_method=CreaseMethod.CHAIKIN)),
         "Chaikin"),
    ],
)
def test_cuts_that_would_change_a_rule_are_refused(features, message):
    cage = _book().with_features(features)
    with pytest.raises(ValueError, match=message):
        cage.check("catmull-clark")


def test_non_manifold_refusals():
    with pytest.raises(ValueError, match="butterfly.*no rules for non-manifold"):
        _book(triangles=True).check("butterfly")
    inconsistent = Cage.from_arrays(np.eye(4)[:, :3] + 0.1, [(0, 1, 2), (0, 1, 3)])  # one edge, the same winding
    with pytest.raises(ValueError, match="butterfly.*no rules for non-manifold"):
        Surface(inconsistent, "butterfly", 2, progress=False)
    cover = inconsistent.manifold_cover("loop")  # OpenSubdiv: two triangles apart, their shared vertices corners
    assert cover.cage.faces == ((0, 2, 4), (1, 3, 5)) and cover.origin.tolist() == [0, 0, 1, 1, 2, 3]
    repeating = Cage.from_arrays([(0, 0, 0), (1, 0, 0), (0.5, 1, 0.1)], [(0, 1, 2, 2)])  # a degenerate edge (2, 2)
    for scheme in ("butterfly", "kobbelt"):
        with pytest.raises(ValueError, match=f"{scheme}.*no rules for non-manifold"):
            Surface(repeating, scheme, 2, progress=False)
    with pytest.raises(ValueError, match="faces need at least 3"):
        Cage.from_arrays(np.eye(3), [(0, 1, 2), (1, 2)])
    # One fan around vertex 0 through both of the hexagon's corners there: the cover would repeat a vertex.
    points = [(0, 0, 0), (1, 0, 0.1), (0.8, 0.9, 0), (-0.9, 0.1, 0.3), (-0.2, -1, 0), (0.6, -0.7, -0.2)]
    with pytest.raises(ValueError, match="meets itself around vertex 0"):
        Cage.from_arrays(points, [(0, 1, 2, 0, 3, 4), (1, 0, 2), (3, 0, 4)]).check("catmull-clark")


REPEATING = [("catmark_nonman_edges", "catmull-clark"), ("loop_nonman_edges", "loop")]


def _repeat_corners(faces) -> set[int]:
    """The vertices of a degenerate side (v, v), or of a vertex pair met twice in one face: OpenSubdiv
    tags their edges non-manifold and boundary, so they are infinitely sharp corners."""
    corners = set()
    for face in faces:
        sides = [frozenset(side) for side in zip(face, face[1:] + face[:1])]
        corners |= {v for side in sides if len(side) == 1 or sides.count(side) > 1 for v in side}
    return corners


@pytest.mark.parametrize("name, scheme", REPEATING)
def test_repeated_corners_are_interpolated(name, scheme, x64):
    cage = load_cage(SHAPES / f"{name}.obj")
    corners = _repeat_corners(cage.faces)
    assert len(corners) >= 5 and any(len(set(face)) < len(face) - 1 for face in cage.faces)
    points = np.asarray(Surface(cage, scheme, 2, progress=False).points(cage.vertices))
    for v in corners:
        assert (points == cage.vertices[v]).all(axis=1).any(), v


@pytest.mark.parametrize("name, scheme", REPEATING)
def test_points_of_repeating_faces_are_linear_in_the_cages_vertices(name, scheme, x64):
    cage = load_cage(SHAPES / f"{name}.obj")
    surface = Surface(cage, scheme, 2, progress=False)
    check_grads(lambda p: surface.points(p), (jnp.asarray(cage.vertices),), order=1, modes=("fwd", "rev"))


def test_a_step_of_the_cover_weighs_a_repeated_vertex_once_per_corner():
    """Catmull-Clark on the quads (0, 1, 2, 2) and (1, 0, 3, 4), by hand (OpenSubdiv's rules, edge-only
    boundaries): the face point of the first counts vertex 2 twice; vertex 2 is a corner (its degenerate
    edge is non-manifold and a boundary); 0, 1, 3 and 4 are crease vertices of the boundary polygon;
    the boundary and degenerate edges' points are midpoints; the shared edge's point is the average of
    its ends and the two face points."""
    vertices = [(0, 0, 0), (1, 0, 0), (0.5, 1, 0.1), (0, -1, 0.2), (1, -1, 0)]
    cage = Cage.from_arrays(vertices, [(0, 1, 2, 2), (1, 0, 3, 4)])
    cover = cage.manifold_cover("catmull-clark")
    assert cover.origin.tolist() == [0, 1, 2, 2, 3, 4]
    step = refine(cover.cage.mesh, "catmull-clark", features=cover.cage.features)
    half, eighth, quarter = Fraction(1, 2), Fraction(1, 8), Fraction(1, 4)
    face = [{0: quarter, 1: quarter, 2: half}, {0: quarter, 1: quarter, 3: quarter, 4: quarter}]
    edge = {(0, 2): {0: half, 2: half}, (1, 2): {1: half, 2: half}, (2, 2): {2: Fraction(1)},
            (0, 3): {0: half, 3: half}, (3, 4): {3: half, 4: half}, (1, 4): {1: half, 4: half}}
    edge[(0, 1)] = {0: Fraction(3, 8), 1: Fraction(3, 8), 2: eighth, 3: Fraction(1, 16), 4: Fraction(1, 16)}
    three = Fraction(3, 4)
    vertex = {0: {0: three, 2: eighth, 3: eighth}, 1: {1: three, 2: eighth, 4: eighth}, 2: {2: Fraction(1)},
              3: {3: three, 0: eighth, 4: eighth}, 4: {4: three, 1: eighth, 3: eighth}}

    def on_cage(row):
        mapped: dict[int, Fraction] = {}
        for u, w in row.items():
            mapped[int(cover.origin[u])] = mapped.get(int(cover.origin[u]), Fraction(0)) + w
        return mapped

    mesh = cover.cage.mesh
    for v in range(mesh.num_vertices):
        assert on_cage(step.rows[v]) == vertex[int(cover.origin[v])], v
    for a, b in mesh.edges:
        ends = tuple(sorted((int(cover.origin[a]), int(cover.origin[b]))))
        assert on_cage(step.rows[edge_point_index(mesh, a, b)]) == edge[ends], (a, b)
    for f in range(2):
        assert on_cage(step.rows[face_point_index(mesh, f)]) == face[f]


def _canonical_faces(faces, place) -> Counter:
    """Faces as cycles of places (rotated to start at the least): a multiset."""
    cycles = [tuple(int(place[v]) for v in face) for face in faces]
    return Counter(min(c[k:] + c[:k] for k in range(len(c))) for c in cycles)


@pytest.mark.parametrize("name, scheme", REPEATING)
def test_the_covers_refinement_is_opensubdivs(name, scheme, tmp_path_factory):
    """Two steps of the cover (refine, exact) give the points of two steps of Far on the cage itself, and
    the same faces through them: points at one place (copies of a repeated vertex, and what they make)
    are one place, so faces are compared as cycles of places."""
    cage = load_cage(SHAPES / f"{name}.obj")
    far = far_refinement(cage.vertices.tolist(), cage.faces, cage.features, scheme, 2, tmp_path_factory.mktemp("far"))
    if far is None:
        pytest.skip("OpenSubdiv's Far library (libosd-dev) or g++ is not installed")
    cover = cage.manifold_cover(scheme)
    mesh, features, points = cover.cage.mesh, cover.cage.features, cage.vertices[cover.origin]
    tolerance = 1e-12 * np.ptp(cage.vertices, axis=0).max()
    for expected, expected_faces, _ in far:
        step = refine(mesh, scheme, features=features)
        points = np.array([sum(float(w) * points[u] for u, w in row.items()) for row in step.rows])
        mesh, features = step.mesh, step.features
        assert cKDTree(expected).query(points)[0].max() < tolerance
        assert cKDTree(points).query(expected)[0].max() < tolerance
        both = np.concatenate([expected, points])
        near = np.array(sorted(cKDTree(both).query_pairs(tolerance))).reshape(-1, 2)
        graph = coo_matrix((np.ones(len(near)), (near[:, 0], near[:, 1])), shape=(len(both), len(both)))
        place = connected_components(graph, directed=False)[1]
        assert _canonical_faces(mesh.faces, place[len(expected):]) == _canonical_faces(expected_faces, place)
        assert len(set(place)) < len(points)  # places shared by copies: the comparison is not by index


@pytest.mark.parametrize("name, scheme", REPEATING)
def test_normals_exist_off_faces_without_area(name, scheme, x64):
    """Along a degenerate edge (v, v) du vanishes: such points take the estimated normal, not du x dv
    (0, or rounding noise there). Faces of fewer than three distinct vertices (their limit is a curve or a
    point) have no normal."""
    cage = load_cage(SHAPES / f"{name}.obj")
    surface = Surface(cage, scheme, 4, progress=False)
    normals = np.asarray(surface.normals(cage.vertices))
    layout = surface.layout
    flat = [f for f, face in enumerate(cage.faces) if len(set(face)) < 3]
    assert flat
    with_area = np.unique(layout.triangles[~np.isin(layout.patch_face[layout.triangle_patch], flat)])
    assert np.allclose(np.linalg.norm(normals[with_area], axis=1), 1)
    # Masks whose tangents collapse on these control points keep the estimate, in both formulations.
    xla = np.asarray(Surface(cage, scheme, 4, progress=False, products="xla").normals(cage.vertices))
    assert np.allclose(xla[with_area], normals[with_area], atol=1e-5)
    collapsed = [[v for c, v in enumerate(face) if v != face[c - 1]] for face in cage.faces]
    triangles = [f for f, face in enumerate(collapsed) if len(face) == 3 and len(cage.faces[f]) == 4]
    assert len(triangles) >= 3 or scheme == "loop"
    for f in triangles:  # a quad with a degenerate edge is a triangle: its normals face the triangle's normal
        corners = cage.vertices[collapsed[f]]
        plane = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        inside = np.unique(layout.triangles[layout.patch_face[layout.triangle_patch] == f])
        assert (normals[inside] @ plane > 0).all(), f


@pytest.mark.parametrize("boundary", list(BoundaryInterpolation))
@pytest.mark.parametrize("scheme", ["catmull-clark", "loop"])
def test_the_cover_carries_the_cages_sharpening(boundary, scheme):
    """On a cage without repeated vertices refine's own sharpening (sharpened_features) is the reference:
    every copy has its vertex's sharpness, every cut side its edge's, and the holes are the same."""
    features = SharpFeatures(edges={(1, 2): Fraction(3, 2)}, options=SubdivisionOptions(boundary))
    cage = _book(triangles=scheme == "loop").with_features(features)
    expected = sharpened_features(cage.mesh, scheme, cage.features)
    cover = cage.manifold_cover(scheme)
    ours, origin = cover.cage.features, cover.origin
    assert ours.holes == expected.holes and (boundary is not BoundaryInterpolation.NONE or ours.holes)
    assert {c: ours.vertex(c) for c in range(len(origin))} == {c: expected.vertex(int(v)) for c, v in enumerate(origin)}
    assert {e: ours.edge(*e) for e in cover.cage.mesh.edges} == \
        {(a, b): expected.edge(int(origin[a]), int(origin[b])) for a, b in cover.cage.mesh.edges}


def test_obj_output_names_no_normal_where_none_exists(tmp_path, x64):
    from subdiv_jax.tessellation import write_surface_obj

    cage = load_cage(SHAPES / "loop_nonman_edges.obj")
    surface = Surface(cage, "loop", 2, progress=False)
    normals = np.asarray(surface.side_normals(cage.vertices))
    missing = ~np.isfinite(normals).all(axis=1)
    assert missing.any()
    write_surface_obj(tmp_path / "out.obj", surface, cage.vertices)
    lines = (tmp_path / "out.obj").read_text().splitlines()
    assert not any("nan" in line for line in lines)
    written = np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("vn ")])
    assert np.array_equal(written, normals[~missing])
    faces = [line.split()[1:] for line in lines if line.startswith("f ")]
    plain = [all("//" not in corner for corner in face) for face in faces]
    assert plain == missing[surface.normal_triangles].any(axis=1).tolist()
    number = np.cumsum(~missing)
    for face, t, n in zip(faces, surface.triangles, surface.normal_triangles):
        if "//" in face[0]:
            assert face == [f"{a + 1}//{number[b]}" for a, b in zip(t, n)]


@pytest.mark.parametrize("name", ["catmark_fan", "catmark_nonman_edges"])
def test_bilinear_cuts_change_no_rule(name, x64):
    """Bilinear refinement reads a vertex, an edge's ends or a face's corners only: every cut is safe, and
    the limit interpolates every cage vertex and edge midpoint (n = 2 samples both)."""
    cage = load_cage(SHAPES / f"{name}.obj")
    points = np.asarray(Surface(cage, "bilinear", 2, progress=False).points(cage.vertices))
    for a, b in {tuple(sorted(side)) for face in cage.faces for side in zip(face, face[1:] + face[:1])}:
        for target in (cage.vertices[a], (cage.vertices[a] + cage.vertices[b]) / 2):
            assert np.abs(points - target).max(axis=1).min() < 1e-15
