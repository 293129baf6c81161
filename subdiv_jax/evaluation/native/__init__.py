"""The layout's products fused into one XLA CPU call: gather, ``W @ P[I]``, ``du x dv / |du x dv|``.

XLA:CPU runs the blockwise products of :mod:`subdiv_jax.evaluation.surface`
as separate dots (a contraction of 12-36 control points) and elementwise
loops; ``products.cc`` does the gather, the three products and the normal of
a chunk of faces in registers and writes each output row once, on XLA's
intra-op threads. It is compiled once per machine with the system's C++
compiler into the user cache (``cache_directory() / "native"``) and
registered with ``jax.ffi`` when first needed, never on import.

The call computes the same rows as the XLA formulation, in the same order,
up to the order of float additions; where it runs faces in SIMD lanes it
skips exact zero weights, so an inf or NaN control point spoils only the rows
that weigh it (XLA's ``0 * inf`` spoils every row that gathers it). It has no derivative rules of its own:
:class:`~subdiv_jax.evaluation.surface.Surface` uses it for primal values
and for tangents of linear maps, and transposes or differentiates the XLA
formulation.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np
from jaxtyping import Array, Float

from subdiv_jax.tables.cache import cache_directory
from subdiv_jax.tables.surfaces import tensor_factors
from subdiv_jax.topology.layout import SurfaceLayout

__all__ = ["NativeUnavailable", "load", "points", "points_and_normals"]

_SOURCE = Path(__file__).with_name("products.cc")
_FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-std=c++17", "-shared", "-fPIC")
# (XLA target name, exported handler symbol) by whether the call forms normals.
_HANDLERS = {True: ("subdiv_jax_points_and_normals", "SubdivPointsAndNormals"), False: ("subdiv_jax_points", "SubdivPoints")}
_BUILD_SECONDS = 300
_TRANSPOSED_ROWS = 8  # fewer rows per face fill too few SIMD lanes: one dot product per row instead


class NativeUnavailable(RuntimeError):
    """The fused CPU call cannot be built or registered here (the message says why)."""


def _compiler() -> str:
    compiler = os.environ.get("CXX", "g++")
    if shutil.which(compiler) is None:
        raise NativeUnavailable(f"no C++ compiler {compiler!r} on PATH (set CXX to one)")
    return compiler


def _machine() -> str:
    """What ``-march=native`` depends on: the CPU's model and feature flags, where Linux tells them."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return "\n".join(sorted({line for line in lines if line.startswith(("model name", "flags"))}))
    except OSError:
        return platform.processor() or platform.machine()


def _library_path(compiler: str) -> Path:
    import jaxlib

    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout
    key = hashlib.sha256("\0".join([_SOURCE.read_text(), jaxlib.__version__, version, " ".join(_FLAGS),
                                    _machine()]).encode()).hexdigest()[:24]
    return cache_directory() / "native" / f"products-{key}.so"


def _build(compiler: str, target: Path, progress: bool) -> None:
    """Compile ``products.cc`` into ``target`` atomically (concurrent builds never see half a file)."""
    if progress:
        print(f"subdiv_jax: compiling the fused CPU products once (a few seconds) into {target}", file=sys.stderr)
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as folder:
        partial = Path(folder) / target.name
        command = [compiler, *_FLAGS, "-isystem", jax.ffi.include_dir(), str(_SOURCE), "-o", str(partial)]
        try:
            result = subprocess.run(command, capture_output=True, text=True, check=False, timeout=_BUILD_SECONDS)
        except subprocess.TimeoutExpired as error:
            raise NativeUnavailable(f"compiling {_SOURCE.name} took over {_BUILD_SECONDS} s: {' '.join(command)}") from error
        if result.returncode != 0:
            raise NativeUnavailable(f"compiling {_SOURCE.name} failed:\n{' '.join(command)}\n{result.stderr[-4000:]}")
        os.replace(partial, target)
    for stale in target.parent.glob("products-*.so"):  # builds of other sources or compilers
        if stale != target:
            stale.unlink(missing_ok=True)


_state: dict = {}  # this process's outcome: "path" (registered) or "error" (a NativeUnavailable)


def load(progress: bool = True) -> Path:
    """Build (once per machine) and register (once per process) the fused call; returns the library's path.

    A failure is remembered for the process: later calls raise it again without rebuilding.

    Raises:
        NativeUnavailable: no compiler, a failed build or load, an unusable cache directory,
            or a jax without ``jax.ffi``.
    """
    if "path" not in _state and "error" not in _state:
        try:
            _state["path"] = _register(progress)
        except NativeUnavailable as error:
            _state["error"] = error
    if "error" in _state:
        raise _state["error"]
    return _state["path"]


def _register(progress: bool) -> Path:
    if not hasattr(jax, "ffi"):
        raise NativeUnavailable(f"jax {jax.__version__} has no jax.ffi (needs jax >= 0.4.38)")
    compiler = _compiler()
    try:
        target = _library_path(compiler)
        if not target.exists():
            _build(compiler, target, progress)
        library = ctypes.cdll.LoadLibrary(str(target))
        for name, symbol in _HANDLERS.values():
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(library, symbol)), platform="cpu")
    except (OSError, AttributeError, subprocess.SubprocessError) as error:
        raise NativeUnavailable(f"{type(error).__name__}: {error}") from error
    return target


def points(layout: SurfaceLayout, control: Float[Array, "V 3"]) -> Float[Array, "points 3"]:
    """The layout's global points (as ``Surface.points``) in one fused call (built and registered if need be)."""
    return _call(layout, control, normals=False)


def points_and_normals(layout: SurfaceLayout, control: Float[Array, "V 3"]) -> tuple[Float[Array, "points 3"], Float[Array, "points 3"]]:
    """The layout's points and unit normals (as ``Surface.points_and_normals``) in one fused call.

    Normals are ``du x dv / |du x dv|`` (0 where it vanishes in a group with
    undefined rows, NaN elsewhere), then at the rows without a derivative the
    summed normals of their fallback triangles, or ``t1 x t2`` of the limit
    tangent masks on that side. Needs derivative tables. Builds and registers the call if need be.
    """
    return _call(layout, control, normals=True)


def _call(layout: SurfaceLayout, control, normals: bool):
    load()
    refined = layout.refined_gather is not None
    groups, fields, total = _group_buffers(layout.groups, control.dtype, ("values", "du", "dv") if normals else ("values",))
    buffers = [control, _int32(layout.refined_gather if refined else np.zeros((0, 1))),
               np.asarray(layout.refined_weights if refined else np.zeros((0, 1)), control.dtype), *groups]
    if normals:  # the fallback normals are filled in the same call: XLA then reuses its output buffers
        tangents = layout.tangent_rows is not None
        buffers += [_int32(layout.undefined), _int32(layout.fallback_triangles), _int32(layout.fallback_owner),
                    _int32(layout.tangent_rows if tangents else np.zeros(0)),
                    _int32(layout.tangent_gather if tangents else np.zeros((0, 0))),
                    np.asarray(layout.tangent_weights if tangents else np.zeros((0, 2, 0)), control.dtype)]
    out = jax.ShapeDtypeStruct((total, 3), control.dtype)
    call = jax.ffi.ffi_call(_HANDLERS[normals][0], (out, out) if normals else out, vmap_method="sequential")
    return call(*buffers, groups=fields)


def _group_buffers(groups, dtype, kinds):
    """Each group's (matrix, gather, valid rows, bank index, separable rows, columns), its fields (see products.cc),
    and the row count.
    """
    buffers, fields, total = [], [], 0
    for group in groups:
        separable = _separable(group, dtype)
        if separable is not None:
            matrix, gather, separable_rows, u_width, grid = separable
            rows, support, undefined, transposed = len(group.rows), gather.shape[1], False, False
            columns = np.zeros(0, np.int32)
        else:
            matrix, undefined = group.stacked(kinds, dtype)
            gather = _int32(group.gather)
            rows, support = matrix.shape[-2] // len(kinds), matrix.shape[-1]
            separable_rows, u_width, grid = np.zeros((0, 3), np.int32), 0, 0
            columns = _nonzero_columns(matrix, len(kinds))
            # Faces with many rows run them in SIMD lanes, from the bank's matrices transposed (a copy per trace).
            transposed = not group.shared and rows >= _TRANSPOSED_ROWS
            if transposed:
                matrix = np.ascontiguousarray(matrix.transpose(0, 2, 1))
        valid = np.zeros(0, np.int32) if group.shared else _int32(group.valid)
        bank_index = np.zeros(0, np.int32) if group.shared else _int32(group.bank_index)
        buffers += [matrix, gather, valid, bank_index, separable_rows, columns]
        jacobian = group.jacobian or ((1, 0), (0, 1))
        fields += [group.shared, rows, support, len(group.gather), group.block_faces, undefined, total, transposed,
                   u_width, grid, *jacobian[0], *jacobian[1]]
        total += len(group.samples)
    return buffers, np.asarray(fields, np.int64), total


def _nonzero_columns(matrix: np.ndarray, kinds: int) -> np.ndarray:
    """Per matrix and row, the count and then the columns where some kind's entry is not 0: (..., rows, m + 1).

    ``matrix`` is (..., kinds * rows, m), the kinds stacked along the rows. The
    lane products visit only these columns (Butterfly's regular rows at n = 16
    have 3.5 of their 27 columns zero in all three kinds).
    """
    *bank, height, width = matrix.shape
    used = (matrix.reshape(*bank, kinds, height // kinds, width) != 0).any(axis=-3)
    counts = used.sum(axis=-1)
    # Stable sort on "unused": each row's used columns first, in ascending order.
    order = np.argsort(~used, axis=-1, kind="stable")
    return np.concatenate([counts[..., None], order], axis=-1).astype(np.int32)


def _separable(group, dtype):
    """A shared group's tensor-product factors X, X', Y, Y' (packed), its gather with columns (a, b) a-major,
    its rows (s, i, j) j-major, |a| and n + 1; None unless its table factors exactly
    (:func:`~subdiv_jax.tables.surfaces.tensor_factors`).
    """
    factors = tensor_factors(group.table) if group.shared else None
    if factors is None:
        return None
    packed = np.concatenate([array.ravel() for array in factors.arrays(dtype)])
    ij = np.array([group.table.samples[row] for row in group.rows], dtype=np.int64).reshape(-1, 2)
    order = np.lexsort((ij[:, 0], ij[:, 1]))
    rows = np.column_stack([order, ij[order]])
    first, second = len(factors.x[0]), len(factors.y[0])
    # Pairs (a, b) without a column vanish at every sample: any control point times 0, so the first one.
    columns = np.zeros(first * second, dtype=np.int64)
    columns[np.array(factors.first) * second + np.array(factors.second)] = np.arange(len(factors.first))
    return packed, _int32(group.gather)[:, columns], _int32(rows), first, group.table.n + 1


def _int32(indices: np.ndarray) -> np.ndarray:
    if indices.size and int(indices.max()) >= 2**31:
        raise ValueError("the fused CPU products index with int32: this layout is too large for them")
    return np.asarray(indices, np.int32)
