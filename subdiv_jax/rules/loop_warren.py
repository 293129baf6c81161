"""Loop subdivision with Warren's rational vertex weights (J. Warren,
"Subdivision methods for geometric design", 1995; also Warren & Weimer 2002).

Same edge rule and regular part as :mod:`subdiv_jax.rules.loop`; the vertex
weight is ``beta = 3 / (8 K)`` for K > 3 and ``3 / 16`` for K = 3, so every
weight is rational.
"""

from fractions import Fraction

from subdiv_jax.rules.parameterisation import TRIANGLE
from subdiv_jax.rules.loop import EDGE_END, EDGE_OPPOSITE, REGULAR_SMOOTHNESS, VALENCE_ONLY_IN_VERTEX_RULE, regular_mask

NAME = "loop-warren"
LATTICE = TRIANGLE
ARITY = 2

__all__ = ["NAME", "LATTICE", "ARITY", "REGULAR_SMOOTHNESS", "VALENCE_ONLY_IN_VERTEX_RULE", "EDGE_END", "EDGE_OPPOSITE", "beta", "vertex_weights", "regular_mask"]


def beta(valence: int) -> Fraction:
    """Warren's neighbour weight: 3/(8K), or 3/16 for K = 3."""
    if valence < 3:
        raise ValueError(f"valence must be >= 3, got {valence}")
    return Fraction(3, 16) if valence == 3 else Fraction(3, 8 * valence)


def vertex_weights(valence: int) -> tuple[Fraction, Fraction]:
    """(weight of the vertex itself, weight of each of its K neighbours)."""
    b = beta(valence)
    return 1 - valence * b, b
