"""Kobbelt's interpolatory quad scheme (L. Kobbelt, "Interpolatory subdivision
on open quadrilateral nets with arbitrary topology", Computer Graphics Forum
15(3), Eurographics 1996).

Rules (quad nets): vertices stay. An edge point applies the four-point rule
``(-w, 1/2 + w, 1/2 + w, -w)`` (w = 1/16) to the edge's ends and the points
behind them; behind a vertex v of valence K, opposite its neighbour q_i,
lies the virtual point

    r_i = 4/K sum_j q_j - (q_{i-1} + q_i + q_{i+1})
          + w'/(4 + w') (d_{i-2} + d_{i-1} + d_i + d_{i+1}) - 4 w'/((4 + w') K) sum_j d_j,

w' = 16 w, with d_j the vertex of the face between q_j and q_{j+1} opposite
v. For K = 4 it is the opposite neighbour q_{i+2}. A face point applies the
four-point rule to the new edge points on the line through two opposite
edges of the face; we average the two lines (they agree on regular nets and
at K = 4; next to an EV they differ by up to 1/320 per weight).

Sources, and what is checked: the paper's own text was not available to us
(only its abstract). The weights above (4/K, -1 on three neighbours,
w'/(4 + w') on four diagonals, -4w'/((4 + w')K) on all) are those of the
open implementation github.com/Instyx/kobbelt_subdivision
(src/kobbelt_subdivision.cpp), which names its diagonals one place
further round: {d_(i-3), ..., d_i} in our indexing, a set that is not
mirror-symmetric about the line v-q_i. We use the symmetric set
{d_(i-2), ..., d_(i+1)}, the only one of the two that does not depend on the
orientation of the net; the tests check that symmetry, affine invariance,
K = 4 (the regular rule), interpolation and the regular tensor product. The
face-point average is our choice; Kobbelt's paper may define the face point
near an EV differently. Reference to settle both: Computer Graphics Forum
15(3):409-420, doi:10.1111/1467-8659.1530409.

Nets with triangles or n-gons: Kobbelt's paper treats quad nets only, so
such a net is first split at edge midpoints and face centroids (one
bilinear step, which makes every face a quad and keeps every vertex); the
scheme's surface of the net is the Kobbelt surface of that quad net, and it
still interpolates the original vertices.

Regular part: the tensor product of the four-point scheme (w = 1/16): edge
points by the four-point rule along the edge, face points by the four-point
rule applied to edge points (the paper's rule is the tensor product on
regular nets). C^1 on the regular lattice.
"""

from fractions import Fraction

from subdiv_jax.rules.parameterisation import QUAD
from subdiv_jax.rules._lattice import tensor_mask

NAME = "kobbelt"
LATTICE = QUAD
ARITY = 2
REGULAR_SMOOTHNESS = 1
# Edge stencils next to an extraordinary vertex change too, so every vertex of a face's
# support must be regular for the face to be regular.
VALENCE_ONLY_IN_VERTEX_RULE = False

_FOUR_POINT = {-3: Fraction(-1, 16), -1: Fraction(9, 16), 0: Fraction(1), 1: Fraction(9, 16), 3: Fraction(-1, 16)}


def regular_mask() -> dict[tuple[int, int], Fraction]:
    """The tensor four-point mask ``s_(i, j)``."""
    return tensor_mask(_FOUR_POINT, _FOUR_POINT)


FOUR_POINT = (Fraction(-1, 16), Fraction(9, 16), Fraction(9, 16), Fraction(-1, 16))
_W = 16 * Fraction(1, 16)


def virtual_point_weights(valence: int) -> tuple[dict[int, Fraction], dict[int, Fraction]]:
    """Weights of the virtual point r_i behind v: ({j: weight of q_(i+j)}, {j: weight of d_(i+j)})."""
    if valence < 3:
        raise ValueError(f"valence must be >= 3, got {valence}")
    k = valence
    neighbours = {j: Fraction(4, k) for j in range(k)}
    for j in (-1, 0, 1):
        neighbours[j % k] -= 1
    diagonals = {j: -4 * _W / ((4 + _W) * k) for j in range(k)}
    for j in (-2, -1, 0, 1):
        diagonals[j % k] += _W / (4 + _W)
    return neighbours, diagonals
