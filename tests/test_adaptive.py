"""Adaptive tessellation: per-face counts, shared edges, stitching strips, criteria."""

from __future__ import annotations

import json
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

from subdiv_jax.cli import main
from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.exact.fields import FieldElement
from subdiv_jax.tessellation import Camera, adaptive_levels, interpolation_error, screen_levels, tolerance_levels
from subdiv_jax.topology.cage import load_cage
from subdiv_jax.topology.patches import mesh_face_rows

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
CAGES = SHARED / "data" / "cages"


def _link_is_one_cycle(triangles: np.ndarray, points: int) -> bool:
    """Every vertex's link (the edges opposite it) is a single cycle: the mesh is vertex-manifold."""
    following: list[dict] = [dict() for _ in range(points)]
    for a, b, c in triangles:
        for v, x, y in ((a, b, c), (b, c, a), (c, a, b)):
            if x in following[v]:
                return False
            following[v][x] = y
    for links in following:
        start = next(iter(links))
        x, steps = links[start], 1
        while x != start:
            x, steps = links[x], steps + 1
        if steps != len(links):
            return False
    return True


def _check(cage, scheme: str, levels: np.ndarray, vertices_to_check: int = 24):
    """Closed, manifold, tiled parameter domains, non-degenerate, and exact vertices."""
    surface = Surface(cage, scheme, levels, progress=False)
    layout = surface.layout
    triangles = layout.triangles
    # Closed and consistently oriented: every directed edge once, its reverse once.
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    undirected, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert (counts == 2).all()  # every edge in two triangles: no cracks, no T-junctions
    cage_euler = len(cage.vertices) - len(cage.mesh.edges) + len(cage.faces)
    assert layout.num_points - len(undirected) + len(triangles) == cage_euler
    assert len(np.unique(triangles)) == layout.num_points
    assert _link_is_one_cycle(triangles, layout.num_points)
    # Each patch's triangles tile its parameter domain: positive exact areas summing to the domain's.
    lattice_area = Fraction(1, 2) if scheme in ("loop", "loop-warren", "butterfly") else Fraction(1)
    where = {(int(p), int(q)): (Fraction(int(i), int(n)), Fraction(int(j), int(n))) for p, q, (i, j), n in
             zip(layout.sample_patch, layout.sample_point, layout.sample_ij, layout.sample_n)}
    for p in range(len(layout.patch_face)):
        total = Fraction(0)
        for t in triangles[layout.triangle_patch == p]:
            (ua, va), (ub, vb), (uc, vc) = (where[(p, int(q))] for q in t)
            area = ((ub - ua) * (vc - va) - (uc - ua) * (vb - va)) / 2
            assert area > 0
            total += area
        assert total == lattice_area
    # Non-degenerate on the surface too.
    points = np.asarray(surface.points(jnp.asarray(cage.vertices)), dtype=np.float64)
    corners = points[triangles]
    area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    assert area.min() > 1e-9 * area.mean()
    # Every vertex is the exact limit point of its sample (checked on a few of them).
    values = np.asarray(surface.sample_values(jnp.asarray(cage.vertices)), dtype=np.float64)
    rng = np.random.default_rng(int(np.sum(levels)))
    for s in rng.choice(len(values), size=min(vertices_to_check, len(values)), replace=False):
        p = int(layout.sample_patch[s])
        f, c, n = int(layout.patch_face[p]), int(layout.patch_subface[p]), int(layout.sample_n[s])
        ij = tuple(int(x) for x in layout.sample_ij[s])
        rows = mesh_face_rows(cage.mesh, scheme, f, n, None if c < 0 else c, only={ij})
        row = dict(zip(rows.samples, rows.values))[ij]
        exact = sum(float(w.to_float() if isinstance(w, FieldElement) else w) * cage.vertices[v] for v, w in row.items())
        np.testing.assert_allclose(values[s], exact, rtol=0, atol=1e-12)
    return surface


PROPERTY_CASES = [
    # Counts 1..40 where tables are cheap; narrower ranges for large supports, EVs and split faces.
    (CAGES / "torus_quad_cgal.off", "catmull-clark", 40, 3),
    (CAGES / "torus_quad_cgal.off", "kobbelt", 16, 2),
    (CAGES / "cube_tri_odedstein.obj", "loop-warren", 24, 2),
    (SHAPES / "catmark_pyramid.obj", "catmull-clark", 12, 3),  # triangles split into sub-faces, EVs
    (SHAPES / "loop_cube.obj", "butterfly", 8, 2),
]


@pytest.mark.parametrize("path, scheme, largest, examples", PROPERTY_CASES, ids=lambda x: getattr(x, "stem", x))
def test_random_counts_give_closed_manifold_exact_tessellations(x64, path, scheme, largest, examples):
    cage = load_cage(path)

    @settings(max_examples=examples, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(st.lists(st.integers(1, largest), min_size=len(cage.faces), max_size=len(cage.faces)))
    def check(levels):
        _check(cage, scheme, np.array(levels, dtype=np.int64))

    check()


@pytest.mark.parametrize("path, scheme", [(CAGES / "cube_tri_odedstein.obj", "loop"),
                                          (CAGES / "spot_control_mesh.obj", "catmull-clark")],
                         ids=["loop-cube", "spot"])
def test_mixed_counts_on_cages_with_extraordinary_vertices(x64, path, scheme):
    cage = load_cage(path)
    levels = 1 + np.arange(len(cage.faces)) % 5
    surface = _check(cage, scheme, levels, vertices_to_check=12)
    layout = surface.layout
    # A cage edge takes the larger count of its two faces (doubled next to split faces).
    assert set(np.unique(layout.patch_n[layout.patch_subface < 0])) <= set(levels)
    assert (layout.patch_sides >= layout.patch_n[:, None]).all()


def test_equal_counts_reproduce_the_uniform_tessellation(x64):
    cage = load_cage(CAGES / "cube_tri_odedstein.obj")
    uniform = Surface(cage, "loop", 3, progress=False)
    adaptive = Surface(cage, "loop", np.full(len(cage.faces), 3), progress=False)
    assert np.array_equal(uniform.triangles, adaptive.triangles)
    control = jnp.asarray(cage.vertices)
    assert np.array_equal(np.asarray(uniform.points(control)), np.asarray(adaptive.points(control)))


def test_adaptive_surface_is_differentiable_and_jittable(x64):
    cage = load_cage(SHAPES / "catmark_pyramid.obj")
    surface = Surface(cage, "catmull-clark", np.array([1, 4, 2, 7, 3]), progress=False)
    control = jnp.asarray(cage.vertices)
    check_grads(lambda p: surface.points(p), (control,), order=1, modes=("fwd", "rev"))
    check_grads(lambda p: surface.normals(p), (control,), order=1, modes=("fwd", "rev"))
    jitted = jax.jit(surface.points)
    assert np.array_equal(np.asarray(jitted(control)), np.asarray(surface.points(control)))
    single = np.asarray(surface.points(control.astype(jnp.float32)))
    assert single.dtype == np.float32 and np.allclose(single, np.asarray(surface.points(control)), atol=1e-5)


def test_tolerance_levels_meet_the_tolerance_and_grow_as_it_shrinks(x64):
    cage = load_cage(SHAPES / "catmark_pyramid.obj")
    diagonal = np.linalg.norm(np.ptp(cage.vertices, axis=0))
    reference = Surface(cage, "catmull-clark", 24, progress=False)
    previous = None
    for relative in (3e-2, 3e-3):
        levels = tolerance_levels(cage, "catmull-clark", cage.vertices, relative * diagonal, progress=False)
        surface = Surface(cage, "catmull-clark", levels, progress=False)
        error = interpolation_error(surface, reference, jnp.asarray(cage.vertices)).max()
        assert error <= 1.1 * relative * diagonal
        if previous is not None:
            assert (levels >= previous).all() and levels.sum() > previous.sum()
        previous = levels


def test_flat_faces_need_one_segment():
    cage = load_cage(SHAPES / "catmark_cube.obj")
    levels = tolerance_levels(cage, "bilinear", cage.vertices, 1e-4, progress=False)
    assert (tolerance_levels(cage, "catmull-clark", cage.vertices, 1e-4, progress=False) > 8).all()
    assert (levels == 1).all()


def _camera(distance: float) -> Camera:
    view = np.eye(4)
    view[2, 3] = distance  # the cage (about the origin) sits `distance` in front of the camera
    return Camera(view, focal=800.0, width=640, height=480)


def test_screen_levels_follow_the_projected_size():
    cage = load_cage(SHAPES / "catmark_cube.obj")
    near = screen_levels(cage, "catmull-clark", cage.vertices, _camera(4.0), 16.0, progress=False)
    far = screen_levels(cage, "catmull-clark", cage.vertices, _camera(40.0), 16.0, progress=False)
    assert near.sum() > 4 * far.sum() and (far >= 1).all()
    behind = screen_levels(cage, "catmull-clark", cage.vertices, _camera(-10.0), 1.0, progress=False)
    assert (behind == 1).all()
    # Grid segments of the result span about `pixels` on screen.
    camera, pixels = _camera(4.0), 16.0
    surface = Surface(cage, "catmull-clark", near, progress=False)
    screen, front = camera.project(np.asarray(surface.points(jnp.asarray(cage.vertices)), dtype=np.float64))
    edges = surface.triangles[:, [0, 1]]
    length = np.linalg.norm(screen[edges[:, 0]] - screen[edges[:, 1]], axis=1)
    assert front.all() and np.percentile(length, 99) <= 2 * pixels


def test_criteria_combine_by_maximum():
    cage = load_cage(SHAPES / "catmark_cube.obj")
    explicit = np.array([1, 9, 1, 1, 1, 2])
    tolerance = tolerance_levels(cage, "catmull-clark", cage.vertices, 0.05, progress=False)
    both = adaptive_levels(cage, "catmull-clark", tolerance=0.05, levels=explicit, progress=False)
    assert np.array_equal(both, np.maximum(explicit, tolerance))


@pytest.mark.parametrize("levels, message", [
    (np.array([1, 2, 3]), "one count per face"),
    (np.array([1, 2, 3, 4, 5, 0]), ">= 1"),
    (np.array([1.0, 2, 3, 4, 5, 6]), "integer"),
])
def test_bad_counts_are_refused(levels, message):
    cage = load_cage(SHAPES / "catmark_cube.obj")
    with pytest.raises(ValueError, match=message):
        Surface(cage, "catmull-clark", levels, progress=False)


def test_bad_criteria_are_refused(tmp_path):
    cage = load_cage(SHAPES / "catmark_cube.obj")
    with pytest.raises(ValueError, match="at least one criterion"):
        adaptive_levels(cage, "catmull-clark")
    with pytest.raises(ValueError, match="go together"):
        adaptive_levels(cage, "catmull-clark", pixels=2.0)
    with pytest.raises(ValueError, match="positive"):
        tolerance_levels(cage, "catmull-clark", cage.vertices, float("nan"))
    with pytest.raises(ValueError, match="finite"):
        tolerance_levels(cage, "catmull-clark", np.full_like(cage.vertices, np.nan), 0.1)
    with pytest.raises(ValueError, match="4x4"):
        Camera(np.eye(3), 100.0, 10, 10)
    bad = tmp_path / "camera.json"
    bad.write_text(json.dumps({"view": np.eye(4).tolist(), "focal": 100}))
    with pytest.raises(ValueError, match="not a camera file"):
        Camera.from_json(bad)


def test_tessellate_cli_with_each_criterion(x64, tmp_path, capsys):  # x64: the CLI enables float64; restore it
    cage = str(SHAPES / "catmark_pyramid.obj")
    out = tmp_path / "adaptive.ply"
    assert main(["tessellate", cage, "--scheme", "catmull-clark", "--tolerance", "1%", "-o", str(out)]) == 0
    assert "closed (watertight)" in capsys.readouterr().out
    levels = tmp_path / "levels.npy"
    np.save(levels, np.array([1, 2, 3, 4, 5]))
    assert main(["tessellate", cage, "--scheme", "catmull-clark", "--levels", str(levels), "-o", str(out)]) == 0
    assert "per-face counts 1..5" in capsys.readouterr().out
    camera = tmp_path / "camera.json"
    view = np.eye(4)
    view[2, 3] = 5.0
    camera.write_text(json.dumps({"view": view.tolist(), "focal": 500, "width": 320, "height": 240}))
    assert main(["tessellate", cage, "--scheme", "catmull-clark", "--pixels", "8", "--camera", str(camera),
                 "-o", str(out)]) == 0
    assert "closed (watertight)" in capsys.readouterr().out
    assert main(["tessellate", cage, "--scheme", "catmull-clark", "--n", "2", "--levels", str(levels),
                 "-o", str(out)]) == 2
    assert "either --n" in capsys.readouterr().err


def test_stitching_strips_are_as_accurate_as_the_grid(x64):
    # Half the faces at r, half at 2r: stitched patches stay within 15% of the uniform-r error
    # (a strip with a long corner edge doubled it).
    cage = load_cage(CAGES / "cube_tri_odedstein.obj")
    reference = Surface(cage, "loop", 24, progress=False)
    control = jnp.asarray(cage.vertices)
    for r in (4, 6):
        uniform = interpolation_error(Surface(cage, "loop", r, progress=False), reference, control)
        levels = np.full(len(cage.faces), r)
        levels[::2] = 2 * r
        surface = Surface(cage, "loop", levels, progress=False)
        error = interpolation_error(surface, reference, control)
        stitched = (surface.layout.patch_sides.max(axis=1) > r) & (surface.layout.patch_n == r)
        assert stitched.sum() > 10
        assert (error[stitched] <= 1.15 * uniform[stitched]).all()
