"""Fitting a control cage's limit surface to target points: ``fit(cage, scheme, target)``.

The outer loop alternates correspondences and inner solves (an ICP on the
exact limit surface), coarse to fine in the sampling resolution n:

1. for each n in ``levels``: build (or take) ``Surface(cage, scheme, n)``;
2. repeat up to ``iterations`` times: evaluate the limit points and
   normals, match target points and samples with KD-trees (both directions,
   :func:`~subdiv_jax.fitting.correspondences.nearest_correspondences`),
   then minimise the energy of :mod:`subdiv_jax.fitting.energy` over the
   control points with the correspondences fixed (``optimistix``:
   Levenberg-Marquardt or Gauss-Newton on the residuals, or BFGS on the
   energy), for at most ``inner_steps`` steps;
3. stop a level when the energy, re-measured with fresh correspondences,
   has not improved on its best by more than ``tol`` (relative) for
   ``patience`` outer iterations in a row; the level ends at its best
   iterate (point-to-plane terms make the energy non-monotone).

The first level's first outer iterations may anneal a membrane term
(``stiffness``); by default (``"auto"``) they do when the first
correspondences show folds (more than ``fold_threshold`` of the nearest
pairs with opposing normals), so a rough cage is untangled and a close one
keeps the fast path.

The least-squares solvers use a matrix-free normal-equations CG
(``lineax.Normal(lineax.CG)``) by default, so no Jacobian is ever formed;
``linear_solver="qr"`` materialises it (small cages only).
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import ArrayLike, Float
from scipy.spatial import cKDTree

from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.fitting.correspondences import (
    DIRECTIONS,
    boundary_edges,
    boundary_points,
    folded_fraction,
    nearest_correspondences,
    past_rim,
    point_mesh_distance,
    rim_conormals,
)
from subdiv_jax.fitting.energy import EnergyWeights, FitArgs, FitEnergy
from subdiv_jax.rules.surfaces import SchemeLike, surface_scheme
from subdiv_jax.topology.cage import Cage

__all__ = ["AUTO", "FOLD_THRESHOLD", "FitReport", "FitResult", "IterationRecord", "SOLVERS", "check_target", "fit",
           "stiffness_schedule"]

SOLVERS = ("levenberg-marquardt", "gauss-newton", "bfgs")
_ALIASES = {"lm": "levenberg-marquardt", "gn": "gauss-newton"}
AUTO = "auto"  # fit's default stiffness: anneal when the first correspondences show folds
# Spot's cage at n = 1 against its dense limit mesh: 0.16% of pairs opposed as published, at most 0.16%
# after noise of 0.2% of the diagonal, at least 1.15% after the rough perturbations of fit_defaults.py.
FOLD_THRESHOLD = 0.005


def stiffness_schedule(start: float = 1.0, steps: int = 12, factor: float = 0.5) -> list[float]:
    """Membrane weights ``mu_k = start * factor^k`` for ``k < steps``: ``fit(..., stiffness=...)``.

    With the default, a cage perturbed by noise of several % of the diagonal is
    first pulled smooth, then released over 12 outer iterations.
    """
    if not (np.isfinite(start) and start >= 0 and 0 < factor < 1 and steps >= 0):
        raise ValueError(f"need start >= 0, 0 < factor < 1 and steps >= 0, got {start}, {factor}, {steps}")
    return [start * factor**k for k in range(int(steps))]


@dataclass
class IterationRecord:
    """One outer iteration, measured *before* its inner solve (fresh correspondences).

    Distances are absolute (the target's units); ``*_percent`` are in % of the
    target's bounding-box diagonal. ``rms``/``max`` pool both directions:
    target points to the limit tessellation at this level's n (exact
    point-to-triangle distances) and limit points to the target mesh (when
    ``target_mesh`` is given; else to the nearest target point), so ``max``
    is a Hausdorff distance. ``sample_rms``/``sample_max`` are the
    nearest-sample distances the correspondences use (they include the
    sample spacing). ``stiffness`` is the membrane weight mu of its inner
    solve (``energy`` includes that term).
    """

    level: int
    iteration: int
    energy: float
    rms: float
    max: float
    rms_percent: float
    max_percent: float
    inner_steps: int
    seconds: float
    result: str
    sample_rms: float = float("nan")
    sample_max: float = float("nan")
    stiffness: float = 0.0


@dataclass
class FitReport:
    """What a fit did: per-iteration history, timings and final distances.

    Attributes:
        scheme, solver, levels: as requested.
        diagonal: the target's bounding-box diagonal (the unit of ``*_percent``).
        history: one :class:`IterationRecord` per outer iteration, plus a last one per level
            after its final solve (``inner_steps`` 0).
        construction_seconds: per level, time to build the Surface (0 when given).
        solve_seconds: time in correspondences and solves (compilation included).
        total_seconds: wall time of the whole call.
        rms, max, rms_percent, max_percent: final, as in the last record.
        iterations: outer iterations in all; inner_steps: their inner steps in all.
        folded: with ``stiffness="auto"`` and target normals, the fraction of the first correspondences
            whose normals oppose (:func:`~subdiv_jax.fitting.correspondences.folded_fraction`); else None.
        annealed: whether the first level annealed the membrane term (the schedule is ``weights["stiffness"]``).
    """

    scheme: str
    solver: str
    levels: list[int]
    diagonal: float
    history: list[IterationRecord] = field(default_factory=list)
    construction_seconds: dict[int, float] = field(default_factory=dict)
    solve_seconds: float = 0.0
    total_seconds: float = 0.0
    weights: dict[str, Any] = field(default_factory=dict)
    folded: float | None = None
    annealed: bool = False

    @property
    def final(self) -> IterationRecord:
        return self.history[-1]

    @property
    def rms(self) -> float:
        return self.final.rms

    @property
    def max(self) -> float:
        return self.final.max

    @property
    def rms_percent(self) -> float:
        return self.final.rms_percent

    @property
    def max_percent(self) -> float:
        return self.final.max_percent

    @property
    def iterations(self) -> int:
        return sum(1 for r in self.history if r.inner_steps > 0)

    @property
    def inner_steps(self) -> int:
        return sum(r.inner_steps for r in self.history)

    def summary(self) -> str:
        build = sum(self.construction_seconds.values())
        folded = "" if self.folded is None else f", {100 * self.folded:.2f}% of the first pairs folded"
        return (
            f"fit {self.scheme} ({self.solver}, n = {', '.join(map(str, self.levels))}): "
            f"RMS {self.rms:.4g} ({self.rms_percent:.4f}% of diagonal), max {self.max:.4g} "
            f"({self.max_percent:.4f}%), {self.iterations} outer iterations, {self.inner_steps} inner steps, "
            f"{'annealed' if self.annealed else 'not annealed'}{folded}, "
            f"solve {self.solve_seconds:.1f} s, surfaces built in {build:.1f} s, total {self.total_seconds:.1f} s"
        )

    def to_dict(self) -> dict:
        """JSON-ready: the fields, the history as a list of dicts and the final figures."""
        data = asdict(self)
        data["construction_seconds"] = {str(k): v for k, v in self.construction_seconds.items()}
        data.update(rms=self.rms, max=self.max, rms_percent=self.rms_percent, max_percent=self.max_percent,
                    iterations=self.iterations, inner_steps=self.inner_steps)
        return data


@dataclass(frozen=True)
class FitResult:
    """The fitted control points, the cage with them, the finest surface and the report."""

    control: np.ndarray
    cage: Cage
    surface: Surface
    report: FitReport


def check_target(target: ArrayLike, normals: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate target points (N, 3) and optional normals (N, 3); returns float64 arrays, normals unit length.

    Raises ValueError for an empty target, a wrong shape, non-finite
    coordinates, or normals of the wrong shape, non-finite or zero.
    """
    target = np.asarray(target, dtype=np.float64)
    if target.ndim != 2 or target.shape[1] != 3:
        raise ValueError(f"target points must have shape (N, 3), got {target.shape}")
    if len(target) == 0:
        raise ValueError("the target has no points")
    bad = np.flatnonzero(~np.isfinite(target).all(axis=1))
    if bad.size:
        raise ValueError(f"target point {bad[0]} is not finite: {target[bad[0]].tolist()} ({bad.size} such points)")
    if normals is None:
        return target, None
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != target.shape:
        raise ValueError(f"target normals must have the shape of the points {target.shape}, got {normals.shape}")
    length = np.linalg.norm(normals, axis=1)
    bad = np.flatnonzero(~np.isfinite(length) | (length == 0))
    if bad.size:
        raise ValueError(f"target normal {bad[0]} is zero or not finite ({bad.size} such normals)")
    return target, normals / length[:, None]


def _target_boundary(target: np.ndarray, vertices: np.ndarray, triangles: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """Target points that are vertices on the target mesh's boundary, and their outward conormals
    (:func:`~subdiv_jax.fitting.correspondences.rim_conormals`, zero elsewhere); None, None for a closed mesh."""
    import trimesh

    edges = boundary_edges(triangles)
    if not len(edges):
        return None, None
    distance, vertex = cKDTree(vertices).query(target)
    on_rim = (distance == 0) & boundary_points(edges, len(vertices))[vertex]
    normals = trimesh.Trimesh(vertices, triangles, process=False).vertex_normals
    outward = rim_conormals(vertices, normals, edges)
    return on_rim, np.where(on_rim[:, None], outward[vertex], 0.0)


def _check_scales(cage: Cage, target: np.ndarray, ratio: float = 5.0) -> None:
    """Warn when the cage and target differ wildly in size or position (the fit then starts far off)."""
    low, high = cage.vertices.min(axis=0), cage.vertices.max(axis=0)
    t_low, t_high = target.min(axis=0), target.max(axis=0)
    cage_size, target_size = np.linalg.norm(high - low), np.linalg.norm(t_high - t_low)
    offset = np.linalg.norm((low + high) / 2 - (t_low + t_high) / 2)
    if target_size == 0:
        raise ValueError("the target points are all at one position (zero bounding box)")
    if not (1 / ratio <= cage_size / target_size <= ratio) or offset > max(cage_size, target_size):
        warnings.warn(
            f"the cage and the target are at wildly different scales or places: bounding-box diagonals "
            f"{cage_size:.4g} (cage) and {target_size:.4g} (target), centres {offset:.4g} apart. Nearest-point "
            "fitting needs the cage roughly on the target: scale and move it first (same units, same frame).",
            stacklevel=3,
        )


def _solver(name: str, rtol: float, atol: float, linear_solver):
    if isinstance(linear_solver, str):
        if linear_solver == "cg":
            cg = lx.CG(rtol=1e-10, atol=1e-12, max_steps=500)
            linear_solver = lx.Normal(cg) if hasattr(lx, "Normal") else lx.NormalCG(rtol=1e-10, atol=1e-12, max_steps=500)
        elif linear_solver == "qr":
            linear_solver = lx.QR()
        else:
            raise ValueError(f"linear_solver must be 'cg', 'qr' or a lineax solver, got {linear_solver!r}")
    if name == "levenberg-marquardt":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=linear_solver)
    if name == "gauss-newton":
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=linear_solver)
    return optx.BFGS(rtol=rtol, atol=atol)


@eqx.filter_jit
def _energy(energy: FitEnergy, control, args):
    return energy.value(control, args)


class _Scaled(eqx.Module):
    """The energy in solver units: unknowns ``z = R (P / s)`` and the objective ``V E`` (same minimiser).

    Means over correspondences make ``J^T J`` of order ``1/V``; optimistix's
    Levenberg-Marquardt starts with damping 1, which would then take many
    tiny steps. In the units ``y = P / s`` with the objective ``V E``,
    ``J^T J`` is of order 1 and the tolerances are relative to the target's
    size. ``R`` (upper triangular, ``R^T R = H``) is a Cholesky factor of the
    Gauss-Newton matrix ``H`` assembled sparsely at the start of the solve
    (:func:`_gauss_newton_matrix`); in ``z`` the problem's ``J^T J`` is the
    identity when the normals are frozen and there is no Huber, so the
    matrix-free CG needs a handful of iterations (without it, the limit
    stencils' smoothing makes ``J^T J`` ill-conditioned). ``R = None``: no
    change of variables.
    """

    energy: FitEnergy

    def _control(self, z, args):
        args, factor = args
        if factor is not None:
            flat = jax.scipy.linalg.solve_triangular(factor, z.reshape(-1), lower=False)
            z = flat.reshape(z.shape)
        return z * args.scale.astype(z.dtype), args

    def residuals(self, z, args):
        control, args = self._control(z, args)
        factor = jnp.sqrt(jnp.asarray(z.shape[0], z.dtype))
        return jax.tree_util.tree_map(lambda r: factor * r, self.energy.residuals(control, args))

    def value(self, z, args):
        control, args = self._control(z, args)
        return z.shape[0] * self.energy.value(control, args)


def _points_matrix(surface: Surface):
    """The sparse (points, V) matrix A with ``points = A @ P`` (from the surface's own evaluation of I)."""
    from scipy import sparse

    vertices = surface.layout.num_vertices
    dense = np.asarray(_identity_points(surface, vertices), np.float64)
    return sparse.csr_matrix(np.where(np.abs(dense) > 1e-15, dense, 0.0))


@eqx.filter_jit
def _identity_points(surface: Surface, vertices: int):
    return surface.points(jnp.eye(vertices, dtype=jnp.result_type(float)))


def _gauss_newton_matrix(energy: FitEnergy, matrix, args: FitArgs) -> np.ndarray:
    """``H = J^T J`` (3V, 3V) of the solver-unit residuals, for frozen normals and without Huber.

    Point rows ``c (A_k y - t_k / s)`` add ``c^2 a_k a_k^T (x) I``, plane rows
    ``c n_k . (A_k y - t_k / s)`` add ``c^2 a_k a_k^T (x) n_k n_k^T`` and the
    smoothness and stiffness rows add ``(lambda + mu) L^T L (x) I`` (``(x)``: the
    Kronecker product, indices ``3 v + i``); rows past the rim add ``c^2 a_k a_k^T (x) I`` like point rows.
    """
    from scipy import sparse

    w = energy.weights
    V = matrix.shape[1]
    H = np.zeros((V, 3, V, 3))
    normals = np.asarray(args.normals, np.float64)
    target_normals = np.asarray(args.target_normals, np.float64)
    blocks = []
    if w.target_to_surface > 0:
        rows = np.asarray(args.surface_of_target)
        blocks.append((matrix[rows], w.target_to_surface / len(rows), normals[rows]))
    if w.surface_to_target > 0:
        plane = target_normals[np.asarray(args.target_of_surface)] if bool(args.has_target_normals) else normals
        blocks.append((matrix, w.surface_to_target / matrix.shape[0], plane))
    for A, weight, n in blocks:
        for i in range(3):
            for j in range(i, 3):
                d = V * weight * (w.plane_weight * n[:, i] * n[:, j] + (w.point_weight if i == j else 0.0))
                block = (A.T @ sparse.diags(d) @ A).toarray()
                H[:, i, :, j] += block
                if j != i:
                    H[:, j, :, i] += block
    for _, weight, mask, surface_rows, _ in energy.rim_terms(args):
        A = matrix if surface_rows is None else matrix[np.asarray(surface_rows)]
        block = (A.T @ sparse.diags(V * weight * np.asarray(mask, np.float64)) @ A).toarray()
        for i in range(3):
            H[:, i, :, i] += block
    membrane = float(args.stiffness) if w.stiffness else 0.0
    if w.smoothness > 0 or membrane > 0:
        rows, cols, values = energy.laplacian
        L = sparse.csr_matrix((values, (rows, cols)), shape=(V, V))
        LtL = (L.T @ L).toarray() * (w.smoothness + membrane)
        for i in range(3):
            H[:, i, :, i] += LtL
    H = H.reshape(3 * V, 3 * V)
    return H + 1e-10 * np.trace(H) / len(H) * np.eye(len(H))


def _inner(energy: FitEnergy, solver, control, args, max_steps: int, factor=None):
    scaled = _Scaled(energy)
    y0 = control / args.scale.astype(control.dtype)
    z0 = y0 if factor is None else (factor @ y0.reshape(-1)).reshape(y0.shape)
    if isinstance(solver, optx.AbstractMinimiser):
        solution = optx.minimise(scaled.value, solver, z0, (args, factor), max_steps=max_steps, throw=False)
    else:
        solution = optx.least_squares(scaled.residuals, solver, z0, (args, factor), max_steps=max_steps, throw=False)
    control, _ = scaled._control(solution.value, (args, factor))
    return control, solution


def _print_progress(record: IterationRecord) -> None:
    print(
        f"  n {record.level:>2}  iter {record.iteration:>3}  energy {record.energy:.6e}  "
        f"RMS {record.rms_percent:.4f}%  max {record.max_percent:.4f}% of diagonal  "
        f"inner steps {record.inner_steps:>3}  {record.seconds:6.2f} s"
        + (f"  stiffness {record.stiffness:.3g}" if record.stiffness > 0 else ""),
        file=sys.stderr,
        flush=True,
    )


def fit(
    cage: Cage,
    scheme: SchemeLike,
    target: Float[ArrayLike, "targets 3"],
    target_normals: Float[ArrayLike, "targets 3"] | None = None,
    *,
    levels: Sequence[int] = (2,),
    iterations: int = 30,
    solver: str = "gauss-newton",
    directions: Sequence[str] = DIRECTIONS,
    point_weight: float = 0.02,
    plane_weight: float = 1.0,
    huber: float | None = None,
    smoothness: float = 1e-4,
    smoothness_reference: str = "previous",
    stiffness: Sequence[float] | str = AUTO,
    differentiate_normals: bool = False,
    inner_steps: int = 20,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    tol: float = 1e-4,
    patience: int = 3,
    linear_solver: str | lx.AbstractLinearSolver = "cg",
    precondition: bool = True,
    target_mesh: tuple[ArrayLike, ArrayLike] | None = None,
    rim_weight: float = 1.0,
    fold_threshold: float = FOLD_THRESHOLD,
    surfaces: dict[int, Surface] | None = None,
    dtype: Any = None,
    progress: bool | Callable[[IterationRecord], None] = True,
) -> FitResult:
    """Fit the control points of ``cage`` so that its exact limit surface under ``scheme`` fits ``target``.

    Minimises the energy of :mod:`subdiv_jax.fitting.energy` (point-to-point
    and point-to-plane data terms in both directions, optional Huber,
    Laplacian smoothness of the displacement) by alternating nearest-sample
    correspondences and ``optimistix`` solves, coarse to fine in ``levels``.

    Args:
        cage: the control cage; its vertices are the starting point and its faces the topology.
        scheme: a surface scheme or its name (``loop``, ``catmull-clark``, ``butterfly``, ``kobbelt``, ...).
        target: (N, 3) target points (a scan, or samples of a mesh).
        target_normals: optional (N, 3) target normals (any length > 0) for the surface -> target
            plane term; without them the surface's own normals are used there.
        levels: sampling resolutions n, coarse to fine (each builds a Surface unless in ``surfaces``).
        iterations: the most outer iterations (correspondence updates) per level.
        solver: ``"levenberg-marquardt"`` (``"lm"``), ``"gauss-newton"`` (``"gn"``) or ``"bfgs"``.
        directions: which of ``"target-to-surface"``, ``"surface-to-target"`` to use.
        point_weight: alpha, the point-to-point weight.
        plane_weight: beta, the point-to-plane weight.
        huber: Huber's delta as a fraction of the target's bounding-box diagonal (None: least squares).
        smoothness: lambda of the Laplacian term.
        smoothness_reference: ``"previous"`` (R = the iterate at the start of each inner solve: damps
            steps, leaves the optimum unbiased) or ``"initial"`` (R = the input cage: a fitting prior).
        stiffness: the membrane weights mu of the first outer iterations of the *first* level, one per
            iteration, then 0 (see :mod:`subdiv_jax.fitting.energy`); e.g. :func:`stiffness_schedule`
            untangles a badly perturbed cage. It must be shorter than ``iterations``, so that the level
            ends with solves at mu = 0. Those iterations count neither towards ``patience`` nor as the
            best iterate (their energy holds the membrane term). ``"auto"`` (default): with target
            normals, :func:`stiffness_schedule` (at most ``iterations - 1`` weights) when more than
            ``fold_threshold`` of the first correspondences (the input cage at the first level) have
            opposing normals (:func:`~subdiv_jax.fitting.correspondences.folded_fraction`), else
            none; without target normals, none. A sequence (``()``: never) is used as given.
        fold_threshold: the folded fraction above which ``stiffness="auto"`` anneals.
        differentiate_normals: differentiate the limit normals in the plane terms (else frozen per solve).
        inner_steps: the most solver steps per inner solve.
        rtol: the optimistix solver's relative tolerance.
        atol: the optimistix solver's absolute tolerance.
        tol: an outer iteration improves if it lowers the best energy so far by more than this fraction.
        patience: stop a level after this many outer iterations in a row without improvement;
            the level ends at its best iterate.
        linear_solver: ``"cg"`` (matrix-free normal equations), ``"qr"`` (dense) or a lineax solver;
            least-squares solvers only.
        target_mesh: optional ``(vertices, triangles)`` of the target, for the reported
            surface -> target distances (point to triangle instead of point to nearest point);
            on an open target, its boundary vertices among the target points are where
            surface -> target pairs are left out (see :mod:`subdiv_jax.fitting.correspondences`).
        rim_weight: w_r, the point-to-point weight of target points whose nearest surface point is on
            an open surface's boundary (they lie past its rim, where the plane term is blind;
            see :mod:`subdiv_jax.fitting.energy`); 0 switches it off.
        surfaces: prebuilt surfaces by n (their construction is then not timed).
        precondition: solve in variables ``z = R P / s`` with ``R^T R`` the Gauss-Newton matrix,
            assembled sparsely per inner solve (dense (3V)^2 Cholesky: fine up to a few thousand
            control points); False: plain ``P / s``.
        dtype: float32 or float64 for the solve (default: JAX's default float).
        progress: print one line per outer iteration and a summary to stderr (True), nothing (False),
            or call this function with each :class:`IterationRecord`.

    Returns:
        A :class:`FitResult`: ``control`` (V, 3) float64, ``cage``, ``surface`` (the finest) and ``report``.

    Raises:
        ValueError: for an empty or non-finite target, bad weights or options, or a cage the scheme
            cannot evaluate (from ``cage.check``). Warns when cage and target differ wildly in scale.
    """
    started = time.perf_counter()
    solver_name = _ALIASES.get(solver, solver)
    if solver_name not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)} (or lm, gn)")
    if smoothness_reference not in ("previous", "initial"):
        raise ValueError(f"smoothness_reference must be 'previous' or 'initial', got {smoothness_reference!r}")
    automatic = isinstance(stiffness, str) and stiffness == AUTO
    if not automatic and (isinstance(stiffness, str) or np.ndim(stiffness) != 1):
        raise ValueError(f"stiffness must be 'auto' or a sequence of weights, one per outer iteration "
                         f"(e.g. stiffness_schedule()), got {stiffness!r}")
    if not (np.isfinite(fold_threshold) and 0 <= fold_threshold <= 1):
        raise ValueError(f"fold_threshold must be a fraction in [0, 1], got {fold_threshold}")
    schedule = [] if automatic else [float(mu) for mu in stiffness]
    if not all(np.isfinite(mu) and mu >= 0 for mu in schedule):
        raise ValueError(f"stiffness weights must be finite and >= 0, got {schedule}")
    if schedule and len(schedule) >= iterations:
        raise ValueError(f"the stiffness schedule ({len(schedule)} weights) must be shorter than iterations "
                         f"({iterations}): the first level must end with solves without the membrane term")
    levels = [int(n) for n in levels]
    if not levels or min(levels) < 1:
        raise ValueError(f"levels must be resolutions n >= 1, got {levels}")
    if iterations < 1 or inner_steps < 1 or patience < 1:
        raise ValueError("iterations, inner_steps and patience must be >= 1")
    directions = tuple(directions)
    if not directions or set(directions) - set(DIRECTIONS):
        raise ValueError(f"directions must be a non-empty subset of {DIRECTIONS}, got {directions}")
    target, target_normals = check_target(target, target_normals)
    scheme = surface_scheme(scheme)
    cage.check(scheme)
    _check_scales(cage, target)
    weights = EnergyWeights(
        point_weight=point_weight, plane_weight=plane_weight,
        target_to_surface=1.0 if "target-to-surface" in directions else 0.0,
        surface_to_target=1.0 if "surface-to-target" in directions else 0.0,
        smoothness=smoothness, huber=huber, rim_weight=rim_weight,
    )
    report_progress = _print_progress if progress is True else (progress or None)
    dtype = jnp.dtype(dtype if dtype is not None else jnp.result_type(float))
    diagonal = float(np.linalg.norm(target.max(axis=0) - target.min(axis=0)))
    report = FitReport(scheme=scheme.name, solver=solver_name, levels=levels, diagonal=diagonal,
                       weights={**{k: getattr(weights, k) for k in ("point_weight", "plane_weight", "smoothness",
                                                                    "huber", "rim_weight")},
                                "directions": list(directions), "smoothness_reference": smoothness_reference,
                                "stiffness": schedule,
                                "differentiate_normals": differentiate_normals})
    optimiser = _solver(solver_name, rtol, atol, linear_solver)
    tree = cKDTree(target)
    mesh = None
    if target_mesh is not None:
        mesh = (np.asarray(target_mesh[0], np.float64), np.asarray(target_mesh[1], np.int64))
        if mesh[0].ndim != 2 or mesh[0].shape[1] != 3 or mesh[1].ndim != 2 or mesh[1].shape[1] != 3 or not len(mesh[1]):
            raise ValueError("target_mesh must be (vertices (V, 3), triangles (T, 3)) with T >= 1")
    target_boundary, target_outward = (None, None) if mesh is None else _target_boundary(target, *mesh)
    initial = jnp.asarray(cage.vertices, dtype)
    control = initial
    target_j = jnp.asarray(target, dtype)
    normals_j = jnp.asarray(target_normals if target_normals is not None else np.zeros_like(target), dtype)
    has_normals = jnp.asarray(target_normals is not None)
    scale = jnp.asarray(diagonal, dtype)
    surface = None

    # Per surface, once: its boundary points and edges (topology alone); None when closed or unweighted.
    rims: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}

    def surface_rim(surface: Surface) -> tuple[np.ndarray, np.ndarray] | None:
        if id(surface) not in rims:
            edges = boundary_edges(surface.triangles) if weights.rim_weight > 0 else np.zeros((0, 2), np.int64)
            on_rim = boundary_points(edges, surface.layout.num_points) if len(edges) else None
            rims[id(surface)] = None if on_rim is None else (on_rim, edges)
        return rims[id(surface)]

    def observe(surface: Surface, control, directions):
        """The surface's points and normals, and their pairs with the target in ``directions``."""
        points, normals = (np.asarray(x, np.float64) for x in surface.points_and_normals(control))
        return points, normals, nearest_correspondences(points, target, directions, target_tree=tree,
                                                        target_boundary=target_boundary)

    def measure(energy, control, mu=0.0, observed=None):
        """The fit's arguments, energy and figures at ``control``; ``observed``: ``observe``'s there, if made."""
        points, normals, corr = observed if observed is not None else observe(energy.surface, control, directions)
        n_s = len(points)
        # The masks are present for the whole level (all zeros at times): FitArgs keeps its structure.
        target_past = surface_past = None
        rim = surface_rim(energy.surface)
        if rim is not None:
            on_rim, edges = rim
            outward = rim_conormals(points, np.nan_to_num(normals), edges)
            if corr.surface_of_target is not None:
                target_past = past_rim(target, corr.surface_of_target, points, outward)
            if corr.target_of_surface is not None and target_outward is not None:
                surface_past = on_rim & past_rim(points, corr.target_of_surface, target, target_outward)
        args = FitArgs(
            target=target_j, target_normals=normals_j, has_target_normals=has_normals,
            surface_of_target=jnp.asarray(corr.surface_of_target if corr.surface_of_target is not None
                                          else np.zeros(len(target), np.int64)),
            target_of_surface=jnp.asarray(corr.target_of_surface if corr.target_of_surface is not None
                                          else np.zeros(n_s, np.int64)),
            normals=jnp.asarray(np.nan_to_num(normals), dtype),
            reference=control if smoothness_reference == "previous" else initial,
            scale=scale, stiffness=jnp.asarray(mu, dtype),
            surface_kept=None if corr.surface_kept is None else jnp.asarray(corr.surface_kept, dtype),
            target_past_rim=None if target_past is None else jnp.asarray(target_past, dtype),
            surface_past_rim=None if surface_past is None else jnp.asarray(surface_past, dtype),
        )
        sample = np.concatenate([d for d in (corr.target_distance, corr.surface_distance) if d is not None])
        to_surface = point_mesh_distance(target, points, energy.surface.triangles)
        if mesh is not None:
            to_target = point_mesh_distance(points, *mesh)
        else:
            to_target = corr.surface_distance if corr.surface_distance is not None else tree.query(points)[0]
        exact = np.concatenate([to_surface, to_target])
        figures = (float(np.sqrt(np.mean(exact**2))), float(exact.max()),
                   float(np.sqrt(np.mean(sample**2))), float(sample.max()))
        return args, float(_energy(energy, control, args)), figures

    def record(level, iteration, value, figures, steps, seconds, result, mu=0.0):
        rms, largest, sample_rms, sample_max = figures
        entry = IterationRecord(level, iteration, value, rms, largest, 100 * rms / diagonal, 100 * largest / diagonal,
                                steps, seconds, result, sample_rms, sample_max, mu)
        report.history.append(entry)
        if report_progress:
            report_progress(entry)

    for level_index, n in enumerate(levels):
        build = time.perf_counter()
        if surfaces is not None and n in surfaces:
            surface = surfaces[n]
            report.construction_seconds[n] = 0.0
        else:
            surface = Surface(cage, scheme, n, progress=bool(progress))
            report.construction_seconds[n] = time.perf_counter() - build
        solve_start = time.perf_counter()
        observed = None  # the fold test's evaluation and pairs, which the first measure reuses
        if automatic and level_index == 0 and target_normals is not None:
            points, normals, pairs = observe(surface, control, DIRECTIONS)
            report.folded = folded_fraction(np.nan_to_num(normals), target_normals, pairs)
            observed = points, normals, pairs.only(directions)
            if report.folded > fold_threshold:
                schedule = stiffness_schedule(steps=min(12, iterations - 1))
            if progress is True:
                print(f"  {100 * report.folded:.2f}% of the first pairs folded (threshold "
                      f"{100 * fold_threshold:.2f}%): {'annealing' if schedule else 'no annealing'}",
                      file=sys.stderr, flush=True)
        report.weights["stiffness"] = schedule  # as decided for the first level
        # The membrane term anneals within the first level only: later levels leave its rows out.
        level_schedule = schedule if level_index == 0 else []
        report.annealed = report.annealed or any(mu > 0 for mu in level_schedule)
        level_weights = replace(weights, stiffness=any(mu > 0 for mu in level_schedule))
        energy = FitEnergy(surface, level_weights, differentiate_normals, cage.faces)
        matrix = _points_matrix(surface) if precondition else None
        best, best_control, stalled = np.inf, control, 0
        for iteration in range(iterations):
            tick = time.perf_counter()
            mu = level_schedule[iteration] if iteration < len(level_schedule) else 0.0
            args, value, figures = measure(energy, control, mu, observed)
            observed = None
            if mu == 0:  # energies with a membrane term are not comparable: annealing iterations count for nothing
                if value < best * (1 - tol):
                    stalled = 0
                else:
                    stalled += 1
                if value < best:
                    best, best_control = value, control
            if stalled >= patience:
                record(n, iteration, value, figures, 0, time.perf_counter() - tick, "converged")
                break
            factor = None
            if precondition:
                H = _gauss_newton_matrix(energy, matrix, args)
                factor = jnp.asarray(np.linalg.cholesky(H).T, dtype)  # upper: H = R^T R
            control, solution = _inner(energy, optimiser, control, args, inner_steps, factor)
            steps = int(solution.stats["num_steps"])
            if solution.result == optx.RESULTS.successful:
                result = "successful"
            elif solution.result == optx.RESULTS.nonlinear_max_steps_reached:
                result = "inner step limit"
            else:
                result = "inner solve failed"
            record(n, iteration, value, figures, steps, time.perf_counter() - tick, result, mu)
        else:
            tick = time.perf_counter()
            _, value, figures = measure(energy, control)
            if value < best:
                best, best_control = value, control
            record(n, iterations, value, figures, 0, time.perf_counter() - tick, "iteration limit")
        if best_control is not control:  # the energy rose at the end: go back to the best iterate
            control = best_control
            tick = time.perf_counter()
            _, value, figures = measure(energy, control)
            record(n, report.history[-1].iteration, value, figures, 0, time.perf_counter() - tick, "best iterate")
        report.solve_seconds += time.perf_counter() - solve_start
    report.total_seconds = time.perf_counter() - started
    if progress:
        print(report.summary(), file=sys.stderr, flush=True)
    fitted = np.asarray(control, dtype=np.float64)
    if not np.isfinite(fitted).all():
        raise FloatingPointError("the fit produced non-finite control points; try more smoothness or Huber")
    fitted_cage = Cage(fitted, cage.mesh, cage.features, cage.scheme_hint)  # the input's tags kept
    return FitResult(control=fitted, cage=fitted_cage, surface=surface, report=report)
