r"""The fitting energy: data terms in both directions, robust weights, a smoothness regulariser.

With control points ``P`` (V, 3), exact global limit points ``x(P)`` (linear
in P) and unit limit normals ``n(P)``, target points ``t_j`` (optional unit
normals ``m_j``), correspondences ``s(j)`` (target -> nearest surface point)
and ``t(i)`` (surface point -> nearest target point), and ``s`` the target's
bounding-box diagonal (distances are measured in units of ``s``, so the
weights do not depend on the model's size):

$$
E(P) = \frac{w_{ts}}{N_t} \sum_j \Big[\alpha\,\rho\big(|x_{s(j)} - t_j| / s\big)
        + \beta\,\rho\big(n_{s(j)} \cdot (x_{s(j)} - t_j) / s\big)\Big]
     + \frac{w_{st}}{N_s} \sum_i \Big[\alpha\,\rho\big(|x_i - t_{t(i)}| / s\big)
        + \beta\,\rho\big(m_{t(i)} \cdot (x_i - t_{t(i)}) / s\big)\Big]
     + \frac{w_{ts} w_r}{N_t} \sum_{j \in \partial_t} \rho\big(|x_{s(j)} - t_j| / s\big)
     + \frac{w_{st} w_r}{N_s} \sum_{i \in \partial_s} \rho\big(|x_i - t_{t(i)}| / s\big)
     + \frac{\lambda}{2V} \sum_v \big|(L(P - R))_v / s\big|^2
     + \frac{\mu}{2V} \sum_v \big|(L P)_v / s\big|^2
$$

* ``alpha`` (``point_weight``): point-to-point. Linear in P; keeps the
  sliding along the surface in check.
* ``beta`` (``plane_weight``): point-to-plane. Each target point is matched
  against the tangent plane of its nearest exact sample (the exact limit
  normal ``n``), each sample against the target's plane (``m``; the surface
  normal when the target has no normals), which removes most of the
  discretisation error of nearest-*point* matching.
* ``rho``: ``r^2 / 2`` (least squares), or Huber's
  ``rho(r) = r^2/2`` for ``|r| <= delta``, ``delta (|r| - delta/2)`` beyond
  (``huber=delta``, a fraction of the diagonal): outliers pull linearly.
* ``w_ts``, ``w_st``: the two directions (``target_to_surface``,
  ``surface_to_target``); each term is a mean over its correspondences.
* ``w_r`` (``rim_weight``): rim to rim, where an open surface's rim and an
  open target's disagree (:func:`~subdiv_jax.fitting.correspondences.past_rim`).
  A target point past the surface's rim (``j`` in ``\partial_t``) lies in (or
  near) the surface's plane there, where the plane term does not see it; a
  point of the surface's rim past the target's rim (``i`` in ``\partial_s``)
  pairs with nothing (its pair is left out). Both pull point-to-point with
  this weight, so that a surface that is too short grows, and one that is too
  long retracts, to the target's rim.
* ``lambda`` (``smoothness``): the uniform (umbrella) Laplacian
  ``(L D)_v = D_v - mean_{u ~ v} D_u`` of the displacement ``D = P - R``
  over the cage's edges, with ``R`` the reference cage (the iterate at the
  start of each inner solve, or the initial cage). It favours smooth
  deformations of the cage and damps the first steps.
* ``mu`` (``stiffness``, per inner solve): the same Laplacian of the cage
  itself, a membrane energy that pulls each control point to the mean of
  its neighbours. Annealed from large to 0 over the first outer iterations
  (as the stiffness of non-rigid ICP, Amberg et al. 2007), it untangles a
  badly perturbed cage before the data term takes over; its weight ends
  at 0, so the final optimum is unbiased.

For least-squares solvers the energy is ``E = 1/2 |r(P)|^2`` with the
residual ``r`` of :meth:`FitEnergy.residuals`: each Huber term is written
as ``r * sqrt(2 rho(|r|)) / |r|`` so that its square is ``2 rho``. With
frozen normals (``differentiate_normals=False``: ``n`` taken at the start
of the inner solve) and no Huber, ``r`` is affine in P for fixed
correspondences: Gauss-Newton solves each inner problem in one step.
"""

from __future__ import annotations

from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from subdiv_jax.evaluation.surface import Surface

__all__ = ["EnergyWeights", "FitArgs", "FitEnergy", "huber", "uniform_laplacian"]


def uniform_laplacian(faces: Sequence[Sequence[int]], num_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The umbrella Laplacian ``L = I - D^{-1} A`` of a polygon mesh's edge graph, as COO triples.

    Returns ``(rows, cols, weights)`` with ``(L X)_r = sum weights * X[cols]`` over entries of row r.
    """
    edges = set()
    for face in faces:
        for k in range(len(face)):
            a, b = face[k], face[(k + 1) % len(face)]
            edges.add((a, b))
            edges.add((b, a))
    pairs = np.array(sorted(edges), dtype=np.int64).reshape(-1, 2)
    degree = np.bincount(pairs[:, 0], minlength=num_vertices).astype(np.float64)
    if np.any(degree == 0):
        raise ValueError(f"vertex {int(np.flatnonzero(degree == 0)[0])} has no edges")
    diagonal = np.arange(num_vertices)
    rows = np.concatenate([diagonal, pairs[:, 0]])
    cols = np.concatenate([diagonal, pairs[:, 1]])
    weights = np.concatenate([np.ones(num_vertices), -1.0 / degree[pairs[:, 0]]])
    return rows, cols, weights


def huber(residual: Float[Array, "n k"], delta: float | None) -> Float[Array, "n k"]:
    """Rows ``r`` rescaled to ``r * sqrt(2 rho(|r|)) / |r|`` with Huber's rho (unchanged when delta is None).

    ``|huber(r)|^2 / 2`` is ``|r|^2 / 2`` for ``|r| <= delta`` and ``delta (|r| - delta / 2)`` beyond.
    """
    if delta is None:
        return residual
    length = jnp.linalg.norm(residual, axis=-1, keepdims=True)
    outside = length > delta
    safe = jnp.where(outside, length, 2.0 * delta)  # keeps both branches finite for gradients
    factor = jnp.where(outside, jnp.sqrt(2.0 * delta * (safe - 0.5 * delta)) / safe, 1.0)
    return residual * factor


class EnergyWeights(eqx.Module):
    """Weights of the energy (see the module docstring); plain floats, static.

    Attributes:
        point_weight: alpha, point-to-point.
        plane_weight: beta, point-to-plane.
        target_to_surface: w_ts, the direction target -> surface (0 switches it off).
        surface_to_target: w_st, the direction surface -> target (0 switches it off).
        smoothness: lambda, Laplacian of the displacement over the cage.
        stiffness: whether the membrane term is on (its weight mu is ``FitArgs.stiffness``).
        huber: Huber's delta as a fraction of the target's diagonal, or None for least squares.
        rim_weight: w_r, point-to-point for target points past the surface's rim (``FitArgs.target_past_rim``).
    """

    point_weight: float = eqx.field(static=True, default=0.02)
    plane_weight: float = eqx.field(static=True, default=1.0)
    target_to_surface: float = eqx.field(static=True, default=1.0)
    surface_to_target: float = eqx.field(static=True, default=1.0)
    smoothness: float = eqx.field(static=True, default=1e-4)
    huber: float | None = eqx.field(static=True, default=None)
    stiffness: bool = eqx.field(static=True, default=False)
    rim_weight: float = eqx.field(static=True, default=1.0)

    def __check_init__(self):
        for name in ("point_weight", "plane_weight", "target_to_surface", "surface_to_target", "smoothness",
                     "rim_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"weight {name} must be finite and >= 0, got {value}")
        if self.point_weight == 0 and self.plane_weight == 0:
            raise ValueError("point_weight and plane_weight are both 0: there is no data term")
        if self.target_to_surface == 0 and self.surface_to_target == 0:
            raise ValueError("target_to_surface and surface_to_target are both 0: there is no data term")
        if self.huber is not None and not (np.isfinite(self.huber) and self.huber > 0):
            raise ValueError(f"huber delta must be > 0, got {self.huber}")


class FitArgs(eqx.Module):
    """The data of one inner solve (arrays; they change between solves, shapes do not).

    Attributes:
        target: (N_t, 3) target points.
        target_normals: (N_t, 3) unit target normals, or zeros (then the surface normals are used).
        has_target_normals: scalar bool.
        surface_of_target: (N_t,) nearest surface point of each target point.
        target_of_surface: (N_s,) nearest target point of each surface point.
        normals: (N_s, 3) frozen unit surface normals (used unless normals are differentiated).
        reference: (V, 3) the cage R of the smoothness term.
        scale: scalar, the target's bounding-box diagonal.
        stiffness: scalar mu >= 0, the membrane weight (used when ``EnergyWeights.stiffness``).
        surface_kept: (N_s,) 1 for surface -> target pairs in the energy, 0 for those left out at the
            target's boundary (:func:`~subdiv_jax.fitting.correspondences.nearest_correspondences`); None keeps all.
        target_past_rim: (N_t,) 1 for target points past the surface's rim
            (:func:`~subdiv_jax.fitting.correspondences.past_rim`), else 0; None when there are none.
        surface_past_rim: (N_s,) 1 for points of the surface's rim past the target's rim, else 0;
            None when there are none.
    """

    target: Float[Array, "targets 3"]
    target_normals: Float[Array, "targets 3"]
    has_target_normals: Array
    surface_of_target: Int[Array, " targets"]
    target_of_surface: Int[Array, " points"]
    normals: Float[Array, "points 3"]
    reference: Float[Array, "V 3"]
    scale: Float[Array, ""]
    stiffness: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    surface_kept: Float[Array, " points"] | None = None
    target_past_rim: Float[Array, " targets"] | None = None
    surface_past_rim: Float[Array, " points"] | None = None


class FitEnergy(eqx.Module):
    """The energy of a fit for one surface (one scheme, topology and n): residuals, value, metrics.

    Attributes:
        surface: the exact limit surface (static tables).
        weights: the :class:`EnergyWeights`.
        differentiate_normals: whether point-to-plane terms use the live normals n(P)
            (differentiated) or the frozen ``args.normals``.
    """

    surface: Surface
    weights: EnergyWeights
    differentiate_normals: bool = eqx.field(static=True)
    laplacian: tuple

    def __init__(self, surface: Surface, weights: EnergyWeights | None = None, differentiate_normals: bool = False,
                 faces: Sequence[Sequence[int]] | None = None):
        """``faces``: the cage's faces, needed for the smoothness term (omit it when smoothness is 0)."""
        self.surface = surface
        self.weights = EnergyWeights() if weights is None else weights
        self.differentiate_normals = differentiate_normals
        if self.weights.smoothness > 0 or self.weights.stiffness:
            if faces is None:
                raise ValueError("the smoothness and stiffness terms need the cage's faces")
            self.laplacian = uniform_laplacian(faces, surface.layout.num_vertices)
        else:
            self.laplacian = ()

    def _laplacian(self, displacement: Float[Array, "V 3"]) -> Float[Array, "V 3"]:
        rows, cols, weights = self.laplacian
        terms = jnp.asarray(weights, displacement.dtype)[:, None] * displacement[cols]
        return jax.ops.segment_sum(terms, jnp.asarray(rows), num_segments=displacement.shape[0])

    def rim_terms(self, args: FitArgs) -> list[tuple[str, float, Array, Array | None, Array | None]]:
        """The rim terms in use: ``(name, weight, mask, surface rows, target rows)``, rows None for all.

        Residual k is ``sqrt(weight) rho(mask_k (x_{surface row k} - t_{target row k}) / s)`` (the
        module docstring's ``w_r`` terms; ``weight`` includes the direction's ``w / N``).
        """
        w = self.weights
        terms = []
        if args.target_past_rim is not None and w.rim_weight > 0 and w.target_to_surface > 0:
            terms.append(("target_past_rim", w.rim_weight * w.target_to_surface / args.target.shape[0],
                          args.target_past_rim, args.surface_of_target, None))
        if args.surface_past_rim is not None and w.rim_weight > 0 and w.surface_to_target > 0:
            terms.append(("surface_past_rim", w.rim_weight * w.surface_to_target / args.target_of_surface.shape[0],
                          args.surface_past_rim, None, args.target_of_surface))
        return terms

    def residuals(self, control: Float[Array, "V 3"], args: FitArgs) -> dict[str, Float[Array, "..."]]:
        """The residual pytree ``r`` with ``E = |r|^2 / 2`` (terms with weight 0 are left out)."""
        w = self.weights
        dtype = control.dtype
        if self.differentiate_normals:
            points, normals = self.surface.points_and_normals(control)
        else:
            points, normals = self.surface.points(control), args.normals
        normals = jnp.nan_to_num(normals.astype(dtype))  # a vanishing normal drops its plane term
        scale = args.scale.astype(dtype)
        out = {}

        def data(name, difference, plane_normals, weight, count, kept):
            if weight == 0:
                return
            difference = difference / scale
            if kept is not None:  # a pair left out is a zero residual (the energy's shape stays)
                difference = difference * kept.astype(dtype)[:, None]
            if w.point_weight > 0:
                out[f"{name}_point"] = jnp.sqrt(w.point_weight * weight / count) * huber(difference, w.huber)
            if w.plane_weight > 0:
                distance = jnp.sum(plane_normals * difference, axis=-1, keepdims=True)
                out[f"{name}_plane"] = jnp.sqrt(w.plane_weight * weight / count) * huber(distance, w.huber)[:, 0]

        target = args.target.astype(dtype)
        s_of_t = args.surface_of_target
        data("target_to_surface", points[s_of_t] - target, normals[s_of_t], w.target_to_surface, target.shape[0], None)
        t_of_s = args.target_of_surface
        plane = jnp.where(args.has_target_normals, args.target_normals.astype(dtype)[t_of_s], normals)
        data("surface_to_target", points - target[t_of_s], plane, w.surface_to_target, points.shape[0],
             args.surface_kept)
        for name, weight, mask, surface_rows, target_rows in self.rim_terms(args):
            moved = points if surface_rows is None else points[surface_rows]
            past = (moved - (target if target_rows is None else target[target_rows])) / scale
            out[name] = jnp.sqrt(weight) * huber(past * mask.astype(dtype)[:, None], w.huber)
        if w.smoothness > 0:
            displacement = (control - args.reference.astype(dtype)) / scale
            out["smoothness"] = jnp.sqrt(w.smoothness / control.shape[0]) * self._laplacian(displacement)
        if w.stiffness:
            weight = jnp.sqrt(args.stiffness.astype(dtype) / control.shape[0])
            out["stiffness"] = weight * self._laplacian(control / scale)
        return out

    def value(self, control: Float[Array, "V 3"], args: FitArgs) -> Float[Array, ""]:
        """The energy ``E(P) = |r(P)|^2 / 2``."""
        residuals = self.residuals(control, args)
        return 0.5 * sum(jnp.sum(r**2) for r in jax.tree_util.tree_leaves(residuals))
