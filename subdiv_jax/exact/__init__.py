"""Exact engine: basis-function values in exact arithmetic (no JAX here)."""

from subdiv_jax.exact.curves import ResidueVectors, curve_basis, dense_curve_basis, residue_vectors
from subdiv_jax.exact.extraordinary import ev_disk
from subdiv_jax.exact.fields import CosineField, FieldElement, field
from subdiv_jax.exact._rationals import coprime_fraction, nearest_float
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import Refinement, refine
from subdiv_jax.exact.smoothness import certified_smoothness

__all__ = [
    "CosineField",
    "FieldElement",
    "PolygonMesh",
    "Refinement",
    "ResidueVectors",
    "certified_smoothness",
    "coprime_fraction",
    "curve_basis",
    "dense_curve_basis",
    "ev_disk",
    "field",
    "nearest_float",
    "refine",
    "residue_vectors",
]
