"""Non-manifold cages: evaluated through their manifold cover (Cage.manifold_cover), exactly as OpenSubdiv refines them."""

from __future__ import annotations

from fractions import Fraction

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from jax.test_util import check_grads

from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import edge_point_index, face_point_index, refine
from subdiv_jax.rules.sharpness import CreaseMethod, SharpFeatures, SubdivisionOptions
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


@pytest.mark.parametrize("scheme", ["catmull-clark", "loop"])
def test_a_cut_changes_no_rule(scheme):
    """Two exact refinement steps of the non-manifold cage (OpenSubdiv's rules) equal those of its cover:
    every vertex, edge and face point of the cover has the cage's row, read through ``origin``."""
    cage = _book(triangles=scheme == "loop")
    features = SharpFeatures(edges={(1, 2): Fraction(3, 2)})  # a semi-sharp edge beside the cuts
    cage = cage.with_features(features)
    cover = cage.manifold_cover(scheme)
    assert len(cover.origin) > len(cage.vertices)
    mesh, cut, origin = PolygonMesh.from_faces(cage.faces, manifold=False), cover.cage.mesh, cover.origin
    given, cut_features = cage.features, cover.cage.features
    for _ in range(2):
        ours, theirs = refine(cut, scheme, features=cut_features), refine(mesh, scheme, features=given)
        fine_origin = np.empty(ours.mesh.num_vertices, dtype=np.int64)
        fine_origin[: cut.num_vertices] = origin
        for a, b in cut.edges:
            fine_origin[edge_point_index(cut, a, b)] = edge_point_index(mesh, origin[a], origin[b])
        if scheme == "catmull-clark":
            for f in range(len(cut.faces)):
                fine_origin[face_point_index(cut, f)] = face_point_index(mesh, f)
        for v, row in enumerate(ours.rows):
            mapped: dict[int, Fraction] = {}
            for u, w in row.items():
                mapped[int(origin[u])] = mapped.get(int(origin[u]), Fraction(0)) + w
            assert mapped == dict(theirs.rows[fine_origin[v]]), v
        mesh, cut, origin = theirs.mesh, ours.mesh, fine_origin
        given, cut_features = theirs.features, ours.features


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

