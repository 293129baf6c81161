"""The layout's products fused into one XLA CPU call: gather, ``W @ P[I]``, ``du x dv / |du x dv|``.

XLA:CPU runs the blockwise products of :mod:`subdiv_jax.evaluation.surface`
as separate dots (a contraction of 12-36 control points) and elementwise
loops; ``products.cc`` does the gather, the three products and the normal of
a chunk of faces in registers and writes each output row once, on XLA's
intra-op threads. It is compiled once per machine, target and float dtype
(one library each: a first build compiles half the kernels) with the
system's C++ compiler into the user cache (``cache_directory() / "native"``)
and registered with ``jax.ffi`` when first needed, never on import: a
``Surface`` builds JAX's default float dtype's from a thread while its layout
is formed, a call in the other dtype builds that one when first traced. Next to
each build a record holds its SHA-256 and name (``<library>.sha256``): a
truncated, corrupted or foreign library is rebuilt, with a warning, before
anything maps it, and one lock (``.lock``) makes processes that build at once
take turns checking, building and loading.

``SUBDIV_JAX_CPU_TARGET`` names the instruction set it is built for (read
when a call is traced; a Surface's methods read it on every call): ``native``
(the default, ``-march=native``)
or one of the x86-64 levels ``x86-64-v2`` (SSE4.2), ``x86-64-v3`` (AVX2,
FMA) and ``x86-64-v4`` (AVX-512), so that every target can be tested and
timed on one machine. The kernel's vector width follows the target (16, 32
or 64 bytes). A level the running CPU lacks (by ``/proc/cpuinfo`` on Linux)
is refused rather than left to fault.

The call computes the same rows as the XLA formulation, in the same order,
up to the order of float additions; where it runs faces in SIMD lanes it
skips exact zero weights, so an inf or NaN control point spoils only the rows
that weigh it (XLA's ``0 * inf`` spoils every row that gathers it). The calls have no derivative rules
of their own: :class:`~subdiv_jax.evaluation.surface.Surface` uses :func:`points` and
:func:`points_and_derivatives` (values, du, dv) as linear maps whose transpose is :func:`transpose`
(fused too), and differentiates the normals' formula on them. Under ``jax.vmap`` (control points
(frames, V, 3)) each call runs every frame at once.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import warnings
import weakref
from pathlib import Path

import jax
import numpy as np
from jaxtyping import Array, Float

from subdiv_jax.tables.cache import cache_directory, write_atomically
from subdiv_jax.tables.surfaces import tensor_factors
from subdiv_jax.topology.layout import SurfaceLayout

__all__ = ["TARGETS", "NativeUnavailable", "cpu_model", "cpu_target", "load", "points", "points_and_derivatives",
           "points_and_normals", "transpose", "vector_bytes"]

_SOURCE = Path(__file__).with_name("products.cc")
_FLAGS = ("-O3", "-fno-math-errno", "-std=c++17", "-shared", "-fPIC")
# (XLA target name, exported handler symbol) per call; the names get the target's.
_HANDLERS = {"normals": ("subdiv_jax_points_and_normals", "SubdivPointsAndNormals"),
             "points": ("subdiv_jax_points", "SubdivPoints"),
             "derivatives": ("subdiv_jax_points_and_derivatives", "SubdivPointsAndDerivatives"),
             "transpose": ("subdiv_jax_transpose", "SubdivTranspose")}
_TARGET_VARIABLE = "SUBDIV_JAX_CPU_TARGET"
_FLOAT_BITS = {"float32": 32, "float64": 64}  # per dtype, its library's -DSUBDIV_JAX_FLOAT_BITS
# Per x86-64 level, the /proc/cpuinfo flags it adds to the level below (psABI's micro-architecture levels).
_LEVELS = {"x86-64-v2": ("cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3"),
           "x86-64-v3": ("abm", "avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "movbe", "xsave"),
           "x86-64-v4": ("avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl")}
TARGETS = ("native", *_LEVELS)
"""The values ``SUBDIV_JAX_CPU_TARGET`` takes."""
_BUILD_SECONDS = 300
_TRANSPOSED_ROWS = 8  # fewer rows per face fill too few SIMD lanes: one dot product per row instead


class NativeUnavailable(RuntimeError):
    """The fused CPU call cannot be built or registered here (the message says why)."""


def _compiler() -> str:
    compiler = os.environ.get("CXX", "g++")
    if shutil.which(compiler) is None:
        raise NativeUnavailable(f"no C++ compiler {compiler!r} on PATH (set CXX to one)")
    return compiler


@functools.cache
def _cpuinfo() -> tuple[str, ...]:
    """The lines of ``/proc/cpuinfo``; none where there is no such file (not Linux)."""
    try:
        return tuple(Path("/proc/cpuinfo").read_text().splitlines())
    except OSError:
        return ()


def _machine() -> str:
    """What ``-march=native`` depends on: the CPU's model and feature flags, where Linux tells them."""
    lines = sorted({line for line in _cpuinfo() if line.startswith(("model name", "flags"))})
    return "\n".join(lines) or platform.processor() or platform.machine()


@functools.cache
def _cpu_flags() -> frozenset[str] | None:
    """The running CPU's feature flags (``/proc/cpuinfo``'s first "flags" line); None where it has none."""
    flags = next((line.partition(":")[2].split() for line in _cpuinfo() if line.startswith("flags")), None)
    return None if flags is None else frozenset(flags)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``'s "model name"), else what :mod:`platform` tells."""
    model = next((line.partition(":")[2].strip() for line in _cpuinfo() if line.startswith("model name")), "")
    return model or platform.processor() or platform.machine()


def cpu_target() -> str:
    """The target ``SUBDIV_JAX_CPU_TARGET`` names (``native`` when unset), checked against the running CPU.

    The variable is read on every call; each value is checked once per process and CPU.

    Raises:
        NativeUnavailable: an unknown name, an x86-64 level on another architecture, or a level whose
            flags the CPU lacks (on Linux; elsewhere the name is trusted).
    """
    target = os.environ.get(_TARGET_VARIABLE, "").strip() or "native"
    return _checked_target(target, platform.machine(), _cpu_flags())


@functools.cache  # per name and CPU (an error is not cached: it is raised again)
def _checked_target(target: str, machine: str, flags: frozenset[str] | None) -> str:
    if target not in TARGETS:
        raise NativeUnavailable(f"{_TARGET_VARIABLE}={target!r} is not a target: use one of {', '.join(TARGETS)}")
    if target == "native":
        return target
    if machine.lower() not in ("x86_64", "amd64"):
        raise NativeUnavailable(f"{_TARGET_VARIABLE}={target} is an x86-64 level; this machine is {machine}")
    if flags is not None:
        levels = list(_LEVELS)
        needed = [flag for level in levels[: levels.index(target) + 1] for flag in _LEVELS[level]]
        missing = [flag for flag in needed if flag not in flags]
        if missing:
            raise NativeUnavailable(f"{_TARGET_VARIABLE}={target}: this CPU cannot run it "
                                    f"(it lacks {' '.join(missing)})")
    return target


def _library_path(compiler: str, target: str, dtype: str = "float32") -> Path:
    import jaxlib

    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout
    # A named level builds the same on every machine: only native's build depends on the CPU.
    machine = _machine() if target == "native" else ""
    key = hashlib.sha256("\0".join([_SOURCE.read_text(), jaxlib.__version__, version, " ".join(_FLAGS), target,
                                    machine, dtype]).encode()).hexdigest()[:24]
    return cache_directory() / "native" / f"products-{target}-{dtype}-{key}.so"


def _record(library: Path, data: bytes) -> str:
    """The text of ``library``'s record: its SHA-256 and name (as ``sha256sum`` writes them)."""
    return f"{hashlib.sha256(data).hexdigest()}  {library.name}\n"


def _record_path(library: Path) -> Path:
    return library.with_name(f"{library.name}.sha256")


def _intact(library: Path) -> bool:
    """Whether ``library`` holds the bytes its record names (mapping a truncated or foreign file could crash).

    A missing library or record (never built, or built before records) is
    False silently; anything else that does not match is False with a ``RuntimeWarning``.
    """
    try:
        expected = _record_path(library).read_text(encoding="ascii")
        data = library.read_bytes()
    except FileNotFoundError:
        return False
    except (OSError, UnicodeDecodeError) as error:
        reason = f"unreadable: {error}"
    else:
        if expected == _record(library, data):
            return True
        reason = "its SHA-256 or name does not match its record"
    warnings.warn(f"subdiv-jax compiled kernel {library} is corrupt or foreign ({reason}); it is rebuilt",
                  RuntimeWarning, stacklevel=2)
    return False


@contextlib.contextmanager
def _locked(directory: Path):
    """Hold the native cache's lock: one process at a time checks, builds and loads (POSIX ``flock``)."""
    directory.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
        handle = os.open(directory / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):  # not POSIX, or a read-only cache: its files are only read
        handle = None
    if handle is None:
        yield
        return
    try:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield
    finally:
        os.close(handle)  # releases the lock


def _open(compiler: str, target: str, progress: bool, dtype: str = "float32") -> tuple[Path, ctypes.CDLL]:
    """The library for ``target`` and ``dtype``, built first where it is missing or not intact, and mapped
    under the lock."""
    path = _library_path(compiler, target, dtype)
    with _locked(path.parent):
        if not _intact(path):
            _build(compiler, target, path, progress, dtype)
        return path, ctypes.cdll.LoadLibrary(str(path))


def _build(compiler: str, target: str, library: Path, progress: bool, dtype: str = "float32") -> None:
    """Compile ``products.cc`` for ``target`` and ``dtype`` into ``library`` and its record, each written
    atomically."""
    if progress:
        print(f"subdiv_jax: compiling the fused CPU products for {target}, {dtype}, once (a few seconds) into "
              f"{library}", file=sys.stderr)
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent, prefix=".build-") as folder:
        partial = Path(folder) / library.name
        command = [compiler, *_FLAGS, f"-march={target}", f"-DSUBDIV_JAX_FLOAT_BITS={_FLOAT_BITS[dtype]}",
                   "-isystem", jax.ffi.include_dir(), str(_SOURCE), "-o", str(partial)]
        try:
            result = subprocess.run(command, capture_output=True, text=True, check=False, timeout=_BUILD_SECONDS)
        except subprocess.TimeoutExpired as error:
            raise NativeUnavailable(f"compiling {_SOURCE.name} took over {_BUILD_SECONDS} s: {' '.join(command)}") from error
        if result.returncode != 0:
            raise NativeUnavailable(f"compiling {_SOURCE.name} failed:\n{' '.join(command)}\n{result.stderr[-4000:]}")
        data = partial.read_bytes()
    write_atomically(library, data)
    write_atomically(_record_path(library), _record(library, data).encode("ascii"))
    for stale in library.parent.glob("products-*.so"):  # this target's builds of other sources or compilers
        name = stale.name
        # (also builds from before targets, then dtypes, had names)
        if stale != library and (name.startswith(f"products-{target}-{dtype}-")
                                 or re.fullmatch(rf"products-(?:{re.escape(target)}-)?[0-9a-f]{{24}}\.so", name)):
            stale.unlink(missing_ok=True)
            _record_path(stale).unlink(missing_ok=True)


# Per target and dtype, this process's outcome: (library path, vector bytes), or a NativeUnavailable.
_state: dict[str, dict[str, tuple[Path, int] | NativeUnavailable]] = {}
_state_lock = threading.Lock()  # a Surface's builder thread and a trace may load at once
# The XLA targets this process registered, each with its build's name: XLA takes a name once, and the same
# build found again (the state reset, another cache directory) runs as registered.
_registered: dict[str, str] = {}


def load(progress: bool = True, dtype=None) -> Path:
    """Build (once per machine, target and dtype) and register (once per process, target and dtype) the
    fused call for :func:`cpu_target` and ``dtype`` (float32 or float64; None: JAX's default float
    dtype); returns the library's path.

    A failure is remembered for the process, target and dtype: later calls raise it again without rebuilding.

    Raises:
        NativeUnavailable: a bad or unrunnable target, no compiler, a failed build or load, an unusable
            cache directory, or a jax without ``jax.ffi``.
    """
    return _loaded(progress, dtype)[1][0]


def vector_bytes() -> int:
    """The SIMD width in bytes that the kernel for :func:`cpu_target` was compiled with (building it if need be)."""
    return _loaded(progress=True)[1][1]


def _loaded(progress: bool, dtype=None) -> tuple[str, tuple[Path, int]]:
    target = cpu_target()
    name = np.dtype(jax.dtypes.canonicalize_dtype(np.float64) if dtype is None else dtype).name
    if name not in _FLOAT_BITS:
        raise ValueError(f"the fused CPU products take float32 or float64, got {name}")
    with _state_lock:
        outcomes = _state.setdefault(target, {})
        if name not in outcomes:
            try:
                outcomes[name] = _register(target, name, progress)
            except NativeUnavailable as error:
                outcomes[name] = error
    if isinstance(outcomes[name], NativeUnavailable):
        raise outcomes[name]
    return target, outcomes[name]


def _target_name(call: str, target: str, dtype) -> str:
    """The XLA target name of ``call``'s handler in the library for ``target`` and ``dtype``."""
    return f"{_HANDLERS[call][0]}_{target}_{np.dtype(dtype).name}"


def _register(target: str, dtype: str, progress: bool) -> tuple[Path, int]:
    if not hasattr(jax, "ffi"):
        raise NativeUnavailable(f"jax {jax.__version__} has no jax.ffi (needs jax >= 0.4.38)")
    compiler = _compiler()
    try:
        path, library = _open(compiler, target, progress, dtype)
        for call, (_, symbol) in _HANDLERS.items():
            name = _target_name(call, target, dtype)
            if _registered.get(name) != path.name:
                jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(library, symbol)), platform="cpu")
                _registered[name] = path.name
        width = ctypes.c_int.in_dll(library, "subdiv_jax_vector_bytes").value
    except (OSError, AttributeError, ValueError, subprocess.SubprocessError) as error:
        raise NativeUnavailable(f"{type(error).__name__}: {error}") from error
    return path, width


def points(layout: SurfaceLayout, control: Float[Array, "V 3"]) -> Float[Array, "points 3"]:
    """The layout's global points (as ``Surface.points``) in one fused call (built and registered if need be)."""
    return _call(layout, control, "points")


def points_and_normals(layout: SurfaceLayout, control: Float[Array, "V 3"]) -> tuple[Float[Array, "points 3"], Float[Array, "points 3"]]:
    """The layout's points and unit normals (as ``Surface.points_and_normals``) in one fused call.

    Normals are ``du x dv / |du x dv|`` (0 where it vanishes in a group with
    undefined rows, NaN elsewhere), then at the rows without a derivative the
    summed normals of their fallback triangles, or ``t1 x t2`` of the limit
    tangent masks on that side. Needs derivative tables. Builds and registers the call if need be.
    """
    return _call(layout, control, "normals")


def points_and_derivatives(layout: SurfaceLayout, control: Float[Array, "V 3"]) -> tuple[Float[Array, "points 3"], Float[Array, "2 points 3"]]:
    """The rows of the layout's groups for the kinds values and (stacked) du, dv (0 where undefined), in one
    fused call: the linear map whose composition with the normals' formula is ``points_and_normals``."""
    return _call(layout, control, "derivatives")


def transpose(layout: SurfaceLayout, *cotangents: Float[Array, "..."]) -> Float[Array, "V 3"]:
    """The transpose of :func:`points` (the points' cotangent) or :func:`points_and_derivatives` (the
    points' and the stacked du, dv's) in one fused call: the cotangent of the control points,
    ``sum_rows W^T ct`` through the gathers and ``E^T``.

    Three arguments (cotangents of the points and of the unit normals ``n = c / |c|``, ``c = du x dv``,
    then the stacked du, dv themselves) transpose the normals' tangent ``P' -> (points', (I - n n^T) c' / |c|)``
    (0 where ``c = 0`` in groups with undefined rows), the rows' cotangents of du and dv formed in the call.

    Race-free on XLA's threads: tasks form their faces' support cotangents, then each control point sums
    the slots that gather it (:func:`_transposed_gather`, built once per layout).
    """
    if len(cotangents) not in (1, 2, 3):
        raise ValueError(f"a transpose takes 1, 2 or 3 arrays, got {len(cotangents)}")
    kinds = ("values",) if len(cotangents) == 1 else ("values", "du", "dv")
    dtype = cotangents[0].dtype
    target, _ = _loaded(progress=True, dtype=dtype)
    groups, fields, total = _group_buffers(layout, dtype, kinds, transposed_banks=False)
    offsets, slots = _transposed_gather(layout, groups[1::6])
    out = jax.ShapeDtypeStruct((layout.num_vertices, 3), dtype)
    call = jax.ffi.ffi_call(_target_name("transpose", target, dtype), out, vmap_method="expand_dims")
    return call(*cotangents, *_refined_buffers(layout, dtype), *groups, offsets, slots, groups=fields,
                vertices=np.int64(layout.num_vertices), rows=np.int64(total), kinds=np.int64(len(cotangents)))


def _transposed_gather(layout: SurfaceLayout, gathers: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The groups' ``gathers`` (as the call takes them: the layout's, the same each time) transposed, as CSR:
    point j's slots (``face * m + k`` past the earlier groups' faces' supports) are
    ``slots[offsets[j]:offsets[j + 1]]``, ascending (cached per layout)."""
    def build():
        extended = layout.num_vertices + (0 if layout.refined_gather is None else len(layout.refined_gather))
        gathered = np.concatenate([gather.ravel() for gather in gathers]).astype(np.int64)
        offsets = np.concatenate([[0], np.cumsum(np.bincount(gathered, minlength=extended))])
        return _int32(offsets), _int32(np.argsort(gathered, kind="stable"))

    return _per_layout(layout, ("transposed gather",), build)


def _refined_buffers(layout: SurfaceLayout, dtype) -> list[np.ndarray]:
    def build():
        refined = layout.refined_gather is not None
        return [_int32(layout.refined_gather if refined else np.zeros((0, 1))),
                np.asarray(layout.refined_weights if refined else np.zeros((0, 1)), dtype)]

    return _per_layout(layout, ("refined", np.dtype(dtype).name), build)


def _fallback_buffers(layout: SurfaceLayout, dtype) -> list[np.ndarray]:
    """The normals' fallback rows, triangles and tangent masks, as the normals call takes them."""
    def build():
        tangents = layout.tangent_rows is not None
        return [_int32(layout.undefined), _int32(layout.fallback_triangles), _int32(layout.fallback_owner),
                _int32(layout.tangent_rows if tangents else np.zeros(0)),
                _int32(layout.tangent_gather if tangents else np.zeros((0, 0))),
                np.asarray(layout.tangent_weights if tangents else np.zeros((0, 2, 0)), dtype)]

    return _per_layout(layout, ("fallback", np.dtype(dtype).name), build)


def _call(layout: SurfaceLayout, control, kind: str):
    """One fused call of ``kind`` (points, normals or derivatives; see products.cc). Under ``vmap`` the
    batch runs in the same call, as frames: each task's table rows are reused for every frame."""
    target, _ = _loaded(progress=True, dtype=control.dtype)
    derived = ("values", "du", "dv") if kind != "points" else ("values",)
    groups, fields, total = _group_buffers(layout, control.dtype, derived)
    buffers = [control, *_refined_buffers(layout, control.dtype), *groups]
    if kind == "normals":  # the fallback normals are filled in the same call: XLA then reuses its output buffers
        buffers += _fallback_buffers(layout, control.dtype)
    out = jax.ShapeDtypeStruct((total, 3), control.dtype)
    outs = {"points": out, "normals": (out, out), "derivatives": (out, jax.ShapeDtypeStruct((2, total, 3), control.dtype))}
    call = jax.ffi.ffi_call(_target_name(kind, target, control.dtype), outs[kind], vmap_method="expand_dims")
    return call(*buffers, groups=fields, vertices=np.int64(layout.num_vertices), rows=np.int64(total))


# Per layout, the call's constant buffers by key (the groups' by dtype, kinds and transposed banks): a grad of
# normals traces them 3-4 times.
_GROUP_BUFFERS: weakref.WeakKeyDictionary[SurfaceLayout, dict] = weakref.WeakKeyDictionary()


def _per_layout(layout: SurfaceLayout, key: tuple, build):
    """``build()``, once per layout and key (the arrays are shared by every trace: not to be written)."""
    cached = _GROUP_BUFFERS.setdefault(layout, {})
    if key not in cached:
        cached[key] = build()
    return cached[key]


def _group_buffers(layout: SurfaceLayout, dtype, kinds: tuple[str, ...], transposed_banks: bool = True):
    """Each of the layout's groups' (matrix, gather, valid rows, bank index, separable rows, columns), its
    fields (see products.cc), and the row count; without ``transposed_banks`` (transposes) every bank as
    stacked. Built once per layout and key (the arrays are shared by every trace: not to be written).
    """
    key = (np.dtype(dtype).name, tuple(kinds), bool(transposed_banks))
    return _per_layout(layout, key, lambda: _built_group_buffers(layout.groups, *key))


def _built_group_buffers(groups, dtype, kinds, transposed_banks):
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
            # Faces with many rows run them in SIMD lanes, from the bank's matrices transposed (a copy per layout).
            transposed = transposed_banks and not group.shared and rows >= _TRANSPOSED_ROWS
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
