"""Scheme rules: exact subdivision masks and stencils, nothing else."""

from subdiv_jax.rules.curves import (
    CurveScheme,
    bspline,
    chaikin,
    curve_scheme,
    four_point,
    scheme_names,
    six_point,
    ternary_four_point,
)
from subdiv_jax.rules.parameterisation import QUAD, TRIANGLE, Lattice
from subdiv_jax.rules.surfaces import SURFACE_SCHEMES, SurfaceScheme, surface_scheme

__all__ = [
    "QUAD",
    "SURFACE_SCHEMES",
    "TRIANGLE",
    "Lattice",
    "SurfaceScheme",
    "surface_scheme",
    "CurveScheme",
    "bspline",
    "chaikin",
    "curve_scheme",
    "four_point",
    "scheme_names",
    "six_point",
    "ternary_four_point",
]
