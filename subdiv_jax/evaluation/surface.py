"""Limit surfaces of control cages in JAX: positions, derivatives, normals, triangles.

``Surface(cage, scheme, n)`` builds the layout once (exact tables, gather
indices, shared points; see :mod:`subdiv_jax.topology.layout`). Evaluation
is then a few gathers and batched matrix products, linear in the control
points ``P`` (V, 3): ``points = B @ X[I]`` per group of patches, over the
extended control points ``X = E P`` (the cage's, then the refined-mesh
vertices that pieces needing refinement gather). On the CPU
the primal products of 3-D points run in one fused call
(:mod:`subdiv_jax.evaluation.native`). Derivatives with respect to ``P``:
a linear map's tangent is the same map and its transpose (``grad``,
``jax.linear_transpose``) ``B^T`` through the gathers and ``E^T``, both fused
again; the normals' JVP is the normals' formula's, on the fused linear map
P -> (points, du, dv) and its fused transpose. Control points of shape
(frames, V, 3), and ``jax.vmap``, run every frame in one fused call.
"""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from subdiv_jax.evaluation import native
from subdiv_jax.evaluation.linear_map import linear_map
from subdiv_jax.rules.surfaces import SchemeLike
from subdiv_jax.topology.cage import Cage
from subdiv_jax.topology.layout import NormalEstimates, SurfaceLayout, layout_samples, surface_layout
from subdiv_jax.topology.memory import check_memory

__all__ = ["Surface"]

_HIGHEST = jax.lax.Precision.HIGHEST


class Surface(eqx.Module):
    """The exact limit surface of a cage's topology under a scheme, sampled at resolution n.

    Built once per topology, scheme and n; call its methods on control points
    of shape (V, 3), or (frames, V, 3) for a batch (any float32/float64 array;
    the same as ``jax.vmap`` over the frames: on the CPU one fused call for all).
    ``n`` is an integer (uniform) or an integer array with one count per face
    (adaptive: edges shared by faces of different counts are sampled at the
    larger count and stitched, see :mod:`subdiv_jax.topology.layout`; counts
    from :func:`subdiv_jax.tessellation.adaptive_levels`).

    ``products`` chooses what computes the primal products of 3-D control
    points on the CPU: ``"fused"``, one fused XLA CPU call (compiled once per
    machine with the system's C++ compiler, see
    :mod:`subdiv_jax.evaluation.native`; an error if that fails), ``"xla"``,
    XLA's own dots (portable, and what ``jax.export`` can serialise), or
    ``"auto"`` (default): fused when JAX's default backend is the CPU and the
    build works (else XLA's, with a warning when the build fails). Other
    backends always run XLA's. Both give the same rows up to float rounding.
    ``memory_limit`` (bytes; None for none; ``"auto"``: ``SUBDIV_JAX_MEMORY_LIMIT`` or half the
    available memory, see :mod:`subdiv_jax.topology.memory`) refuses, before any work, with a
    ValueError naming the estimate, a request whose layout and outputs would not fit.
    Points and derivatives are linear maps: their tangents run the same
    products, their transposes (``grad``, ``jax.linear_transpose``) the transposed
    products (fused too where the primal is); JVPs of normals differentiate the
    normals' formula on those maps.

    Attributes:
        layout: patches, shared points, triangles and the float tables.
        fused: whether the CPU runs the primal products in the fused call.
    """

    layout: SurfaceLayout = eqx.field(static=True)
    fused: bool = eqx.field(static=True)
    _compiled: "_Compiled" = eqx.field(static=True, repr=False)

    def __init__(self, cage: Cage, scheme: SchemeLike, n: int | Int[ArrayLike, " faces"], *, progress: bool = True,
                 products: Literal["auto", "fused", "xla"] = "auto", memory_limit: int | float | str | None = "auto"):
        if products not in ("auto", "fused", "xla"):
            raise ValueError(f"products must be 'auto', 'fused' or 'xla', got {products!r}")
        check_memory(layout_samples(cage, scheme, n), memory_limit, scheme)  # before the fused build starts
        # A first build of the fused call (a compiler process) overlaps the layout; for JAX's default float
        # dtype, read here (jax.experimental.enable_x64 is per thread), the other one is built when traced.
        dtype = jax.dtypes.canonicalize_dtype(np.float64)
        with ThreadPoolExecutor(1) as pool:
            fused = pool.submit(_fused_call, products, progress, dtype)
            self.layout = surface_layout(cage, scheme, n, progress=progress, memory_limit=None)
        self.fused = _fused(products, fused.result())
        self._compiled = _Compiled()

    def _jitted(self, body, batched: bool = False):
        """``body(layout, fused, control)`` jitted once per surface and fused call's CPU target
        (:func:`~subdiv_jax.evaluation.native.cpu_target`; jax then caches per shape and dtype),
        vmapped over a leading frames axis where ``batched``.

        Eager calls would otherwise trace the blockwise products on every call;
        inside a user's ``jax.jit``, ``vmap`` or ``grad`` the inner jit is
        inlined. The jitted function holds the layout, not the surface: no
        reference cycle keeps its compiled code alive.
        """
        key = (body.__name__, batched, native.cpu_target() if self.fused else None)  # a trace names its target's kernel
        function = self._compiled.functions.get(key)
        if function is None:
            function = partial(body, self.layout, self.fused)
            function = self._compiled.functions[key] = jax.jit(jax.vmap(function) if batched else function)
        return function

    def _run(self, body, control: Array):
        """``body`` on validated control points, frames batched (see :meth:`_controls`)."""
        return self._jitted(body, control.ndim == 3)(control)

    @property
    def triangles(self) -> np.ndarray:
        """(T, 3) indices into :meth:`points`, counter-clockwise: a closed, watertight mesh for a closed cage."""
        return self.layout.triangles

    @property
    def normal_triangles(self) -> Int[np.ndarray, "T 3"]:
        """(T, 3) per triangle corner, its row of :meth:`side_normals` (OBJ's ``f v//vn``).

        A point has one side per set of faces around it between infinitely sharp edges (its
        crease's two sides, a corner's sectors); off such edges it has one, whose row is the point
        itself, so that on a cage without infinitely sharp edges this equals :attr:`triangles`.
        """
        return self.layout.triangles if self.layout.normal_triangles is None else self.layout.normal_triangles

    @property
    def side_points(self) -> Int[np.ndarray, " sides"]:
        """Per row of :meth:`side_normals`, its global point (the identity on the first ``len(points)`` rows)."""
        layout = self.layout
        return np.arange(layout.num_points) if layout.side_point is None else layout.side_point

    def _controls(self, control: ArrayLike, normals: bool = False) -> Array:
        """``control`` as a float array of shape (V, d) or (frames, V, d), d = 3 for ``normals``; else a ValueError."""
        control = jnp.asarray(control)
        if not jnp.issubdtype(control.dtype, jnp.floating):
            control = control.astype(jnp.result_type(float))
        if control.dtype not in (jnp.float32, jnp.float64):
            raise ValueError(f"control points must be float32 or float64, got {control.dtype}")
        if control.ndim not in (2, 3) or control.shape[-2] != self.layout.num_vertices:
            raise ValueError(
                f"control points must have shape ({self.layout.num_vertices}, dim) or "
                f"(frames, {self.layout.num_vertices}, dim), got {control.shape}"
            )
        if normals and control.shape[-1] != 3:
            raise ValueError("normals need 3-D control points")
        return control

    def sample_values(self, control: Float[ArrayLike, "V d"]) -> Float[Array, "samples d"]:
        """Per-patch samples in output order; a limit point shared by patches is bitwise identical in each."""
        return self._run(_sample_values, self._controls(control))

    def sample_derivatives(self, control: Float[ArrayLike, "V d"]) -> tuple[Float[Array, "samples d"], Float[Array, "samples d"]]:
        """d/du and d/dv of every sample in its own patch's parameters (NaN where they do not exist)."""
        control = self._controls(control)
        if self.layout.groups[0].du is None:
            raise ValueError(f"scheme {self.layout.scheme.name!r} is only C^0: no derivative tables")
        return self._run(_sample_derivatives, control)

    def points(self, control: Float[ArrayLike, "V d"]) -> Float[Array, "points d"]:
        """The global limit points, each evaluated once (index them with :attr:`triangles`)."""
        return self._run(_points, self._controls(control))

    def normals(self, control: Float[ArrayLike, "V 3"]) -> Float[Array, "points 3"]:
        """Unit normals at the global points (see :meth:`points_and_normals`).

        On an infinitely sharp crease or at a sharp vertex a point has a normal per side
        (:meth:`side_normals`); this is the side of the point's owner (the first patch that samples
        it): ``normals(P) == side_normals(P)[:len(points)]``.
        """
        return self.points_and_normals(control)[1]

    def side_normals(self, control: Float[ArrayLike, "V 3"]) -> Float[Array, "sides 3"]:
        """Unit normals per side of each point, indexed by :attr:`normal_triangles` (rows: :attr:`side_points`).

        A side's normal is :meth:`points_and_normals`'s rule on that side alone: ``du x dv / |du x dv|``
        of the side's first patch sample; where that has no derivative (the centre of a sector), the
        side's ``t1 x t2``, ``t_k = l_k . P`` with the sector's masks
        (:func:`subdiv_jax.tables.tangents.sector_normal_masks`), or at the points without any (cone
        points, valence-2 vertices, non-manifold points) the area-weighted normal of the side's triangles. The first ``len(points)`` rows are
        :meth:`normals`; the positions of every side of a point are that one point's, bit for bit.
        """
        return self._run(_side_normals, self._controls(control, normals=True))

    def points_and_normals(self, control: Float[ArrayLike, "V 3"]) -> tuple[Float[Array, "points 3"], Float[Array, "points 3"]]:
        """The global points and their unit normals ``du x dv / |du x dv|``, from one product per block.

        At extraordinary cage vertices (Loop, Catmull-Clark, Butterfly), where
        the patch parameters have no derivative, the
        normal is ``t1 x t2`` of the limit tangents ``t_k = l_k . P`` (the
        subdominant left eigenvectors of the local subdivision matrix, exact and
        correctly rounded, see
        :func:`subdiv_jax.tables.tangents.ev_tangent_masks`; at the centre of a
        dart, crease or corner sector the sector's masks,
        :func:`subdiv_jax.tables.tangents.sector_normal_masks`), on the side of
        the surrounding triangles; points whose configuration has none at the cage (n-gon centres,
        EVs whose neighbourhood needs refinement) take those of the refined level where they are a
        vertex with masks. At cone points, valence-2 vertices and non-manifold points (no tangent plane)
        and everywhere for C^0 schemes (bilinear), it is the
        area-weighted normal of the sample triangles around the point (a float
        estimate). On an infinitely sharp crease every rule takes the owner's
        side only (see :meth:`side_normals`). Along a degenerate edge (v, v) (a face that repeats a
        vertex) ``du`` vanishes, and the normal is estimated too. Where ``du x dv`` vanishes elsewhere (a
        degenerate cage, a face of fewer than three distinct vertices) the normal is NaN (or rounding
        noise), or 0 in patches that also hold an EV.
        """
        return self._run(_points_and_normals, self._controls(control, normals=True))

    def to_trimesh(self, control: Float[ArrayLike, "V 3"], sides: bool = False):
        """The tessellation as a ``trimesh.Trimesh`` with vertex normals.

        By default one vertex per global point with :meth:`normals` (watertight where the cage is
        closed). ``sides=True`` makes one vertex per side (:attr:`side_points`, with
        :meth:`side_normals`, faces :attr:`normal_triangles`): a renderer then shows infinitely
        sharp creases as sharp, but the vertices of a crease's sides are separate (equal positions),
        so the mesh is open there. For both in one file see :func:`subdiv_jax.tessellation.write_surface_obj`.
        """
        import trimesh

        control = self._controls(control, normals=True)
        if control.ndim != 2:
            raise ValueError(f"to_trimesh takes one frame of control points, got shape {control.shape}")
        if not sides:
            points, normals = (np.asarray(x, dtype=np.float64) for x in self.points_and_normals(control))
            return trimesh.Trimesh(points, self.triangles, vertex_normals=normals, process=False)
        points, normals = (np.asarray(x, dtype=np.float64) for x in self._run(_points_and_side_normals, control))
        points = points[self.side_points]
        return trimesh.Trimesh(points, self.normal_triangles, vertex_normals=normals, process=False)


def _fused_call(products: str, progress: bool, dtype) -> bool | native.NativeUnavailable:
    """Whether the fused CPU call is wanted and ready (built and registered for ``dtype``), or why it cannot be."""
    if products == "xla" or (products == "auto" and jax.default_backend() != "cpu"):
        return False
    try:
        native.load(progress=progress, dtype=dtype)
    except native.NativeUnavailable as error:
        return error
    return True


def _fused(products: str, ready: bool | native.NativeUnavailable) -> bool:
    """Whether a new surface runs its primal products in the fused CPU call (see :class:`Surface`)."""
    if not isinstance(ready, native.NativeUnavailable):
        return ready
    if products == "fused":
        raise ready
    warnings.warn(f"subdiv_jax.Surface runs XLA's products: the fused CPU products are unavailable ({ready})",
                  stacklevel=3)
    return False


# The method bodies, functions of the layout, whether to fuse, and the (validated) control points.


def _points(layout: SurfaceLayout, fused: bool, control: Array) -> Array:
    def rows(control, in_place):
        return tuple(_evaluate(layout, control, layout.groups, ("values",), in_place=in_place))

    def native_call(control):
        return (native.points(layout, control),)

    if not fused or control.shape[1] != 3:
        return _linear_rows(rows, None, control)[0]
    return _linear_rows(rows, native_call, control, partial(native.transpose, layout))[0]


def _sample_values(layout: SurfaceLayout, fused: bool, control: Array) -> Array:
    return _points(layout, fused, control)[layout.sample_point]


def _sample_derivatives(layout: SurfaceLayout, fused: bool, control: Array) -> tuple[Array, Array]:
    def rows(control, in_place):
        return tuple(_evaluate(layout, control, layout.groups + layout.repeat_groups, ("du", "dv"), in_place=in_place))

    parts = _linear_rows(rows, None, control)
    # NaN where undefined, but through a where on finite products, so gradients elsewhere stay finite.
    mask = jnp.asarray(layout.sample_undefined)[:, None]
    nan = jnp.asarray(jnp.nan, control.dtype)
    return tuple(jnp.where(mask, nan, part[layout.sample_row]) for part in parts)


def _points_and_normals(layout: SurfaceLayout, fused: bool, control: Array) -> tuple[Array, Array]:
    if layout.groups[0].du is None:  # C^0 schemes have no derivative tables
        points = _points(layout, fused, control)
        return points, _estimated_normals(layout.point_estimates, control, points, jnp.zeros_like(points))
    if not fused:
        return _with_derivatives(partial(_xla_points_and_normals, layout), None, control)
    return _with_derivatives(partial(_xla_points_and_normals, layout), partial(native.points_and_normals, layout),
                             control, partial(_fused_normals_jvp, layout))


def _fused_normals_jvp(layout: SurfaceLayout, primals, tangents):
    """The JVP of points and normals from the fused calls: the primal rows (points, du, dv) in one call,
    then the normals' formula; the tangent ``P' -> (points', (I - n n^T) c' / |c|)``, ``c = du x dv``,
    a linear map in ``P'`` (the fused rows of ``P'``, then the normals' tangent) whose transpose is one
    fused call, that forms each row's cotangents of du and dv from those of its normal.
    The estimated rows (:func:`_estimated_normals`) are differentiated as they are."""
    (control,), (tangent,) = primals, tangents
    kinds = ("values", "du", "dv")

    def rows(control, in_place):  # points, and du and dv stacked (as the fused call writes them)
        values, du, dv = _evaluate(layout, control, layout.groups, kinds, in_place=in_place)
        return values, jnp.stack([du, dv])

    linear_rows = partial(_linear_rows, rows, partial(native.points_and_derivatives, layout),
                          native_transpose=partial(native.transpose, layout))
    points, derivatives = linear_rows(control)
    # Per row, whether its group has rows without a derivative (zeroed there, as _evaluate's combine does).
    safe = np.repeat([group.stacked(kinds, control.dtype)[1] for group in layout.groups],
                     [len(group.samples) for group in layout.groups])[:, None]

    def forward(derivatives, tangent):
        moved, moved_derivatives = linear_rows(tangent)
        return moved, _unit_tangent(*derivatives, *moved_derivatives, safe)

    struct = jax.ShapeDtypeStruct(tangent.shape, tangent.dtype)

    def transpose(derivatives, ct_points, ct_normals):
        def xla(derivatives, ct_points, ct_normals):
            return jax.linear_transpose(partial(forward, derivatives), struct)((ct_points, ct_normals))

        # Derivatives of the transpose itself (second order, in the residual too) from XLA's formulation.
        @jax.custom_jvp
        def fused(derivatives, ct_points, ct_normals):
            return (native.transpose(layout, ct_points, ct_normals, derivatives),)

        fused.defjvp(lambda primals, tangents: jax.jvp(xla, primals, tangents))
        return jax.lax.platform_dependent(derivatives, ct_points, ct_normals, cpu=fused, default=xla)

    moved, moved_unit = linear_map(forward, transpose, tangent, residuals=(derivatives,))
    estimated = partial(_estimated_normals, layout.point_estimates)
    normals, moved_normals = jax.jvp(estimated, (control, points, _unit(_cross(*derivatives), safe)),
                                     (tangent, moved, moved_unit))
    return (points, normals), (moved, moved_normals)


def _unit_tangent(du, dv, moved_du, moved_dv, safe: np.ndarray) -> Array:
    """The tangent of ``_unit(du x dv, safe)`` along (du', dv'): ``(I - n n^T) c' / |c|`` with
    ``c' = du' x dv + du x dv'`` (0 where c = 0), linear in du', dv'; JAX's JVP of that normal."""
    return jax.jvp(lambda du, dv: _unit(_cross(du, dv), safe), (du, dv), (moved_du, moved_dv))[1]


def _xla_points_and_normals(layout: SurfaceLayout, control: Array, in_place: bool) -> tuple[Array, Array]:
    def combine(safe):
        return lambda values, du, dv: (values, _unit(_cross(du, dv), safe))

    points, normal = _evaluate(layout, control, layout.groups, ("values", "du", "dv"), combine, in_place)
    return points, _estimated_normals(layout.point_estimates, control, points, normal)


def _side_normals(layout: SurfaceLayout, fused: bool, control: Array) -> Array:
    """The points' normals, then those of the further sides (see :meth:`Surface.side_normals`)."""
    return _points_and_side_normals(layout, fused, control)[1]


def _points_and_side_normals(layout: SurfaceLayout, fused: bool, control: Array) -> tuple[Array, Array]:
    """The points, and the normals of every side (:func:`_side_normals`)."""
    points, normals = _points_and_normals(layout, fused, control)
    extra = layout.num_sides - layout.num_points
    if not extra:
        return points, normals
    if layout.groups[0].du is None:  # C^0: every further side is estimated
        sides = jnp.zeros((extra, 3), normals.dtype)
    else:
        def combine(safe):
            return lambda du, dv: (_unit(_cross(du, dv), safe),)

        sides = _evaluate(layout, control, layout.side_groups, ("du", "dv"), combine, in_place=False)[0]
        sides = sides[layout.side_rows]
    normals = jnp.concatenate([normals, sides.astype(normals.dtype)])
    if layout.side_estimates is None:
        return points, normals
    return points, _estimated_normals(layout.side_estimates, control, points, normals)


def _estimated_normals(estimates: NormalEstimates, control: Array, points: Array, normal: Array) -> Array:
    """``normal`` with the rows without ``du x dv`` set: limit tangents' normals where the
    estimates have tangent masks and these span a plane, else the area-weighted normal of the
    triangles around them."""
    if len(estimates.rows):
        t = estimates.triangles
        cross = _cross(points[t[:, 1]] - points[t[:, 0]], points[t[:, 2]] - points[t[:, 0]])
        estimate = jax.ops.segment_sum(cross, estimates.owner, num_segments=len(estimates.rows))
        if estimates.tangent_rows is not None:
            weights = jnp.asarray(estimates.tangent_weights, control.dtype)
            tangents = jnp.einsum("ukm,umd->ukd", weights, control[estimates.tangent_gather], precision=_HIGHEST)
            limit = _cross(tangents[:, 0], tangents[:, 1])
            around = estimate[estimates.tangent_rows]
            # The masks fix the plane, not its side: take the side of the surrounding triangles.
            side = jnp.where(jnp.sum(limit * around, axis=-1, keepdims=True) < 0, -1, 1)
            # Tangents that span no plane for these control points (a collapsed cage) keep the estimate.
            spans = jnp.sum(limit * limit, axis=-1, keepdims=True) > (jnp.finfo(limit.dtype).eps ** 2) * (
                jnp.sum(tangents[:, 0] ** 2, axis=-1, keepdims=True) * jnp.sum(tangents[:, 1] ** 2, axis=-1, keepdims=True))
            estimate = estimate.at[estimates.tangent_rows].set(jnp.where(spans, side * limit, around))
        normal = normal.at[estimates.rows].set(_unit(estimate, False))
    return normal


def _primal(rows, native_call):
    """``rows(control, in_place=True)``, or ``native_call(control)`` on the CPU where given (tuples of arrays).

    The two XLA formulations compute the same rows (see :func:`_evaluate`):
    writing in place is the faster primal, concatenating has the faster
    transpose. The fused calls have no derivative rules of their own.
    """
    def run(control):
        if native_call is None:
            return rows(control, in_place=True)
        return jax.lax.platform_dependent(control, cpu=native_call, default=partial(rows, in_place=True))

    return run


def _linear_rows(rows, native_call, control: Array, native_transpose=None):
    """The :func:`_primal` of a linear map (points, derivatives) as one
    :func:`~subdiv_jax.evaluation.linear_map.linear_map`: its tangent is the
    same map of the tangent (the fused call again), its transpose
    ``native_transpose(*cotangents)`` on the CPU where given, else that of
    ``rows(control, in_place=False)``, so ``jax.linear_transpose`` works too.
    """
    struct = jax.ShapeDtypeStruct(control.shape, control.dtype)  # not the tracer: the transpose outlives the trace

    def xla_transpose(*cotangents):
        return jax.linear_transpose(partial(rows, in_place=False), struct)(cotangents)

    def transpose(*cotangents):
        if native_transpose is None:
            return xla_transpose(*cotangents)
        return jax.lax.platform_dependent(*cotangents, cpu=lambda *cts: (native_transpose(*cts),),
                                          default=xla_transpose)

    return linear_map(_primal(rows, native_call), transpose, control)


def _with_derivatives(rows, native_call, control: Array, jvp=None):
    """The :func:`_primal` of a map that is not linear (normals), with the JVP rule ``jvp(primals,
    tangents)`` where given, else the derivatives of ``rows(control, in_place=False)``: its tangent
    needs the products' own primal, and the JVP returns that primal too, rather than computing
    the primal twice.
    """
    run = jax.custom_jvp(_primal(rows, native_call))

    @run.defjvp
    def run_jvp(primals, tangents):
        if jvp is not None:
            return jvp(primals, tangents)
        return jax.jvp(partial(rows, in_place=False), primals, tangents)

    return run(control)


class _Compiled:
    """A surface's jitted method bodies by name and CPU target; hashed by identity, as a static field must be hashable.

    Copies and pickles start empty: compiled functions are neither picklable nor worth sharing.
    """

    def __init__(self):
        self.functions: dict[tuple[str, str | None], object] = {}

    def __reduce__(self):
        return _Compiled, ()


def _evaluate(layout: SurfaceLayout, control: Array, groups, kinds: tuple[str, ...], combine=None,
              in_place: bool = True) -> list[Array]:
    """Per kind (values, du, dv), the groups' output rows in layout order.

    One gather and one product per group; a large shared group runs block by
    block (see :attr:`subdiv_jax.topology.layout.Group.block_faces`).
    ``combine(safe)`` (optional) gives a map from the kinds' rows of a block
    to other per-row outputs (e.g. du, dv to normals), applied inside the
    block so that intermediate rows stay in cache; ``safe`` is True when
    the group has rows without a derivative (zeroed here).

    ``in_place`` writes every block's rows into the outputs
    (``dynamic_update_slice``), which saves the copy that concatenating the
    pieces costs; but the transpose of those writes costs about a pass over
    the outputs per block, so derivatives use the concatenated form (on the
    benchmark cages at n = 16, gradients 1.35-9x faster; docs/src/benchmarks.md).
    """
    control = _extended(layout, control)
    total = sum(len(group.samples) for group in groups)
    outputs = None  # in place: the outputs, written block by block
    pieces = []  # otherwise: each group's rows, concatenated at the end
    offset = 0
    for group in groups:
        # NaN rows (no derivative at an EV) would poison gradients even where masked out: zeroed.
        stacked, undefined = group.stacked(kinds, control.dtype)
        stacked = jnp.asarray(stacked)
        finish = combine(undefined) if combine else (lambda *parts: parts)
        rows, dim = stacked.shape[-2] // len(kinds), control.shape[1]

        def block(gathered, stacked=stacked, rows=rows, group=group, finish=finish):
            if group.shared:  # sample-major within the block: the product's natural layout
                out = jnp.einsum("sm,fmd->sfd", stacked, gathered, precision=_HIGHEST)
                parts = [out[k * rows : (k + 1) * rows].reshape(-1, dim) for k in range(len(kinds))]
            else:  # each member's matrix from the group's bank, gathered per call
                # (the barrier keeps XLA from folding the gather into a per-face constant of them all)
                bank = jax.lax.optimization_barrier(stacked)
                out = jnp.einsum("fsm,fmd->fsd", bank[group.bank_index], gathered, precision=_HIGHEST)
                parts = [out[:, k * rows : (k + 1) * rows].reshape(-1, dim)[group.valid] for k in range(len(kinds))]
            return tuple(finish(*parts))

        gathered = control[group.gather]  # (F, m, d)
        per_block = group.block_faces
        count = len(gathered) // per_block
        if in_place and outputs is None:
            shapes = jax.eval_shape(block, gathered[:per_block])
            outputs = tuple(jnp.zeros((total, *x.shape[1:]), x.dtype) for x in shapes)
        if count > 1:
            blocks = gathered[: count * per_block].reshape(count, per_block, *gathered.shape[1:])
            if in_place:
                block_rows = per_block * len(group.samples) // len(gathered)

                def step(outputs, inputs, block=block, start=offset, block_rows=block_rows):
                    index, faces = inputs
                    return _write(outputs, block(faces), start + index * block_rows), None

                outputs, _ = jax.lax.scan(step, outputs, (jnp.arange(count), blocks))
                offset += count * block_rows
            else:
                _, stacks = jax.lax.scan(lambda carry, faces, block=block: (carry, block(faces)), None, blocks)
                pieces.append(tuple(stack.reshape(-1, *stack.shape[2:]) for stack in stacks))
            gathered = gathered[count * per_block :]
        if len(gathered):
            piece = block(gathered)
            if in_place:
                outputs = _write(outputs, piece, offset)
                offset += len(piece[0])
            else:
                pieces.append(piece)
    if in_place:
        return list(outputs)
    return [jnp.concatenate(parts) if len(parts) > 1 else parts[0] for parts in zip(*pieces)]


def _extended(layout: SurfaceLayout, control: Float[Array, "V d"]) -> Float[Array, "V+R d"]:
    """The extended control points ``X = E P``: the cage's, then the refined vertices level by level,
    each its refinement row's weights times points of the level above (earlier in X)."""
    if layout.refined_gather is None:
        return control
    weights = jnp.asarray(layout.refined_weights, control.dtype)
    extended = control
    for start, stop in zip(layout.refined_blocks[:-1], layout.refined_blocks[1:]):
        level = jnp.einsum("rw,rwd->rd", weights[start:stop], extended[layout.refined_gather[start:stop]], precision=_HIGHEST)
        extended = jnp.concatenate([extended, level])
    return extended


def _cross(a: Float[Array, "N 3"], b: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
    """``a x b`` row by row, written out: XLA fuses it into one loop (jnp.cross does not, on CPU)."""
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
    return jnp.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _unit(v: Float[Array, "N 3"], safe: bool | np.ndarray) -> Float[Array, "N 3"]:
    """``v / |v|``; where ``safe`` (a bool, or one per row (N, 1)), 0 where v = 0, with finite gradients
    there (rows that are replaced later)."""
    squared = jnp.sum(v * v, axis=-1, keepdims=True)
    if np.ndim(safe) == 0 and not safe:
        return v * jax.lax.rsqrt(squared)
    zero = jnp.logical_and(safe, ~(squared > 0))
    return jnp.where(zero, 0, v * jax.lax.rsqrt(jnp.where(zero, 1, squared)))


def _write(outputs: tuple[Array, ...], pieces: tuple[Array, ...], start) -> tuple[Array, ...]:
    """Each piece written into its output at row ``start`` (in place under jit)."""
    return tuple(jax.lax.dynamic_update_slice_in_dim(out, piece, start, axis=0) for out, piece in zip(outputs, pieces))
