"""Polygon-mesh connectivity for exact refinement (no geometry).

A mesh is a tuple of faces, each a tuple of vertex indices in counter-
clockwise order. Manifold meshes only: every directed edge appears at most
once. Boundaries are allowed (a local patch has one); rules that need a full
ring around a boundary vertex refuse it.

Edges are named by their two vertices, except on meshes with edge instances
(OpenSubdiv's Vtr): non-manifold input whose faces have a degenerate side
(v, v) or an edge twice in one face, and refined levels with parallel edges
(two edges with the same two ends). There each face side names its edge
(``face_edges``), which :func:`subdiv_jax.exact.refinement.refine` and the
manifold cover of a cage (:mod:`subdiv_jax.topology.cage`) read, and faces are
found and crossed by their sides (``face_of``, ``face_beyond``,
``side_edges``; ``halfedges``, and with it ``face_across`` and ``ring``, refuse
one where a directed side repeats).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple, Sequence

import numpy as np

__all__ = ["HalfEdges", "PolygonMesh", "Ring", "half_edges"]

Edge = tuple[int, int]


@dataclass(frozen=True)
class Ring:
    """The neighbours around an interior vertex v, in the faces' rotation order.

    ``neighbours[j]`` is the j-th neighbour; ``faces[j]`` is the face that
    contains the corner ``(neighbours[j-1], v, neighbours[j])``.
    """

    vertex: int
    neighbours: tuple[int, ...]
    faces: tuple[int, ...]

    @property
    def valence(self) -> int:
        return len(self.neighbours)

    def starting_at(self, neighbour: int) -> "Ring":
        """The same ring rotated so that ``neighbours[0] == neighbour``."""
        j = self.neighbours.index(neighbour)
        return Ring(self.vertex, self.neighbours[j:] + self.neighbours[:j], self.faces[j:] + self.faces[:j])


@dataclass(frozen=True, eq=False)
class PolygonMesh:
    """Faces as tuples of vertex indices, counter-clockwise.

    Attributes:
        faces: the faces.
        num_vertices: vertices are ``0 .. num_vertices - 1``.
    """

    faces: tuple[tuple[int, ...], ...]
    num_vertices: int
    _cache: dict = field(default_factory=dict, repr=False, compare=False)
    # (edges, face_edges) where a vertex pair names several edges or an edge is degenerate; else None.
    _instances: tuple | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_faces(cls, faces: Sequence[Sequence[int]], num_vertices: int | None = None, *,
                   manifold: bool = True, face_edges: Sequence[Sequence[int]] | None = None) -> "PolygonMesh":
        """The mesh of the given faces, checked.

        ``manifold=False`` accepts non-manifold input as OpenSubdiv does (an edge in more than two
        faces, two faces of the same winding on an edge, a face repeating a vertex); only
        :func:`subdiv_jax.exact.refinement.refine` with Catmull-Clark, Loop or bilinear handles such a
        mesh (``halfedges``, ``ring`` and ``face_across`` refuse it). Its edges are OpenSubdiv's
        (``Vtr::Level::completeTopologyFromFaceVertices``): a side (a, b) is the first edge made for
        that pair, except that a degenerate side (v, v), and a side whose first edge this face already
        has, is an edge of its own; edges are numbered in order of first appearance, face by face,
        side by side.

        ``face_edges`` (with ``manifold=False``) gives the edges instead: ``face_edges[f][c]`` is the
        edge of side c, from ``faces[f][c]`` to ``faces[f][c + 1]``; the ids are ``0 .. E - 1`` and the
        sides of one edge have the same two ends.
        """
        faces = tuple(tuple(map(int, face)) for face in faces)
        if not faces:
            raise ValueError("the mesh has no faces")
        for index, face in enumerate(faces):
            if len(face) < 3:
                raise ValueError(f"face {index} has {len(face)} vertices; faces need at least 3")
            if manifold and len(set(face)) != len(face):
                raise ValueError(f"face {index} repeats a vertex: {face}")
            if min(face) < 0:
                raise ValueError(f"face {index} has a negative vertex index: {face}")
        used = max(map(max, faces)) + 1
        if num_vertices is None:
            num_vertices = used
        elif num_vertices < used:
            raise ValueError(f"a face refers to vertex {used - 1} but the mesh has {num_vertices} vertices")
        if face_edges is not None and manifold:
            raise ValueError("face_edges are for non-manifold meshes (manifold=False)")
        instances = None
        if face_edges is not None:
            instances = _given_edges(faces, face_edges)
        elif not manifold:
            instances = _vtr_edges(faces)
        mesh = cls(faces, num_vertices, _instances=instances)
        if manifold:
            mesh.halfedges  # validates manifoldness now
        return mesh

    @cached_property
    def halfedges(self) -> dict[Edge, tuple[int, int]]:
        """``(a, b) -> (face, corner of a)`` for every directed edge a -> b of a face."""
        result: dict[Edge, tuple[int, int]] = {}
        for f, face in enumerate(self.faces):
            for corner, edge in enumerate(zip(face, face[1:] + face[:1])):
                if edge in result:
                    raise ValueError(
                        f"non-manifold or inconsistently oriented mesh: the directed edge {edge[0]}->{edge[1]} "
                        f"appears in faces {result[edge][0]} and {f}"
                    )
                result[edge] = (f, corner)
        return result

    @cached_property
    def edges(self) -> tuple[Edge, ...]:
        """Undirected edges ``(min, max)`` in order of first appearance (with edge instances, a pair may
        recur and an edge may be degenerate, ``(v, v)``)."""
        if self._instances is not None:
            return self._instances[0]
        seen: dict[Edge, None] = {}
        for face in self.faces:
            for a, b in zip(face, face[1:] + face[:1]):
                seen[(a, b) if a < b else (b, a)] = None
        return tuple(seen)

    @cached_property
    def face_edges(self) -> tuple[tuple[int, ...], ...]:
        """``face_edges[f][c]``: the edge (index into ``edges``) of side c of face f, from ``faces[f][c]`` to ``faces[f][c + 1]``."""
        if self._instances is not None:
            return self._instances[1]
        index = self.edge_index
        return tuple(tuple(index[(a, b) if a < b else (b, a)] for a, b in zip(face, face[1:] + face[:1]))
                     for face in self.faces)

    @cached_property
    def edge_sides(self) -> tuple[tuple[tuple[int, int], ...], ...]:
        """``edge_sides[e]``: the face sides on edge e, as ``(face, corner where the side starts)``, face by face."""
        sides: list[list[tuple[int, int]]] = [[] for _ in self.edges]
        for f, ids in enumerate(self.face_edges):
            for c, e in enumerate(ids):
                sides[e].append((f, c))
        return tuple(map(tuple, sides))

    @cached_property
    def non_manifold_edges(self) -> frozenset[int]:
        """OpenSubdiv's non-manifold edges: of more than two faces, of two faces of the same winding, and
        the edge instances of ``from_faces`` (a degenerate edge (v, v); both edges of a vertex pair that
        one face's sides meet twice)."""
        faces = self.faces

        def rising(f: int, c: int) -> bool:
            return faces[f][c] < faces[f][(c + 1) % len(faces[f])]

        bad = {e for e, x in enumerate(self.edge_sides)
               if len(x) > 2 or (len(x) == 2 and rising(*x[0]) == rising(*x[1]))}
        if self.has_edge_instances:
            bad.update(e for e, (a, b) in enumerate(self.edges) if a == b)
            for ids in self.face_edges:
                pairs = [self.edges[e] for e in ids]
                bad.update(e for e, pair in zip(ids, pairs) if pairs.count(pair) > 1)
        return frozenset(bad)

    @property
    def has_edge_instances(self) -> bool:
        """Whether a vertex pair names several edges or an edge is degenerate (see ``from_faces``)."""
        return self._instances is not None

    @cached_property
    def edge_index(self) -> dict[Edge, int]:
        """``(min, max) -> edge``; with edge instances, the pair's first edge."""
        if self._instances is None:
            return {edge: i for i, edge in enumerate(self.edges)}
        index: dict[Edge, int] = {}
        for i, edge in enumerate(self.edges):
            index.setdefault(edge, i)
        return index

    @cached_property
    def _pair_edges(self) -> dict[Edge, tuple[int, ...]]:
        pairs: dict[Edge, list[int]] = {}
        for i, edge in enumerate(self.edges):
            pairs.setdefault(edge, []).append(i)
        return {edge: tuple(ids) for edge, ids in pairs.items()}

    def edges_between(self, a: int, b: int) -> tuple[int, ...]:
        """Every edge with the ends a and b (one, unless the mesh has edge instances; none if no edge)."""
        key = (a, b) if a < b else (b, a)
        if self._instances is None:
            return (self.edge_index[key],) if key in self.edge_index else ()
        return self._pair_edges.get(key, ())

    def edge_id(self, a: int, b: int) -> int:
        """The edge with the ends a and b (ValueError where several edges have them)."""
        if self._instances is not None and len(self.edges_between(a, b)) > 1:
            raise ValueError(f"the vertices {a} and {b} are the ends of {len(self.edges_between(a, b))} edges; "
                             "name the edge by its face side (face_edges)")
        return self.edge_index[(a, b) if a < b else (b, a)]

    def face_across(self, a: int, b: int) -> int | None:
        """The face containing the directed edge b -> a (across the edge a -> b), or None on a boundary."""
        entry = self.halfedges.get((b, a))
        return None if entry is None else entry[0]

    def face_of(self, face: Sequence[int]) -> int:
        """The face with these corners in this cyclic order (any rotation); KeyError if none.

        Without edge instances the side ``face[0] -> face[1]`` names it (as ``halfedges``); with them
        (two faces may share a directed side) the whole cycle does, and a cycle of two faces is refused.
        """
        if self._instances is None:
            return self.halfedges[(face[0], face[1])][0]
        found = self._cycles.get(_least_rotation(face))
        if found is None:
            raise KeyError(f"no face {tuple(face)}")
        if found < 0:
            raise ValueError(f"two faces have the corners {tuple(face)}")
        return found

    def face_beyond(self, f: int, a: int, b: int) -> int | None:
        """The face across side a -> b of face f: the other face of that side's edge, which runs b -> a
        there; None where there is none (a boundary, an edge of more faces or of one winding).

        Without edge instances, ``face_across(a, b)``; with them the side's edge (``face_edges``) decides,
        so that parallel edges (two edges with the same ends) lead to their own faces.
        """
        if self._instances is None:
            return self.face_across(a, b)
        face = self.faces[f]
        size = len(face)
        c = next(c for c in range(size) if face[c] == a and face[(c + 1) % size] == b)
        sides = self.edge_sides[self.face_edges[f][c]]
        if len(sides) != 2:
            return None
        (g, d), = [side for side in sides if side != (f, c)]
        other = self.faces[g]
        return g if (other[d], other[(d + 1) % len(other)]) == (b, a) else None

    def side_edges(self, f: int) -> dict[Edge, int]:
        """``{(a, b): edge}`` for each side of face f, both directions (an edge by its face side: with edge
        instances two edges elsewhere may have the same ends)."""
        face, ids = self.faces[f], self.face_edges[f]
        sides = {}
        for c, e in enumerate(ids):
            a, b = face[c], face[(c + 1) % len(face)]
            sides[(a, b)] = sides[(b, a)] = e
        return sides

    @cached_property
    def _cycles(self) -> dict[tuple[int, ...], int]:
        """Each face's least rotation -> the face (-1 where several faces have it)."""
        cycles: dict[tuple[int, ...], int] = {}
        for f, face in enumerate(self.faces):
            key = _least_rotation(face)
            cycles[key] = -1 if key in cycles else f
        return cycles

    @cached_property
    def vertex_faces(self) -> tuple[tuple[int, ...], ...]:
        """For each vertex, its faces in face order (a face once per corner there)."""
        corners = half_edges(self)
        order = np.argsort(corners.vertex, kind="stable")
        faces = corners.face[order].tolist()
        bounds = np.concatenate([[0], np.cumsum(np.bincount(corners.vertex, minlength=self.num_vertices))]).tolist()
        return tuple(tuple(faces[a:b]) for a, b in zip(bounds[:-1], bounds[1:]))

    @cached_property
    def vertex_edges(self) -> tuple[tuple[int, ...], ...]:
        """For each vertex, the indices (into ``edges``) of its edges, in ``edges`` order."""
        ends = np.array(self.edges, dtype=np.int64).reshape(-1)  # a, b of each edge in turn
        order = np.argsort(ends, kind="stable")
        edges = (order // 2).tolist()
        bounds = np.concatenate([[0], np.cumsum(np.bincount(ends, minlength=self.num_vertices))]).tolist()
        return tuple(tuple(edges[a:b]) for a, b in zip(bounds[:-1], bounds[1:]))

    @cached_property
    def boundary_vertices(self) -> frozenset[int]:
        """The ends of edges of one face side (with edge instances, by ``face_edges``)."""
        if self._instances is not None:
            return frozenset(v for e, sides in enumerate(self.edge_sides) if len(sides) == 1 for v in self.edges[e])
        corners = half_edges(self)
        if corners.duplicated:
            self.halfedges  # raises: a directed edge twice
        alone = corners.twin < 0
        return frozenset(corners.vertex[alone].tolist()) | frozenset(corners.vertex[corners.following[alone]].tolist())

    @cached_property
    def has_non_quads(self) -> bool:
        return any(len(face) != 4 for face in self.faces)

    def check_features(self, features) -> None:
        """Raise ValueError unless every crease of ``features`` (SharpFeatures) is an edge and every index is in range."""
        for (a, b) in features.edges:
            if (a, b) not in self.edge_index:
                if not (0 <= a < self.num_vertices and 0 <= b < self.num_vertices):
                    raise ValueError(f"crease ({a}, {b}) refers to a vertex outside 0..{self.num_vertices - 1}")
                raise ValueError(f"crease ({a}, {b}) is not an edge of the mesh")
        for v in features.vertices:
            if not 0 <= v < self.num_vertices:
                raise ValueError(f"corner vertex {v} is outside 0..{self.num_vertices - 1}")
        for f in features.holes:
            if not 0 <= f < len(self.faces):
                raise ValueError(f"hole face {f} is outside 0..{len(self.faces) - 1}")

    def next_in_face(self, f: int, v: int, step: int = 1) -> int:
        face = self.faces[f]
        return face[(face.index(v) + step) % len(face)]

    def ring(self, v: int) -> Ring:
        """The ordered ring of an interior vertex (ValueError on a boundary or isolated vertex)."""
        key = ("ring", v)
        if key in self._cache:
            return self._cache[key]
        if not self.vertex_faces[v]:
            raise ValueError(f"vertex {v} belongs to no face")
        if v in self.boundary_vertices:
            raise ValueError(f"vertex {v} is on a boundary; boundary rules are not implemented")
        start = self.vertex_faces[v][0]
        neighbours, faces = [], []
        f = start
        while True:
            w = self.next_in_face(f, v)
            faces.append(f)
            neighbours.append(w)
            f = self.face_across(v, w)
            if f == start:
                break
            if len(faces) > len(self.vertex_faces[v]):
                raise ValueError(f"the faces around vertex {v} do not form a single fan (non-manifold vertex)")
        if len(faces) != len(self.vertex_faces[v]):
            raise ValueError(f"the faces around vertex {v} do not form a single fan (non-manifold vertex)")
        ring = Ring(v, tuple(neighbours), tuple(faces))
        self._cache[key] = ring
        return ring

    def valence(self, v: int) -> int:
        """Number of edges at v (for interior vertices, the number of faces)."""
        return sum(1 for (a, b) in self.edges if v in (a, b)) if v in self.boundary_vertices else len(self.vertex_faces[v])


class HalfEdges(NamedTuple):
    """A mesh's face sides as arrays, one per corner in face order (the side from that corner to the next).

    Attributes:
        vertex: (C,) the corner's vertex.
        sizes: (F,) the face sizes.
        first: (F,) each face's first corner.
        following: (C,) the next corner in its face.
        twin: (C,) the side running the other way (b -> a for a -> b), -1 where none (a boundary); where a
            directed side repeats (``duplicated``), one of them.
        face: (C,) the corner's face.
        duplicated: whether a directed side a -> b occurs twice.
    """

    vertex: np.ndarray
    sizes: np.ndarray
    first: np.ndarray
    following: np.ndarray
    twin: np.ndarray
    face: np.ndarray
    duplicated: bool


def half_edges(mesh: PolygonMesh) -> HalfEdges:
    """:class:`HalfEdges` of the mesh, kept with it."""
    found = mesh._cache.get("half edges")
    if found is None:
        sizes = np.fromiter(map(len, mesh.faces), dtype=np.int64, count=len(mesh.faces))
        vertex = np.fromiter((v for face in mesh.faces for v in face), dtype=np.int64, count=int(sizes.sum()))
        first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        face = np.repeat(np.arange(len(sizes)), sizes)
        following = np.arange(len(vertex)) + 1
        following[first + sizes - 1] = first
        V = mesh.num_vertices
        code = vertex * V + vertex[following]
        ranked = np.argsort(code)
        ordered = code[ranked]
        back = vertex[following] * V + vertex
        at = np.minimum(np.searchsorted(ordered, back), len(code) - 1)
        twin = np.where(ordered[at] == back, ranked[at], -1)
        found = mesh._cache["half edges"] = HalfEdges(vertex, sizes, first, following, twin, face,
                                                       bool((ordered[1:] == ordered[:-1]).any()))
    return found


def _vtr_edges(faces: tuple[tuple[int, ...], ...]) -> tuple | None:
    """``(edges, face_edges)`` as OpenSubdiv's Vtr makes them from face vertices, or None where they are
    one edge per vertex pair (no degenerate side, no edge twice in one face)."""
    edges: list[Edge] = []
    last_face: list[int] = []
    first: dict[Edge, int] = {}  # Vtr's findEdge: the first edge of the pair
    face_edges = []
    for f, face in enumerate(faces):
        sides = []
        for a, b in zip(face, face[1:] + face[:1]):
            key = (a, b) if a < b else (b, a)
            e = first.get(key) if a != b else None
            if e is None or last_face[e] == f:  # new, degenerate, or already a side of this face
                e = len(edges)
                edges.append(key)
                last_face.append(f)
                first.setdefault(key, e)
            last_face[e] = f
            sides.append(e)
        face_edges.append(tuple(sides))
    if len(edges) == len(first) and all(a != b for a, b in edges):
        return None
    return tuple(edges), tuple(face_edges)


def _given_edges(faces: tuple[tuple[int, ...], ...], face_edges: Sequence[Sequence[int]]) -> tuple:
    """``(edges, face_edges)`` from explicit face sides, checked: one id per side, ids ``0 .. E - 1``,
    each edge's sides with the same ends."""
    face_edges = tuple(tuple(map(int, ids)) for ids in face_edges)
    if len(face_edges) != len(faces) or any(len(ids) != len(face) for ids, face in zip(face_edges, faces)):
        raise ValueError("face_edges needs one edge per side of every face")
    ends: dict[int, Edge] = {}
    for f, (face, ids) in enumerate(zip(faces, face_edges)):
        for e, a, b in zip(ids, face, face[1:] + face[:1]):
            key = (a, b) if a < b else (b, a)
            if ends.setdefault(e, key) != key:
                raise ValueError(f"edge {e} is the side ({a}, {b}) of face {f} but also joins {ends[e]}")
    if sorted(ends) != list(range(len(ends))):
        raise ValueError(f"face_edges must number the edges 0 .. {len(ends) - 1}")
    return tuple(ends[e] for e in range(len(ends))), face_edges


def _least_rotation(face: Sequence[int]) -> tuple[int, ...]:
    """The face's rotation that is least as a tuple (one name per cyclic order)."""
    face = tuple(face)
    return min(face[c:] + face[:c] for c in range(len(face)))
