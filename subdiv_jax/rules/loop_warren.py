"""Loop subdivision with Warren's rational vertex weights (J. Warren,
"Subdivision methods for geometric design", 1995; also Warren & Weimer 2002).

Same edge rule and regular part as :mod:`subdiv_jax.rules.loop`; the vertex
weight is ``beta = 3 / (8 K)`` for K > 3 and ``3 / 16`` for K = 3, so every
weight is rational. Sharp features: Loop's crease, corner and transition
rules (:func:`vertex_mask`, :func:`edge_mask`).
"""

from fractions import Fraction

from subdiv_jax.rules.loop import (
    EDGE_END,
    EDGE_OPPOSITE,
    PHANTOM_STENCILS,
    REGULAR_SMOOTHNESS,
    VALENCE_ONLY_IN_VERTEX_RULE,
    edge_mask,
    regular_mask,
    smooth_or_sharp_vertex_mask,
)
from subdiv_jax.rules.parameterisation import TRIANGLE
from subdiv_jax.rules.sharpness import VertexMask, VertexRule

NAME = "loop-warren"
LATTICE = TRIANGLE
ARITY = 2

__all__ = ["NAME", "LATTICE", "ARITY", "REGULAR_SMOOTHNESS", "VALENCE_ONLY_IN_VERTEX_RULE", "EDGE_END", "EDGE_OPPOSITE", "PHANTOM_STENCILS", "beta", "vertex_weights", "regular_mask", "vertex_mask", "edge_mask"]


def beta(valence: int, minimum: int = 3) -> Fraction:
    """Warren's neighbour weight: 3/(8K), or 3/16 for K = 3 (and K = 2 where ``minimum=2`` allows it)."""
    if valence < minimum:
        raise ValueError(f"valence must be >= {minimum}, got {valence}")
    return Fraction(3, 16) if valence <= 3 else Fraction(3, 8 * valence)


def vertex_weights(valence: int, minimum: int = 3) -> tuple[Fraction, Fraction]:
    """(weight of the vertex itself, weight of each of its K neighbours)."""
    b = beta(valence, minimum)
    return 1 - valence * b, b


def vertex_mask(rule: VertexRule, edges: int, faces: int, crease_ends: tuple[int, int] | None = None) -> VertexMask:
    """Loop's vertex masks (:func:`subdiv_jax.rules.loop.vertex_mask`) with Warren's beta in the smooth rule."""
    return smooth_or_sharp_vertex_mask(vertex_weights, rule, edges, faces, crease_ends)
