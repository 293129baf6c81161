"""Exact one-step mesh refinement driven by the scheme rules.

``refine(mesh, scheme)`` returns the refined connectivity and the exact
sparse matrix A with ``P_fine = A P_coarse``: one row per fine vertex, a dict
``{coarse vertex: weight}``. Weights are Fractions, or elements of
Q(cos 2 pi / K) where a rule uses cosines (Loop's beta(K), the modified
Butterfly's K >= 5 stencils). Fine vertices: the vertex points first (same
indices), then one edge point per coarse edge (in ``mesh.edges`` order),
then, for quad schemes, one face point per coarse face.

Child faces keep a fixed order that the evaluation relies on: triangle
``(a, b, c)`` -> ``(a, ab, ca), (ab, b, bc), (ca, bc, c), (bc, ca, ab)``;
a k-gon ``(v_0 .. v_{k-1})`` -> ``(v_c, e_c, F, e_{c-1})`` for c = 0 .. k-1
(e_c the edge point of edge (v_c, v_{c+1}), F the face point), as in
conventions.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Callable, Collection, Union

from subdiv_jax.exact._rationals import fraction
from subdiv_jax.exact.fields import FieldElement, _as_fmpq, field
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.rules import bilinear, butterfly, catmull_clark, kobbelt, loop, loop_warren
from subdiv_jax.rules._cosines import CosineSum
from subdiv_jax.rules.parameterisation import Lattice
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme

__all__ = ["Refinement", "refine", "exact_weight"]

Exact = Union[Fraction, FieldElement]
Row = dict[int, Exact]


def exact_weight(weight) -> Exact:
    """A rule's weight as an exact number: Fractions stay, cosine sums go to Q(cos 2pi/K)."""
    if isinstance(weight, CosineSum):
        k = field(weight.period)
        value = k.zero
        for m, a in weight.terms:
            value = value + k.cos(m) * a
        return value.as_fraction() if value.is_rational() else value
    return Fraction(weight)


@dataclass(frozen=True, eq=False)
class Refinement:
    """One refinement step: fine mesh, exact rows, and where each fine vertex came from.

    Attributes:
        coarse: the coarse mesh.
        mesh: the fine mesh.
        rows: ``rows[i]`` = ``{coarse vertex: weight}`` of fine vertex i, or None where a
            rule needed a full ring that a boundary cuts (local patches only).
        children: for each coarse face, its child faces (indices into ``mesh.faces``) in the fixed order.
    """

    coarse: PolygonMesh
    mesh: PolygonMesh
    rows: tuple[Row | None, ...]
    children: tuple[tuple[int, ...], ...]

    def edge_point(self, a: int, b: int) -> int:
        return edge_point_index(self.coarse, a, b)

    def face_point(self, f: int) -> int:
        return face_point_index(self.coarse, f)


def edge_point_index(coarse: PolygonMesh, a: int, b: int) -> int:
    """The fine vertex that the edge (a, b) of ``coarse`` becomes (known before refining)."""
    return coarse.num_vertices + coarse.edge_id(a, b)


def face_point_index(coarse: PolygonMesh, f: int) -> int:
    """The fine vertex that face f of ``coarse`` becomes (quad schemes)."""
    return coarse.num_vertices + len(coarse.edges) + f


def _add(row: Row, other: Row, scale: Exact = Fraction(1)) -> None:
    for v, w in other.items():
        row[v] = row.get(v, Fraction(0)) + w * scale


def _clean(row: Row) -> Row:
    return {v: w for v, w in row.items() if w != 0}


class _Refiner:
    def __init__(self, mesh: PolygonMesh, scheme: SurfaceScheme, local: bool, wanted: Collection[int] | None = None):
        self.mesh = mesh
        self.scheme = scheme
        self.local = local
        self.wanted = wanted

    def wants(self, fine_vertex: int) -> bool:
        """Whether the caller asked for this fine vertex's row (all rows unless ``wanted`` was given)."""
        return self.wanted is None or fine_vertex in self.wanted

    def guarded(self, rule: Callable[..., Row], *args) -> Row | None:
        """Apply a rule; on a local patch a missing ring makes the row unknown instead of an error."""
        try:
            return rule(*args)
        except _NeedsRing:
            if self.local:
                return None
            raise

    def ring(self, v: int):
        if v in self.mesh.boundary_vertices:
            raise _NeedsRing(v)
        return self.mesh.ring(v)

    def opposite(self, a: int, b: int) -> int:
        """The vertex after b in the triangle containing a -> b."""
        entry = self.mesh.halfedges.get((a, b))
        if entry is None:
            raise _NeedsRing(a)
        return self.mesh.next_in_face(entry[0], b)


class _NeedsRing(ValueError):
    """A rule needs the full ring of a boundary vertex."""

    def __init__(self, vertex: int):
        super().__init__(f"vertex {vertex} is on a boundary; boundary rules are not implemented yet")


def _child_topology(mesh: PolygonMesh, lattice: Lattice) -> tuple[list[tuple[int, ...]], list[tuple[int, ...]]]:
    """The fine faces in split order (:meth:`Lattice.child_faces`), and each coarse face's children."""
    faces, children = [], []

    def edge_point(a: int, b: int) -> int:
        return edge_point_index(mesh, a, b)

    for f, face in enumerate(mesh.faces):
        start = len(faces)
        centre = None if lattice.triangular else face_point_index(mesh, f)
        faces += lattice.child_faces(face, int, edge_point, centre)
        children.append(tuple(range(start, len(faces))))
    return faces, children


def _loop_rows(r: _Refiner, rules) -> list[Row | None]:
    mesh = r.mesh

    def vertex(v: int) -> Row:
        ring = r.ring(v)
        centre, neighbour = (exact_weight(w) for w in rules.vertex_weights(ring.valence))
        row: Row = {v: centre}
        for w in ring.neighbours:
            row[w] = row.get(w, Fraction(0)) + neighbour
        return row

    def edge(a: int, b: int) -> Row:
        c, d = r.opposite(a, b), r.opposite(b, a)
        return {a: rules.EDGE_END, b: rules.EDGE_END, c: rules.EDGE_OPPOSITE, d: rules.EDGE_OPPOSITE}

    return [r.guarded(vertex, v) for v in range(mesh.num_vertices)] + [r.guarded(edge, a, b) for a, b in mesh.edges]


def _butterfly_rows(r: _Refiner, rules) -> list[Row | None]:
    mesh = r.mesh

    def extraordinary(v: int, other: int) -> Row:
        ring = r.ring(v).starting_at(other)
        row: Row = {v: rules.EXTRAORDINARY_CENTRE}
        for w, s in zip(ring.neighbours, rules.extraordinary_weights(ring.valence)):
            row[w] = row.get(w, Fraction(0)) + exact_weight(s)
        return row

    def edge(a: int, b: int) -> Row:
        ka, kb = r.ring(a).valence, r.ring(b).valence
        if ka == 6 and kb == 6:
            c, d = r.opposite(a, b), r.opposite(b, a)
            row: Row = {a: rules.REGULAR_END, b: rules.REGULAR_END, c: rules.REGULAR_OPPOSITE, d: rules.REGULAR_OPPOSITE}
            # Wings: across the other two edges of each of the two triangles.
            for p, q in ((a, c), (c, b), (b, d), (d, a)):
                wing = r.opposite(p, q)
                row[wing] = row.get(wing, Fraction(0)) + rules.REGULAR_WING
            return _clean(row)
        if kb == 6:
            return _clean(extraordinary(a, b))
        if ka == 6:
            return _clean(extraordinary(b, a))
        row = {}
        _add(row, extraordinary(a, b), Fraction(1, 2))
        _add(row, extraordinary(b, a), Fraction(1, 2))
        return _clean(row)

    return [{v: Fraction(1)} for v in range(mesh.num_vertices)] + [r.guarded(edge, a, b) for a, b in mesh.edges]


def _face_points(mesh: PolygonMesh) -> list[Row]:
    return [{v: Fraction(1, len(face)) for v in face} for face in mesh.faces]


def _catmull_clark_rows(r: _Refiner, rules) -> list[Row | None]:
    mesh = r.mesh
    faces = _face_points(mesh)

    def vertex(v: int) -> Row:
        ring = r.ring(v)
        own, neighbour, face = rules.vertex_weights(ring.valence)
        row: Row = {v: own}
        for w in ring.neighbours:
            row[w] = row.get(w, Fraction(0)) + neighbour
        for f in ring.faces:
            _add(row, faces[f], face)
        return row

    def edge(a: int, b: int) -> Row:
        f, g = mesh.face_across(b, a), mesh.face_across(a, b)
        if f is None or g is None:
            raise _NeedsRing(a)
        row: Row = {a: rules.EDGE_END, b: rules.EDGE_END}
        _add(row, faces[f], rules.EDGE_FACE)
        _add(row, faces[g], rules.EDGE_FACE)
        return row

    return [r.guarded(vertex, v) for v in range(mesh.num_vertices)] + [r.guarded(edge, a, b) for a, b in mesh.edges] + faces


def _bilinear_rows(r: _Refiner, rules) -> list[Row | None]:
    mesh = r.mesh
    edges = [{a: Fraction(1, 2), b: Fraction(1, 2)} for a, b in mesh.edges]
    return [{v: Fraction(1)} for v in range(mesh.num_vertices)] + edges + _face_points(mesh)


@lru_cache(maxsize=None)
def _scaled_virtual_weights(rules, valence: int, scale: Fraction) -> tuple[tuple, tuple]:
    """Kobbelt's virtual-point weights times ``scale``, as fmpq ``(j, weight)`` pairs (neighbours, diagonals).

    The same few valences recur at every vertex of a mesh, and edge rules only
    use the weights scaled by a four-point weight, so both are done once.
    """
    neighbour_weights, diagonal_weights = rules.virtual_point_weights(valence)

    def scaled(weights: dict) -> tuple:
        return tuple((j, _as_fmpq(weight * scale)) for j, weight in weights.items())

    return scaled(neighbour_weights), scaled(diagonal_weights)


def _accumulate(row: dict, vertex: int, weight) -> None:
    row[vertex] = row[vertex] + weight if vertex in row else weight


def _kobbelt_rows(r: _Refiner, rules) -> list[Row | None]:
    # Kobbelt's weights are all rational: rows are summed in fmpq (C arithmetic) and
    # turned into Fractions once at the end; a face row sums eight edge rows, which
    # in Fraction arithmetic made Kobbelt's refinement the slowest of all schemes.
    mesh = r.mesh
    w0, w1, w2, w3 = rules.FOUR_POINT
    end_weights = (_as_fmpq(w1), _as_fmpq(w2))
    half_weights = tuple(_as_fmpq(w) / 2 for w in rules.FOUR_POINT)

    def add_virtual(row: dict, v: int, towards: int, scale: Fraction) -> None:
        """Add ``scale`` times the virtual point behind v, opposite its neighbour ``towards``."""
        ring = r.ring(v).starting_at(towards)
        k = ring.valence
        # faces[j] holds (q_{j-1}, v, q_j); the diagonal between q_j and q_{j+1} lies in faces[j+1].
        diagonals = [mesh.next_in_face(ring.faces[(j + 1) % k], ring.neighbours[(j + 1) % k]) for j in range(k)]
        neighbour_weights, diagonal_weights = _scaled_virtual_weights(rules, k, scale)
        for j, weight in neighbour_weights:
            _accumulate(row, ring.neighbours[j], weight)
        for j, weight in diagonal_weights:
            _accumulate(row, diagonals[j], weight)

    def edge(a: int, b: int) -> dict:
        row = {a: end_weights[0], b: end_weights[1]}
        add_virtual(row, a, b, w0)
        add_virtual(row, b, a, w3)
        return {v: w for v, w in row.items() if w}

    edge_rows: dict[int, dict | None] = {}

    def edge_entry(e: int) -> dict | None:
        # On demand: face rows need edge rows that a caller of refine_part may not want.
        if e not in edge_rows:
            edge_rows[e] = r.guarded(edge, *mesh.edges[e])
        return edge_rows[e]

    def edge_row(a: int, b: int) -> dict:
        row = edge_entry(mesh.edge_id(a, b))
        if row is None:
            raise _NeedsRing(a)
        return row

    def beyond(a: int, b: int) -> dict:
        """The edge point on the far edge of the quad across the edge a -> b."""
        g = mesh.face_across(a, b)
        if g is None:
            raise _NeedsRing(a)
        x = mesh.next_in_face(g, a)  # g = (b, a, x, y)
        y = mesh.next_in_face(g, x)
        return edge_row(x, y)

    def face(f: int) -> dict:
        v0, v1, v2, v3 = mesh.faces[f]
        row: dict = {}
        for (a, b), (c, d) in (((v0, v1), (v2, v3)), ((v1, v2), (v3, v0))):
            for part, weight in zip((beyond(a, b), edge_row(a, b), edge_row(c, d), beyond(c, d)), half_weights):
                for v, w in part.items():
                    _accumulate(row, v, w * weight)
        return {v: w for v, w in row.items() if w}

    def as_fractions(row: dict | None) -> Row | None:
        return None if row is None else {v: fraction(w) for v, w in row.items()}

    vertices: list[Row | None] = [{v: Fraction(1)} for v in range(mesh.num_vertices)]
    edges = [edge_entry(e) if r.wants(edge_point_index(mesh, *mesh.edges[e])) else None for e in range(len(mesh.edges))]
    faces = [r.guarded(face, f) if r.wants(face_point_index(mesh, f)) else None for f in range(len(mesh.faces))]
    return vertices + [as_fractions(row) for row in edges + faces]


_ROWS = {
    loop.NAME: _loop_rows,
    loop_warren.NAME: _loop_rows,
    butterfly.NAME: _butterfly_rows,
    catmull_clark.NAME: _catmull_clark_rows,
    bilinear.NAME: _bilinear_rows,
    kobbelt.NAME: _kobbelt_rows,
}


def refine(mesh: PolygonMesh, scheme: SchemeLike, *, local: bool = False) -> Refinement:
    """One exact refinement step of ``mesh`` with the named scheme's rules.

    ``local=True`` is for patches cut out of a larger mesh: rows whose rule
    needs a ring that the patch's boundary cuts are returned as None instead
    of raising. Closed meshes need no flag.
    """
    return _refine(mesh, surface_scheme(scheme), local, None)


def refine_part(mesh: PolygonMesh, scheme: SchemeLike, wanted: Collection[int]) -> Refinement:
    """:func:`refine` of a local patch (``local=True``) with the rows of the fine vertices in ``wanted`` only.

    Every other row is None. For a disk cropped after refinement most rows are
    not needed, and Kobbelt's are costly enough to skip; the wanted rows are
    exactly those of :func:`refine` (fine vertices are numbered as there, see
    :func:`edge_point_index` and :func:`face_point_index`).
    """
    wanted = frozenset(wanted)
    refinement = _refine(mesh, surface_scheme(scheme), True, wanted)
    rows = tuple(row if v in wanted else None for v, row in enumerate(refinement.rows))
    return Refinement(refinement.coarse, refinement.mesh, rows, refinement.children)


def _refine(mesh: PolygonMesh, scheme: SurfaceScheme, local: bool, wanted: frozenset[int] | None) -> Refinement:
    rules = scheme.rules
    if scheme.lattice.triangular:
        bad = [f for f, face in enumerate(mesh.faces) if len(face) != 3]
        if bad:
            raise ValueError(f"scheme {scheme.name!r} needs a triangle mesh; face {bad[0]} has {len(mesh.faces[bad[0]])} vertices")
    faces, children = _child_topology(mesh, scheme.lattice)
    refiner = _Refiner(mesh, scheme, local, wanted)
    step_rules = _ROWS[scheme.name]
    if scheme.quad_net_first and mesh.has_non_quads:
        # Kobbelt's rules need a quad net: a net with other faces is first made one by a
        # midpoint split. It keeps every vertex, so the limit still interpolates the cage.
        step_rules = _bilinear_rows
    rows = tuple(None if row is None else _clean(row) for row in step_rules(refiner, rules))
    fine = PolygonMesh.from_faces(faces, len(rows))
    return Refinement(mesh, fine, rows, tuple(children))
