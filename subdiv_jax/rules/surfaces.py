"""Surface schemes as objects: a name is resolved once, where a user calls in, into a :class:`SurfaceScheme`.

Each scheme's masks live in its rules module (``rules/loop.py`` ...); the
object adds what the rest of the library asks of a scheme: its split
(:class:`~subdiv_jax.rules.parameterisation.Lattice`), the smoothness of its
regular part, which vertices' valences its stencils depend on, and how far its
stencils reach (support and EV-disk rings).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Union

from subdiv_jax.rules import bilinear, butterfly, catmull_clark, kobbelt, loop, loop_warren
from subdiv_jax.rules.parameterisation import Lattice

__all__ = ["SurfaceScheme", "SURFACE_SCHEMES", "SHARP_SCHEMES", "surface_scheme", "SchemeLike"]


@dataclass(frozen=True, eq=False, repr=False)
class SurfaceScheme:
    """One surface scheme (one instance per name: compare with ``is``, hash by identity).

    Attributes:
        name: the name of conventions.md (``loop``, ``catmull-clark``, ...).
        rules: the rules module with the scheme's masks.
        lattice: the split and parameterisation of its faces.
        arity: the dilation of one step (2 for every scheme here).
        regular_smoothness: k such that the regular part is C^k.
        valence_only_in_vertex_rule: only a vertex's own vertex point depends on its valence, so a
            face with regular corners is regular whatever lies further out.
        support_rings: face rings around a regular face that its limit depends on.
        disk_rings: rings of the EV disk the tables refine (enough for every stencil to close).
        quad_net_first: a cage with non-quads is first split into a quad net (bilinear step) before
            the scheme's own rules apply (Kobbelt's rules need a quad net).
        sharp_features: OpenSubdiv's rules for creases, corners and holes apply (``refine``), and its
            boundary, crease and corner sectors are tabulated (``Surface`` of open and sharp cages).
        boundary_rules: the scheme has boundary rules of its own but none for sharp features (the
            interpolatory schemes): open cages are tabulated through boundary sectors and the half-plane
            (:mod:`subdiv_jax.exact.interpolatory_boundary`); creases, corners and holes are refused.
    """

    name: str
    rules: ModuleType
    lattice: Lattice
    arity: int
    regular_smoothness: int
    valence_only_in_vertex_rule: bool
    support_rings: int
    disk_rings: int
    quad_net_first: bool = False
    sharp_features: bool = False
    boundary_rules: bool = False

    def __repr__(self) -> str:
        return f"SurfaceScheme({self.name!r})"

    def __str__(self) -> str:
        return self.name

    def __reduce__(self):  # one instance per scheme, also across pickling
        return (surface_scheme, (self.name,))

    @property
    def face_size(self) -> int:
        """Vertices per face of the scheme's own split (other faces are split first, quad schemes only)."""
        return self.lattice.face_size

    @property
    def regular_valence(self) -> int:
        return self.lattice.regular_valence


def _scheme(rules: ModuleType, support_rings: int, disk_rings: int, quad_net_first: bool = False,
            sharp_features: bool = False, boundary_rules: bool = False) -> SurfaceScheme:
    return SurfaceScheme(rules.NAME, rules, rules.LATTICE, rules.ARITY, rules.REGULAR_SMOOTHNESS, rules.VALENCE_ONLY_IN_VERTEX_RULE,
                         support_rings, disk_rings, quad_net_first, sharp_features, boundary_rules)


SURFACE_SCHEMES: dict[str, SurfaceScheme] = {
    s.name: s
    for s in (
        _scheme(loop, support_rings=2, disk_rings=7, sharp_features=True),
        _scheme(loop_warren, support_rings=2, disk_rings=7, sharp_features=True),
        _scheme(catmull_clark, support_rings=2, disk_rings=6, sharp_features=True),
        _scheme(butterfly, support_rings=4, disk_rings=10, boundary_rules=True),
        _scheme(kobbelt, support_rings=4, disk_rings=10, quad_net_first=True, boundary_rules=True),
        _scheme(bilinear, support_rings=1, disk_rings=4, sharp_features=True),
    )
}
SHARP_SCHEMES: tuple[str, ...] = tuple(name for name, s in SURFACE_SCHEMES.items() if s.sharp_features)

SchemeLike = Union[str, SurfaceScheme]


def surface_scheme(scheme: SchemeLike) -> SurfaceScheme:
    """The scheme object of a name (see conventions.md); a scheme object is returned as it is."""
    if isinstance(scheme, SurfaceScheme):
        return scheme
    try:
        return SURFACE_SCHEMES[scheme]
    except (KeyError, TypeError):
        raise ValueError(f"unknown surface scheme {scheme!r}; known: {', '.join(SURFACE_SCHEMES)}") from None
