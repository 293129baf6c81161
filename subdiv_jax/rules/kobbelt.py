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

Open nets (our choice; the paper, by its abstract, makes the boundary
curves depend on boundary vertices only, C^0 joins of patches, but its
boundary rules were not readable to us). We follow the boundary handling of
the same implementation (github.com/Instyx/kobbelt_subdivision,
src/kobbelt_subdivision.cpp: ``compute_extrapolatedcorner``,
``compute_extrapolatedpoint``, ``special_rule5`` and the face-point cases),
stated where it is ambiguous or breaks:

* boundary edge (p1, p2): the four-point rule along the boundary polygon,
  (p0, p1, p2, p3) with p0, p3 the other boundary neighbours of p1, p2; at a
  corner of the polygon (a vertex with one face) the virtual end point
  2 p1 - p2 (:data:`CORNER_VIRTUAL_POINT`), at each end on its own. The
  implementation's comment says corners are the boundary vertices not
  joined to an interior vertex; its test as written (an exterior halfedge
  and the next one in the same face) holds at every boundary vertex, since
  consecutive exterior halfedges share their boundary loop, and it lets one
  end's case override the other's and finds p0 among boundary *vertices*
  rather than along boundary *edges*; we take the polygon corners of a
  quad net, the vertices with one face;
* interior edge with an end b on the boundary: the virtual point behind b is
  2 b - mean of the far ends of b's interior edges
  (:func:`boundary_virtual_point`; the implementation takes b's neighbours
  that are interior vertices, which is the same next to a regular boundary
  but undefined where all of them are on the boundary, as in a strip one
  quad wide);
* face with boundary edges: of the two directions (lines through the edge
  points of opposite edges) those that cross the fewest boundary edges,
  averaged (:func:`boundary_face_directions`); past a boundary edge the
  virtual edge point 2 E - E' (E the edge point on it, E' the opposite one),
  i.e. ((8 - w')/16, (8 + 2 w')/16, -w'/16) on (E, E', beyond E'). One
  boundary edge: the direction along it; two at a corner: both, averaged;
  two opposite (a strip one quad wide): the direction across the strip
  avoided, the one along it; three: the one direction with one boundary
  edge; four (a lone quad): both, each the mean of E and E'.
  (These are the implementation's cases for one and two adjacent boundary
  edges; its cases for two opposite and three boundary edges do not work.)

On the regular half-plane (and the quadrant) the rules are the tensor
product of the four-point rule with its linearly extrapolated end
(2 p0 - p1 behind p0) and the four-point rule: the tests check it exactly.
The boundary limit curve is the four-point curve of the boundary polygon,
ended at a corner of one face by the virtual point there. ``Surface`` of an
open net is exact with these rules
(:mod:`subdiv_jax.exact.interpolatory_boundary`); there are no rules for
sharp features (creases, corners and holes are refused, not treated as
boundaries).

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


# Behind the end v of a boundary edge (v, u) at a corner of the boundary polygon: 2 v - u, as weights of (v, u).
CORNER_VIRTUAL_POINT = (Fraction(2), Fraction(-1))


def boundary_virtual_point(interior_edges: int) -> tuple[Fraction, Fraction]:
    """Behind a boundary vertex b on an interior edge: 2 b - mean(far ends of b's interior edges).

    Returns (weight of b, weight of each far end).
    """
    if interior_edges < 1:
        raise ValueError("a boundary vertex on an interior edge has at least that interior edge")
    return Fraction(2), Fraction(-1, interior_edges)


def boundary_face_directions(crossings: tuple[int, int] | list[int]) -> tuple[int, ...]:
    """The face-point directions of a face with boundary edges: those that cross the fewest of them.

    ``crossings[i]``: how many of direction i's two edges (0: the edges (v0, v1) and (v2, v3),
    1: (v1, v2) and (v3, v0)) are boundary edges. The face point averages the chosen directions.
    """
    fewest = min(crossings)
    return tuple(i for i, count in enumerate(crossings) if count == fewest)
