"""Loop subdivision (C. Loop, "Smooth subdivision surfaces based on triangles",
MSc thesis, University of Utah, 1987).

Rules (triangles only): an edge point takes 3/8 from each end and 1/8 from
the two opposite vertices; a vertex of valence K keeps ``1 - K beta`` and
takes ``beta`` from each neighbour, with Loop's original
``beta(K) = (5/8 - (3/8 + cos(2 pi / K) / 4)^2) / K`` (as in OpenSubdiv);
expanded, ``beta = (29/64 - 3/16 cos(2pi/K) - 1/32 cos(4pi/K)) / K``.

Sharp features (OpenSubdiv ``sdc/loopScheme.h``): :func:`vertex_mask` and
:func:`edge_mask` give the mask of each rule; crease and corner masks, and
the blends of semi-sharp transitions, are shared with Catmull-Clark in
:mod:`subdiv_jax.rules.sharpness`.

Regular part: the quartic three-direction box spline M_222 with directions
(1,0), (0,1), (1,1); symbol ``(1+z1)^2 (1+z2)^2 (1+z1 z2)^2 / 16``. Even
vertices: 5/8 centre, 1/16 per neighbour; odd: 3/8, 3/8, 1/8, 1/8. C^2 on the
regular lattice.
"""

from fractions import Fraction

from subdiv_jax.rules.parameterisation import TRIANGLE
from subdiv_jax.rules._cosines import CosineSum, Weight
from subdiv_jax.rules._lattice import polynomial_mask
from subdiv_jax.rules.sharpness import (
    EdgeMask,
    VertexMask,
    VertexRule,
    corner_vertex_mask,
    crease_edge_mask,
    crease_vertex_mask,
)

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

_DIRECTIONS = ((1, 0), (1, 1), (0, 1), (-1, 0), (-1, -1), (0, -1))  # counter-clockwise on the lattice
PHANTOM_STENCILS: tuple[dict[tuple[int, int], Fraction], ...] = tuple(
    {a: Fraction(1), b: Fraction(1), (a[0] + b[0], a[1] + b[1]): Fraction(-1)}
    for a, b in zip(_DIRECTIONS, _DIRECTIONS[1:] + _DIRECTIONS[:1])
)
"""A lattice point p beyond a boundary (or an infinitely sharp crease) as offsets from p: the phantom
``P = B_i + B_j - I`` across the boundary edge (B_i, B_j) of the triangle (B_i, B_j, I) (OpenSubdiv's
regular boundary patches, ``far/patchBasis.cpp``). With them the quartic box spline reproduces the crease
rule, so regular boundary faces have closed forms."""


def beta(valence: int, minimum: int = 3) -> Weight:
    """Loop's neighbour weight beta(K) for a vertex of valence K (exact, possibly irrational).

    OpenSubdiv also applies it at interior vertices of valence 2 (``minimum=2``): beta(2) = 39/128.
    """
    if valence < minimum:
        raise ValueError(f"valence must be >= {minimum}, got {valence}")
    value = CosineSum.of(valence, {0: Fraction(29, 64), 1: Fraction(-3, 16), 2: Fraction(-1, 32)}) / valence
    rational = value.rational_value()
    return value if rational is None else rational


def vertex_weights(valence: int, minimum: int = 3) -> tuple[Weight, Weight]:
    """(weight of the vertex itself, weight of each of its K neighbours)."""
    b = beta(valence, minimum)
    return 1 - valence * b, b


def vertex_mask(rule: VertexRule, edges: int, faces: int, crease_ends: tuple[int, int] | None = None) -> VertexMask:
    """The vertex-vertex mask of one rule (no face weights: Loop has no face points).

    Smooth and dart: ``1 - K beta(K)``, beta per neighbour (an interior vertex,
    ``edges == faces == K``); crease: 3/4 and 1/8 at the two ``crease_ends``;
    corner: 1.
    """
    return smooth_or_sharp_vertex_mask(vertex_weights, rule, edges, faces, crease_ends)


def smooth_or_sharp_vertex_mask(weights, rule: VertexRule, edges: int, faces: int, crease_ends=None) -> VertexMask:
    """:func:`vertex_mask` with the smooth rule's ``weights(K, minimum)`` (Loop's or Warren's beta)."""
    if rule in (VertexRule.SMOOTH, VertexRule.DART):
        if edges != faces:
            raise ValueError(f"the smooth rule needs an interior vertex; this one has {edges} edges and {faces} faces")
        own, neighbour = weights(edges, 2)
        return VertexMask(own, (neighbour,) * edges, (Fraction(0),) * faces)
    if rule is VertexRule.CREASE:
        return crease_vertex_mask(edges, faces, crease_ends)
    return corner_vertex_mask(edges, faces)


def edge_mask(rule: VertexRule, face_sizes: tuple[int, ...], triangles=None) -> EdgeMask:
    """The edge-vertex mask (face weights: the vertex of each face opposite the edge).

    Smooth: 3/8 each end, 1/8 each opposite vertex (``1/(4n)`` with n != 2
    faces, as OpenSubdiv); crease: 1/2, 1/2. ``triangles`` is Catmull-Clark's
    option and ignored.
    """
    n = len(face_sizes)
    if rule is not VertexRule.SMOOTH:
        return crease_edge_mask(n)
    return EdgeMask(EDGE_END, (EDGE_OPPOSITE,) * 2 if n == 2 else (Fraction(1, 4 * n),) * n)
