"""Limit surfaces of control cages in JAX: positions, derivatives, normals, triangles.

``Surface(cage, scheme, n)`` builds the layout once (exact tables, gather
indices, shared points; see :mod:`subdiv_jax.topology.layout`). Evaluation
is then a few gathers and batched matrix products, linear in the control
points ``P`` (V, 3): ``points = B @ P[I]`` per group of patches.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from subdiv_jax.topology.cage import Cage
from subdiv_jax.topology.layout import SurfaceLayout, surface_layout

__all__ = ["Surface"]

_HIGHEST = jax.lax.Precision.HIGHEST


class Surface(eqx.Module):
    """The exact limit surface of a cage's topology under a scheme, sampled at resolution n.

    Built once per topology, scheme and n; call its methods on control points
    of shape (V, 3) (any float32/float64 array; batches through ``jax.vmap``).
    ``n`` is an integer (uniform) or an integer array with one count per face
    (adaptive: edges shared by faces of different counts are sampled at the
    larger count and stitched, see :mod:`subdiv_jax.topology.layout`; counts
    from :func:`subdiv_jax.tessellation.adaptive_levels`).

    Attributes:
        layout: patches, shared points, triangles and the float tables.
    """

    layout: SurfaceLayout = eqx.field(static=True)

    def __init__(self, cage: Cage, scheme: str, n: int | Int[ArrayLike, " faces"], *, progress: bool = True):
        self.layout = surface_layout(cage, scheme, n, progress=progress)

    @property
    def triangles(self) -> np.ndarray:
        """(T, 3) indices into :meth:`points`, counter-clockwise: a closed, watertight mesh for a closed cage."""
        return self.layout.triangles

    def _controls(self, control: ArrayLike) -> Array:
        control = jnp.asarray(control)
        if not jnp.issubdtype(control.dtype, jnp.floating):
            control = control.astype(jnp.result_type(float))
        if control.dtype not in (jnp.float32, jnp.float64):
            raise ValueError(f"control points must be float32 or float64, got {control.dtype}")
        if control.ndim != 2 or control.shape[0] != self.layout.num_vertices:
            raise ValueError(
                f"control points must have shape ({self.layout.num_vertices}, dim), got {control.shape}; "
                "use jax.vmap for batches"
            )
        return control

    def _evaluate(self, control: Array, kind: str, finite: bool = False) -> Array:
        return self._evaluate_kinds(control, (kind,), finite)[0]

    def _evaluate_kinds(self, control: Array, kinds: tuple[str, ...], finite: bool = False) -> list[Array]:
        """Samples for several tables (values, du, dv) with one gather and one product per group."""
        outputs = [[] for _ in kinds]
        for group in self.layout.groups:
            matrices = [group.matrix(kind, control.dtype) for kind in kinds]
            # NaN rows (no derivative at an EV) would poison gradients even where masked out.
            stacked = np.concatenate([np.nan_to_num(m, nan=0.0) if finite else m for m in matrices], axis=-2)
            gathered = control[group.gather]  # (F, m, d)
            if group.shared:
                out = jnp.einsum("sm,fmd->fsd", jnp.asarray(stacked), gathered, precision=_HIGHEST)
            else:
                out = jnp.einsum("fsm,fmd->fsd", jnp.asarray(stacked), gathered, precision=_HIGHEST)
            rows = matrices[0].shape[-2]
            for k in range(len(kinds)):
                part = out[:, k * rows : (k + 1) * rows]
                outputs[k].append(part.reshape(-1, control.shape[1])[group.valid])
        inverse = np.empty_like(self.layout.group_order)
        inverse[self.layout.group_order] = np.arange(len(inverse))
        return [jnp.concatenate(parts, axis=0)[inverse] for parts in outputs]

    def sample_values(self, control: Float[ArrayLike, "V d"]) -> Float[Array, "samples d"]:
        """Per-patch samples in output order; a limit point shared by patches is bitwise identical in each."""
        control = self._controls(control)
        return self.points(control)[self.layout.sample_point]

    def sample_derivatives(self, control: Float[ArrayLike, "V d"]) -> tuple[Float[Array, "samples d"], Float[Array, "samples d"]]:
        """d/du and d/dv of every sample in its own patch's parameters (NaN where they do not exist)."""
        control = self._controls(control)
        if self.layout.groups[0].du is None:
            raise ValueError(f"scheme {self.layout.scheme!r} is only C^0: no derivative tables")
        # NaN where undefined, but through a where on finite products, so gradients elsewhere stay finite.
        mask = jnp.asarray(self.layout.sample_undefined)[:, None]
        nan = jnp.asarray(jnp.nan, control.dtype)
        return tuple(jnp.where(mask, nan, x) for x in self._evaluate_kinds(control, ("du", "dv"), finite=True))

    def points(self, control: Float[ArrayLike, "V d"]) -> Float[Array, "points d"]:
        """The global limit points, each evaluated once (index them with :attr:`triangles`)."""
        control = self._controls(control)
        return self._evaluate(control, "values")[self.layout.point_source]

    def normals(self, control: Float[ArrayLike, "V 3"]) -> Float[Array, "points 3"]:
        """Unit normals ``du x dv / |du x dv|`` at the global points.

        At extraordinary cage vertices of approximating schemes (Loop,
        Catmull-Clark), where the patch parameters have no derivative, the
        normal is ``t1 x t2`` of the limit tangents ``t_k = l_k . P`` (the
        subdominant left eigenvectors of the local subdivision matrix, see
        :func:`subdiv_jax.tables.tangents.ev_tangent_masks`), on the side of
        the surrounding triangles. At other points without derivatives (EVs of
        interpolatory schemes, EVs whose neighbourhood needs refinement, n-gon
        centres) and everywhere for C^0 schemes (bilinear), it is the
        area-weighted normal of the sample triangles around the point (a float
        estimate).
        """
        control = self._controls(control)
        if control.shape[1] != 3:
            raise ValueError("normals need 3-D control points")
        layout = self.layout
        source = layout.point_source
        if layout.groups[0].du is None:  # a C^0 scheme: no derivative tables
            points = self._evaluate(control, "values")[source]
            normal = jnp.zeros_like(points)
        else:
            values, du, dv = self._evaluate_kinds(control, ("values", "du", "dv"), finite=True)
            points = values[source]
            normal = jnp.cross(du[source], dv[source])
        if len(layout.undefined):
            t = layout.fallback_triangles
            cross = jnp.cross(points[t[:, 1]] - points[t[:, 0]], points[t[:, 2]] - points[t[:, 0]])
            estimate = jax.ops.segment_sum(cross, layout.fallback_owner, num_segments=len(layout.undefined))
            if layout.tangent_rows is not None:
                weights = jnp.asarray(layout.tangent_weights, control.dtype)
                tangents = jnp.einsum("ukm,umd->ukd", weights, control[layout.tangent_gather], precision=_HIGHEST)
                limit = jnp.cross(tangents[:, 0], tangents[:, 1])
                # The masks fix the plane, not its side: take the side of the surrounding triangles.
                side = jnp.where(jnp.sum(limit * estimate[layout.tangent_rows], axis=-1, keepdims=True) < 0, -1, 1)
                estimate = estimate.at[layout.tangent_rows].set(side * limit)
            normal = normal.at[layout.undefined].set(estimate)
        length = jnp.linalg.norm(normal, axis=-1, keepdims=True)
        return normal / length

    def to_trimesh(self, control: Float[ArrayLike, "V 3"]):
        """The tessellation as a ``trimesh.Trimesh`` with vertex normals."""
        import trimesh

        points = np.asarray(self.points(control), dtype=np.float64)
        normals = np.asarray(self.normals(control), dtype=np.float64)
        return trimesh.Trimesh(points, self.triangles, vertex_normals=normals, process=False)
