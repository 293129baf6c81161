"""Surfaces of whole cages in JAX: exact rows, watertightness, gradients, dtypes."""

from __future__ import annotations

import gc
import pickle
import weakref

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from jax.test_util import check_grads

from subdiv_jax.evaluation.surface import Surface, _evaluate, _extended, _xla_points_and_normals
from subdiv_jax.exact.fields import FieldElement
from subdiv_jax.rules.parameterisation import QUAD
from subdiv_jax.topology.cage import Cage, load_cage
from subdiv_jax.topology.features import sharp_features
from subdiv_jax.topology.patches import mesh_face_rows

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
CAGES = SHARED / "data" / "cages"

SMALL = [(SHAPES / "catmark_cube.obj", "catmull-clark"), (SHAPES / "catmark_pyramid.obj", "catmull-clark"),
         (SHAPES / "loop_icosahedron.obj", "loop"), (SHAPES / "loop_cube.obj", "butterfly"),
         (SHAPES / "catmark_cube.obj", "kobbelt"), (SHAPES / "catmark_pyramid.obj", "kobbelt"),
         (SHAPES / "catmark_cube.obj", "bilinear"), (SHAPES / "loop_cube.obj", "loop-warren")]


def _float(x) -> float:
    return float(x.to_float()) if isinstance(x, FieldElement) else float(x)


def _exact_matrix(surface: Surface, cage: Cage) -> np.ndarray:
    """Rows of every output sample from the exact face tables (float64 of exact sums)."""
    layout = surface.layout
    matrix = np.zeros((len(layout.sample_patch), len(cage.vertices)))
    cache = {}
    for s, (p, (i, j)) in enumerate(zip(layout.sample_patch, layout.sample_ij)):
        f, c, r = int(layout.patch_face[p]), int(layout.patch_subface[p]), int(layout.sample_n[s])
        key = (f, c, r)
        if key not in cache:
            rows = mesh_face_rows(cage.mesh, layout.scheme, f, r, None if c < 0 else c)
            cache[key] = dict(zip(rows.samples, rows.values))
        for v, w in cache[key][(int(i), int(j))].items():
            matrix[s, v] = _float(w)
    return matrix


@pytest.mark.parametrize("path, scheme", SMALL, ids=lambda x: getattr(x, "stem", x))
def test_samples_and_jacobian_equal_the_exact_tables(x64, path, scheme):
    cage = load_cage(path)
    surface = Surface(cage, scheme, 3, progress=False)
    exact = _exact_matrix(surface, cage)
    control = jnp.asarray(np.random.default_rng(0).normal(size=(len(cage.vertices), 3)))
    np.testing.assert_allclose(np.asarray(surface.sample_values(control)), exact @ np.asarray(control), rtol=0, atol=1e-12)
    jacobian = jax.jacobian(lambda p: surface.sample_values(p)[:, 0])(control)[:, :, 0]
    np.testing.assert_allclose(np.asarray(jacobian), exact, rtol=0, atol=1e-15)
    # The map's own tangent and transpose, as jax.linearize and lineax's operators take them.
    rng = np.random.default_rng(1)
    tangent, cotangent = rng.normal(size=control.shape), rng.normal(size=(len(exact), 3))
    _, pushed = jax.jvp(surface.sample_values, (control,), (jnp.asarray(tangent),))
    np.testing.assert_allclose(np.asarray(pushed), exact @ tangent, rtol=0, atol=1e-12)
    (pulled,) = jax.linear_transpose(surface.sample_values, control)(jnp.asarray(cotangent))
    np.testing.assert_allclose(np.asarray(pulled), exact.T @ cotangent, rtol=0, atol=1e-12)


@pytest.mark.parametrize("path, scheme", [(SHAPES / "catmark_pyramid.obj", "catmull-clark"), (SHAPES / "loop_cube.obj", "butterfly"),
                                           (SHAPES / "catmark_cube.obj", "kobbelt")], ids=lambda x: getattr(x, "stem", x))
@pytest.mark.parametrize("share", [False, True], ids=["banks", "shared"])
def test_refined_pieces_give_the_exact_derivatives(x64, monkeypatch, path, scheme, share):
    """Tiles of refined faces gather refined vertices; their derivatives are turned back to the patch parameters."""
    import subdiv_jax.topology.layout as layout_module

    if share:  # tiles of one table share its matrix, whatever their level and Jacobian
        monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)
        monkeypatch.setattr(layout_module, "_SHARED_MEMBERS", 1)
    cage = load_cage(path)
    surface = Surface(cage, scheme, 4, progress=False)
    layout = surface.layout
    assert layout.refined_gather is not None
    # Refined vertices come level by level, each from points formed before it (cage vertices first).
    blocks, gather = layout.refined_blocks, layout.refined_gather
    assert blocks[0] == 0 and blocks[-1] == len(gather) and (np.diff(blocks) > 0).all() and len(blocks) > 2
    for start, stop in zip(blocks[:-1], blocks[1:]):
        assert gather[start:stop].max() < len(cage.vertices) + start
    probe = np.random.default_rng(3).normal(size=(len(cage.vertices), 3))
    np.testing.assert_allclose(layout.extension() @ probe, np.asarray(_extended(layout, jnp.asarray(probe))), rtol=0, atol=1e-13)
    turned = [g for g in layout.groups if g.shared and g.jacobian is not None and g.gather.max() >= len(cage.vertices)]
    assert bool(turned) == share
    control = np.random.default_rng(2).normal(size=(len(cage.vertices), 3))
    du, dv = (np.asarray(x) for x in surface.sample_derivatives(jnp.asarray(control)))
    rows = {}
    for s, (p, (i, j)) in enumerate(zip(layout.sample_patch, layout.sample_ij)):
        f, c, r = int(layout.patch_face[p]), int(layout.patch_subface[p]), int(layout.sample_n[s])
        if (f, c, r) not in rows:
            exact = mesh_face_rows(cage.mesh, scheme, f, r, None if c < 0 else c)
            rows[f, c, r] = {ij: (u, v) for ij, u, v in zip(exact.samples, exact.du, exact.dv)}
        exact_u, exact_v = rows[f, c, r][int(i), int(j)]
        if exact_u is None:
            assert np.isnan(du[s]).all() and np.isnan(dv[s]).all()
            continue
        for mine, exact in ((du[s], exact_u), (dv[s], exact_v)):
            expected = sum(_float(w) * control[v] for v, w in exact.items()) if exact else np.zeros(3)
            np.testing.assert_allclose(mine, expected, rtol=0, atol=1e-11)


@pytest.mark.parametrize("path, scheme", [(CAGES / "torus_quad_cgal.off", "catmull-clark"), (CAGES / "cube_tri_odedstein.obj", "loop")],
                         ids=lambda x: getattr(x, "stem", x))
def test_blockwise_products_keep_the_exact_samples(x64, monkeypatch, path, scheme):
    """Large shared groups run in blocks of faces (sample-major in each, a remainder block last)."""
    import subdiv_jax.topology.layout as layout_module

    cage = load_cage(path)
    monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)  # small cages: share tables anyway
    whole = Surface(cage, scheme, 4, progress=False)
    monkeypatch.setattr(layout_module, "_BLOCK_ROWS", 9)  # blocks of 3 faces for 3 rows, 1 face for 9
    blocked = Surface(cage, scheme, 4, progress=False)
    blocks = [(len(g.gather), g.faces_per_block) for g in blocked.layout.groups if g.shared]
    assert any(faces > 2 * per_block and faces % per_block for faces, per_block in blocks), blocks
    control = jnp.asarray(np.random.default_rng(1).normal(size=(len(cage.vertices), 3)))
    np.testing.assert_allclose(np.asarray(blocked.sample_values(control)), _exact_matrix(blocked, cage) @ np.asarray(control),
                               rtol=0, atol=1e-12)
    for mine, reference in zip(blocked.sample_derivatives(control), whole.sample_derivatives(control)):
        np.testing.assert_allclose(np.asarray(mine), np.asarray(reference), rtol=0, atol=1e-12)
    normals = [np.asarray(s.normals(control))[s.layout.sample_point] for s in (blocked, whole)]
    np.testing.assert_allclose(normals[0], normals[1], rtol=0, atol=1e-12)
    # Primals write each block in place, derivatives concatenate the blocks: the same rows, bit for bit
    # (values, du and dv of owned and repeated samples; points and normals with the normals formed per block).
    layout = blocked.layout
    forms = (lambda p, flag: _evaluate(layout, p, layout.groups + layout.repeat_groups, ("values", "du", "dv"),
                                       in_place=flag),
             lambda p, flag: _xla_points_and_normals(layout, p, in_place=flag))
    for form in forms:
        in_place, concatenated = (jax.jit(form, static_argnums=1)(control, flag) for flag in (True, False))
        for mine, reference in zip(concatenated, in_place):
            np.testing.assert_array_equal(np.asarray(mine), np.asarray(reference))
    check_grads(blocked.points, (control,), order=1, modes=("fwd", "rev"))
    # Normals of random control points curve sharply: a small step keeps the finite differences accurate.
    check_grads(blocked.normals, (control,), order=1, modes=("fwd", "rev"), eps=1e-6)
    xla = Surface(cage, scheme, 4, progress=False, products="xla")  # the in-place primal with the concatenated tangents
    check_grads(xla.normals, (control,), order=1, modes=("fwd", "rev"), eps=1e-6)
    batch = jnp.stack([control, 2 * control])
    np.testing.assert_allclose(np.asarray(jax.vmap(blocked.points)(batch)[1]), 2 * np.asarray(blocked.points(control)), atol=1e-12)


@pytest.mark.parametrize("path, scheme", [(CAGES / "torus_quad_cgal.off", "catmull-clark"),
                                          (CAGES / "torus_quad_cgal.off", "kobbelt"),
                                          (CAGES / "torus_quad_cgal.off", "bilinear"),
                                          (CAGES / "cube_tri_odedstein.obj", "loop"),
                                          (CAGES / "cube_tri_odedstein.obj", "butterfly"),
                                          (CAGES / "spot_control_mesh.obj", "catmull-clark"),
                                          (SHAPES / "catmark_pyramid.obj", "kobbelt")], ids=lambda x: getattr(x, "stem", x))
@pytest.mark.parametrize("n", [1, 2, 3])
def test_tessellation_is_closed_and_watertight(path, scheme, n):
    if n == 3 and path.stem == "spot_control_mesh":
        pytest.skip("n = 3 on Spot is covered by the benchmark; n = 1, 2 here keep the suite fast")
    cage = load_cage(path)
    surface = Surface(cage, scheme, n, progress=False)
    mesh = surface.to_trimesh(cage.vertices)
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # every edge in exactly two triangles: closed, manifold, no T-junctions
    cage_euler = len(cage.vertices) - len(cage.mesh.edges) + len(cage.faces)
    assert mesh.euler_number == cage_euler
    assert mesh.is_winding_consistent
    assert len(np.unique(surface.triangles)) == surface.layout.num_points  # every point is used
    assert not np.isnan(np.asarray(surface.normals(cage.vertices))).any()


def test_spot_cage_has_mixed_faces_and_doubles_quad_resolution():
    cage = load_cage(CAGES / "spot_control_mesh.obj")
    surface = Surface(cage, "catmull-clark", 2, progress=False)
    layout = surface.layout
    whole = layout.patch_subface < 0
    assert set(layout.patch_n[whole]) == {4} and set(layout.patch_n[~whole]) == {2}


@pytest.mark.parametrize("scheme", ["butterfly", "kobbelt"])
def test_interpolatory_schemes_pass_through_the_cage_vertices_exactly(scheme):
    path = CAGES / ("cube_tri_odedstein.obj" if scheme == "butterfly" else "torus_quad_cgal.off")
    cage = load_cage(path)
    surface = Surface(cage, scheme, 4, progress=False)
    layout = surface.layout
    control = jnp.asarray(np.random.default_rng(1).normal(size=(len(cage.vertices), 3)), jnp.float32)
    samples = np.asarray(surface.sample_values(control))
    checked = 0
    for s, (p, (i, j)) in enumerate(zip(layout.sample_patch, layout.sample_ij)):
        if (int(i), int(j)) == (0, 0):
            vertex = cage.faces[int(layout.patch_face[p])][0]
            assert np.array_equal(samples[s], np.asarray(control)[vertex])
            checked += 1
    assert checked == len(cage.faces)


def test_gradients_transformations_and_dtypes(x64):
    cage = load_cage(SHAPES / "loop_icosahedron.obj")
    surface = Surface(cage, "loop", 3, progress=False)
    control = jnp.asarray(cage.vertices)
    check_grads(surface.points, (control,), order=2, modes=("fwd", "rev"))
    check_grads(lambda p: surface.normals(p), (control,), order=1, modes=("fwd", "rev"))
    du, dv = surface.sample_derivatives(control)
    defined = ~np.isnan(np.asarray(du)).any(axis=1)
    assert defined.sum() > len(defined) // 2 and not defined.all()  # NaN exactly at the EVs
    check_grads(lambda p: surface.sample_derivatives(p)[0][defined], (control,), order=1)
    assert surface.points(control).dtype == jnp.float64
    assert surface.points(control.astype(jnp.float32)).dtype == jnp.float32
    batch = jnp.stack([control, 2 * control])
    out = jax.jit(jax.vmap(surface.points))(batch)
    np.testing.assert_allclose(np.asarray(out[1]), 2 * np.asarray(out[0]), rtol=1e-12)
    tangent = jnp.asarray(np.random.default_rng(2).normal(size=control.shape))
    _, pushed = jax.jvp(surface.points, (control,), (tangent,))
    np.testing.assert_allclose(np.asarray(pushed), np.asarray(surface.points(tangent)), atol=1e-12)


def test_eager_calls_trace_the_products_once_per_shape_and_dtype(monkeypatch):
    cage = load_cage(SHAPES / "catmark_cube.obj")
    surface = Surface(cage, "catmull-clark", 4, progress=False)
    import subdiv_jax.evaluation.surface as surface_module

    traces = []
    evaluate = surface_module._evaluate
    monkeypatch.setattr(surface_module, "_evaluate", lambda *args, **kw: traces.append(1) or evaluate(*args, **kw))
    control = np.asarray(cage.vertices, np.float32)
    first = surface.points_and_normals(control)
    for _ in range(3):
        again = surface.points_and_normals(control + 1)
    assert len(traces) == 1
    np.testing.assert_allclose(np.asarray(again[0]), np.asarray(first[0]) + 1, atol=1e-5)  # new values, not a stale result
    surface.points(control)
    surface.points(control[:, :2])  # another shape: traced again
    assert len(traces) == 3
    jax.jit(surface.points)(control)  # inside a user's jit: the cached trace is reused
    assert len(traces) == 3
    # No tracer outlives its trace, through the derivatives' rules either.
    with jax.checking_leaks():
        surface.points(control)
        jax.grad(lambda p: jnp.sum(surface.points(p) ** 2))(jnp.asarray(control))
    jax.linear_transpose(surface.points, control)(surface.points(control))
    jax.vmap(surface.points)(jnp.stack([control, control]))
    # The compiled functions hold the layout, not the surface: it is freed without the cycle collector,
    # and the layout (its tables) with it, once traced code that used it is gone.
    gc.disable()
    try:
        alive, layout = weakref.ref(surface), weakref.ref(surface.layout)
        del surface
        assert alive() is None
    finally:
        gc.enable()
    gc.collect()
    assert layout() is None


def test_a_used_surface_pickles_and_evaluates_the_same():
    cage = load_cage(SHAPES / "catmark_cube.obj")
    surface = Surface(cage, "catmull-clark", 3, progress=False)
    control = np.asarray(cage.vertices, np.float32)
    points, normals = surface.points_and_normals(control)
    copy = pickle.loads(pickle.dumps(surface))
    copied_points, copied_normals = copy.points_and_normals(control)
    assert np.array_equal(np.asarray(points), np.asarray(copied_points))
    assert np.array_equal(np.asarray(normals), np.asarray(copied_normals))


@pytest.mark.parametrize("members", [8, 12])
def test_a_patch_s_samples_share_one_key_where_enough_patches_share_them(x64, monkeypatch, members):
    """A patch's interior, corner and side rows are one shared key where enough patches share them all, else one per class.

    On this 25-face torus at n = 4 the commonest whole piece (interior, two sides
    and a corner) belongs to 9 patches; the interior alone to all 25.
    """
    import subdiv_jax.topology.layout as layout_module

    monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)  # a small cage: share its tables anyway
    monkeypatch.setattr(layout_module, "_SHARED_MEMBERS", members)
    cage = load_cage(CAGES / "torus_quad_cgal.off")
    surface = Surface(cage, "catmull-clark", 4, progress=False)
    shared = {(len(g.gather), frozenset(layout_module._sample_class(QUAD, 4, *g.table.samples[row]) for row in g.rows))
              for g in surface.layout.groups if g.shared}
    if members == 8:
        assert (9, frozenset({0, 2, 5, 6})) in shared and (16, frozenset({0})) in shared, shared
    else:  # no whole piece has 12 patches: every patch's interior in one key
        assert (25, frozenset({0})) in shared and all(len(classes) == 1 for _, classes in shared), shared
    control = jnp.asarray(np.random.default_rng(5).normal(size=(len(cage.vertices), 3)))
    np.testing.assert_allclose(np.asarray(surface.sample_values(control)), _exact_matrix(surface, cage) @ np.asarray(control),
                               rtol=0, atol=1e-12)


def test_float32_tables_are_correctly_rounded_not_double_rounded(monkeypatch):
    import subdiv_jax.topology.layout as layout_module

    monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)  # a small cage: share its tables anyway
    cage = load_cage(CAGES / "torus_quad_cgal.off")
    surface = Surface(cage, "catmull-clark", 3, progress=False)
    shared = [g for g in surface.layout.groups if g.shared][0]
    exact = shared.table
    for kind in ("values", "du"):
        m32 = shared.matrix(kind, np.float32)
        reference = exact.array(kind, np.float32)[list(shared.rows)]
        assert np.array_equal(m32, reference, equal_nan=True)


def test_normals_point_outwards_on_a_convex_cage():
    cage = load_cage(SHAPES / "catmark_cube.obj")
    surface = Surface(cage, "catmull-clark", 4, progress=False)
    points, normals = np.asarray(surface.points(cage.vertices)), np.asarray(surface.normals(cage.vertices))
    centre = points.mean(axis=0)
    assert (np.einsum("ij,ij->i", points - centre, normals) > 0).all()
    assert np.allclose(np.linalg.norm(normals, axis=1), 1)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Cage.from_arrays(np.zeros((3, 2)), [(0, 1, 2)]), "shape \\(V, 3\\)"),
        (lambda: Cage.from_arrays([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]], [(0, 1, 2)]), "non-finite"),
        (lambda: Cage.from_arrays(np.eye(3), [(0, 1, 5)]), "outside 0..2"),
        (lambda: Cage.from_arrays(np.eye(3), [(0, 1)]), "faces need at least 3"),
        (lambda: Cage.from_arrays([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [(0, 1, 2)]), "degenerate"),
        (lambda: Surface(Cage.from_arrays(np.eye(4)[:, :3] + 0.1, [(0, 1, 2), (0, 1, 3)]), "butterfly", 2), "non-manifold"),
        (lambda: Surface(Cage.from_arrays(np.eye(3), [(0, 1, 2)], features=sharp_features(corners=[0], corner_sharpness=10)),
                         "butterfly", 2), "no rules for sharp features"),
        (lambda: Surface(load_cage(SHAPES / "catmark_cube.obj"), "loop", 2), "needs a triangle mesh"),
        (lambda: Surface(load_cage(SHAPES / "catmark_cube.obj"), "catmull-clark", 0), "n must be an integer >= 1"),
        (lambda: load_cage(SHAPES / "missing.obj"), "no such file"),
    ],
)
def test_bad_cages_raise_clear_errors(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_loaders_keep_polygons(tmp_path):
    obj = load_cage(CAGES / "spot_control_mesh.obj")
    assert {len(f) for f in obj.faces} == {3, 4, 5} and len(obj.vertices) == 188
    off = load_cage(CAGES / "torus_quad_cgal.off")
    assert len(off.faces) == 25 and all(len(f) == 4 for f in off.faces)
    from plyfile import PlyData, PlyElement

    vertex = np.array([tuple(v) for v in off.vertices], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    face = np.array([(list(f),) for f in off.faces], dtype=[("vertex_indices", "i4", (4,))])
    path = tmp_path / "torus.ply"
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")]).write(str(path))
    ply = load_cage(path)
    assert ply.faces == off.faces and np.array_equal(ply.vertices, off.vertices)


def test_spot_limit_surface_matches_the_published_dense_mesh():
    """The shared data's dense Spot mesh is a triangulated Catmull-Clark limit of the cage (MANIFEST.md)."""
    from references import read_obj
    from scipy.spatial import cKDTree

    cage = load_cage(CAGES / "spot_control_mesh.obj")
    surface = Surface(cage, "catmull-clark", 2, progress=False)
    ours = np.asarray(surface.points(cage.vertices))
    target = np.array(read_obj(SHARED / "data" / "targets" / "spot_triangulated.obj")[0])
    assert len(ours) == len(target) and len(surface.triangles) == 5856
    distance, _ = cKDTree(ours).query(target)
    diagonal = np.linalg.norm(np.ptp(target, axis=0))
    assert distance.mean() < 0.002 * diagonal and distance.max() < 0.01 * diagonal


def test_loop_on_a_cage_with_neighbouring_evs_of_different_valences():
    # The fan-triangulated Spot cage has EVs of valences 8 and 9 side by side: their rows mix two fields.
    quads = load_cage(CAGES / "spot_control_mesh.obj")
    triangles = np.array([(f[0], f[i], f[i + 1]) for f in quads.faces for i in range(1, len(f) - 1)])
    cage = Cage.from_arrays(quads.vertices, triangles)
    valences = np.bincount(triangles.ravel())
    assert {8, 9} <= set(valences.tolist())
    mesh = Surface(cage, "loop", 1, progress=False).to_trimesh(cage.vertices)
    assert mesh.is_watertight and mesh.euler_number == 2


def _corner_vertex(surface: Surface, cage: Cage, point: int) -> int:
    """The cage vertex that a global point at a triangle patch's corner is."""
    layout = surface.layout
    s = layout.point_source[point]
    p, n = layout.sample_patch[s], layout.sample_n[s]
    corner = {(0, 0): 0, (n, 0): 1, (0, n): 2}[tuple(int(x) for x in layout.sample_ij[s])]
    return cage.faces[int(layout.patch_face[p])][corner]


def test_loop_normals_at_evs_equal_the_closed_form_tangent_masks(x64):
    # Loop's limit tangents at a vertex of valence K: sum_i cos(2 pi i / K) p_i and sum_i sin(2 pi i / K) p_i
    # over its ring in order (Hoppe et al. 1994), independent of the eigenvector computation.
    cage = load_cage(CAGES / "cube_tri_odedstein.obj")
    control = cage.vertices + np.random.default_rng(3).normal(scale=0.05, size=cage.vertices.shape)
    surface = Surface(cage, "loop", 2, progress=False)
    layout = surface.layout
    normals = np.asarray(surface.normals(jnp.asarray(control)))
    assert layout.tangent_rows is not None and len(layout.tangent_rows) == len(layout.undefined) == 8
    for point in layout.undefined:
        vertex = _corner_vertex(surface, cage, int(point))
        following = {}
        for f in cage.mesh.vertex_faces[vertex]:
            face = cage.mesh.faces[f]
            k = face.index(vertex)
            following[face[(k + 1) % 3]] = face[(k + 2) % 3]
        ring = [next(iter(following))]
        while len(ring) < len(following):
            ring.append(following[ring[-1]])
        angles = 2 * np.pi * np.arange(len(ring)) / len(ring)
        expected = np.cross(np.cos(angles) @ control[ring], np.sin(angles) @ control[ring])
        assert abs(abs(expected @ normals[point]) / np.linalg.norm(expected) - 1) < 1e-12


def test_catmull_clark_normals_at_evs_are_the_limit_of_nearby_normals(x64):
    cage = load_cage(SHAPES / "catmark_cube.obj")
    control = jnp.asarray(cage.vertices + np.random.default_rng(4).normal(scale=0.1, size=cage.vertices.shape))
    coarse = Surface(cage, "catmull-clark", 1, progress=False)
    assert len(coarse.layout.tangent_rows) == len(coarse.layout.undefined) == 8
    at_ev = np.asarray(coarse.normals(control))[coarse.layout.undefined]
    gaps = []
    for n in (8, 32):
        fine = Surface(cage, "catmull-clark", n, progress=False)
        layout = fine.layout
        normals = np.asarray(fine.normals(control))
        # The sample one step from each face corner along the face's edge: derivatives exist there.
        near_corner = {(1, 0): 0, (n, 1): 1, (n - 1, n): 2, (0, n - 1): 3}
        corner = {}
        for s, ij in enumerate(layout.sample_ij):
            c = near_corner.get(tuple(int(x) for x in ij))
            if c is not None:
                corner[cage.faces[int(layout.patch_face[layout.sample_patch[s]])][c]] = layout.sample_point[s]
        vertex_of = [cage.faces[int(coarse.layout.patch_face[coarse.layout.sample_patch[coarse.layout.point_source[q]]])][
            {(0, 0): 0, (1, 0): 1, (1, 1): 2, (0, 1): 3}[tuple(int(x) for x in coarse.layout.sample_ij[coarse.layout.point_source[q]])]]
            for q in coarse.layout.undefined]
        gaps.append(max(np.arccos(np.clip(at_ev[k] @ normals[corner[v]], -1, 1)) for k, v in enumerate(vertex_of)))
    assert gaps[1] < gaps[0] / 2 and gaps[1] < 0.05


def _memory_words(message: str) -> tuple[str, str]:
    """The estimate's samples and the limit's GiB, as the refusal names them."""
    import re

    found = re.search(r"refused: (\S+) samples would need about (\S+) GiB .* memory limit of (\S+) GiB", message)
    assert found, message
    return found.group(1), found.group(3)


_UNIT_SECONDS = {"s": 1, "min": 60, "h": 3600, "days": 86400, "years": 31557600}


def _layout_time(message: str) -> tuple[str, str]:
    """The expected layout time, as the refusal names it: (figure, unit)."""
    import re

    found = re.search(r"and take about (\S+) (s|min|h|days|years) to lay out \(with the exact tables cached\)", message)
    assert found, message
    return found.group(1), found.group(2)


def _layout_seconds(message: str) -> float:
    figure, unit = _layout_time(message)
    return float(figure) * _UNIT_SECONDS[unit]


def test_huge_n_is_refused_up_front_naming_the_estimate(monkeypatch):
    import time

    from subdiv_jax.topology.memory import NANOSECONDS_PER_SAMPLE

    monkeypatch.delenv("SUBDIV_JAX_MEMORY_LIMIT", raising=False)
    cage = load_cage(SHAPES / "catmark_cube.obj")
    for n, samples in [(10**8, "6.00e16"), (10**400, "6.00e800")]:  # 6 (n+1)^2, past float and int64 range
        start = time.perf_counter()
        with pytest.raises(ValueError, match="refused") as caught:
            Surface(cage, "catmull-clark", n, progress=False)
        assert time.perf_counter() - start < 1.0
        assert _memory_words(str(caught.value))[0] == samples
        figure, unit = _layout_time(str(caught.value))
        years = 6 * (n + 1) ** 2 * NANOSECONDS_PER_SAMPLE["catmull-clark"] // (_UNIT_SECONDS["years"] * 10**9)
        assert unit == "years" and (figure == str(years) if years < 10**7 else figure.endswith(f"e{len(str(years)) - 1}"))


def test_the_expected_layout_time_grows_as_the_samples_and_per_scheme():
    cage = load_cage(SHAPES / "catmark_cube.obj")
    rates = {}
    for scheme in ("catmull-clark", "kobbelt"):
        for n in (10**3, 10**4, 10**5):  # the samples grow 100-fold per step
            with pytest.raises(ValueError, match="refused") as caught:
                Surface(cage, scheme, n, progress=False, memory_limit=2**20)
            samples = int(float(_memory_words(str(caught.value))[0]))
            rates.setdefault(scheme, []).append(_layout_seconds(str(caught.value)) / samples)
        assert rates[scheme] == pytest.approx([rates[scheme][0]] * 3, rel=1e-2)  # not constant, not growing with n
    assert rates["kobbelt"][0] > 5 * rates["catmull-clark"][0]  # the interpolatory scheme's tiles cost more


@pytest.mark.parametrize("shape, scheme, n", [("catmark_cube.obj", "catmull-clark", 48), ("loop_cube.obj", "loop", 32),
                                              ("loop_cube.obj", "butterfly", 16)])
def test_the_expected_layout_time_is_that_of_a_real_layout(monkeypatch, shape, scheme, n):
    """Within a factor of 10 either way of timing the layout with its tables cached (the machine may be shared)."""
    import time

    from subdiv_jax.tables.surfaces import clear_memory_caches
    from subdiv_jax.topology.layout import surface_layout

    cage = load_cage(SHAPES / shape)
    surface_layout(cage, scheme, n, progress=False)  # fills the table cache
    clear_memory_caches()
    start = time.perf_counter()
    surface_layout(cage, scheme, n, progress=False)
    elapsed = time.perf_counter() - start
    with pytest.raises(ValueError, match="refused") as caught:
        surface_layout(cage, scheme, n, progress=False, memory_limit=1)
    assert elapsed / 10 < _layout_seconds(str(caught.value)) < elapsed * 10, (elapsed, str(caught.value))


def test_memory_limit_refuses_and_a_raised_limit_lets_through(monkeypatch):
    from subdiv_jax.topology.memory import BYTES_PER_SAMPLE

    monkeypatch.delenv("SUBDIV_JAX_MEMORY_LIMIT", raising=False)
    cage = load_cage(SHAPES / "catmark_pyramid.obj")
    needed = (4 * 3 * 9 * 9 + 17 * 17) * BYTES_PER_SAMPLE  # n = 8: the triangles' 12 sub-quads, the quad at 16
    with pytest.raises(ValueError, match="refused: 1261 samples") as caught:
        Surface(cage, "catmull-clark", 8, progress=False, memory_limit=needed - 1)
    assert float(_memory_words(str(caught.value))[1]) == pytest.approx((needed - 1) / 2**30, rel=1e-2)
    for limit in (needed, None):
        assert Surface(cage, "catmull-clark", 8, progress=False, memory_limit=limit).layout.sample_patch.size == 1261
    monkeypatch.setenv("SUBDIV_JAX_MEMORY_LIMIT", str(needed - 1))
    with pytest.raises(ValueError, match="refused: 1261 samples"):
        Surface(cage, "catmull-clark", 8, progress=False)
    monkeypatch.setenv("SUBDIV_JAX_MEMORY_LIMIT", "none")
    assert Surface(cage, "catmull-clark", 8, progress=False).layout.sample_patch.size == 1261


@pytest.mark.parametrize("value", ["0", "-1", "lots", "1 TB"])
def test_bad_memory_limits_are_refused(monkeypatch, value):
    cage = load_cage(SHAPES / "catmark_cube.obj")
    monkeypatch.setenv("SUBDIV_JAX_MEMORY_LIMIT", value)
    with pytest.raises(ValueError, match="SUBDIV_JAX_MEMORY_LIMIT"):
        Surface(cage, "catmull-clark", 2, progress=False)
    with pytest.raises(ValueError, match="memory_limit must be"):
        Surface(cage, "catmull-clark", 2, progress=False, memory_limit=float(value) if value in ("0", "-1") else value)


def test_refuse_limit_units_and_the_machine_default(monkeypatch):
    from subdiv_jax.topology import memory

    for text, expected in [("2GiB", 2 * 2**30), ("1.5 MiB", 3 * 2**19), ("4096", 4096), ("NONE", None)]:
        monkeypatch.setenv("SUBDIV_JAX_MEMORY_LIMIT", text)
        assert memory.memory_limit() == expected
    monkeypatch.delenv("SUBDIV_JAX_MEMORY_LIMIT")
    with open("/proc/meminfo") as handle:
        available = next(int(line.split()[1]) * 1024 for line in handle if line.startswith("MemAvailable:"))
    assert memory.memory_limit() == pytest.approx(available / 2, rel=0.2)  # the machine is shared: it moves
    monkeypatch.setattr(memory, "available_memory", lambda: None)
    assert memory.memory_limit() == 8 * 2**30


@pytest.mark.parametrize("shape, scheme", [("catmark_cube.obj", "catmull-clark"), ("catmark_pyramid.obj", "catmull-clark"),
                                           ("loop_cube.obj", "loop"), ("catmark_torus.obj", "catmull-clark")])
def test_refuse_estimates_adaptive_counts_from_above(shape, scheme):
    from subdiv_jax.topology.layout import layout_samples, surface_layout

    cage = load_cage(SHAPES / shape)
    assert layout_samples(cage, scheme, 5) == surface_layout(cage, scheme, 5, progress=False).sample_patch.size
    levels = np.random.default_rng(3).integers(1, 12, len(cage.faces))
    estimate = layout_samples(cage, scheme, levels)
    actual = surface_layout(cage, scheme, levels, progress=False).sample_patch.size
    assert actual <= estimate <= 1.25 * actual
    huge = levels.copy()
    huge[0] = 10**9
    with pytest.raises(ValueError, match="refused"):
        Surface(cage, scheme, huge, progress=False, memory_limit=2**40)
