"""The fused CPU products against XLA's on the same layouts: rows, order, NaN rules, derivatives, the build."""

from __future__ import annotations

import dataclasses
import os
import pickle
import shutil
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from jax.test_util import check_grads

from subdiv_jax.evaluation import native
from subdiv_jax.evaluation.surface import Surface, _evaluate, _points_and_normals, _xla_points_and_normals
from subdiv_jax.tables.cache import cache_directory
from subdiv_jax.topology.cage import Cage, load_cage

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
CAGES = SHARED / "data" / "cages"

pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="the fused products need a C++ compiler")


def _xla(surface: Surface, control):
    return jax.jit(lambda p: _points_and_normals(surface.layout, False, p))(control)


def _assert_same_rows(surface: Surface, control, atol: float, xla=None):
    """The fused points and normals are XLA's (``xla``, computed if not given) to ``atol``."""
    assert surface.fused
    fused, xla = surface.points_and_normals(control), _xla(surface, control) if xla is None else xla
    for mine, reference in zip(fused, xla):
        assert mine.dtype == reference.dtype == control.dtype
        np.testing.assert_allclose(np.asarray(mine), np.asarray(reference), rtol=0, atol=atol)
    np.testing.assert_allclose(np.asarray(surface.points(control)), np.asarray(xla[0]), rtol=0, atol=atol)


# Per case, what its layout must hold so that each path of the kernel is covered: shared tables,
# shared tensor-product tables run separably (with and without a Jacobian turning their derivatives),
# per-face matrices run one face at a time row-wise (few rows) and transposed (many rows), or in SIMD
# lanes (runs of faces on one matrix; from plain and transposed banks), rows without a derivative,
# rows with limit tangent masks, pieces gathering refined vertices.
# Small cages get per-face matrices unless told to share tables (the last field).
CASES = [(CAGES / "torus_quad_cgal.off", "catmull-clark", 5, {"face lanes", "face lanes transposed", "face dots"}, False),
         (CAGES / "spot_control_mesh.obj", "catmull-clark", 2,
          {"face rows", "face dots", "face lanes", "face lanes transposed", "undefined", "tangents"}, False),
         (CAGES / "spot_control_mesh.obj", "catmull-clark", 1, {"shared", "separable", "undefined", "tangents"}, True),
         (SHAPES / "catmark_torus.obj", "kobbelt", 3, {"separable turned", "refined"}, True),
         (CAGES / "cube_tri_odedstein.obj", "loop", 4, {"shared", "undefined", "tangents"}, True),
         (SHAPES / "loop_cube.obj", "butterfly", 12, {"face rows", "face dots", "undefined", "refined levels"}, False),
         (SHAPES / "catmark_pyramid.obj", "kobbelt", 2, {"face dots", "undefined", "refined levels"}, False),
         (SHAPES / "catmark_pyramid.obj", "catmull-clark", 8, {"face rows", "face dots", "undefined", "refined"}, False),
         # Bilinear matches every quad at level 0 (a face sees its corners only): non-quads refine.
         (SHAPES / "bilinear_nonquads0.obj", "bilinear", 3, {"face dots", "undefined", "refined"}, False),
         (CAGES / "torus_tri_odedstein.obj", "loop-warren", 3, {"shared"}, False)]


# Runs of at least half the SIMD lanes run in lanes (products.cc, every build: 16 faces in float32, 8 in
# float64): runs of 16 do in both, runs under 8 in neither.
LANE_RUN = 16


def _bank_runs(group) -> list[tuple[int, int, bool]]:
    """(first face, length, leading) of each run of consecutive faces on one matrix of a per-face group's bank;
    leading where every face of the run has the same valid rows [0, r), r > 0 (what runs in lanes)."""
    bank, rows = group.bank_index, group.values.shape[-2]
    starts = np.flatnonzero(np.r_[True, bank[1:] != bank[:-1]])
    face, row = np.divmod(group.valid, rows)
    counts = np.bincount(face, minlength=len(bank))
    leading = np.bincount(face, weights=row < counts[face], minlength=len(bank)) == counts  # rows [0, count)
    runs = []
    for start, stop in zip(starts, np.r_[starts[1:], len(bank)]):
        same = counts[start] > 0 and (counts[start:stop] == counts[start]).all() and leading[start:stop].all()
        runs.append((int(start), int(stop - start), bool(same)))
    return runs


def _paths(surface: Surface) -> set[str]:
    layout, paths = surface.layout, set()
    for group in layout.groups:
        rows = group.values.shape[-2]
        if native._separable(group, np.float64) is not None:
            paths.add("separable" if group.jacobian in (None, ((1, 0), (0, 1))) else "separable turned")
        elif group.shared:
            paths.add("shared")
        else:
            transposed = rows >= native._TRANSPOSED_ROWS
            runs = _bank_runs(group)
            if any(length < LANE_RUN // 2 or not leading for _, length, leading in runs):
                paths.add("face rows" if transposed else "face dots")
            if any(length >= LANE_RUN and leading for _, length, leading in runs):
                paths.add("face lanes transposed" if transposed else "face lanes")
    if len(layout.undefined):
        paths.add("undefined")
    if layout.tangent_rows is not None:
        paths.add("tangents")
    if layout.refined_gather is not None:
        paths.add("refined")
        if len(layout.refined_blocks) > 2:  # refined vertices formed from refined vertices
            paths.add("refined levels")
    return paths


def _case_id(x) -> str:
    """A parameter's test id, the same in every process (set order varies with hash randomisation)."""
    if isinstance(x, (set, frozenset)):
        return "+".join(sorted(x))
    return getattr(x, "stem", None) or str(x)


@pytest.mark.parametrize("path, scheme, n, covers, share", CASES, ids=_case_id)
def test_fused_rows_equal_xla_rows_in_float64(x64, monkeypatch, path, scheme, n, covers, share):
    import subdiv_jax.topology.layout as layout_module

    if share:
        monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)
    cage = load_cage(path)
    surface = Surface(cage, scheme, n, progress=False)
    assert covers <= _paths(surface), _paths(surface)
    control = jnp.asarray(cage.vertices) + jnp.asarray(np.random.default_rng(0).normal(scale=0.05, size=cage.vertices.shape))
    _assert_same_rows(surface, control, atol=1e-12)


def test_fused_rows_equal_xla_rows_in_float32_and_adaptively():
    cage = load_cage(CAGES / "spot_control_mesh.obj")
    counts = 1 + np.arange(len(cage.faces)) % 4
    surface = Surface(cage, "catmull-clark", counts, progress=False)
    control = jnp.asarray(cage.vertices, jnp.float32)
    _assert_same_rows(surface, control, atol=2e-5)


def test_lane_runs_in_float32():
    """Runs of per-face matrices in float32's 32 lanes (runs from 16 faces), from plain and transposed banks."""
    cage = load_cage(CAGES / "torus_quad_cgal.off")
    surface = Surface(cage, "catmull-clark", 5, progress=False)
    assert {"face lanes", "face lanes transposed"} <= _paths(surface), _paths(surface)
    _assert_same_rows(surface, jnp.asarray(cage.vertices, jnp.float32), atol=2e-5)


@pytest.mark.parametrize("path, scheme, n, covers", [(SHAPES / "catmark_torus.obj", "catmull-clark", 3, {"separable"}),
                                                      (SHAPES / "catmark_torus.obj", "kobbelt", 3, {"separable turned"}),
                                                      (SHAPES / "catmark_torus.obj", "kobbelt", 2, {"separable turned"})],
                         ids=_case_id)
def test_separable_rows_equal_xla_rows_in_float32(monkeypatch, path, scheme, n, covers):
    """The separable path in float32 (Kobbelt at n = 2 has columns left out of its valence-4 table)."""
    import subdiv_jax.topology.layout as layout_module

    monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)
    cage = load_cage(path)
    surface = Surface(cage, scheme, n, progress=False)
    assert covers <= _paths(surface), _paths(surface)
    control = jnp.asarray(cage.vertices, jnp.float32)
    _assert_same_rows(surface, control, atol=5e-5)


@pytest.mark.parametrize("kinds", [3, 1])
def test_the_column_lists_hold_each_row_s_columns_with_an_entry(kinds):
    rng = np.random.default_rng(5)
    bank = rng.normal(size=(4, kinds * 5, 7)) * (rng.random((4, kinds * 5, 7)) < 0.4)
    bank[1, 2::5] = 0  # row 2 of bank matrix 1: no entry in any kind
    for matrix in (bank, bank[0]):  # a bank, and a shared group's one matrix
        columns = native._nonzero_columns(matrix, kinds)
        assert columns.shape == (*matrix.shape[:-2], 5, 8) and columns.dtype == np.int32
        for k in np.ndindex(matrix.shape[:-2]):
            for s in range(5):
                expected = np.flatnonzero((matrix[k].reshape(kinds, 5, 7)[:, s] != 0).any(axis=0))
                count = columns[k][s, 0]
                assert count == len(expected) and list(columns[k][s, 1 : 1 + count]) == list(expected)
    assert native._nonzero_columns(bank, kinds)[1, 2, 0] == 0


@pytest.mark.parametrize("drop", ["a first row", "last rows but the last face's", "a whole face"])
def test_bank_runs_without_leading_valid_rows_run_one_face_at_a_time(x64, drop):
    """Faces of a run on one matrix whose valid rows are not [0, r) each, with one r (a layout may drop any), fall back."""
    cage = load_cage(CAGES / "torus_quad_cgal.off")
    layout = Surface(cage, "catmull-clark", 5, progress=False).layout
    group = next(g for g in layout.groups if not g.shared and g.values.shape[-2] > 1
                 and any(length >= LANE_RUN and leading for _, length, leading in _bank_runs(g)))
    rows = group.values.shape[-2]
    start, length = next((first, length) for first, length, leading in _bank_runs(group) if length >= LANE_RUN and leading)
    face, row = np.divmod(group.valid, rows)
    inside = (face >= start) & (face < start + length)
    last_row = np.r_[face[1:] != face[:-1], True]
    keep = {"a first row": ~((face == start + 3) & (row == 0)),
            "last rows but the last face's": ~(inside & last_row & (face < start + length - 1)),
            "a whole face": face != start + 3}[drop]
    assert not keep.all()
    mended = dataclasses.replace(group, valid=group.valid[keep], samples=group.samples[keep], _stacked={})
    assert not any(leading for first, _, leading in _bank_runs(mended) if first == start)
    for groups in ((group,), (mended,)):
        part = dataclasses.replace(layout, groups=groups, undefined=np.zeros(0, np.int64),
                                   fallback_triangles=np.zeros((0, 3), np.int64), fallback_owner=np.zeros(0, np.int64),
                                   tangent_rows=None)
        control = jnp.asarray(np.random.default_rng(4).normal(size=cage.vertices.shape))
        fused = jax.jit(lambda p: native.points_and_normals(part, p))(control)
        xla = jax.jit(lambda p: _points_and_normals(part, False, p))(control)
        assert len(fused[0]) == len(groups[0].samples)
        for mine, reference in zip(fused, xla):
            np.testing.assert_allclose(np.asarray(mine), np.asarray(reference), rtol=0, atol=1e-12)


@pytest.mark.parametrize("block_rows", [9, 40, 120])
def test_fused_rows_follow_the_block_order(x64, monkeypatch, block_rows):
    """Blocks of faces, remainders, and groups of one to two blocks (which run as a single block)."""
    import subdiv_jax.topology.layout as layout_module

    cage = load_cage(CAGES / "torus_quad_cgal.off")
    monkeypatch.setattr(layout_module, "_SHARED_ROWS", 0)
    monkeypatch.setattr(layout_module, "_BLOCK_ROWS", block_rows)
    surface = Surface(cage, "catmull-clark", 4, progress=False)
    blocks = {(len(g.gather), g.faces_per_block) for g in surface.layout.groups if g.shared}
    if block_rows == 120:
        assert any(per_block < faces < 2 * per_block for faces, per_block in blocks), blocks
    control = jnp.asarray(np.random.default_rng(3).normal(size=cage.vertices.shape))
    _assert_same_rows(surface, control, atol=1e-12)


def test_degenerate_cages_give_the_same_nan_and_zero_normals(x64):
    """du x dv = 0: NaN in plain groups, 0 in groups holding an EV (replaced there), as in XLA's products."""
    cage = load_cage(CAGES / "spot_control_mesh.obj")  # plain groups and groups with EVs
    surface = Surface(cage, "catmull-clark", 3, progress=False)
    assert {bool(np.isnan(g.du).any()) for g in surface.layout.groups} == {True, False}
    flat = jnp.zeros((len(cage.vertices), 3))  # du = dv = 0 exactly, whatever the order of additions
    points, normals = surface.points_and_normals(flat)
    reference = _xla(surface, flat)
    np.testing.assert_allclose(np.asarray(points), np.asarray(reference[0]), atol=1e-12)
    np.testing.assert_array_equal(np.isnan(np.asarray(normals)), np.isnan(np.asarray(reference[1])))
    np.testing.assert_allclose(np.asarray(normals), np.asarray(reference[1]), atol=1e-12)
    assert np.isnan(np.asarray(normals)).any()


def test_derivatives_of_fused_surfaces(x64):
    cage = load_cage(CAGES / "torus_quad_cgal.off")
    surface = Surface(cage, "catmull-clark", 2, progress=False)
    assert surface.fused
    control = jnp.asarray(cage.vertices)
    check_grads(surface.points, (control,), order=2, modes=("fwd", "rev"))
    check_grads(surface.normals, (control,), order=1, modes=("fwd", "rev"))
    # The primal is the fused call, the gradient that of the XLA formulation of the same map; the reference
    # is JAX's own derivative of the in-place form (no custom rule), Surface's that of the concatenated form.
    layout = surface.layout
    loss = lambda p: jnp.sum(surface.normals(p)[:, 2] ** 2) + jnp.sum(surface.points(p) ** 2)  # noqa: E731
    reference = lambda p: (jnp.sum(_xla_points_and_normals(layout, p, in_place=True)[1][:, 2] ** 2)  # noqa: E731
                           + jnp.sum(_evaluate(layout, p, layout.groups, ("values",), in_place=True)[0] ** 2))
    value, gradient = jax.value_and_grad(loss)(control)
    np.testing.assert_allclose(float(value), float(reference(control)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(gradient), np.asarray(jax.grad(reference)(control)), rtol=1e-10, atol=1e-12)
    batch = jnp.stack([control, 2 * control, control + 1])
    for mine, one in zip(jax.vmap(surface.points_and_normals)(batch), zip(*[surface.points_and_normals(p) for p in batch])):
        np.testing.assert_allclose(np.asarray(mine), np.asarray(jnp.stack(one)), atol=1e-12)
    # Points are linear: their tangent is the same fused call on the tangent, bit for bit.
    tangent = jnp.asarray(np.random.default_rng(0).normal(size=control.shape))
    primal, pushed = jax.jvp(surface.points, (control,), (tangent,))
    assert np.array_equal(np.asarray(primal), np.asarray(surface.points(control)))
    assert np.array_equal(np.asarray(pushed), np.asarray(surface.points(tangent)))
    weights = jnp.asarray(np.random.default_rng(1).normal(size=primal.shape))
    per_point = jax.vmap(jax.grad(lambda p: jnp.sum(weights * surface.points(p) ** 2)))(batch)
    whole = jax.grad(lambda b: jnp.sum(weights * jax.vmap(surface.points)(b) ** 2))(batch)
    in_place = lambda p: jnp.sum(weights * _evaluate(layout, p, layout.groups, ("values",))[0] ** 2)  # noqa: E731
    expected = jnp.stack([jax.grad(in_place)(p) for p in batch])
    np.testing.assert_allclose(np.asarray(per_point), np.asarray(expected), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(whole), np.asarray(expected), rtol=1e-10, atol=1e-10)


def test_lineax_least_squares_through_the_fused_points(x64):
    """A least-squares solver that transposes the operator (LSMR) recovers the control points from samples."""
    import lineax as lx

    cage = load_cage(CAGES / "torus_quad_cgal.off")
    surface = Surface(cage, "catmull-clark", 3, progress=False)
    assert surface.fused
    offsets = np.random.default_rng(2).normal(scale=0.1, size=cage.vertices.shape)
    control = jnp.asarray(cage.vertices + offsets)
    operator = lx.FunctionLinearOperator(surface.points, jax.ShapeDtypeStruct(control.shape, control.dtype))
    solution = lx.linear_solve(operator, surface.points(control), lx.LSMR(rtol=1e-12, atol=1e-12), throw=True)
    np.testing.assert_allclose(np.asarray(solution.value), np.asarray(control), rtol=0, atol=1e-8)


def test_other_dimensions_and_the_xla_choice_agree(x64):
    cage = load_cage(CAGES / "cube_tri_odedstein.obj")
    fused = Surface(cage, "loop", 3, progress=False)
    xla = Surface(cage, "loop", 3, progress=False, products="xla")
    assert fused.fused and not xla.fused
    plane = jnp.asarray(cage.vertices[:, :2])  # 2-D points take XLA's products
    np.testing.assert_allclose(np.asarray(fused.points(plane)), np.asarray(xla.points(plane)), atol=1e-12)
    control = jnp.asarray(cage.vertices)
    for mine, reference in zip(fused.points_and_normals(control), xla.points_and_normals(control)):
        np.testing.assert_allclose(np.asarray(mine), np.asarray(reference), atol=1e-12)
    # XLA's forward maps (2-D points, products="xla") have the same tangent and transpose rules.
    rng = np.random.default_rng(3)
    for surface, points in ((fused, plane), (xla, control)):
        tangent = jnp.asarray(rng.normal(size=points.shape))
        _, pushed = jax.jvp(surface.points, (points,), (tangent,))
        assert np.array_equal(np.asarray(pushed), np.asarray(surface.points(tangent)))
        cotangent = jnp.asarray(rng.normal(size=(surface.layout.num_points, points.shape[1])))
        (pulled,) = jax.linear_transpose(surface.points, points)(cotangent)
        layout = surface.layout
        gradient = jax.grad(lambda p: jnp.sum(cotangent * _evaluate(layout, p, layout.groups, ("values",))[0]))
        np.testing.assert_allclose(np.asarray(pulled), np.asarray(gradient(points)), rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="products must be"):
        Surface(cage, "loop", 3, progress=False, products="gpu")


def test_the_library_is_built_once_into_the_user_cache(monkeypatch):
    path = native.load(progress=False)
    assert path.parent == cache_directory() / "native" and path.exists()
    monkeypatch.setattr(native, "_state", {})

    def no_build(*args):
        raise AssertionError("rebuilt although the library is cached")

    monkeypatch.setattr(native, "_build", no_build)
    assert native.load(progress=False) == path  # loaded and registered again, not recompiled


# One small cage per scheme for the named targets (cage, scheme, n, kernel paths it covers, shared tables):
# together every kernel (separable_chunk runs turned).
TARGET_CASES = [(CAGES / "torus_quad_cgal.off", "catmull-clark", 5,
                 {"face lanes", "face lanes transposed", "face dots"}, False),
                (CAGES / "cube_tri_odedstein.obj", "loop", 4, {"shared", "undefined", "tangents"}, True),
                (SHAPES / "loop_cube.obj", "butterfly", 12, {"face rows", "face dots", "refined levels"}, False),
                (SHAPES / "catmark_torus.obj", "kobbelt", 3, {"separable turned", "refined"}, True)]


@pytest.fixture(scope="module")
def target_surfaces():
    import subdiv_jax.topology.layout as layout_module

    surfaces, previous = [], jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)  # as the x64 fixture, for the module
    try:
        for path, scheme, n, covers, share in TARGET_CASES:
            with pytest.MonkeyPatch.context() as patch:
                if share:
                    patch.setattr(layout_module, "_SHARED_ROWS", 0)
                cage = load_cage(path)
                surface = Surface(cage, scheme, n, progress=False)
            offsets = np.random.default_rng(0).normal(scale=0.05, size=cage.vertices.shape)
            controls = [jnp.asarray(cage.vertices + offsets, dtype) for dtype in (jnp.float64, jnp.float32)]
            surfaces.append((surface, covers, [(control, _xla(surface, control)) for control in controls]))
    finally:
        jax.config.update("jax_enable_x64", previous)
    return surfaces


@pytest.mark.parametrize("target", [t for t in native.TARGETS if t != "native"])
def test_each_cpu_target_gives_xla_s_rows(x64, monkeypatch, tmp_path, target_surfaces, target):
    """Each x86-64 level this CPU runs, built once into a fresh cache: its vector width, and on one small
    cage per scheme the rows of XLA's formulation in float64 and float32 (one surface, every target)."""
    monkeypatch.setenv("SUBDIV_JAX_CPU_TARGET", target)
    try:
        native.cpu_target()
    except native.NativeUnavailable as error:
        pytest.skip(str(error))
    monkeypatch.setattr(native, "_state", {})
    with monkeypatch.context() as cache:  # the build only: the tables stay in the user's cache
        cache.setenv("SUBDIV_JAX_CACHE", str(tmp_path))
        path = native.load(progress=False)
    assert path.parent == tmp_path / "native" and path.name.startswith(f"products-{target}-")
    assert native.vector_bytes() == {"x86-64-v2": 16, "x86-64-v3": 32, "x86-64-v4": 64}[target]
    for surface, covers, references in target_surfaces:
        assert covers <= _paths(surface), _paths(surface)
        for control, xla in references:
            _assert_same_rows(surface, control, atol=1e-12 if control.dtype == jnp.float64 else 5e-5, xla=xla)
    assert list(native._state) == [target]  # every call ran this target's kernel


def test_an_unknown_cpu_target_is_an_error_naming_the_targets(monkeypatch):
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setenv("SUBDIV_JAX_CPU_TARGET", "x86-64-v9")
    with pytest.raises(native.NativeUnavailable, match="'x86-64-v9' is not a target: use one of native, x86-64-v2, "
                                                       "x86-64-v3, x86-64-v4"):
        native.load(progress=False)
    with pytest.raises(native.NativeUnavailable, match="x86-64-v9"):
        Surface(Cage.from_arrays(*_tetrahedron()), "loop", 2, progress=False, products="fused")


def test_a_target_the_cpu_lacks_is_refused(monkeypatch):
    """Flags of an AVX2 CPU: v4 is refused before any build, v3 accepted; elsewhere than Linux the name is trusted."""
    import platform

    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    avx2 = frozenset(flag for level in ("x86-64-v2", "x86-64-v3") for flag in native._LEVELS[level]) | {"fpu", "sse2"}
    monkeypatch.setattr(native, "_cpu_flags", lambda: avx2)
    monkeypatch.setattr(native, "_build", lambda *args: pytest.fail("built a target the CPU cannot run"))
    monkeypatch.setenv("SUBDIV_JAX_CPU_TARGET", "x86-64-v4")
    with pytest.raises(native.NativeUnavailable, match="x86-64-v4: this CPU cannot run it \\(it lacks avx512f avx512bw "
                                                       "avx512cd avx512dq avx512vl\\)"):
        native.load(progress=False)
    monkeypatch.setattr(native, "_cpu_flags", lambda: avx2 - {"fma"})
    with pytest.raises(native.NativeUnavailable, match="x86-64-v3: this CPU cannot run it \\(it lacks fma\\)"):
        monkeypatch.setenv("SUBDIV_JAX_CPU_TARGET", "x86-64-v3")
        native.cpu_target()
    monkeypatch.setattr(native, "_cpu_flags", lambda: avx2)
    assert native.cpu_target() == "x86-64-v3"
    monkeypatch.setattr(native, "_cpu_flags", lambda: None)  # no /proc/cpuinfo
    monkeypatch.setenv("SUBDIV_JAX_CPU_TARGET", "x86-64-v4")
    assert native.cpu_target() == "x86-64-v4"
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    with pytest.raises(native.NativeUnavailable, match="x86-64-v4 is an x86-64 level; this machine is aarch64"):
        native.cpu_target()
    monkeypatch.delenv("SUBDIV_JAX_CPU_TARGET")
    assert native.cpu_target() == "native"


def test_a_missing_compiler_is_an_error_for_fused_and_a_warning_for_auto(monkeypatch):
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setenv("CXX", "no-such-compiler-subdiv-jax")
    cage = Cage.from_arrays(*_tetrahedron())
    with pytest.raises(native.NativeUnavailable, match="no C\\+\\+ compiler 'no-such-compiler-subdiv-jax'"):
        Surface(cage, "loop", 2, progress=False, products="fused")
    monkeypatch.setenv("CXX", "g++")  # the failure is remembered: no second attempt in this process
    with pytest.raises(native.NativeUnavailable, match="no-such-compiler-subdiv-jax"):
        native.load(progress=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        surface = Surface(cage, "loop", 2, progress=False)
    assert not surface.fused
    assert any("fused CPU products are unavailable" in str(w.message) for w in caught)
    control = jnp.asarray(cage.vertices, jnp.float32)
    assert np.isfinite(np.asarray(surface.points_and_normals(control)[1])).all()


def test_a_failed_build_reports_the_compiler_output(monkeypatch, tmp_path):
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path))
    broken = tmp_path / "products.cc"
    broken.write_text("this is not C++\n")
    monkeypatch.setattr(native, "_SOURCE", broken)
    with pytest.raises(native.NativeUnavailable, match="compiling products.cc failed") as error:
        native.load(progress=False)
    assert "error" in str(error.value)
    assert not list((tmp_path / "native").glob("*.so"))  # nothing half-built left behind


def test_an_unusable_cache_directory_falls_back_to_xla_with_a_warning(monkeypatch, tmp_path):
    monkeypatch.setattr(native, "_state", {})
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(blocker / "cache"))  # below a file: no directory can be made
    with pytest.warns(UserWarning, match="fused CPU products are unavailable"):
        surface = Surface(Cage.from_arrays(*_tetrahedron()), "loop", 2, progress=False)
    assert not surface.fused


def test_an_unpickled_surface_registers_the_call_in_a_new_process(tmp_path):
    """A fused surface sent to another process (pickle, multiprocessing) registers the call when traced."""
    surface = Surface(Cage.from_arrays(*_tetrahedron()), "loop", 2, progress=False)
    assert surface.fused
    control = np.asarray(_tetrahedron()[0], np.float32)
    (tmp_path / "surface.pkl").write_bytes(pickle.dumps(surface))
    code = ("import pickle, sys, numpy as np; s = pickle.load(open(sys.argv[1], 'rb')); "
            "np.save(sys.argv[2], np.asarray(s.points_and_normals(np.load(sys.argv[3]))[1]))")
    np.save(tmp_path / "control.npy", control)
    result = subprocess.run([sys.executable, "-c", code, str(tmp_path / "surface.pkl"), str(tmp_path / "normals.npy"),
                             str(tmp_path / "control.npy")], capture_output=True, text=True, env=os.environ.copy())
    assert result.returncode == 0, result.stderr
    np.testing.assert_allclose(np.load(tmp_path / "normals.npy"), np.asarray(surface.normals(control)), atol=1e-6)


def _tetrahedron():
    vertices = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    faces = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    return vertices, faces
