"""Fitting control cages to point clouds and scans: exact limit surfaces, optimistix solves.

``fit(cage, scheme, target)`` returns the fitted control points and a report;
:mod:`~subdiv_jax.fitting.energy` states the energy,
:mod:`~subdiv_jax.fitting.correspondences` the matching and the distances,
:mod:`~subdiv_jax.fitting.targets` reading targets, writing polygon cages and perturbing them.
"""

from subdiv_jax.fitting.correspondences import (
    Correspondences,
    boundary_edges,
    boundary_points,
    folded_fraction,
    nearest_correspondences,
    past_rim,
    point_mesh_distance,
    rim_conormals,
)
from subdiv_jax.fitting.energy import EnergyWeights, FitArgs, FitEnergy, huber, uniform_laplacian
from subdiv_jax.fitting.solve import (
    AUTO,
    FOLD_THRESHOLD,
    SOLVERS,
    FitReport,
    FitResult,
    IterationRecord,
    check_target,
    fit,
    stiffness_schedule,
)
from subdiv_jax.fitting.targets import NOISE_MODELS, Target, check_cage_path, load_target, perturbed_cage, write_cage

__all__ = [
    "AUTO",
    "FOLD_THRESHOLD",
    "NOISE_MODELS",
    "Correspondences",
    "EnergyWeights",
    "FitArgs",
    "FitEnergy",
    "FitReport",
    "FitResult",
    "IterationRecord",
    "SOLVERS",
    "Target",
    "boundary_edges",
    "boundary_points",
    "past_rim",
    "rim_conormals",
    "check_cage_path",
    "check_target",
    "fit",
    "folded_fraction",
    "huber",
    "load_target",
    "nearest_correspondences",
    "perturbed_cage",
    "point_mesh_distance",
    "stiffness_schedule",
    "uniform_laplacian",
    "write_cage",
]
