"""Exact one-step mesh refinement driven by the scheme rules.

``refine(mesh, scheme)`` returns the refined connectivity and the exact
sparse matrix A with ``P_fine = A P_coarse``: one row per fine vertex, a dict
``{coarse vertex: weight}``. Weights are Fractions, or elements of
Q(cos 2 pi / K) where a rule uses cosines (Loop's beta(K), the modified
Butterfly's K >= 5 stencils). Fine vertices: the vertex points first (same
indices), then one edge point per coarse edge (in ``mesh.edges`` order; on a
mesh with edge instances, one per instance: see ``PolygonMesh.from_faces``),
then, for quad schemes, one face point per coarse face.

Catmull-Clark and Loop follow OpenSubdiv's Sdc semantics for boundaries,
creases, corners and holes (see :func:`refine`): the scheme-independent logic
is in :mod:`subdiv_jax.rules.sharpness`, each scheme's masks per rule in its
rules module (``vertex_mask``, ``edge_mask``); this module only gathers each
vertex's and edge's neighbourhood and sharpness and applies them.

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

import flint

from subdiv_jax.exact._rationals import fraction
from subdiv_jax.exact.fields import FieldElement, _as_fmpq, field
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.rules import bilinear, butterfly, catmull_clark, kobbelt, loop, loop_warren
from subdiv_jax.rules import sharpness as sdc
from subdiv_jax.rules._cosines import CosineSum
from subdiv_jax.rules.parameterisation import Lattice
from subdiv_jax.rules.sharpness import NO_FEATURES, BoundaryInterpolation, SharpFeatures, VertexMask
from subdiv_jax.rules.surfaces import SHARP_SCHEMES, SchemeLike, SurfaceScheme, surface_scheme

__all__ = ["Refinement", "exact_weight", "refine", "sharpened_edge_instances", "sharpened_features"]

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
        features: the fine mesh's sharp features, so that ``refine(r.mesh, scheme, features=r.features)``
            gives the next level as OpenSubdiv does: decayed sharpness on the child edges and vertices
            (boundary edges and sharpened corners included, as infinitely sharp), the children of hole
            faces as holes, the same options.
    """

    coarse: PolygonMesh
    mesh: PolygonMesh
    rows: tuple[Row | None, ...]
    children: tuple[tuple[int, ...], ...]
    features: SharpFeatures = NO_FEATURES

    def edge_point(self, a: int, b: int) -> int:
        return edge_point_index(self.coarse, a, b)

    def face_point(self, f: int) -> int:
        return face_point_index(self.coarse, f)


def edge_point_of(coarse: PolygonMesh, e: int) -> int:
    """The fine vertex that edge e of ``coarse`` (an index into ``coarse.edges``) becomes, known before
    refining: ``coarse.num_vertices + e``, the edge points following the vertex points in edge order."""
    return coarse.num_vertices + e


def edge_point_index(coarse: PolygonMesh, a: int, b: int) -> int:
    """The fine vertex that the edge (a, b) of ``coarse`` becomes: :func:`edge_point_of` its edge
    (ValueError for a pair that names several edges)."""
    return edge_point_of(coarse, coarse.edge_id(a, b))


def face_point_index(coarse: PolygonMesh, f: int) -> int:
    """The fine vertex that face f of ``coarse`` becomes (quad schemes)."""
    return coarse.num_vertices + len(coarse.edges) + f


def _add(row: Row, other: Row, scale: Exact = Fraction(1)) -> None:
    for v, w in other.items():
        row[v] = row.get(v, Fraction(0)) + w * scale


def _clean(row: Row) -> Row:
    """The row without its zero weights, and as Fractions the fmpq weights that the sharp and Kobbelt rules sum in."""
    return {v: fraction(w) if type(w) is flint.fmpq else w for v, w in row.items() if w != 0}


class _Refiner:
    def __init__(self, mesh: PolygonMesh, scheme: SurfaceScheme, local: bool, wanted: Collection[int] | None = None,
                 sharpness: "_Sharpness | None" = None, intact: frozenset[int] = frozenset()):
        self.mesh = mesh
        self.scheme = scheme
        self.local = local
        self.intact = intact
        self.wanted = wanted
        self.sharpness = sharpness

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


class _Sharpness:
    """A mesh's sharpness as OpenSubdiv's level 0 sees it (``prepareComponentTagsAndSharpness``,
    ``far/topologyRefinerFactory.cpp``), and its decay to the child level.

    Boundary edges are infinitely sharp, and so are non-manifold edges (more than two faces, two
    faces of the same winding, a degenerate edge (v, v), an edge twice in one face: each occurrence
    its own edge, see ``PolygonMesh.from_faces``). With ``EDGE_AND_CORNER`` a vertex with one
    face and two edges is an infinitely sharp corner. A non-manifold vertex (on a non-manifold edge,
    or whose faces do not form one fan: a bow-tie) is infinitely sharp, except on an interior
    non-manifold crease (two non-manifold edges, no boundary edge, more faces than edges). With
    ``BoundaryInterpolation.NONE`` (schemes with a neighbourhood, not bilinear), every face at a
    boundary vertex with a boundary edge not tagged infinitely sharp by the caller is a hole. Like
    OpenSubdiv this happens on the base level only: ``features.sharpened`` (set on every
    ``Refinement.features``) says it is done. On a local patch (``local=True``) the mesh's boundary
    is a cut, not a boundary: only the given features count.

    Topology comes from the faces and their sides' edges (``PolygonMesh.face_edges``; no half-edges), so
    that non-manifold meshes and parallel edges work.
    """

    def __init__(self, mesh: PolygonMesh, features: SharpFeatures, local: bool, sharpen: bool):
        self.mesh, self.options = mesh, features.options
        mesh.check_features(features)
        faces = mesh.faces

        def falling(side: tuple[int, int]) -> bool:
            f, c = side
            return faces[f][c] > faces[f][(c + 1) % len(faces[f])]

        # edge_faces[e]: (face, corner where the edge starts) for each face side on edge e; the sides
        # that run from the lower vertex to the higher come first (the order rows have always used).
        self.edge_faces = [tuple(sorted(x, key=falling)) for x in mesh.edge_sides]
        self.boundary_edges = {e for e, x in enumerate(mesh.edge_sides) if len(x) == 1}
        self.non_manifold_edges = mesh.non_manifold_edges
        self.boundary_vertices = {v for e in self.boundary_edges for v in mesh.edges[e]}
        self._rings: dict[int, tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]] | None] = {}
        given = [Fraction(0)] * len(mesh.edges)
        for edge, s in features.edges.items():  # each an edge of the mesh (check_features); a pair names all its edges
            for e in mesh.edges_between(*edge):
                given[e] = s
        self.edges = list(given)
        self.vertices = [Fraction(0)] * mesh.num_vertices
        for v, s in features.vertices.items():
            self.vertices[v] = s
        holes = set(features.holes)
        if not local and sharpen and not features.sharpened:
            self._sharpen(given, holes)
        self.holes = frozenset(holes)

    def _sharpen(self, given: list[Fraction], holes: set[int]) -> None:
        mesh, boundary = self.mesh, self.options.boundary
        for e in self.boundary_edges | self.non_manifold_edges:
            self.edges[e] = sdc.INFINITELY_SHARP
        for v in range(mesh.num_vertices):
            edges, faces = mesh.vertex_edges[v], mesh.vertex_faces[v]
            bounding = [e for e in edges if e in self.boundary_edges]
            non_manifold = self.ring(v) is None and not self._boundary_fan(v)
            if boundary is BoundaryInterpolation.NONE and any(not sdc.is_infinite(given[e]) for e in bounding):
                holes.update(faces)
            if boundary is BoundaryInterpolation.EDGE_AND_CORNER and len(faces) == 1 and len(edges) == 2:
                self.vertices[v] = sdc.INFINITELY_SHARP
            elif non_manifold:
                crease = sum(e in self.non_manifold_edges for e in edges) == 2 and not bounding and len(faces) > len(edges)
                if not crease:
                    self.vertices[v] = sdc.INFINITELY_SHARP

    def _corners(self, v: int) -> tuple[dict, dict] | None:
        """v's face corners as {edge into v: face} and {edge out of v: (face, next vertex)}, or None if v
        is not manifold there (a face repeating it, an edge of two of its corners alike, a non-manifold edge)."""
        mesh = self.mesh
        into, out = {}, {}
        for f in mesh.vertex_faces[v]:
            face = mesh.faces[f]
            if face.count(v) != 1:
                return None
            c = face.index(v)
            before, after = mesh.face_edges[f][c - 1], mesh.face_edges[f][c]
            if before in into or after in out:
                return None
            into[before], out[after] = f, (f, face[(c + 1) % len(face)])
        if any(e in self.non_manifold_edges for e in mesh.vertex_edges[v]):
            return None
        return into, out

    def ring(self, v: int) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]] | None:
        """:meth:`_fan`, found once per vertex and only for the vertices asked (a part's rows need few)."""
        if v not in self._rings:
            self._rings[v] = self._fan(v)
        return self._rings[v]

    def _fan(self, v: int) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]] | None:
        """(neighbours, edges, faces) of an interior manifold vertex, as ``PolygonMesh.ring`` orders it; else None."""
        mesh = self.mesh
        corners = self._corners(v) if mesh.vertex_faces[v] and v not in self.boundary_vertices else None
        if corners is None:
            return None
        into, out = corners
        by_face = {f: (e, w) for e, (f, w) in out.items()}
        start = f = mesh.vertex_faces[v][0]
        neighbours, edges, faces = [], [], []
        while True:
            e, w = by_face[f]
            neighbours.append(w)
            edges.append(e)
            faces.append(f)
            f = into.get(e)
            if f is None or f == start or len(faces) > len(mesh.vertex_faces[v]):
                break
        if f == start and len(faces) == len(mesh.vertex_faces[v]):
            return tuple(neighbours), tuple(edges), tuple(faces)
        return None

    def _boundary_fan(self, v: int) -> bool:
        """Whether a boundary vertex's faces form one fan (a half disk)."""
        mesh = self.mesh
        corners = self._corners(v) if v in self.boundary_vertices else None
        if corners is None:
            return False
        into, out = corners
        starts = [f for e, f in into.items() if e not in out]  # the face after the boundary edge into v
        if len(starts) != 1:
            return False
        by_face = {f: e for e, (f, _) in out.items()}
        count, f = 0, starts[0]
        while f is not None and count <= len(mesh.vertex_faces[v]):
            count += 1
            f = into.get(by_face[f])
        return count == len(mesh.vertex_faces[v])

    def neighbourhood(self, v: int) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        """The far ends of v's edges, those edges, and v's faces: in ring order for an interior manifold vertex."""
        mesh = self.mesh
        ring = self.ring(v)
        if ring is not None:
            return ring
        edges = mesh.vertex_edges[v]
        return tuple(sum(mesh.edges[e]) - v for e in edges), edges, mesh.vertex_faces[v]

    def child_edge(self, e: int, at: int) -> Fraction:
        """Sharpness of the child of edge e that ends at its end ``at``."""
        s = self.edges[e]
        if s <= 0:
            return Fraction(0)
        around = [self.edges[d] for d in self.mesh.vertex_edges[at]]
        return sdc.child_edge_sharpness(s, around, self.options.crease_method)

    def child_features(self, children) -> SharpFeatures:
        """The child level's features: decayed sharpness on the two children of each edge and on vertex
        children (edge and face children start smooth), holes' children as holes, the same options.

        Keyed by vertex pairs: two child edges share a pair only as the halves of a degenerate edge
        (the same sharpness) or as face children (smooth), so the pairs say it all."""
        edges = {}
        # Sharpness is never negative, and truth is cheaper than comparison: nonzero means sharp.
        for e, (a, b) in enumerate(self.mesh.edges):
            if self.edges[e]:
                m = edge_point_of(self.mesh, e)
                for end in (a, b):
                    s = self.child_edge(e, end)
                    if s > 0:
                        edges[(min(end, m), max(end, m))] = s
        decayed = ((v, sdc.decay(s)) for v, s in enumerate(self.vertices) if s)
        vertices = {v: s for v, s in decayed if s > 0}
        holes = frozenset(c for f in self.holes for c in children[f])
        return SharpFeatures(edges, vertices, holes, self.options, sharpened=True)


def _refuse_features(mesh: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures, local: bool) -> None:
    """The Butterfly and Kobbelt's scheme have boundary rules but none for sharp features: name the first one.

    Options alone are no feature, except ``BoundaryInterpolation.NONE`` on a mesh with a boundary
    (it would make holes of the faces at the boundary); ``EDGE_ONLY`` and ``EDGE_AND_CORNER`` both
    give these schemes' own boundary rules, which interpolate every boundary vertex.
    """
    if features.edges:
        (a, b), s = next(iter(features.edges.items()))
        feature = f"edge ({a}, {b}) has sharpness {s}"
    elif features.vertices:
        v, s = next(iter(features.vertices.items()))
        feature = f"vertex {v} has sharpness {s}"
    elif features.holes:
        feature = f"face {min(features.holes)} is a hole"
    elif features.options.boundary is BoundaryInterpolation.NONE and not local and mesh.boundary_vertices:
        feature = "boundary interpolation NONE (holes at the boundary) is asked for"
    else:
        return
    raise ValueError(f"scheme {scheme.name!r} has no rules for sharp features ({feature}); they exist for "
                     f"{', '.join(SHARP_SCHEMES)}; its boundaries follow its own boundary rules")


class _NeedsRing(ValueError):
    """A rule needs what the cut of a local patch removes (the row is then None)."""

    def __init__(self, vertex: int):
        super().__init__(f"the rule at vertex {vertex} needs the full ring, which the cut of this local patch removes")


@lru_cache(maxsize=None)
def _split(lattice: Lattice, k: int) -> tuple[tuple[tuple[int, ...], ...], tuple[tuple[tuple, ...], ...]]:
    """A k-gon's children (:meth:`Lattice.child_faces`) named locally: corner c is c, side c's edge
    point k + c, the face point 2k; and each child side's parent: ``("half", side, corner)`` for the
    half of a side at one of its corners, ``("inner", x, y)`` for an edge inside the face."""
    children = lattice.child_faces(tuple(range(k)), int, lambda i, j: k + (i if (i + 1) % k == j else j),
                                   None if lattice.triangular else 2 * k)
    parents = tuple(
        tuple(("half", max(x, y) - k, min(x, y)) if min(x, y) < k else ("inner", min(x, y), max(x, y))
              for x, y in zip(child, child[1:] + child[:1]))
        for child in children)
    return tuple(map(tuple, children)), parents


def _child_topology(mesh: PolygonMesh, lattice: Lattice):
    """The fine faces in split order (:meth:`Lattice.child_faces`), each coarse face's children, and the
    fine faces' edges (``face_edges``) where the fine mesh has parallel edges, else None.

    Edge points are those of the sides' edges (``mesh.face_edges``). Child edges come from their
    parents as in OpenSubdiv's Vtr (``vtr/quadRefinement.cpp``, ``triRefinement.cpp``): two halves of
    each edge (of a degenerate edge, told apart by the side's start and end) and the edges inside
    each face, never looked up by their vertices; the fine mesh needs them where that would join two
    distinct edges: the halves of a degenerate edge, the inner edges of two triangles that share
    two edges (a pillow), and below such a mesh.
    """
    keyed = mesh.has_edge_instances or (lattice.triangular and len(set(map(frozenset, mesh.faces))) < len(mesh.faces))
    faces, children, fine_edges, keys = [], [], [], {}
    for f, (face, ids) in enumerate(zip(mesh.faces, mesh.face_edges)):
        local, parents = _split(lattice, len(face))
        names = face + tuple(edge_point_of(mesh, e) for e in ids) + (() if lattice.triangular else (face_point_index(mesh, f),))
        start = len(faces)
        faces += [tuple(names[x] for x in child) for child in local]
        children.append(tuple(range(start, len(faces))))
        if not keyed:
            continue
        for sides in parents:
            edges = []
            for kind, x, y in sides:
                if kind == "inner":
                    key = (kind, f, x, y)
                else:
                    e = ids[x]
                    a, b = mesh.edges[e]
                    key = (kind, e, face[y]) if a != b else ("degenerate half", e, y == x)
                edges.append(keys.setdefault(key, len(keys)))
            fine_edges.append(tuple(edges))
    if keyed:
        ends = {}
        for face, edges in zip(faces, fine_edges):
            for e, a, b in zip(edges, face, face[1:] + face[:1]):
                ends[e] = (a, b) if a < b else (b, a)
        if len(set(ends.values())) < len(ends):
            return faces, children, fine_edges
    return faces, children, None


def _boundary_neighbours(mesh: PolygonMesh, scheme: str) -> dict[int, tuple[int, int]]:
    """Each boundary vertex's two neighbours along the boundary polygon (the ends of its boundary edges).

    The interpolatory schemes' boundary rules run along the boundary polygon, so a vertex where
    the boundary touches itself (more than two boundary edges) is refused.
    """
    found: dict[int, list[int]] = {}
    for (a, b) in mesh.halfedges:
        if (b, a) not in mesh.halfedges:
            found.setdefault(a, []).append(b)
            found.setdefault(b, []).append(a)
    for v, ends in found.items():
        if len(ends) != 2:
            raise ValueError(f"vertex {v} has {len(ends)} boundary edges; the {scheme} scheme's boundary rules "
                             "need a boundary polygon that passes each vertex once")
    return {v: (ends[0], ends[1]) for v, ends in found.items()}


def _along_boundary(boundary: dict[int, tuple[int, int]], v: int, other: int) -> int:
    """v's neighbour along the boundary polygon that is not ``other`` (for a two-edge loop, ``other`` itself)."""
    first, second = boundary[v]
    return second if first == other else first


def _butterfly_rows(r: _Refiner, rules) -> list[Row | None]:
    """The modified Butterfly: Zorin, Schroeder and Sweldens' interior rules, OpenMesh's boundary rules
    (:mod:`subdiv_jax.rules.butterfly`). On a local patch the cut is no boundary: rows whose stencil
    reaches past it are None."""
    mesh = r.mesh
    boundary = {} if r.local else _boundary_neighbours(mesh, rules.NAME)

    def extraordinary(v: int, other: int) -> Row:
        ring = r.ring(v).starting_at(other)
        row: Row = {v: rules.EXTRAORDINARY_CENTRE}
        for w, s in zip(ring.neighbours, rules.extraordinary_weights(ring.valence)):
            row[w] = row.get(w, Fraction(0)) + exact_weight(s)
        return row

    def end(v: int) -> tuple[bool, int]:
        """(on the boundary, valence) of an edge's end; on a local patch a cut end's rule is unknown."""
        if v in boundary:
            return True, 0
        return False, r.ring(v).valence

    def edge(a: int, b: int) -> Row:
        if boundary and ((a, b) not in mesh.halfedges or (b, a) not in mesh.halfedges):  # a boundary edge
            row: Row = {}
            ends = (_along_boundary(boundary, a, b), a, b, _along_boundary(boundary, b, a))
            for v, w in zip(ends, rules.BOUNDARY_FOUR_POINT):
                row[v] = row.get(v, Fraction(0)) + w
            return _clean(row)
        irregular = rules.interior_edge_stencils((end(a), end(b)))
        if not irregular:
            c, d = r.opposite(a, b), r.opposite(b, a)
            row = {a: rules.REGULAR_END, b: rules.REGULAR_END, c: rules.REGULAR_OPPOSITE, d: rules.REGULAR_OPPOSITE}
            # Wings: across the other two edges of each of the two triangles; one outside the mesh
            # (across a boundary edge (p, q) from the edge's third vertex) is reflected.
            for (p, q), third in (((a, c), b), ((c, b), a), ((b, d), a), ((d, a), b)):
                if boundary and (p, q) not in mesh.halfedges:
                    for v, w in zip((p, q, third), rules.REFLECTED_WING):
                        row[v] = row.get(v, Fraction(0)) + w * rules.REGULAR_WING
                    continue
                wing = r.opposite(p, q)
                row[wing] = row.get(wing, Fraction(0)) + rules.REGULAR_WING
            return _clean(row)
        ends = (a, b)
        if len(irregular) == 1:
            i = irregular[0]
            return _clean(extraordinary(ends[i], ends[1 - i]))
        row = {}
        _add(row, extraordinary(a, b), Fraction(1, 2))
        _add(row, extraordinary(b, a), Fraction(1, 2))
        return _clean(row)

    return [{v: Fraction(1)} for v in range(mesh.num_vertices)] + [r.guarded(edge, a, b) for a, b in mesh.edges]


def _face_points(mesh: PolygonMesh) -> list[Row]:
    """The centroid of each face's corners (a vertex a face repeats counts once per corner)."""
    weights = {k: Fraction(1, k) for k in {len(face) for face in mesh.faces}}  # one Fraction per face size
    rows = [dict.fromkeys(face, weights[len(face)]) for face in mesh.faces]
    for row, face in zip(rows, mesh.faces):
        if len(row) < len(face):  # non-manifold input only
            for v in set(face):
                row[v] = face.count(v) * weights[len(face)]
    return rows


@lru_cache(maxsize=None)
def _vertex_mask(rules, rule: sdc.VertexRule, edges: int, faces: int, ends: tuple[int, int] | None) -> VertexMask:
    """The scheme's mask of one rule, its weights exact (:func:`exact_weight`); the same few recur everywhere."""
    mask = rules.vertex_mask(rule, edges, faces, ends)
    return VertexMask(exact_weight(mask.vertex), tuple(map(exact_weight, mask.edges)), tuple(map(exact_weight, mask.faces)))


@lru_cache(maxsize=None)
def _edge_mask(rules, rule: sdc.VertexRule, face_sizes: tuple[int, ...], triangles) -> sdc.EdgeMask:
    return rules.edge_mask(rule, face_sizes, triangles)


def _sharp_rows(r: _Refiner, rules) -> list[Row | None]:
    """Catmull-Clark and Loop (either beta) with OpenSubdiv's rules for boundaries, creases and corners.

    Each vertex and edge gets ``sdc.vertex_vertex_mask`` / ``sdc.edge_vertex_mask`` of the scheme's
    ``vertex_mask`` / ``edge_mask``; the face weights of a mask go to face points (Catmull-Clark) or to
    the vertices opposite the edge (Loop).
    """
    # Rows are summed in fmpq (C arithmetic; Loop's irrational weights stay field elements) and
    # turned into Fractions by _clean, as Kobbelt's rows are.
    mesh, sharp = r.mesh, r.sharpness
    quads = not rules.LATTICE.triangular
    faces = _face_points(mesh) if quads else []
    method = sharp.options.crease_method
    cut = sharp.boundary_vertices - r.intact
    inverse_sizes = {k: flint.fmpq(1, k) for k in {len(face) for face in mesh.faces}} if quads else {}
    converted: dict[int, tuple] = {}

    def weights(mask) -> tuple:
        """The mask's weights in fmpq: (vertex or ends, edges or (), faces)."""
        # Keyed by identity (the entry keeps the mask alive): the cached masks recur as the same
        # objects, and hashing a Fraction costs more than converting it.
        entry = converted.get(id(mask))
        if entry is None:
            if isinstance(mask, VertexMask):
                exact = (_fmpq_weight(mask.vertex), tuple(map(_fmpq_weight, mask.edges)), tuple(map(_fmpq_weight, mask.faces)))
            else:
                exact = (_fmpq_weight(mask.ends), (), tuple(map(_fmpq_weight, mask.faces)))
            entry = converted[id(mask)] = (mask, exact)
        return entry[1]

    def add_face(row: dict, f: int, weight) -> None:
        face = mesh.faces[f]
        share = weight * inverse_sizes[len(face)]
        for u in face:  # the face point's row, corner by corner (as _face_points counts them)
            _accumulate(row, u, share)

    def vertex(v: int) -> Row:
        if r.local and ((v in sharp.boundary_vertices and v not in r.intact) or not mesh.vertex_faces[v]):
            raise _NeedsRing(v)  # the cut hides some of its edges (or all): its rule is unknown
        neighbours, edges, around = sharp.neighbourhood(v)
        edge_sharpness = [sharp.edges[e] for e in edges]
        if sharp.vertices[v] or any(edge_sharpness):  # sharpness is never negative: nonzero means sharp
            mask = sdc.vertex_vertex_mask(
                lambda rule, ends: _vertex_mask(rules, rule, len(neighbours), len(around), ends),
                sharp.vertices[v], edge_sharpness, method,
            )
        else:  # vertex_vertex_mask's smooth rule, without its comparisons
            mask = _vertex_mask(rules, sdc.VertexRule.SMOOTH, len(neighbours), len(around), None)
        centre, edge_weights, face_weights = weights(mask)
        row: dict = {v: centre}
        for w, weight in zip(neighbours, edge_weights):
            if weight:
                _accumulate(row, w, weight)
        if quads:
            for f, weight in zip(around, face_weights):
                if weight:
                    add_face(row, f, weight)
        return row

    def edge(e: int) -> Row:
        a, b = mesh.edges[e]
        s = sharp.edges[e]
        incident = sharp.edge_faces[e]
        if r.local and ((len(incident) < 2 and not {a, b} <= r.intact) or (s > 0 and method is not sdc.CreaseMethod.UNIFORM and
                                                                          ({a, b} & cut))):
            raise _NeedsRing(a)  # a cut edge, or a Chaikin decay that depends on edges beyond the cut
        # The new vertex's rule, from its two child edges (only needed when the edge is sharp).
        child_rule = sdc.vertex_rule(Fraction(0), sdc.is_sharp(sharp.child_edge(e, a)) + sdc.is_sharp(sharp.child_edge(e, b))) \
            if s > 0 else sdc.VertexRule.SMOOTH
        sizes = tuple(len(mesh.faces[f]) for f, _ in incident)
        ends, _, face_weights = weights(
            sdc.edge_vertex_mask(lambda rule: _edge_mask(rules, rule, sizes, sharp.options.triangles), s, child_rule))
        row: dict = {a: ends, b: ends} if a != b else {a: 2 * ends}  # (v, v): a degenerate edge
        for (f, corner), weight in zip(incident, face_weights):
            if not weight:
                continue
            if quads:
                add_face(row, f, weight)
            else:
                _accumulate(row, mesh.faces[f][(corner + 2) % 3], weight)  # the vertex opposite the edge
        return row

    vertices = [r.guarded(vertex, v) if r.wants(v) else None for v in range(mesh.num_vertices)]
    edges = [r.guarded(edge, e) if r.wants(edge_point_of(mesh, e)) else None for e in range(len(mesh.edges))]
    return vertices + edges + faces


def _fmpq_weight(weight):
    """A mask weight for fmpq sums: rationals as fmpq, field elements as they are."""
    return weight if isinstance(weight, FieldElement) else _as_fmpq(weight)


def _bilinear_rows(r: _Refiner, rules) -> list[Row | None]:
    mesh = r.mesh
    edges = [{a: Fraction(1, 2), b: Fraction(1, 2)} if a != b else {a: Fraction(1)} for a, b in mesh.edges]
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
    # turned into Fractions once at the end (_clean); a face row sums eight edge rows, which
    # in Fraction arithmetic made Kobbelt's refinement the slowest of all schemes.
    mesh = r.mesh
    w0, w1, w2, w3 = rules.FOUR_POINT
    end_weights = (_as_fmpq(w1), _as_fmpq(w2))
    half_weights = tuple(_as_fmpq(w) / 2 for w in rules.FOUR_POINT)

    boundary = {} if r.local else _boundary_neighbours(mesh, rules.NAME)

    def add_virtual(row: dict, v: int, towards: int, scale: Fraction) -> None:
        """Add ``scale`` times the virtual point behind v, opposite its neighbour ``towards``."""
        if v in boundary:  # behind a boundary vertex on an interior edge (rules.boundary_virtual_point)
            ends = (sum(mesh.edges[e]) - v for e in mesh.vertex_edges[v])
            inner = [u for u in ends if (u, v) in mesh.halfedges and (v, u) in mesh.halfedges]
            centre, each = rules.boundary_virtual_point(len(inner))
            _accumulate(row, v, _as_fmpq(centre * scale))
            for u in inner:
                _accumulate(row, u, _as_fmpq(each * scale))
            return
        ring = r.ring(v).starting_at(towards)
        k = ring.valence
        # faces[j] holds (q_{j-1}, v, q_j); the diagonal between q_j and q_{j+1} lies in faces[j+1].
        diagonals = [mesh.next_in_face(ring.faces[(j + 1) % k], ring.neighbours[(j + 1) % k]) for j in range(k)]
        neighbour_weights, diagonal_weights = _scaled_virtual_weights(rules, k, scale)
        for j, weight in neighbour_weights:
            _accumulate(row, ring.neighbours[j], weight)
        for j, weight in diagonal_weights:
            _accumulate(row, diagonals[j], weight)

    def behind_on_boundary(row: dict, v: int, towards: int, scale: Fraction) -> None:
        """Add ``scale`` times the point behind v on the boundary polygon, opposite its neighbour ``towards``."""
        if len(mesh.vertex_faces[v]) == 1:  # a corner of the polygon: the virtual end point
            for u, weight in zip((v, towards), rules.CORNER_VIRTUAL_POINT):
                _accumulate(row, u, _as_fmpq(weight * scale))
        else:
            _accumulate(row, _along_boundary(boundary, v, towards), _as_fmpq(scale))

    def edge(a: int, b: int) -> dict:
        row = {a: end_weights[0], b: end_weights[1]}
        if boundary and ((a, b) not in mesh.halfedges or (b, a) not in mesh.halfedges):  # a boundary edge
            behind_on_boundary(row, a, b, w0)
            behind_on_boundary(row, b, a, w3)
        else:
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
        directions = (((v0, v1), (v2, v3)), ((v1, v2), (v3, v0)))
        if boundary and any(mesh.face_across(a, b) is None for a, b in ((v0, v1), (v1, v2), (v2, v3), (v3, v0))):
            return boundary_face(directions)
        for (a, b), (c, d) in directions:
            for part, weight in zip((beyond(a, b), edge_row(a, b), edge_row(c, d), beyond(c, d)), half_weights):
                for v, w in part.items():
                    _accumulate(row, v, w * weight)
        return {v: w for v, w in row.items() if w}

    def boundary_face(directions) -> dict:
        """A face with a boundary edge (rules.boundary_face_directions): the four-point rule along the
        directions that cross the fewest boundary edges, averaged; past a boundary edge the virtual
        edge point 2 E - E' (E on that edge, E' on the opposite one)."""
        crossings = [sum(mesh.face_across(a, b) is None for a, b in sides) for sides in directions]
        chosen = rules.boundary_face_directions(crossings)
        weights = tuple(_as_fmpq(w) / len(chosen) for w in rules.FOUR_POINT)
        row: dict = {}
        for i in chosen:
            (a, b), (c, d) = directions[i]
            near, far = edge_row(a, b), edge_row(c, d)
            parts = []
            for (p, q), here, there in (((a, b), near, far), ((c, d), far, near)):
                if mesh.face_across(p, q) is None:
                    virtual: dict = {}
                    for part, scale in zip((here, there), rules.CORNER_VIRTUAL_POINT):
                        for v, w in part.items():
                            _accumulate(virtual, v, w * _as_fmpq(scale))
                    parts.append(virtual)
                else:
                    parts.append(beyond(p, q))
            for part, weight in zip((parts[0], near, far, parts[1]), weights):
                for v, w in part.items():
                    _accumulate(row, v, w * weight)
        return {v: w for v, w in row.items() if w}

    vertices: list[Row | None] = [{v: Fraction(1)} for v in range(mesh.num_vertices)]
    edges = [edge_entry(e) if r.wants(edge_point_of(mesh, e)) else None for e in range(len(mesh.edges))]
    faces = [r.guarded(face, f) if r.wants(face_point_index(mesh, f)) else None for f in range(len(mesh.faces))]
    return vertices + edges + faces


_ROWS = {
    loop.NAME: _sharp_rows,
    loop_warren.NAME: _sharp_rows,
    butterfly.NAME: _butterfly_rows,
    catmull_clark.NAME: _sharp_rows,
    bilinear.NAME: _bilinear_rows,
    kobbelt.NAME: _kobbelt_rows,
}
# Schemes with OpenSubdiv's sharp features; bilinear needs none (its rules interpolate already) but
# carries them to the children, holes included.


def refine(mesh: PolygonMesh, scheme: SchemeLike, *, features: SharpFeatures = NO_FEATURES, local: bool = False,
           intact: Collection[int] = ()) -> Refinement:
    """One exact refinement step of ``mesh`` with the named scheme's rules.

    For Catmull-Clark and Loop (and Loop with Warren's beta) the step follows
    OpenSubdiv's Sdc semantics (``sdc/crease.cpp``, ``sdc/scheme.h``,
    ``vtr/refinement.cpp``, ``far/topologyRefinerFactory.cpp``): boundary edges
    are infinitely sharp; ``features`` adds edge and vertex sharpness (integer,
    fractional or infinite), holes and the options (boundary interpolation,
    uniform or Chaikin crease decay, Catmull-Clark's smooth triangles). Each
    vertex gets the mask of its rule (smooth, dart, crease, corner; see
    :func:`subdiv_jax.rules.sharpness.vertex_rule`), blended with the child's
    rule where a semi-sharp value decays to 0; each edge the smooth or crease
    mask, or their blend for ``0 < s < 1``. Holes change no mask: their faces
    are refined and their children are holes (``Refinement.features``), so
    repeated calls give OpenSubdiv's levels 2, 3, ... Non-manifold meshes
    (``PolygonMesh.from_faces(..., manifold=False)``) are refined as
    OpenSubdiv does (non-manifold edges infinitely sharp, non-manifold
    vertices corners), degenerate edges (v, v) and an edge twice in one face
    included: each face side has its edge (``PolygonMesh.face_edges``), child
    edges come from their parents, and where two come out with the same ends
    (parallel edges: the halves of a degenerate edge, the inner edges of two
    triangles that share two edges) the fine mesh keeps them apart. Features
    stay keyed by vertex pairs: a crease on a pair that names several edges
    applies to all of them.

    The modified Butterfly and Kobbelt's scheme have boundary rules of their
    own (the four-point rule along the boundary polygon; see
    :mod:`subdiv_jax.rules.butterfly` and :mod:`subdiv_jax.rules.kobbelt`) and
    no rules for sharp features: a tagged ``features`` is refused by name.

    ``local=True`` is for patches cut out of a larger mesh: the patch's
    boundary is a cut, not a boundary (only ``features`` are sharp), and rows
    whose rule needs what the cut removes are returned as None instead of
    raising. ``intact`` (local patches only) names the patch's boundary
    vertices whose every face is in the patch (they lie on the whole mesh's
    boundary): their rows, and those of edges between two of them, are
    computed (with ``features`` sharpened, as
    :func:`sharpened_features` gives them). Closed meshes need no flag.

    Raises ValueError for features that name edges, vertices or faces not in
    the mesh, and for sharp features with a scheme that has no rules for them.
    """
    return _refine(mesh, surface_scheme(scheme), local, None, features, frozenset(intact))


def sharpened_features(mesh: PolygonMesh, scheme: SchemeLike, features: SharpFeatures = NO_FEATURES) -> SharpFeatures:
    """The base level's features as OpenSubdiv's refinement sees them (``features.sharpened`` set).

    Boundary and non-manifold edges infinitely sharp, the corners and holes that the options imply
    (see :func:`refine`), the given sharpness and holes; what ``Refinement.features`` is for the
    next levels. Schemes without sharp rules (and bilinear, which sharpens nothing) get ``features``
    back unchanged.
    """
    return sharpened_edge_instances(mesh, scheme, features)[0]


def sharpened_edge_instances(mesh: PolygonMesh, scheme: SchemeLike,
                             features: SharpFeatures = NO_FEATURES) -> tuple[SharpFeatures, tuple[Fraction, ...]]:
    """:func:`sharpened_features`, and the sharpness of each edge (``mesh.edges`` order).

    The features name edges by their two vertices; where a pair names several edges (edge instances,
    see ``PolygonMesh.from_faces``) the second value has each one's own.
    """
    scheme = surface_scheme(scheme)
    if not scheme.sharp_features or scheme.name == bilinear.NAME or features.sharpened:
        return features, tuple(features.edge(a, b) for a, b in mesh.edges)
    sharpness = _Sharpness(mesh, features, local=False, sharpen=True)
    edges = {edge: s for edge, s in zip(mesh.edges, sharpness.edges) if s > 0}
    vertices = {v: s for v, s in enumerate(sharpness.vertices) if s > 0}
    return SharpFeatures(edges, vertices, sharpness.holes, features.options, sharpened=True), tuple(sharpness.edges)


def refine_part(mesh: PolygonMesh, scheme: SchemeLike, wanted: Collection[int], *, features: SharpFeatures = NO_FEATURES,
                intact: Collection[int] = ()) -> Refinement:
    """:func:`refine` of a local patch (``local=True``) with the rows of the fine vertices in ``wanted`` only.

    Every other row is None. For a disk cropped after refinement most rows are
    not needed, and Kobbelt's are costly enough to skip; the wanted rows are
    exactly those of :func:`refine` (fine vertices are numbered as there, see
    :func:`edge_point_index` and :func:`face_point_index`). ``intact`` as for
    :func:`refine`.
    """
    wanted = frozenset(wanted)
    refinement = _refine(mesh, surface_scheme(scheme), True, wanted, features, frozenset(intact))
    rows = tuple(row if v in wanted else None for v, row in enumerate(refinement.rows))
    return Refinement(refinement.coarse, refinement.mesh, rows, refinement.children, refinement.features)


def _refine(mesh: PolygonMesh, scheme: SurfaceScheme, local: bool, wanted: frozenset[int] | None,
            features: SharpFeatures = NO_FEATURES, intact: frozenset[int] = frozenset()) -> Refinement:
    rules = scheme.rules
    if scheme.lattice.triangular:
        bad = [f for f, face in enumerate(mesh.faces) if len(face) != 3]
        if bad:
            raise ValueError(f"scheme {scheme.name!r} needs a triangle mesh; face {bad[0]} has {len(mesh.faces[bad[0]])} vertices")
    faces, children, face_edges = _child_topology(mesh, scheme.lattice)
    sharpness = None
    if scheme.sharp_features:
        # Bilinear has no neighbourhood: OpenSubdiv makes no holes and sharpens nothing for it.
        sharpness = _Sharpness(mesh, features, local, sharpen=scheme.name != bilinear.NAME)
    else:
        _refuse_features(mesh, scheme, features, local)
    refiner = _Refiner(mesh, scheme, local, wanted, sharpness, intact)
    step_rules = _ROWS[scheme.name]
    if scheme.quad_net_first and mesh.has_non_quads:
        # Kobbelt's rules need a quad net: a net with other faces is first made one by a
        # midpoint split. It keeps every vertex, so the limit still interpolates the cage.
        step_rules = _bilinear_rows
    rows = tuple(None if row is None else _clean(row) for row in step_rules(refiner, rules))
    # Non-manifold edges have non-manifold children; parallel edges need their face sides' edges.
    manifold = face_edges is None and not (sharpness and sharpness.non_manifold_edges)
    fine = PolygonMesh.from_faces(faces, len(rows), manifold=manifold, face_edges=face_edges)
    child_features = NO_FEATURES if sharpness is None else sharpness.child_features(children)
    return Refinement(mesh, fine, rows, tuple(children), child_features)
