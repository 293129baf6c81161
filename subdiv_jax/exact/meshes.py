"""Polygon-mesh connectivity for exact refinement (no geometry).

A mesh is a tuple of faces, each a tuple of vertex indices in counter-
clockwise order. Manifold meshes only: every directed edge appears at most
once. Boundaries are allowed (a local patch has one); rules that need a full
ring around a boundary vertex refuse it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

__all__ = ["PolygonMesh", "Ring"]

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

    @classmethod
    def from_faces(cls, faces: Sequence[Sequence[int]], num_vertices: int | None = None, *,
                   manifold: bool = True) -> "PolygonMesh":
        """The mesh of the given faces, checked.

        ``manifold=False`` accepts non-manifold input as OpenSubdiv does (an edge in more than two
        faces, two faces of the same winding on an edge, a face repeating a vertex); only
        :func:`subdiv_jax.exact.refinement.refine` with Catmull-Clark, Loop or bilinear handles such a
        mesh (``halfedges``, ``ring`` and ``face_across`` refuse it).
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
        mesh = cls(faces, num_vertices)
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
        """Undirected edges ``(min, max)`` in order of first appearance."""
        seen: dict[Edge, None] = {}
        for face in self.faces:
            for a, b in zip(face, face[1:] + face[:1]):
                seen[(a, b) if a < b else (b, a)] = None
        return tuple(seen)

    @cached_property
    def edge_index(self) -> dict[Edge, int]:
        return {edge: i for i, edge in enumerate(self.edges)}

    def edge_id(self, a: int, b: int) -> int:
        return self.edge_index[(a, b) if a < b else (b, a)]

    def face_across(self, a: int, b: int) -> int | None:
        """The face containing the directed edge b -> a (across the edge a -> b), or None on a boundary."""
        entry = self.halfedges.get((b, a))
        return None if entry is None else entry[0]

    @cached_property
    def vertex_faces(self) -> tuple[tuple[int, ...], ...]:
        lists: list[list[int]] = [[] for _ in range(self.num_vertices)]
        for f, face in enumerate(self.faces):
            for v in face:
                lists[v].append(f)
        return tuple(tuple(x) for x in lists)

    @cached_property
    def vertex_edges(self) -> tuple[tuple[int, ...], ...]:
        """For each vertex, the indices (into ``edges``) of its edges, in ``edges`` order."""
        lists: list[list[int]] = [[] for _ in range(self.num_vertices)]
        for e, (a, b) in enumerate(self.edges):
            lists[a].append(e)
            lists[b].append(e)
        return tuple(tuple(x) for x in lists)

    @cached_property
    def boundary_vertices(self) -> frozenset[int]:
        return frozenset(a for (a, b) in self.halfedges if (b, a) not in self.halfedges) | frozenset(
            b for (a, b) in self.halfedges if (b, a) not in self.halfedges
        )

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
