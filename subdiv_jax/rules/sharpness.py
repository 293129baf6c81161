"""Sharp features of a cage and the options that govern them (OpenSubdiv's Sdc semantics).

Sources: OpenSubdiv ``opensubdiv/sdc/options.h`` (the options and their
defaults), ``opensubdiv/sdc/crease.h`` (sharpness values: smooth ``s <= 0``,
infinitely sharp ``s >= 10``, semi-sharp in between).

Also the scheme-independent rules of those features (``sdc/crease.cpp``,
``sdc/scheme.h``): the vertex rule, the decay of sharpness per level
(uniform or Chaikin), the transition fraction, the crease and corner masks
(the same for Catmull-Clark and Loop) and the blends of a semi-sharp
feature's masks, written against a neighbourhood (:class:`VertexMask`,
:class:`EdgeMask`) so that the exact engine applies them generically; each
scheme's rules module gives its own masks per :class:`VertexRule`.

Sharpness values are exact rationals: a decimal ``2.6`` in a file is ``13/5``.
Edge keys are vertex pairs ``(min, max)`` of the cage's numbering; only
positive sharpness is stored (a zero entry means smooth and is dropped).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from fractions import Fraction
from types import MappingProxyType
from typing import Callable, Mapping, Sequence

__all__ = [
    "BoundaryInterpolation",
    "CreaseMethod",
    "TriangleSubdivision",
    "SubdivisionOptions",
    "SharpFeatures",
    "INFINITELY_SHARP",
    "NO_FEATURES",
    "VertexRule",
    "VertexMask",
    "EdgeMask",
    "is_sharp",
    "is_infinite",
    "is_semi_sharp",
    "decay",
    "child_edge_sharpness",
    "vertex_rule",
    "crease_ends",
    "transition_fraction",
    "corner_vertex_mask",
    "crease_vertex_mask",
    "crease_edge_mask",
    "vertex_vertex_mask",
    "edge_vertex_mask",
]

INFINITELY_SHARP = Fraction(10)
_SMOOTH = Fraction(0)  # one shared zero: most lookups miss, and a Fraction is slow to make


class BoundaryInterpolation(enum.Enum):
    """How boundary vertices behave (``t interpolateboundary`` values 0, 1, 2)."""

    NONE = 0
    EDGE_AND_CORNER = 1
    EDGE_ONLY = 2


class CreaseMethod(enum.Enum):
    """How semi-sharp edge sharpness decays per level (``t creasemethod normal|chaikin``)."""

    UNIFORM = "normal"
    CHAIKIN = "chaikin"


class TriangleSubdivision(enum.Enum):
    """Catmull-Clark's face-point weights next to triangles (``t smoothtriangles catmark|smooth``)."""

    CATMARK = "catmark"
    SMOOTH = "smooth"


@dataclass(frozen=True)
class SubdivisionOptions:
    """The options of a cage's sharp features; defaults are those of OpenSubdiv's regression shapes."""

    boundary: BoundaryInterpolation = BoundaryInterpolation.EDGE_ONLY
    crease_method: CreaseMethod = CreaseMethod.UNIFORM
    triangles: TriangleSubdivision = TriangleSubdivision.CATMARK


def _frozen(mapping: Mapping) -> Mapping:
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True, eq=False)
class SharpFeatures:
    """Edge and vertex sharpness, hole faces and options of one mesh.

    Attributes:
        edges: ``{(a, b): s}`` with ``a < b`` and ``s > 0`` (Fractions).
        vertices: ``{v: s}`` with ``s > 0`` (Fractions).
        holes: indices of faces that have no surface.
        options: boundary interpolation, crease method, triangle subdivision.
        sharpened: whether the base level's implicit sharpening (boundary and non-manifold edges,
            corners, non-manifold vertices, the holes of ``BoundaryInterpolation.NONE``) is already in
            ``edges``, ``vertices`` and ``holes``: true for the features of a refined level, which
            OpenSubdiv does not sharpen again (``prepareComponentTagsAndSharpness`` runs on level 0).
    """

    edges: Mapping[tuple[int, int], Fraction] = field(default_factory=dict)
    vertices: Mapping[int, Fraction] = field(default_factory=dict)
    holes: frozenset[int] = frozenset()
    options: SubdivisionOptions = SubdivisionOptions()
    sharpened: bool = False

    def __post_init__(self):
        edges = {}
        for (a, b), s in self.edges.items():
            s = Fraction(s)
            if s > 0:
                edges[(min(a, b), max(a, b))] = min(s, INFINITELY_SHARP)
        vertices = {int(v): min(Fraction(s), INFINITELY_SHARP) for v, s in self.vertices.items() if Fraction(s) > 0}
        object.__setattr__(self, "edges", _frozen(edges))
        object.__setattr__(self, "vertices", _frozen(vertices))
        object.__setattr__(self, "holes", frozenset(int(f) for f in self.holes))

    def _key(self) -> tuple:
        return (frozenset(self.edges.items()), frozenset(self.vertices.items()), self.holes, self.options, self.sharpened)

    def __eq__(self, other) -> bool:
        """The same sharpness (exactly), holes, options and sharpening."""
        return self._key() == other._key() if isinstance(other, SharpFeatures) else NotImplemented

    def __hash__(self) -> int:
        return hash(self._key())

    def edge(self, a: int, b: int) -> Fraction:
        """Sharpness of the edge (a, b); 0 where smooth."""
        return self.edges.get((min(a, b), max(a, b)), _SMOOTH)

    def vertex(self, v: int) -> Fraction:
        """Sharpness of the vertex v; 0 where smooth."""
        return self.vertices.get(v, _SMOOTH)

    @property
    def tagged(self) -> bool:
        """Whether any sharpness or hole is set (the options alone are not a feature)."""
        return bool(self.edges or self.vertices or self.holes)


NO_FEATURES = SharpFeatures()


# ---------------------------------------------------------------------------
# Scheme-independent Sdc rules: decay of sharpness, vertex rules, transitions.
# ---------------------------------------------------------------------------


class VertexRule(enum.Enum):
    """``Sdc::Crease::Rule``: which mask a vertex-vertex gets (a dart uses the smooth mask)."""

    SMOOTH = "smooth"
    DART = "dart"
    CREASE = "crease"
    CORNER = "corner"


def is_sharp(s: Fraction) -> bool:
    """``Crease::IsSharp``: any positive sharpness."""
    return s > 0


def is_infinite(s: Fraction) -> bool:
    """``Crease::IsInfinite``: ``s >= 10``."""
    return s >= INFINITELY_SHARP


def is_semi_sharp(s: Fraction) -> bool:
    """``Crease::IsSemiSharp``: ``0 < s < 10``."""
    return 0 < s < INFINITELY_SHARP


def decay(s: Fraction) -> Fraction:
    """Uniform decay of one level (``Crease::decrementSharpness``): ``s - 1`` above 1, else 0; infinite stays.

    Used for every vertex sharpness and, with ``CreaseMethod.UNIFORM``, every edge.
    """
    if s <= 0:
        return Fraction(0)
    if is_infinite(s):
        return INFINITELY_SHARP
    return s - 1 if s > 1 else Fraction(0)


def child_edge_sharpness(s: Fraction, around_vertex: Sequence[Fraction], method: CreaseMethod) -> Fraction:
    """Sharpness of the child of an edge of sharpness ``s`` at its end vertex v.

    ``around_vertex`` holds the sharpness of every edge at v, this one included.
    Uniform: :func:`decay`. Chaikin (``Crease::SubdivideEdgeSharpnessAtVertex``,
    OpenSubdiv ``sdc/crease.cpp``): with ``n >= 2`` semi-sharp edges at v of
    sum S, ``s' = 3/4 s + 1/4 (S - s)/(n - 1) - 1`` clamped at 0; with one,
    ``s - 1``. Infinitely sharp edges stay infinite and are left out of the average.
    """
    if method is CreaseMethod.UNIFORM or len(around_vertex) < 2:
        return decay(s)
    if s <= 0:
        return Fraction(0)
    if is_infinite(s):
        return INFINITELY_SHARP
    semi = [t for t in around_vertex if is_semi_sharp(t)]
    if len(semi) > 1:
        s = Fraction(3, 4) * s + Fraction(1, 4) * (sum(semi) - s) / (len(semi) - 1)
    s -= 1
    return s if s > 0 else Fraction(0)


def vertex_rule(vertex_sharpness: Fraction, sharp_edges: int) -> VertexRule:
    """``Crease::DetermineVertexVertexRule``: a sharp vertex is a corner; else by the count of sharp edges.

    0 sharp edges: smooth, 1: dart, 2: crease, more: corner (boundary edges
    count, being infinitely sharp).
    """
    if is_sharp(vertex_sharpness) or sharp_edges > 2:
        return VertexRule.CORNER
    return (VertexRule.SMOOTH, VertexRule.DART, VertexRule.CREASE)[sharp_edges]


def crease_ends(edge_sharpness: Sequence[Fraction]) -> tuple[int, int]:
    """``Crease::GetSharpEdgePairOfCrease``: the first and the last sharp edge of a crease vertex."""
    sharp = [i for i, s in enumerate(edge_sharpness) if is_sharp(s)]
    return sharp[0], sharp[-1]


def transition_fraction(
    vertex_sharpness: Fraction,
    child_vertex_sharpness: Fraction,
    edge_sharpness: Sequence[Fraction],
    child_edges: Sequence[Fraction],
    method: CreaseMethod,
) -> Fraction:
    """The weight t of the parent's mask when a vertex's rule changes (``Crease::ComputeFractionalWeightAtVertex``).

    The average of the sharpness values that decay to 0 this level: the
    vertex's own if it does, and of its edges those with ``0 < s <= 1``
    (uniform) or those sharp in the parent and smooth in the child (Chaikin);
    clamped to at most 1. The vertex then moves by ``t mask(parent rule) +
    (1 - t) mask(child rule)`` (``Scheme::ComputeVertexVertexMask``, ``sdc/scheme.h``).
    """
    decayed = []
    if is_sharp(vertex_sharpness) and not is_sharp(child_vertex_sharpness):
        decayed.append(vertex_sharpness)
    for s, child in zip(edge_sharpness, child_edges):
        if is_sharp(s) and ((s <= 1) if method is CreaseMethod.UNIFORM else not is_sharp(child)):
            decayed.append(s)
    if not decayed:
        return Fraction(0)
    return min(sum(decayed) / len(decayed), Fraction(1))


@dataclass(frozen=True)
class VertexMask:
    """A vertex-vertex mask over a vertex's neighbourhood (OpenSubdiv's mask layout).

    Attributes:
        vertex: weight of the vertex itself.
        edges: weight of the far end of each incident edge, in the caller's edge order.
        faces: weight of each incident face (Catmull-Clark: of its face point), in the caller's face order.
    Weights are Fractions or cosine sums (Loop's beta).
    """

    vertex: object
    edges: tuple
    faces: tuple


@dataclass(frozen=True)
class EdgeMask:
    """An edge-vertex mask: ``ends`` for each end point, ``faces`` for each incident face
    (Catmull-Clark: its face point; Loop: its vertex opposite the edge)."""

    ends: object
    faces: tuple


def corner_vertex_mask(valence: int, faces: int) -> VertexMask:
    """The corner rule: the vertex stays (``Scheme::assignCornerMaskForVertex``)."""
    return VertexMask(Fraction(1), (Fraction(0),) * valence, (Fraction(0),) * faces)


def crease_vertex_mask(valence: int, faces: int, ends: tuple[int, int]) -> VertexMask:
    """The crease rule of Catmull-Clark and Loop alike: 3/4 the vertex, 1/8 each of its two crease neighbours
    (``assignCreaseMaskForVertex`` in ``sdc/catmarkScheme.h`` and ``sdc/loopScheme.h``)."""
    edges = [Fraction(0)] * valence
    for i in ends:
        edges[i] = Fraction(1, 8)
    return VertexMask(Fraction(3, 4), tuple(edges), (Fraction(0),) * faces)


CREASE_EDGE_END = Fraction(1, 2)
"""The crease edge rule: the midpoint (``Scheme::assignCreaseMaskForEdge``)."""


def crease_edge_mask(faces: int) -> EdgeMask:
    """The crease edge rule: 1/2, 1/2 at the ends, nothing from the faces."""
    return EdgeMask(CREASE_EDGE_END, (Fraction(0),) * faces)


def _blend(a, b, t: Fraction):
    return t * a + (1 - t) * b if t not in (0, 1) else (a if t == 1 else b)


def vertex_vertex_mask(
    mask: Callable[[VertexRule, tuple[int, int] | None], VertexMask],
    vertex_sharpness: Fraction,
    edge_sharpness: Sequence[Fraction],
    method: CreaseMethod,
    child_vertex_sharpness: Fraction | None = None,
    child_edges: Sequence[Fraction] | None = None,
) -> VertexMask:
    """``Scheme::ComputeVertexVertexMask`` (``sdc/scheme.h``) with the rules of parent and child determined here.

    ``mask(rule, crease_ends)`` is the scheme's mask for one rule (its
    ``vertex_mask``). The parent rule P comes from the given sharpness, the
    child rule C from the decayed values (computed here unless given). P smooth
    or dart: the smooth mask. P = C: mask(P). Otherwise
    ``t mask(P) + (1 - t) mask(C)`` with t = :func:`transition_fraction`.
    """
    parent = vertex_rule(vertex_sharpness, sum(map(is_sharp, edge_sharpness)))
    if parent in (VertexRule.SMOOTH, VertexRule.DART):
        return mask(parent, None)
    parent_mask = mask(parent, crease_ends(edge_sharpness) if parent is VertexRule.CREASE else None)
    if child_vertex_sharpness is None:
        child_vertex_sharpness = decay(vertex_sharpness)
    if child_edges is None:
        child_edges = [child_edge_sharpness(s, edge_sharpness, method) for s in edge_sharpness]
    child = vertex_rule(child_vertex_sharpness, sum(map(is_sharp, child_edges)))
    if child is parent:
        return parent_mask
    child_mask = mask(child, crease_ends(child_edges) if child is VertexRule.CREASE else None)
    t = transition_fraction(vertex_sharpness, child_vertex_sharpness, edge_sharpness, child_edges, method)
    return VertexMask(
        _blend(parent_mask.vertex, child_mask.vertex, t),
        tuple(_blend(p, c, t) for p, c in zip(parent_mask.edges, child_mask.edges)),
        tuple(_blend(p, c, t) for p, c in zip(parent_mask.faces, child_mask.faces)),
    )


def edge_vertex_mask(mask: Callable[[VertexRule], EdgeMask], sharpness: Fraction, child_rule: VertexRule) -> EdgeMask:
    """``Scheme::ComputeEdgeVertexMask`` (``sdc/scheme.h``) with the rules OpenSubdiv's PrimvarRefiner passes.

    ``mask(rule)`` is the scheme's edge mask (SMOOTH or CREASE). The parent
    rule is crease iff ``sharpness > 0``; ``child_rule`` is the rule of the new
    edge vertex (from its two child edges: 2 sharp crease, 1 dart, 0 smooth).
    Smooth parent: the smooth mask; crease child: the crease mask; otherwise
    the smooth mask with the ends moved towards the midpoint,
    ``ends = s/2 + (1 - s) smooth_end`` and faces scaled by ``1 - s``, using s
    itself, not clamped (``far/primvarRefiner.h`` passes both rules, so a
    Chaikin edge with ``s > 1`` whose children both decay extrapolates).
    """
    if sharpness <= 0:
        return mask(VertexRule.SMOOTH)
    if child_rule is VertexRule.CREASE:
        return mask(VertexRule.CREASE)
    smooth = mask(VertexRule.SMOOTH)
    s = sharpness
    return EdgeMask(s * CREASE_EDGE_END + (1 - s) * smooth.ends, tuple((1 - s) * w for w in smooth.faces))
