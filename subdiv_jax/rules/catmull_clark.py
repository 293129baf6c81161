"""Catmull-Clark subdivision (E. Catmull, J. Clark, "Recursively generated
B-spline surfaces on arbitrary topological meshes", CAD 10(6), 1978).

Rules (any polygons): a face point is the centroid of its face; an edge
point is ``(v + w + f1 + f2) / 4`` with the face points of the two faces; a
vertex of valence K moves to ``(K - 2)/K v + 1/K^2 sum e_j + 1/K^2 sum f_j``
(neighbours e_j, face points f_j of its K faces). Non-quads become quads
after one step, so only quads remain from the second step on.

Regular part: the bicubic tensor-product B-spline, mask ``b_i b_j`` with
``b = (1, 4, 6, 4, 1) / 8`` on indices -2..2. C^2 on the regular lattice.
"""

from fractions import Fraction

from subdiv_jax.rules.parameterisation import QUAD
from subdiv_jax.rules._lattice import tensor_mask

NAME = "catmull-clark"
LATTICE = QUAD
ARITY = 2
REGULAR_SMOOTHNESS = 2
# Only a vertex's own vertex point depends on its valence (edge stencils never do; face points depend only on their face's size),
# so a face whose corners are regular (valence and faces around them) has the regular limit
# whatever lies further out.
VALENCE_ONLY_IN_VERTEX_RULE = True

_CUBIC = {i - 2: Fraction(c, 8) for i, c in enumerate((1, 4, 6, 4, 1))}


def regular_mask() -> dict[tuple[int, int], Fraction]:
    """The bicubic B-spline mask ``s_(i, j)``."""
    return tensor_mask(_CUBIC, _CUBIC)


EDGE_END = Fraction(1, 4)
EDGE_FACE = Fraction(1, 4)


def vertex_weights(valence: int) -> tuple[Fraction, Fraction, Fraction]:
    """(weight of the vertex, of each neighbour, of each incident face point)."""
    if valence < 3:
        raise ValueError(f"valence must be >= 3, got {valence}")
    k = Fraction(valence)
    return (k - 2) / k, 1 / k**2, 1 / k**2
