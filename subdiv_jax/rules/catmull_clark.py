"""Catmull-Clark subdivision (E. Catmull, J. Clark, "Recursively generated
B-spline surfaces on arbitrary topological meshes", CAD 10(6), 1978).

Rules (any polygons): a face point is the centroid of its face; an edge
point is ``(v + w + f1 + f2) / 4`` with the face points of the two faces; a
vertex of valence K moves to ``(K - 2)/K v + 1/K^2 sum e_j + 1/K^2 sum f_j``
(neighbours e_j, face points f_j of its K faces). Non-quads become quads
after one step, so only quads remain from the second step on.

Sharp features (OpenSubdiv ``sdc/catmarkScheme.h``): :func:`vertex_mask` and
:func:`edge_mask` give the mask of each rule; crease and corner masks, and
the blends of semi-sharp transitions, are shared with Loop in
:mod:`subdiv_jax.rules.sharpness`. With ``TriangleSubdivision.SMOOTH`` a
smooth edge next to a triangle weights that triangle's face point 0.470
(OpenSubdiv's float constant, read as exactly 47/100) instead of 1/4.

Regular part: the bicubic tensor-product B-spline, mask ``b_i b_j`` with
``b = (1, 4, 6, 4, 1) / 8`` on indices -2..2. C^2 on the regular lattice.
"""

from fractions import Fraction

from subdiv_jax.rules.parameterisation import QUAD
from subdiv_jax.rules._lattice import tensor_mask
from subdiv_jax.rules.sharpness import (
    EdgeMask,
    TriangleSubdivision,
    VertexMask,
    VertexRule,
    corner_vertex_mask,
    crease_edge_mask,
    crease_vertex_mask,
)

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

PHANTOM_STENCILS: tuple[dict[tuple[int, int], Fraction], ...] = tuple(
    {(dx, dy): Fraction(2), (2 * dx, 2 * dy): Fraction(-1)} for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1))
)
"""A lattice point p beyond a boundary (or an infinitely sharp crease) as offsets from p: the phantom row
``P_0j = 2 P_1j - P_2j`` of OpenSubdiv's regular boundary patches (``far/patchBasis.cpp``); applied twice at a
corner it gives ``P_00 = 4 P_11 - 2 P_12 - 2 P_21 + P_22``. With them the bicubic B-spline reproduces the
crease and corner rules, so regular boundary faces have closed forms."""


SMOOTH_TRIANGLE_FACE = Fraction(47, 100)
"""TRI_SUB_SMOOTH's face weight of a triangle next to a smooth edge (``CATMARK_SMOOTH_TRI_EDGE_WEIGHT``)."""


def vertex_weights(valence: int, minimum: int = 3) -> tuple[Fraction, Fraction, Fraction]:
    """(weight of the vertex, of each neighbour, of each incident face point) of the smooth rule.

    OpenSubdiv also applies it at interior vertices of valence 2 (``minimum=2``), where the vertex weighs 0.
    """
    if valence < minimum:
        raise ValueError(f"valence must be >= {minimum}, got {valence}")
    k = Fraction(valence)
    return (k - 2) / k, 1 / k**2, 1 / k**2


def vertex_mask(rule: VertexRule, edges: int, faces: int, crease_ends: tuple[int, int] | None = None) -> VertexMask:
    """The vertex-vertex mask of one rule at a vertex with ``edges`` incident edges and ``faces`` faces.

    Smooth and dart: ``(K - 2)/K``, ``1/K^2`` per neighbour and per face point
    (an interior vertex: ``edges == faces == K``); crease: 3/4 and 1/8 at the
    two ``crease_ends`` (indices into the edges); corner: 1.
    """
    if rule in (VertexRule.SMOOTH, VertexRule.DART):
        if edges != faces:
            raise ValueError(f"the smooth rule needs an interior vertex; this one has {edges} edges and {faces} faces")
        own, neighbour, face = vertex_weights(edges, minimum=2)
        return VertexMask(own, (neighbour,) * edges, (face,) * faces)
    if rule is VertexRule.CREASE:
        return crease_vertex_mask(edges, faces, crease_ends)
    return corner_vertex_mask(edges, faces)


def edge_mask(
    rule: VertexRule, face_sizes: tuple[int, ...], triangles: TriangleSubdivision = TriangleSubdivision.CATMARK
) -> EdgeMask:
    """The edge-vertex mask of an edge with faces of the given sizes (weights of the face points).

    Smooth: 1/4 each end, 1/4 each face point (``1/(2n)`` with n != 2 faces, as
    OpenSubdiv); with ``TriangleSubdivision.SMOOTH`` and a triangle among the two
    faces, ``f_i = 47/100`` for a triangle and 1/4 otherwise, both face points
    ``(f_0 + f_1)/2`` and each end ``(1 - (f_0 + f_1))/2``. Crease: 1/2, 1/2.
    """
    n = len(face_sizes)
    if rule is not VertexRule.SMOOTH:
        return crease_edge_mask(n)
    if n == 2 and triangles is TriangleSubdivision.SMOOTH and 3 in face_sizes:
        f0, f1 = (SMOOTH_TRIANGLE_FACE if size == 3 else EDGE_FACE for size in face_sizes)
        face = (f0 + f1) / 2
        return EdgeMask((1 - 2 * face) / 2, (face, face))
    return EdgeMask(EDGE_END, (EDGE_FACE,) * 2 if n == 2 else (Fraction(1, 2 * n),) * n)
