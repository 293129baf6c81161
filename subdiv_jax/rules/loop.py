"""Loop subdivision (C. Loop, "Smooth subdivision surfaces based on triangles",
MSc thesis, University of Utah, 1987).

Rules (triangles only): an edge point takes 3/8 from each end and 1/8 from
the two opposite vertices; a vertex of valence K keeps ``1 - K beta`` and
takes ``beta`` from each neighbour, with Loop's original
``beta(K) = (5/8 - (3/8 + cos(2 pi / K) / 4)^2) / K`` (as in OpenSubdiv);
expanded, ``beta = (29/64 - 3/16 cos(2pi/K) - 1/32 cos(4pi/K)) / K``.

Regular part: the quartic three-direction box spline M_222 with directions
(1,0), (0,1), (1,1); symbol ``(1+z1)^2 (1+z2)^2 (1+z1 z2)^2 / 16``. Even
vertices: 5/8 centre, 1/16 per neighbour; odd: 3/8, 3/8, 1/8, 1/8. C^2 on the
regular lattice.
"""

from fractions import Fraction

from subdiv_jax.rules.parameterisation import TRIANGLE
from subdiv_jax.rules._cosines import CosineSum, Weight
from subdiv_jax.rules._lattice import polynomial_mask

NAME = "loop"
LATTICE = TRIANGLE
ARITY = 2
REGULAR_SMOOTHNESS = 2
# Only a vertex's own vertex point depends on its valence (edge stencils never do),
# so a face whose corners are regular (valence and faces around them) has the regular limit
# whatever lies further out.
VALENCE_ONLY_IN_VERTEX_RULE = True


def regular_mask() -> dict[tuple[int, int], Fraction]:
    """The box-spline mask ``s_(i, j)`` on the three-direction lattice, N centred on 0."""
    one = (0, 0)
    mask = polynomial_mask([{one: 1, (1, 0): 1}] * 2 + [{one: 1, (0, 1): 1}] * 2 + [{one: 1, (1, 1): 1}] * 2, 16)
    # Shift by (-2, -2) so that N is centred on the origin.
    return {(i - 2, j - 2): value for (i, j), value in mask.items()}


EDGE_END = Fraction(3, 8)
EDGE_OPPOSITE = Fraction(1, 8)


def beta(valence: int) -> Weight:
    """Loop's neighbour weight beta(K) for a vertex of valence K (exact, possibly irrational)."""
    if valence < 3:
        raise ValueError(f"valence must be >= 3, got {valence}")
    value = CosineSum.of(valence, {0: Fraction(29, 64), 1: Fraction(-3, 16), 2: Fraction(-1, 32)}) / valence
    rational = value.rational_value()
    return value if rational is None else rational


def vertex_weights(valence: int) -> tuple[Weight, Weight]:
    """(weight of the vertex itself, weight of each of its K neighbours)."""
    b = beta(valence)
    return 1 - valence * b, b
