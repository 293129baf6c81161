"""Bilinear subdivision: midpoint refinement of quads (OpenSubdiv's "bilinear").

Regular part: the tensor product of hat functions, mask ``h_i h_j`` with
``h = (1/2, 1, 1/2)``; the limit is the bilinear interpolant. C^0.
"""

from fractions import Fraction

from subdiv_jax.rules.parameterisation import QUAD
from subdiv_jax.rules._lattice import tensor_mask

NAME = "bilinear"
LATTICE = QUAD
ARITY = 2
REGULAR_SMOOTHNESS = 0
# No stencil depends on valence: a face's limit is the bilinear patch of its corners.
VALENCE_ONLY_IN_VERTEX_RULE = True

PHANTOM_STENCILS: tuple = ()
"""None needed: a face's limit depends on its own corners only."""

_HAT = {-1: Fraction(1, 2), 0: Fraction(1), 1: Fraction(1, 2)}


def regular_mask() -> dict[tuple[int, int], Fraction]:
    """The bilinear mask ``s_(i, j)``."""
    return tensor_mask(_HAT, _HAT)
