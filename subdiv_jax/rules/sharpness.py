"""Sharp features of a cage and the options that govern them (OpenSubdiv's Sdc semantics).

Sources: OpenSubdiv ``opensubdiv/sdc/options.h`` (the options and their
defaults), ``opensubdiv/sdc/crease.h`` (sharpness values: smooth ``s <= 0``,
infinitely sharp ``s >= 10``, semi-sharp in between).

Sharpness values are exact rationals: a decimal ``2.6`` in a file is ``13/5``.
Edge keys are vertex pairs ``(min, max)`` of the cage's numbering; only
positive sharpness is stored (a zero entry means smooth and is dropped).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from fractions import Fraction
from types import MappingProxyType
from typing import Mapping

__all__ = [
    "BoundaryInterpolation",
    "CreaseMethod",
    "TriangleSubdivision",
    "SubdivisionOptions",
    "SharpFeatures",
    "INFINITELY_SHARP",
    "NO_FEATURES",
]

INFINITELY_SHARP = Fraction(10)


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
    """

    edges: Mapping[tuple[int, int], Fraction] = field(default_factory=dict)
    vertices: Mapping[int, Fraction] = field(default_factory=dict)
    holes: frozenset[int] = frozenset()
    options: SubdivisionOptions = SubdivisionOptions()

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

    def edge(self, a: int, b: int) -> Fraction:
        """Sharpness of the edge (a, b); 0 where smooth."""
        return self.edges.get((min(a, b), max(a, b)), Fraction(0))

    def vertex(self, v: int) -> Fraction:
        """Sharpness of the vertex v; 0 where smooth."""
        return self.vertices.get(v, Fraction(0))

    @property
    def tagged(self) -> bool:
        """Whether any sharpness or hole is set (the options alone are not a feature)."""
        return bool(self.edges or self.vertices or self.holes)


NO_FEATURES = SharpFeatures()
