"""The fused transpose (gradients w.r.t. control points) and frames batched in one fused call, against XLA's."""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from jax.test_util import check_grads

from subdiv_jax.evaluation import native
from subdiv_jax.evaluation.surface import Surface, _evaluate, _points, _points_and_normals, _unit_tangent
from subdiv_jax.topology.cage import load_cage

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
CAGES = SHARED / "data" / "cages"

pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="the fused products need a C++ compiler")

# Shared tables (separable, turned or not, with EVs and tangent masks: Spot at n = 1 has every shared path
# of n = 2 in 26 groups instead of 63), per-face banks in lanes and one face at a time, refined vertices over
# levels, creases with corners, an open cage with boundary corners, and per-face matrices transposed (face rows).
CASES = [(CAGES / "spot_control_mesh.obj", "catmull-clark", 1, True),
         (CAGES / "cube_tri_odedstein.obj", "loop", 4, True),
         (CAGES / "torus_quad_cgal.off", "catmull-clark", 5, False),
         (SHAPES / "loop_cube.obj", "butterfly", 6, False),
         (SHAPES / "catmark_torus.obj", "kobbelt", 3, True),
         (SHAPES / "catmark_cube_creases1.obj", "catmull-clark", 4, False),
         (SHAPES / "loop_saddle_edgecorner.obj", "loop", 4, False),
         (CAGES / "spot_control_mesh.obj", "catmull-clark", 2, False)]


def _surface(monkeypatch, path, scheme, n, share):
    import subdiv_jax.topology.layout as layout_module

    if share:
        monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)
    cage = load_cage(path)
    surface = Surface(cage, scheme, n, progress=False)
    assert surface.fused
    offsets = np.random.default_rng(0).normal(scale=0.05, size=cage.vertices.shape)
    return surface, cage.vertices + offsets


def _losses(surface, dtype):
    """Losses on points and on points and normals, fused and by XLA's formulation of the same layout."""
    layout, rng = surface.layout, np.random.default_rng(1)
    w, v = (jnp.asarray(rng.normal(size=(layout.num_points, 3)), dtype) for _ in range(2))

    def on_normals(evaluate):
        return lambda p: jnp.sum(w * evaluate(p)[0]) + jnp.sum(v * evaluate(p)[1] ** 2)

    return {"points": (lambda p: jnp.sum(w * surface.points(p) ** 2),
                       lambda p: jnp.sum(w * _points(layout, False, p) ** 2)),
            "normals": (on_normals(surface.points_and_normals), on_normals(lambda p: _points_and_normals(layout, False, p)))}


def _assert_close(mine, reference, rtol):
    mine, reference = np.asarray(mine), np.asarray(reference)
    np.testing.assert_allclose(mine, reference, rtol=rtol, atol=rtol * np.abs(reference).max())


@pytest.mark.parametrize("path, scheme, n, share", CASES, ids=lambda x: getattr(x, "stem", str(x)))
def test_fused_gradients_equal_xla_s_in_float64(x64, monkeypatch, path, scheme, n, share):
    surface, control = _surface(monkeypatch, path, scheme, n, share)
    control = jnp.asarray(control)
    for name, (fused, xla) in _losses(surface, jnp.float64).items():
        gradient = jax.jit(jax.grad(fused))
        # The gradient runs the fused transpose (three kinds through normals), not XLA's.
        assert "subdiv_jax_transpose" in gradient.lower(control).as_text(), name
        _assert_close(gradient(control), jax.jit(jax.grad(xla))(control), rtol=1e-12)


def test_fused_transposes_are_the_linear_transposes_of_the_rows(x64, monkeypatch):
    """Each input form of the call itself (points; points and du, dv; points and normals' tangents), against
    JAX's transposes of XLA's rows, in float64 and float32; and the fused rows of points, du, dv."""
    surface, control = _surface(monkeypatch, *CASES[4])  # separable turned, and refined vertices: E^T too
    layout = surface.layout
    rng = np.random.default_rng(2)
    safe = np.repeat([g.stacked(("values", "du", "dv"), np.float64)[1] for g in layout.groups],
                     [len(g.samples) for g in layout.groups])[:, None]
    for dtype, rtol in ((jnp.float64, 1e-12), (jnp.float32, 2e-5)):
        p = jnp.asarray(control, dtype)

        def rows(p):
            values, du, dv = _evaluate(layout, p, layout.groups, ("values", "du", "dv"), in_place=False)
            return values, jnp.stack([du, dv])

        values, derivatives = rows(p)
        maps = {"points": lambda t: (rows(t)[0],), "derivatives": rows,
                "normals": lambda t: (rows(t)[0], _unit_tangent(*derivatives, *rows(t)[1], safe))}
        for name, linear in maps.items():
            cotangents = tuple(jnp.asarray(rng.normal(size=x.shape), dtype) for x in jax.eval_shape(linear, p))
            (expected,) = jax.linear_transpose(linear, p)(cotangents)
            inputs = (*cotangents, derivatives) if name == "normals" else cotangents
            pulled = jax.jit(lambda *c: native.transpose(layout, *c))(*inputs)
            assert pulled.dtype == dtype
            _assert_close(pulled, expected, rtol)
        fused = jax.jit(lambda p: native.points_and_derivatives(layout, p))(p)
        for mine, reference in zip(fused, (values, derivatives)):
            _assert_close(mine, reference, rtol)


def test_check_grads_through_the_fused_path(x64, monkeypatch):
    # (Spot's normals fail check_grads' finite differences in XLA's formulation too, by 8%: EV neighbourhoods.)
    surface, control = _surface(monkeypatch, CAGES / "torus_quad_cgal.off", "catmull-clark", 3, True)
    control = jnp.asarray(control)
    check_grads(surface.points, (control,), order=1, modes=("rev",))
    check_grads(lambda p: surface.points_and_normals(p)[1], (control,), order=1, modes=("rev",))


@pytest.mark.parametrize("case", [CASES[0], CASES[7]], ids=["shared", "per-face"])
def test_fused_gradients_in_float32(monkeypatch, case):
    surface, control = _surface(monkeypatch, *case)
    control = jnp.asarray(control, jnp.float32)
    for fused, xla in _losses(surface, jnp.float32).values():
        gradient = jax.jit(jax.grad(fused))(control)
        assert gradient.dtype == jnp.float32
        _assert_close(gradient, jax.jit(jax.grad(xla))(control), rtol=2e-4)


def _frames(control, count=4):
    rng = np.random.default_rng(3)
    return np.stack([control + rng.normal(scale=0.1, size=control.shape) for _ in range(count)])


@pytest.mark.parametrize("case", [CASES[0], CASES[7], CASES[4]], ids=["shared", "per-face", "refined"])
def test_frames_run_in_one_fused_call_equal_to_each_frame(x64, monkeypatch, case):
    surface, control = _surface(monkeypatch, *case)
    frames = jnp.asarray(_frames(control))
    for method in (surface.points, surface.points_and_normals, surface.normals):
        batched = jax.tree.leaves(method(frames))
        per_frame = [jax.tree.leaves(method(frame)) for frame in frames]
        vmapped = jax.tree.leaves(jax.vmap(method)(frames))
        for k, output in enumerate(batched):
            assert output.shape[0] == len(frames)
            # The same operations per frame, in the same order: bit for bit.
            assert np.array_equal(np.asarray(output), np.stack([np.asarray(one[k]) for one in per_frame]), equal_nan=True)
            assert np.array_equal(np.asarray(output), np.asarray(vmapped[k]), equal_nan=True)
    text = jax.jit(surface.points_and_normals).lower(frames).as_text()
    assert text.count("subdiv_jax_points_and_normals") == 1 and "while" not in text  # one call, no loop over frames
    # Gradients of every frame at once: one fused transpose of all frames.
    w = jnp.asarray(np.random.default_rng(4).normal(size=(len(frames), surface.layout.num_points, 3)))
    gradient = jax.jit(jax.grad(lambda f: jnp.sum(w * surface.points(f))))
    text = gradient.lower(frames).as_text()
    assert text.count("subdiv_jax_transpose") == 1 and "while" not in text
    # XLA's gradient of each frame alone, compiled once (run op by op it takes seconds per frame).
    per_frame = jax.jit(jax.grad(lambda p, w_k: jnp.sum(w_k * _points(surface.layout, False, p))))
    expected = [per_frame(p, w_k) for p, w_k in zip(frames, w)]
    _assert_close(gradient(frames), np.stack(expected), rtol=1e-12)


def test_frames_of_the_wrong_shape_are_refused(monkeypatch):
    surface, control = _surface(monkeypatch, *CASES[1])
    vertices = len(control)
    with pytest.raises(ValueError, match=rf"\(frames, {vertices}, dim\), got \(2, {vertices + 1}, 3\)"):
        surface.points(np.zeros((2, vertices + 1, 3), np.float32))
    with pytest.raises(ValueError, match=rf"got \(1, 2, {vertices}, 3\)"):
        surface.points_and_normals(np.zeros((1, 2, vertices, 3), np.float32))


def test_to_trimesh_with_sides_evaluates_once(monkeypatch):
    surface, control = _surface(monkeypatch, SHAPES / "catmark_cubes_infsharp.obj", "catmull-clark", 2, False)
    calls = []
    run = surface._run
    monkeypatch.setattr(type(surface), "_run", lambda self, body, c: calls.append(body.__name__) or run(body, c))
    mesh = surface.to_trimesh(control, sides=True)
    assert calls == ["_points_and_side_normals"]
    np.testing.assert_allclose(mesh.vertices, np.asarray(surface.points(control))[surface.side_points], atol=1e-6)
    np.testing.assert_allclose(mesh.vertex_normals, np.asarray(surface.side_normals(control)), atol=1e-6)
    with pytest.raises(ValueError, match="one frame"):
        surface.to_trimesh(np.stack([control, control]))


def test_cpu_target_reads_the_variable_each_call_and_checks_each_value_once(monkeypatch):
    monkeypatch.delenv("SUBDIV_JAX_CPU_TARGET", raising=False)
    assert native.cpu_target() == "native"
    before = native._checked_target.cache_info()
    for _ in range(3):
        assert native.cpu_target() == "native"
    after = native._checked_target.cache_info()
    assert after.hits == before.hits + 3 and after.misses == before.misses
    monkeypatch.setenv("SUBDIV_JAX_CPU_TARGET", "x86-64-v9")
    with pytest.raises(native.NativeUnavailable, match="x86-64-v9"):
        native.cpu_target()


def test_second_derivatives_through_the_fused_normals(x64, monkeypatch):
    """A Hessian-vector product (the transpose's own derivative, in its residual du, dv) equals XLA's."""
    surface, control = _surface(monkeypatch, CAGES / "torus_quad_cgal.off", "catmull-clark", 2, False)
    control = jnp.asarray(control)
    rng = np.random.default_rng(5)
    w, tangent = jnp.asarray(rng.normal(size=(surface.layout.num_points, 3))), jnp.asarray(rng.normal(size=control.shape))
    fused = lambda p: jnp.sum(w * surface.normals(p) ** 2)  # noqa: E731
    xla = lambda p: jnp.sum(w * _points_and_normals(surface.layout, False, p)[1] ** 2)  # noqa: E731
    hvp = [jax.jvp(jax.grad(loss), (control,), (tangent,))[1] for loss in (fused, xla)]
    _assert_close(*hvp, rtol=1e-12)
