"""The fused kernel's libraries per float dtype, and the groups' buffers built once per layout."""

from __future__ import annotations

import ctypes
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED

from subdiv_jax.evaluation import native
from subdiv_jax.evaluation.surface import Surface, _points_and_normals
from subdiv_jax.topology.cage import load_cage

pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="the fused products need a C++ compiler")

CUBE = SHARED / "data" / "cages" / "cube_tri_odedstein.obj"


def test_each_float_dtype_has_its_own_library_built_when_first_traced(x64, monkeypatch, tmp_path):
    """A Surface builds JAX's default dtype's library (float64 under x64); a float32 call then builds and
    registers the float32 one, which runs float32 only; both give XLA's rows."""
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path))  # the kernels' builds and the cube's tables
    surface = Surface(load_cage(CUBE), "loop", 3, progress=False)
    target = native.cpu_target()
    assert surface.fused and list(native._state[target]) == ["float64"]
    for dtype, atol in ((jnp.float64, 1e-12), (jnp.float32, 5e-5)):
        control = jnp.asarray(load_cage(CUBE).vertices, dtype)
        fused = surface.points_and_normals(control)
        xla = jax.jit(lambda p: _points_and_normals(surface.layout, False, p))(control)
        for mine, reference in zip(fused, xla):
            assert mine.dtype == dtype
            np.testing.assert_allclose(np.asarray(mine), np.asarray(reference), rtol=0, atol=atol)
    assert sorted(native._state[target]) == ["float32", "float64"]
    paths = {dtype: native.load(progress=False, dtype=dtype) for dtype in ("float32", "float64")}
    for dtype, path in paths.items():
        assert path.name.startswith(f"products-{target}-{dtype}-") and path.parent == tmp_path / "native"
        assert ctypes.c_int.in_dll(ctypes.CDLL(str(path)), "subdiv_jax_float_bits").value == int(dtype[-2:])
    assert len(list((tmp_path / "native").glob("*.so"))) == 2  # neither build took the other for stale


def test_a_dtype_the_kernel_does_not_take_is_a_value_error():
    with pytest.raises(ValueError, match="take float32 or float64, got float16"):
        native.load(progress=False, dtype=np.float16)


def test_group_buffers_are_built_once_per_layout_and_key(monkeypatch):
    """A grad of the normals, traced twice, builds each (dtype, kinds, banks) key's buffers once."""
    surface = Surface(load_cage(CUBE), "loop", 3, progress=False)
    built = []
    inner = native._built_group_buffers
    monkeypatch.setattr(native, "_built_group_buffers", lambda *args: built.append(args[1:]) or inner(*args))
    control = jnp.asarray(load_cage(CUBE).vertices, jnp.float32)

    def loss(p):
        return sum(jnp.sum(x) for x in surface.points_and_normals(p))

    for _ in range(2):  # a new jit each time: traced again
        jax.block_until_ready(jax.jit(jax.grad(loss))(control))
    kinds = ("values", "du", "dv")
    assert sorted(built) == sorted([("float32", kinds, True), ("float32", kinds, False)])
    layout = surface.layout
    first = native._group_buffers(layout, jnp.float32, kinds)
    assert native._group_buffers(layout, np.dtype("float32"), list(kinds)) is first
    assert native._group_buffers(layout, jnp.float32, ("values",)) is not first
