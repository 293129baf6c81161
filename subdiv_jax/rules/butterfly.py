"""Modified Butterfly subdivision (D. Zorin, P. Schroeder, W. Sweldens,
"Interpolating subdivision for meshes with arbitrary topology", SIGGRAPH 1996).

Rules (triangles only; Zorin, Schroeder, Sweldens 1996, Sec. 4): vertices
stay. An edge whose ends both have valence 6 uses the regular stencil below.
An edge with one end of valence K != 6 and the other of valence 6 takes 3/4
from the K-valent end v and ``s_j`` from its neighbours ``e_j`` (e_0 the
other end, j counted around v): K = 3: s = (5/12, -1/12, -1/12); K = 4:
s = (3/8, 0, -1/8, 0); K >= 5: ``s_j = (1/4 + cos(2 pi j/K) + cos(4 pi j/K)/2)/K``.
An edge with both ends extraordinary takes the average of the two stencils.

Regular part: the Butterfly scheme of Dyn, Levin and Gregory (1990) with
w = 1/16: the new point on an edge takes 1/2 from each end, 1/8 from the two
opposite vertices and -1/16 from the four wing vertices. Interpolatory;
reproduces cubic polynomials; C^1 on the regular lattice.

Open meshes (our choice, following OpenMesh's
``ModifiedButterflyT::compute_midpoint``,
``OpenMesh/Tools/Subdivider/Uniform/ModifiedButterFlyT.hh``; Zorin's own
boundary stencils, in his thesis and the SIGGRAPH 2000 course notes, were not
available to us). Vertices stay. A boundary edge (a0, a1) takes the
four-point rule along the boundary polygon, ``9/16 (a0 + a1) - 1/16 (b0 +
b1)`` with b0, b1 the other boundary neighbours of a0 and a1
(:data:`BOUNDARY_FOUR_POINT`): the boundary limit curve is the four-point
curve of the boundary polygon. An interior edge uses the one-sided stencils
above of those of its ends that are interior and of valence K != 6 (the
average of two); where there is none (both ends regular, or an end on the
boundary and the other of valence 6 or on the boundary; the valence of a
boundary vertex never matters) the regular 8-point stencil, a wing that lies
outside the mesh (across a boundary edge (p, q) from r) replaced by its
reflection p + q - r (:func:`interior_edge_stencils`). OpenMesh computes in
floats what these rules give exactly; the tests compare against it.
Consequence (checked exactly in the tests): on the half-plane lattice the
boundary rows reproduce cubics, the interior edges at the boundary only
polynomials of degree 1 (y^2 and xy fail, y the lattice coordinate off the
boundary: a reflected wing is a linear extrapolation); the rest cubics.

Evaluation: ``Surface`` of an open cage is exact with these rules
(:mod:`subdiv_jax.exact.interpolatory_boundary`: boundary sectors of any
number of faces and the half-plane, no phantom points). There are no rules
for sharp features: creases, corners and holes are refused, not treated as
boundaries.
"""

from fractions import Fraction
from functools import lru_cache

from subdiv_jax.rules.parameterisation import TRIANGLE
from subdiv_jax.rules._cosines import CosineSum, Weight, cosine
from subdiv_jax.rules._lattice import interpolatory_triangle_mask

NAME = "butterfly"
LATTICE = TRIANGLE
ARITY = 2
REGULAR_SMOOTHNESS = 1
# Edge stencils next to an extraordinary vertex change too, so every vertex of a face's
# support must be regular for the face to be regular.
VALENCE_ONLY_IN_VERTEX_RULE = False

# Weights of coarse points relative to the edge (0,0)-(1,0) on the lattice
# with triangles {(0,0), (1,0), (1,1)} and {(0,0), (1,0), (0,-1)}.
_EDGE_STENCIL = {
    (0, 0): Fraction(1, 2),
    (1, 0): Fraction(1, 2),
    (1, 1): Fraction(1, 8),
    (0, -1): Fraction(1, 8),
    (0, 1): Fraction(-1, 16),
    (2, 1): Fraction(-1, 16),
    (-1, -1): Fraction(-1, 16),
    (1, -1): Fraction(-1, 16),
}


def regular_mask() -> dict[tuple[int, int], Fraction]:
    """The Butterfly mask ``s_(i, j)`` on the three-direction lattice."""
    return interpolatory_triangle_mask(_EDGE_STENCIL)


REGULAR_END = Fraction(1, 2)
REGULAR_OPPOSITE = Fraction(1, 8)
REGULAR_WING = Fraction(-1, 16)
EXTRAORDINARY_CENTRE = Fraction(3, 4)
# Boundary edge (a0, a1): weights of (b0, a0, a1, b1) along the boundary polygon.
BOUNDARY_FOUR_POINT = (Fraction(-1, 16), Fraction(9, 16), Fraction(9, 16), Fraction(-1, 16))
# A wing outside the mesh, across the boundary edge (p, q) from r: p + q - r, as weights of (p, q, r).
REFLECTED_WING = (Fraction(1), Fraction(1), Fraction(-1))


def interior_edge_stencils(ends: tuple[tuple[bool, int], tuple[bool, int]]) -> tuple[int, ...]:
    """Which ends' one-sided stencils an interior edge takes (OpenMesh's ``compute_midpoint``).

    ``ends``: ``(on_boundary, valence)`` of the edge's two ends (the valence is only read for
    interior vertices). Returns the indices (0, 1) of the ends that are interior and of valence
    K != 6, whose stencils :func:`extraordinary_weights` are averaged; an empty tuple means the
    regular 8-point stencil, with :data:`REFLECTED_WING` for wings outside the mesh.
    """
    return tuple(i for i, (boundary, valence) in enumerate(ends) if not boundary and valence != 6)


@lru_cache(maxsize=None)
def extraordinary_weights(valence: int) -> tuple[Weight, ...]:
    """``s_0 .. s_{K-1}`` of the stencil of an edge at a vertex of valence K (s_0: the edge's other end)."""
    if valence < 3:
        raise ValueError(f"valence must be >= 3, got {valence}")
    if valence == 3:
        return (Fraction(5, 12), Fraction(-1, 12), Fraction(-1, 12))
    if valence == 4:
        return (Fraction(3, 8), Fraction(0), Fraction(-1, 8), Fraction(0))
    weights: list[Weight] = []
    for j in range(valence):
        value = (CosineSum.of(valence, {0: Fraction(1, 4)}) + cosine(j, valence) + cosine(2 * j, valence) / 2) / valence
        rational = value.rational_value()
        weights.append(value if rational is None else rational)
    return tuple(weights)
