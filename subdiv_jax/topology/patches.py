"""Exact face tables on a user's mesh: configurations, matching, refinement.

``mesh_face_rows(mesh, scheme, f, n)`` gives, for every sample (i/n, j/n)
of face f (or of corner sub-face c of a non-quad face), the exact rows
(values, d/du, d/dv) over the mesh's control points. A face is matched onto
a configuration whose table exists: a regular patch, or the disk around one
extraordinary vertex (EV) at a corner of the face. The match is a
simultaneous walk over the faces of the configuration's disk and of the
mesh, and is accepted only if the vertices whose valence matters map to
mesh vertices of the same valence: every control point of the support for
Butterfly and Kobbelt, only the face's corners (valence and the faces
around them) for Loop, Catmull-Clark and bilinear, whose edge and face
stencils never depend on valence (``VALENCE_ONLY_IN_VERTEX_RULE``). A face
that matches nothing (two such EVs, an EV in the support but not at a corner,
a non-quad face, a Kobbelt net with non-quads) is refined once with the
scheme's exact rules and its children are resolved in turn, their rows
composed with the refinement matrix. Refining a face whose support reaches
an EV elsewhere, rather than tabulating it at its place in the EV's disk,
leaves children that are regular (or at the EV's corner) within a step or
two, whose tables every such face shares: the tables of one position in one
disk are few faces' each, wide, and slow to build at large n.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import NamedTuple
from functools import lru_cache
from fractions import Fraction


import math

import numpy as np

from subdiv_jax.exact.extraordinary import EVDisk, SectorKind, _compose, ev_disk
from subdiv_jax.exact.meshes import PolygonMesh, half_edges
from subdiv_jax.exact.refinement import edge_point_index, edge_point_of, face_point_index, refine, refine_part, sharpened_features
from subdiv_jax.rules import bilinear
from subdiv_jax.rules.parameterisation import Lattice
from subdiv_jax.rules.sharpness import NO_FEATURES, SharpFeatures, is_infinite, is_semi_sharp
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.tables.rounding import round_weight
from subdiv_jax.tables.surfaces import ev_face_table, face_support
from subdiv_jax.topology.cage import closed_manifold

__all__ = ["ArrayMatches", "FaceRows", "Tile", "array_matches", "face_tiles", "mesh_face_rows"]

Row = dict


@dataclass(frozen=True)
class FaceRows:
    """Exact rows of one face's samples over the mesh's vertices.

    Attributes:
        samples: the sample numerators (i, j), as :meth:`subdiv_jax.rules.parameterisation.Lattice.samples`.
        values, du, dv: one ``{mesh vertex: weight}`` row per sample (du/dv None where undefined).
        levels: how many refinement steps the deepest sample needed before a table applied.
    """

    samples: tuple[tuple[int, int], ...]
    values: tuple[Row, ...]
    du: tuple[Row | None, ...]
    dv: tuple[Row | None, ...]
    levels: int


@dataclass(frozen=True)
class Tile:
    """Samples of a face that one table covers, after ``level`` refinement steps.

    ``items`` are ``(sample index, table row)``: the sample's rows are the
    table's rows over ``columns`` (vertices of the level-``level`` mesh), and
    ``d/du, d/dv = jacobian^T (d/du', d/dv')``, with the integer Jacobian of
    the tile's refinement steps (one per tile: each child's depends on the
    child alone; None for the identity: tiles reached without a child step).
    """

    level: int
    table: object
    columns: tuple[int, ...]
    jacobian: tuple[tuple[int, int], tuple[int, int]] | None
    items: tuple[tuple[int, int], ...]


class _PartStep:
    """One refinement step of part of a level's mesh, with :class:`~subdiv_jax.exact.refinement.Refinement`'s
    interface over the whole level: ``rows[fine vertex]`` over the level's vertices, ``children[face]``
    (faces of the part only), ``edge_point``, ``face_point`` and ``vertex_point``.

    The part is refined as a local patch (its cut is no boundary: the level's features are already
    sharpened); vertices whose stencils the cut hides have None rows and are never used (the part
    reaches a few rings beyond the faces that need refining).
    """

    def __init__(self, coarse: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures, faces: list[int] | None,
                 needed: set[int] | None = None):
        self.coarse = coarse
        if faces is None:  # the whole level, refined as a mesh
            self.refinement = refine(coarse, scheme, features=features)
            self.vertices = None
            self.local = None
            self.face_index = None
            self.rows = self.refinement.rows
            self.children = dict(enumerate(self.refinement.children))
        else:
            vertices = sorted({v for f in faces for v in coarse.faces[f]})
            local = {v: k for k, v in enumerate(vertices)}
            part = _part_mesh(coarse, faces, local)
            face_index = {f: k for k, f in enumerate(faces)}
            part_features = SharpFeatures(
                {(local[a], local[b]): x for (a, b), x in features.edges.items()
                 if a in local and b in local and (min(local[a], local[b]), max(local[a], local[b])) in part.edge_index},
                {local[v]: x for v, x in features.vertices.items() if v in local},
                frozenset(face_index[f] for f in features.holes if f in face_index), features.options, sharpened=True)
            chosen = set(faces)
            intact = [local[v] for v in vertices if all(f in chosen for f in coarse.vertex_faces[v])]
            # Rows only where the next level can use them: the children of the faces around ``needed``.
            wanted = set()
            for f in needed if needed is not None else faces:
                k = face_index[f]
                wanted |= {u for c in _child_vertices(part, scheme.lattice, k) for u in c}
            self.refinement = refine_part(part, scheme, wanted, features=part_features, intact=intact)
            self.vertices, self.local, self.face_index = vertices, local, face_index
            self.rows = tuple(None if row is None else dict(zip(map(vertices.__getitem__, row), row.values()))
                              for row in self.refinement.rows)
            self.children = {f: self.refinement.children[k] for f, k in face_index.items()}
        self.mesh = self.refinement.mesh
        self.features = self.refinement.features

    def vertex_point(self, v: int) -> int:
        return v if self.local is None else self.local[v]

    def edge_point(self, a: int, b: int) -> int:
        if self.local is None:
            return self.refinement.edge_point(a, b)
        return self.refinement.edge_point(self.local[a], self.local[b])

    def face_point(self, f: int) -> int:
        return self.refinement.face_point(f if self.face_index is None else self.face_index[f])


class _Hierarchy:
    """A mesh and its exact refinements (with its sharp features), built on demand, with rows back to level 0.

    ``features[l]`` are level l's features as refinement sees them: level 0's sharpened
    (:func:`~subdiv_jax.exact.refinement.sharpened_features`), the others ``Refinement.features``.
    For the schemes with sharp rules a level refines only the faces that match no configuration
    (``pending``: at level 0 the cage's faces, then the children of pending faces) and a few rings
    around them, so that a semi-sharp feature costs its neighbourhood's refinement, not the cage's.
    So do Butterfly and Kobbelt on a closed mesh of their faces for a layout's ``resolutions`` (a face is
    pending where its match fails at one of the resolutions it holds samples of; a boundary would be
    the part's cut), so that an EV costs its neighbourhood's refinement.
    """

    RINGS = 3  # rings of faces refined around the pending ones: their children's supports and stencils

    def __init__(self, mesh: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures = NO_FEATURES,
                 resolutions: frozenset[int] | None = None):
        self.scheme = scheme
        self.meshes = [mesh]
        self.features = [sharpened(mesh, scheme, features)]
        self.steps: list[_PartStep] = []
        self._to_base: list[dict[int, Row]] = [{}]
        self._weight_floats: dict = {}
        semi = [s for s in (*features.edges.values(), *features.vertices.values()) if is_semi_sharp(s)]
        # Each level decays finite sharpness by at least 1 (Chaikin may average up to the largest value).
        self.semi_sharp_levels = math.ceil(max(semi)) if semi else 0
        self.sparse = scheme.sharp_features and not scheme.quad_net_first
        self.rings = self.RINGS
        if (not scheme.sharp_features and resolutions is not None and not mesh.boundary_vertices
                and all(len(face) == scheme.face_size for face in mesh.faces)):
            self.sparse, self.rings = True, scheme.support_rings  # wider stencils and supports
        self._pending = [frozenset(f for f in range(len(mesh.faces)) if f not in self.features[0].holes)]
        # With ``resolutions`` (a layout's), only faces that hold samples of them are refined further:
        # per pending face, its samples {n: {(i, j)}} (None: every sample of every resolution).
        self.resolutions = resolutions
        self._samples: list[dict | None] = [None]

    def mesh(self, level: int) -> PolygonMesh:
        while len(self.meshes) <= level:
            coarse, features = self.meshes[-1], self.features[-1]
            part = None
            if self.sparse:
                if self.scheme.sharp_features:
                    # Faces matched with arrays at level 0 have a configuration: no per-face search for them.
                    first = len(self.meshes) == 1
                    known = array_matches(coarse, self.scheme, features).matched if first else frozenset()
                    pending = {f for f in self._pending[-1]
                               if f not in known and _structure(coarse, features, self.scheme, coarse.faces[f]) is None}
                else:
                    held = self._samples[-1]
                    pending = {f for f in self._pending[-1]
                               if any(_match(coarse, features, self.scheme, coarse.faces[f], n) is None
                                      for n in (self.resolutions if held is None or held.get(f) is None else held[f]))}
                needed = _grow(coarse, pending, 1)
                part = sorted(_grow(coarse, needed, self.rings - 1))  # rings grow one by one from pending
                if len(needed) == len(coarse.faces):  # then part is every face too
                    part = None
            step = _PartStep(coarse, self.scheme, features, part, needed if part is not None else None)
            self.steps.append(step)
            self.meshes.append(step.mesh)
            self.features.append(step.features)
            self._to_base.append({})
            if self.sparse:
                self._pending.append(self._pending_children(len(self.meshes) - 2, pending, step))
        return self.meshes[level]

    def _pending_children(self, level: int, pending: set[int], step: "_PartStep") -> frozenset[int]:
        """The children of the pending faces that hold samples (all of them without ``resolutions``)."""
        if self.resolutions is None:
            return frozenset(c for f in pending for c in step.children[f])
        lattice, size = self.scheme.lattice, self.scheme.face_size
        held, below = self._samples[level], {}
        coarse = self.meshes[level]
        for f in pending:
            if level == 0 and len(coarse.faces[f]) != size:
                for c in step.children[f]:
                    below[c] = None
                continue
            if held is None or held.get(f) is None:
                # Level 0, or a non-quad's corner sub-faces (each takes every sample): every sample.
                for n in self.resolutions:
                    for child, points in zip(step.children[f], _split_samples(lattice, n)):
                        if points:
                            below.setdefault(child, {}).setdefault(n, set()).update(points)
                continue
            for n, points in held[f].items():
                for a, b in points:
                    child, a2, b2, _ = lattice.child_sample(n, a, b)
                    below.setdefault(step.children[f][child], {}).setdefault(n, set()).add((a2, b2))
        self._samples.append(below)
        return frozenset(below)

    def to_base(self, level: int, vertex: int) -> Row:
        """The level-``level`` vertex as exact weights of level-0 vertices."""
        cache = self._to_base[level]
        if vertex not in cache:
            if level == 0:
                cache[vertex] = {vertex: Fraction(1)}
            else:
                row: Row = {}
                step_row = self.steps[level - 1].rows[vertex]
                if step_row is None:
                    raise RuntimeError(f"internal: level-{level} vertex {vertex} lies outside the refined part")
                for u, w in step_row.items():
                    for t, x in self.to_base(level - 1, u).items():
                        row[t] = row.get(t, Fraction(0)) + w * x
                cache[vertex] = {t: x for t, x in row.items() if x != 0}
        return cache[vertex]

    def step_row_float(self, level: int, vertex: int) -> tuple[list[int], list[float]]:
        """The level-``level`` vertex's refinement row over level ``level - 1`` vertices, in float64.

        The step's exact weights correctly rounded (certified, once per distinct weight).
        """
        row = self.steps[level - 1].rows[vertex]
        return list(row), [self._float(w) for w in row.values()]

    def _float(self, weight) -> float:
        """The weight correctly rounded to float64 (a field element's once per distinct value)."""
        if type(weight) is Fraction:  # int / int is correctly rounded, and cheaper than hashing the Fraction
            return float(weight)
        irrational = hasattr(weight, "to_float")
        # A field element's hash is its rounded value: keyed by its coefficients instead.
        key = (weight.field.K, str(weight.poly)) if irrational else weight
        value = self._weight_floats.get(key)
        if value is None:
            value = self._weight_floats[key] = round_weight(weight)
        return value


@lru_cache(maxsize=256)
def _split_samples(lattice: Lattice, n: int) -> tuple[frozenset, ...]:
    """Per child of a split face, the numerators there of the face's samples at n (:meth:`Lattice.child_sample`)."""
    children: dict[int, set] = {}
    for a, b in lattice.samples(n):
        child, a2, b2, _ = lattice.child_sample(n, a, b)
        children.setdefault(child, set()).add((a2, b2))
    return tuple(frozenset(children.get(child, ())) for child in range(4))


def _kept(mesh: PolygonMesh, name: str, scheme: SurfaceScheme, features: SharpFeatures, build):
    """``build(mesh, scheme, features)``, kept with the mesh per scheme for those features (compared by identity)."""
    key = (name, scheme)
    entry = mesh._cache.get(key)
    if entry is None or entry[0] is not features:
        entry = mesh._cache[key] = (features, build(mesh, scheme, features))
    return entry[1]


def sharpened(mesh: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures) -> SharpFeatures:
    """:func:`~subdiv_jax.exact.refinement.sharpened_features`, kept with the mesh.

    A closed manifold mesh without features has nothing to sharpen (no boundary or non-manifold edge, no
    corner, no non-manifold vertex): only the flag is set, without visiting its vertices.
    """
    if (scheme.sharp_features and scheme.name != bilinear.NAME and not features.tagged and not features.sharpened
            and closed_manifold(mesh)):
        return _kept(mesh, "sharpened", scheme, features, lambda *_: replace(features, sharpened=True))
    return _kept(mesh, "sharpened", scheme, features, sharpened_features)


def _walk(disk: EVDisk, disk_face: tuple[int, ...], mesh: PolygonMesh, mesh_face: tuple[int, ...], needed: set[int],
          until: tuple[int, ...] | None = None, admit=None) -> dict[int, int] | None:
    """Map disk vertices to mesh vertices by walking both meshes face by face from a matched face.

    With ``until`` (mesh vertices), the walk goes breadth first and stops once
    they are all mapped: enough to locate a face, not to check a region.
    ``admit(disk vertex, mesh vertex)`` (optional) checks each pair once, when
    it is first found, and may reject it (most walks that fail meet another
    irregular vertex): a returned mapping has only admitted pairs.
    """
    if len(disk_face) != len(mesh_face):
        return None
    pairs = dict(zip(disk_face, mesh_face))
    back = {m: d for d, m in pairs.items()}
    if len(back) != len(pairs) or (admit is not None and not all(admit(d, m) for d, m in pairs.items())):
        return None
    # Faces are followed by id, across their own sides (face_beyond): two faces may join the same
    # vertices (a disk of two triangles), and parallel edges the same two ends.
    d_faces, m_faces = [disk_face], [mesh.face_of(mesh_face)]
    for step in _disk_walk(disk, disk_face, needed, until is not None):
        if step is None:  # the walk takes its next face
            if until is not None and all(v in back for v in until):
                return pairs
            continue
        slot, c, d_cycle = step
        d_face, m_here = d_faces[slot], m_faces[slot]
        a, b = d_face[c], d_face[(c + 1) % len(d_face)]
        m_other = mesh.face_beyond(m_here, pairs[a], pairs[b])
        if m_other is None:
            return None
        m_cycle = _cycle_from(mesh.faces[m_other], pairs[b])
        if len(m_cycle) != len(d_cycle):
            return None
        for dv, mv in zip(d_cycle, m_cycle):
            new = dv not in pairs
            if pairs.setdefault(dv, mv) != mv or back.setdefault(mv, dv) != dv:
                return None
            if new and admit is not None and not admit(dv, mv):
                return None
        d_faces.append(d_cycle)
        m_faces.append(m_other)
    return pairs


def _disk_walk(disk: EVDisk, disk_face: tuple[int, ...], needed, breadth_first: bool):
    """The course of :func:`_walk` over the disk's faces whose corners are all ``needed``, from ``disk_face``
    (it depends on the disk alone while the walk holds): per face reached, (the face it is reached from,
    by place in this order with ``disk_face`` 0, the side of that face it crosses, its cycle from that
    side's far end); None before the walk takes its next face (where a walk ``until`` may stop).
    Depth first, or breadth first."""
    start = disk.mesh.face_of(disk_face)
    queue = deque([(disk_face, start, 0)])
    take = queue.popleft if breadth_first else queue.pop
    seen, reached = {start}, 0
    while queue:
        yield None
        d_face, here, slot = take()
        for c in range(len(d_face)):
            other = disk.mesh.face_beyond(here, d_face[c], d_face[(c + 1) % len(d_face)])
            if other is None:
                continue
            cycle = _cycle_from(disk.mesh.faces[other], d_face[(c + 1) % len(d_face)])
            if not set(cycle) <= needed or other in seen:
                continue
            seen.add(other)
            reached += 1
            yield slot, c, cycle
            queue.append((cycle, other, reached))


def ev_neighbourhood(mesh: PolygonMesh, scheme: SchemeLike, vertex: int) -> dict[tuple[int, int, int], int] | None:
    """Disk coordinate -> mesh vertex for the faces around ``vertex``, or None if they are not the scheme's faces.

    Only the faces touching the vertex are matched (any valences beyond them):
    enough for masks supported there, such as the limit tangents.
    """
    scheme = surface_scheme(scheme)
    size = scheme.face_size
    faces = mesh.vertex_faces[vertex]
    if vertex in mesh.boundary_vertices or len(faces) < 3 or any(len(mesh.faces[f]) != size for f in faces):
        return None
    disk = ev_disk(scheme, len(faces))
    face = _cycle_from(mesh.faces[faces[0]], vertex)
    needed = {u for f in disk.mesh.vertex_faces[0] for u in disk.mesh.faces[f]}
    pairs = _walk(disk, disk.corner_face, mesh, face, needed)
    if pairs is None or not needed <= set(pairs):
        return None
    return {disk.coordinates[d]: m for d, m in pairs.items() if d in needed}


def _cycle_from(face: tuple[int, ...], start: int) -> tuple[int, ...]:
    i = face.index(start)
    return face[i:] + face[:i]


def _irregular_vertices(mesh: PolygonMesh, lattice: Lattice) -> frozenset[int]:
    """The mesh's irregular vertices: on a boundary, of another valence, or on a face of another size (once per mesh)."""
    key = ("irregular", lattice)
    if key not in mesh._cache:
        size, valence = lattice.face_size, lattice.regular_valence
        mesh._cache[key] = frozenset(
            v for v in range(mesh.num_vertices)
            if v in mesh.boundary_vertices or len(mesh.vertex_faces[v]) != valence
            or any(len(mesh.faces[f]) != size for f in mesh.vertex_faces[v]))
    return mesh._cache[key]


def _match(mesh: PolygonMesh, features: SharpFeatures, scheme: SurfaceScheme, face: tuple[int, ...], n: int):
    """(table, disk vertex -> mesh vertex) for a face that fits one configuration, else None (refine it)."""
    if not scheme.sharp_features:
        if scheme.boundary_rules and any(v in mesh.boundary_vertices for v in face):
            return _match_boundary(mesh, scheme, face, n)
        # Faces near irregular vertices, where refinement asks, are matched with arrays level by level
        # (in the mesh's rotation: corner 0 is the regular face's centre).
        f = mesh.face_of(face)
        near = array_matches(mesh, scheme, features, _ARRAY_RINGS)
        matched = near.match(f, n) if mesh.faces[f] == tuple(face) else False
        return _match_smooth(mesh, scheme, face, n) if matched is False else matched
    found = _structure(mesh, features, scheme, face)
    if found is None:
        return None
    configuration, disk, disk_face, pairs = found
    corners_at = None if disk_face == disk.corner_face else tuple(disk.coordinates[d] for d in disk_face)
    table = ev_face_table(scheme, configuration.faces, n, corners=corners_at, kind=configuration.kind)
    if not all(disk.index[c] in pairs for c in table.support):
        raise RuntimeError(f"internal: the support of a {configuration.kind.value} table leaves its corners' rings")
    return table, {c: pairs[disk.index[c]] for c in table.support}


def _structure(mesh: PolygonMesh, features: SharpFeatures, scheme: SurfaceScheme, face: tuple[int, ...]):
    """The configuration a face fits, whatever the resolution: (configuration, its disk, the face in the disk,
    disk vertex -> mesh vertex over the faces around the face's corners), or None (refine it).

    Kept with the mesh per face (the hierarchy asks it when it refines, each resolution's match again),
    for the features it was found with (compared by identity: hashing a feature set costs its size).
    """
    memo = mesh._cache.setdefault(("structure", scheme), {})
    entry = memo.get(face)
    if entry is None or entry[0] is not features:
        entry = memo[face] = (features, _find_structure(mesh, features, scheme, face))
    return entry[1]


def _find_structure(mesh: PolygonMesh, features: SharpFeatures, scheme: SurfaceScheme, face: tuple[int, ...]):
    lattice = scheme.lattice
    if len(face) != lattice.face_size:
        return None
    if _corners_only(scheme):
        # The face's limit is the patch of its own corners (bilinear): any face is the regular one.
        return _locate(mesh, features, scheme, face, 0, _Corner(SectorKind.SMOOTH, lattice.regular_valence, 0, True), None)
    corners = [_corner(mesh, features, scheme, face, v) for v in face]
    if any(c is None for c in corners):
        return None
    irregular = [c for c, corner in enumerate(corners) if not corner.regular]
    if len(irregular) > 1:
        return None
    if irregular:
        centre = irregular[0]
    else:  # a regular crease corner is the centre of a regular crease sector; else the plain regular disk
        centre = next((c for c, corner in enumerate(corners) if corner.kind is SectorKind.CREASE), 0)
    return _locate(mesh, features, scheme, face, centre, corners[centre], corners)


@lru_cache(maxsize=32)
def _corners_only(scheme: SurfaceScheme) -> bool:
    """Whether a face's limit depends on its own corners only (bilinear)."""
    return len(face_support(scheme)) == scheme.face_size


@dataclass(frozen=True)
class _Corner:
    """A face's corner as a configuration: the sector kind, its faces, the face's sector there
    (counted counter-clockwise from ray 0, or from any face of a smooth disk) and whether it is regular."""

    kind: SectorKind
    faces: int
    index: int
    regular: bool


def _corner(mesh: PolygonMesh, features: SharpFeatures, scheme: SurfaceScheme, face: tuple[int, ...], v: int) -> _Corner | None:
    """The configuration at corner v of the face, or None where it needs refinement (semi-sharp features,
    faces of another size in its sector). Raises for what refinement cannot turn into a configuration."""
    level = _level_sharpness(mesh, features)
    if v in level.semi_sharp_vertices:
        return None
    vertex_sharpness = features.vertex(v)
    sharp = level.infinite_edges_at.get(v, 0)
    fan, index = _sector_fan(mesh, features, v, face)
    if any(len(mesh.faces[f]) != scheme.face_size for f in fan):
        return None
    k = len(fan)
    corner = vertex_sharpness > 0
    if sharp == 0:
        kind = SectorKind.CORNER_DISK if corner else SectorKind.SMOOTH
    elif sharp == 1:
        kind = SectorKind.CORNER_DART if corner else SectorKind.DART
    else:
        kind = SectorKind.CORNER if corner or sharp > 2 else SectorKind.CREASE
    if k < kind.smallest(scheme.lattice.triangular):
        raise ValueError(f"vertex {v} is a {kind.value} vertex of {k} faces; {scheme.name!r} has no disk of "
                         f"fewer than {kind.smallest(scheme.lattice.triangular)} such faces")
    regular_faces = scheme.regular_valence if kind is SectorKind.SMOOTH else scheme.regular_valence // 2
    regular = kind in (SectorKind.SMOOTH, SectorKind.CREASE) and k == regular_faces
    return _Corner(kind, k, index, regular)


@dataclass(frozen=True)
class _LevelSharpness:
    """A mesh's features as matching asks about them, per edge ``(min, max)`` and vertex.

    Attributes:
        infinite_edges, semi_sharp_edges: the mesh's edges of each kind.
        semi_sharp_vertices: the semi-sharp vertices and the ends of semi-sharp edges.
        infinite_edges_at: per vertex, its number of infinitely sharp edges (absent: none).
    """

    infinite_edges: frozenset[tuple[int, int]]
    semi_sharp_edges: frozenset[tuple[int, int]]
    semi_sharp_vertices: frozenset[int]
    infinite_edges_at: dict[int, int]


def _level_sharpness(mesh: PolygonMesh, features: SharpFeatures) -> _LevelSharpness:
    """The features' summary for matching, kept with the mesh as :func:`_structure` keeps its configurations
    (corners and walks would otherwise compare the same Fractions again for every face around them)."""
    entry = mesh._cache.get("level sharpness")
    if entry is None or entry[0] is not features:
        edges = [(edge, s) for edge, s in features.edges.items() if edge in mesh.edge_index]
        infinite = frozenset(edge for edge, s in edges if is_infinite(s))
        semi = frozenset(edge for edge, s in edges if is_semi_sharp(s))
        at: dict[int, int] = {}
        for edge in infinite:
            for v in edge:
                at[v] = at.get(v, 0) + 1
        vertices = frozenset({v for v, s in features.vertices.items() if is_semi_sharp(s)} | {v for edge in semi for v in edge})
        entry = mesh._cache["level sharpness"] = (features, _LevelSharpness(infinite, semi, vertices, at))
    return entry[1]


def _sector_fan(mesh: PolygonMesh, features: SharpFeatures, v: int, face: tuple[int, ...]) -> tuple[list[int], int]:
    """The faces of the face's sector at v, counter-clockwise from the sector's first face, and the face's place.

    A sector runs between two sharp edges (boundary edges are sharp); a dart's or a smooth disk's is the
    whole disk, from the face after the sharp edge (dart) or from the face itself (smooth).
    """
    limit = len(mesh.vertex_faces[v])  # features.edges holds the sharp edges (s > 0) only
    this = mesh.face_of(face)
    first, steps = this, 0
    while steps <= limit:  # clockwise to the sector's first face: its edge (v, next) is sharp
        w = mesh.next_in_face(first, v)
        previous = None if ((v, w) if v < w else (w, v)) in features.edges else mesh.face_beyond(first, v, w)
        if previous is None:
            break
        first, steps = previous, steps + 1
        if first == this:
            break  # a smooth disk: start at the face itself
    fan = [first]
    while len(fan) <= limit:
        p = mesh.next_in_face(fan[-1], v, -1)
        following = None if ((p, v) if p < v else (v, p)) in features.edges else mesh.face_beyond(fan[-1], p, v)
        if following is None or following == first:
            break
        fan.append(following)
    return fan, fan.index(this)


def _locate(mesh: PolygonMesh, features: SharpFeatures, scheme: SurfaceScheme, face: tuple[int, ...], centre: int,
            configuration: _Corner, corners: list[_Corner] | None):
    """The face in the configuration around its corner ``centre`` (an index into the face), and the walk
    that maps the faces around its corners (which hold every table's support) onto the mesh; None if the
    mesh there is not the configuration (a corner's rule, an edge's sharpness, the faces themselves)."""
    lattice = scheme.lattice
    disk = ev_disk(scheme, configuration.faces, kind=configuration.kind)
    s = configuration.index
    points = ((0, 0), (1, 0), (0, 1)) if lattice.triangular else ((0, 0), (1, 0), (1, 1), (0, 1))
    centred = [disk.index[disk.coordinate(s, i, j)] for i, j in points]
    size = len(face)
    disk_face = tuple(centred[(c - centre) % size] for c in range(size))
    if corners is None:  # the face's own corners are its support
        pairs = _walk(disk, disk_face, mesh, face, set(disk_face))
        return None if pairs is None else (configuration, disk, disk_face, pairs)
    on_rays = {v for edge in disk.sharp_edges for v in edge}
    for c, d in enumerate(disk_face):
        if c != centre:  # the disk's other corners are regular, crease on a ray, else smooth
            expected = SectorKind.CREASE if d in on_rays else SectorKind.SMOOTH
            if not corners[c].regular or corners[c].kind is not expected:
                return None
    # The faces around the corners: they hold the support, and the other corners' edges are checked
    # below (the centre's sector is known already).
    rings = {u for d in disk_face for f in disk.mesh.vertex_faces[d] for u in disk.mesh.faces[f]}
    pairs = _walk(disk, disk_face, mesh, face, rings)
    if pairs is None or not rings <= set(pairs):
        return None
    level = _level_sharpness(mesh, features)
    for c, d in enumerate(disk_face):  # every edge at a corner as sharp as the configuration's (smooth or infinite)
        if c == centre:
            continue
        if corners[c].kind is SectorKind.SMOOTH and len(disk.mesh.vertex_edges[d]) != len(mesh.vertex_edges[pairs[d]]):
            return None
        for e in disk.mesh.vertex_edges[d]:
            a, b = disk.mesh.edges[e]
            u = pairs[a + b - d]
            edge = (pairs[d], u) if pairs[d] < u else (u, pairs[d])
            if edge not in mesh.edge_index:
                return None
            if ((a, b) in disk.sharp_edges) != (edge in level.infinite_edges) or edge in level.semi_sharp_edges:
                return None
    return configuration, disk, disk_face, pairs


def _match_smooth(mesh: PolygonMesh, scheme: SurfaceScheme, face: tuple[int, ...], n: int):
    """(table, disk vertex -> mesh vertex) for a face that fits one configuration, else None.

    The centre is the face's one irregular corner, or none (a regular patch)
    when no corner is irregular; the support walk then decides whether other
    irregular vertices nearby fall in the support (then None: refinement).
    For schemes whose valences matter only at vertex points only corners
    count. Two irregular corners need refinement.
    """
    lattice = scheme.lattice
    if len(face) != lattice.face_size:
        return None
    # Schemes without any boundary tables: layouts refuse boundaries up front (Cage.check). With them, a
    # face near the boundary fails the support walk below and is refined.
    if (not scheme.boundary_rules and mesh.boundary_vertices
            and any(v in mesh.boundary_vertices for v in _near(mesh, face, scheme.support_rings))):
        raise ValueError("the mesh has a boundary near this face; boundary rules are not implemented yet")
    # Only an irregular corner is a centre: a face with one elsewhere in its support is refined, and
    # its descendants are regular (or at an EV corner) within a few steps, with tables that many share.
    irregular_vertices = _irregular_vertices(mesh, lattice)
    centres = [v for v in face if v in irregular_vertices]
    if not centres:  # the support walk decides whether the irregular vertices nearby are in the support
        return _match_centre(mesh, scheme, face, n, face[0], lattice.regular_valence)
    if len(centres) > 1:
        return None
    return _match_centre(mesh, scheme, face, n, centres[0], len(mesh.vertex_faces[centres[0]]))


def _match_boundary(mesh: PolygonMesh, scheme: SurfaceScheme, face: tuple[int, ...], n: int):
    """(table, disk vertex -> mesh vertex) for a face of an interpolatory scheme at the boundary, else None.

    The centre is the face's boundary corner whose sector (its faces between its two boundary edges)
    has other than the regular count (3 triangles, 2 quads), or its first boundary corner when none
    has; any other irregular corner means refinement. The table is the centre's boundary sector's
    (``kind="crease"``); it applies where the mesh is the sector over the support and the two rings
    whose rules make it: every vertex there on the boundary exactly where the disk's is, with the
    disk's number of faces.
    """
    lattice = scheme.lattice
    size = lattice.face_size
    if len(face) != size:
        return None
    regular_count = lattice.regular_valence // 2
    fans = {c: _sector_fan(mesh, NO_FEATURES, v, face) for c, v in enumerate(face) if v in mesh.boundary_vertices}
    irregular = [c for c, v in enumerate(face)
                 if (len(fans[c][0]) != regular_count if c in fans else len(mesh.vertex_faces[v]) != lattice.regular_valence)]
    if len(irregular) > 1 or (irregular and irregular[0] not in fans):
        return None
    centre = irregular[0] if irregular else min(fans)
    fan, s = fans[centre]
    if any(len(mesh.faces[f]) != size for f in fan):
        return None
    located = _locate(mesh, NO_FEATURES, scheme, face, centre, _Corner(SectorKind.CREASE, len(fan), s, not irregular), None)
    if located is None:
        return None
    _, disk, disk_face, _ = located
    corners_at = None if disk_face == disk.corner_face else tuple(disk.coordinates[d] for d in disk_face)
    table = ev_face_table(scheme, len(fan), n, corners=corners_at, kind=SectorKind.CREASE)
    support = {disk.index[c] for c in table.support}
    region = set(support)
    for _ in range(2):
        region |= {u for d in region for f in disk.mesh.vertex_faces[d] for u in disk.mesh.faces[f]}
    if any(lattice.ring(i, j) >= disk.rings for _, i, j in (disk.coordinates[d] for d in region)):
        raise RuntimeError(f"internal: the support of a boundary table reaches the {disk.rings}-ring disk's cut")

    def admit(d: int, m: int) -> bool:
        return ((d in disk.mesh.boundary_vertices) == (m in mesh.boundary_vertices)
                and len(disk.mesh.vertex_faces[d]) == len(mesh.vertex_faces[m])
                and all(len(mesh.faces[f]) == size for f in mesh.vertex_faces[m]))

    pairs = _walk(disk, disk_face, mesh, face, region, admit=admit)
    if pairs is None or not region <= set(pairs):
        return None
    return table, {c: pairs[disk.index[c]] for c in table.support}


def _near(mesh: PolygonMesh, face: tuple[int, ...], rings: int) -> set[int]:
    """Vertices within ``rings`` face-rings of the face."""
    near = set(face)
    frontier = set(face)
    for _ in range(rings):
        frontier = {u for v in frontier for f in mesh.vertex_faces[v] for u in mesh.faces[f]} - near
        near |= frontier
    return near


def _match_centre(mesh: PolygonMesh, scheme: SurfaceScheme, face: tuple[int, ...], n: int, centre_vertex: int, valence: int):
    lattice = scheme.lattice
    size = lattice.face_size
    disk = ev_disk(scheme, valence)
    corner = disk.corner_face
    # Locate the face in the disk: align the disk's corner face with a mesh face at the centre vertex.
    if centre_vertex == face[0]:
        disk_face = corner  # the face is the configuration's corner face: nothing to locate
    else:
        start_face = _cycle_from(mesh.faces[mesh.vertex_faces[centre_vertex][0]], centre_vertex)
        near = _disk_within(scheme, valence, scheme.support_rings + 1)
        # Only locates the face: the walk over the support below checks the whole region.
        pairs = _walk(disk, corner, mesh, start_face, near, until=face)
        if pairs is None:
            return None
        back = {m: d for d, m in pairs.items()}
        if not all(v in back for v in face):
            return None
        disk_face = tuple(back[v] for v in face)
        if not any(_cycle_from(disk.mesh.faces[f], disk_face[0]) == disk_face for f in disk.mesh.vertex_faces[disk_face[0]]):
            return None  # the walk's path to the face crossed another irregularity
    corners = None if disk_face == corner else tuple(disk.coordinates[v] for v in disk_face)
    table = ev_face_table(scheme, valence, n, corners=corners)
    # Map the table's support, walking over the disk's faces out to the support's farthest ring.
    index = disk.index
    corners_only = scheme.valence_only_in_vertex_rule
    support = {index[c] for c in table.support}
    if corners_only:
        # Valences further out do not matter: walk the support's own faces only.
        region = support | set(disk_face)
    else:
        region = _disk_within(scheme, valence, max(lattice.ring(i, j) for _, i, j in table.support)) | set(disk_face)

    irregular_vertices = _irregular_vertices(mesh, lattice)

    def admit(d: int, m: int) -> bool:
        """Whether mesh vertex m can stand for disk vertex d of the support (True off the support)."""
        if d not in support:
            return True
        if m in mesh.boundary_vertices:
            return False
        if d == 0:
            return len(mesh.vertex_faces[m]) == valence and all(len(mesh.faces[f]) == size for f in mesh.vertex_faces[m])
        if corners_only:
            return d not in disk_face or m not in irregular_vertices
        return len(mesh.vertex_faces[m]) == lattice.regular_valence

    pairs = _walk(disk, disk_face, mesh, face, region, admit=admit)
    if pairs is None or not all(d in pairs for d in support):
        return None
    return table, {c: pairs[index[c]] for c in table.support}


@lru_cache(maxsize=1024)
def _disk_within(scheme: SurfaceScheme, valence: int, radius: int) -> frozenset[int]:
    """The disk vertices within ``radius`` rings of the centre."""
    ring = scheme.lattice.ring
    return frozenset(v for v, (_, i, j) in enumerate(ev_disk(scheme, valence).coordinates) if ring(i, j) <= radius)


def _child_vertices(mesh: PolygonMesh, lattice: Lattice, f: int) -> list[tuple[int, ...]]:
    """The fine vertices of face f's children after one step of ``mesh`` (refinement's numbering)."""
    centre = None if lattice.triangular else face_point_index(mesh, f)
    edge_point = _side_points(mesh, f) if mesh.has_edge_instances else (lambda a, b: edge_point_index(mesh, a, b))
    return lattice.child_faces(mesh.faces[f], int, edge_point, centre)


def _part_mesh(coarse: PolygonMesh, faces: list[int], local: dict[int, int]) -> PolygonMesh:
    """The faces of ``coarse`` in the local numbering; with edge instances each side keeps its own edge."""
    renamed = [tuple(local[v] for v in coarse.faces[f]) for f in faces]
    if not coarse.has_edge_instances:
        return PolygonMesh.from_faces(renamed, len(local))
    edges: dict[int, int] = {}
    sides = [tuple(edges.setdefault(e, len(edges)) for e in coarse.face_edges[f]) for f in faces]
    return PolygonMesh.from_faces(renamed, len(local), manifold=False, face_edges=sides)


def _grow(mesh: PolygonMesh, faces: set[int], rings: int) -> set[int]:
    """The faces and every face within ``rings`` rings of them (sharing a vertex, ring by ring)."""
    grown = set(faces)
    frontier = set(faces)
    for _ in range(rings):
        vertices = {v for f in frontier for v in mesh.faces[f]}
        frontier = {g for v in vertices for g in mesh.vertex_faces[v]} - grown
        grown |= frontier
    return grown


def _child_face(step: "_PartStep", face: tuple[int, ...], lattice: Lattice, child: int) -> tuple[int, ...]:
    """Child ``child`` of a face given in any rotation (in the mesh's orientation), in split order."""
    centre = None
    edge_point = step.edge_point
    if not lattice.triangular:
        f = step.coarse.halfedges[(face[0], face[1])][0]
        if _cycle_from(step.coarse.faces[f], face[0]) != tuple(face):
            raise ValueError(f"{face} is not a face of the mesh in its orientation")
        centre = step.face_point(f)
    elif step.coarse.has_edge_instances:
        f = step.coarse.face_of(face)
        if step.local is None:
            edge_point = _side_points(step.coarse, f)
        else:
            inner = _side_points(step.refinement.coarse, step.face_index[f])
            edge_point = lambda a, b: inner(step.local[a], step.local[b])  # noqa: E731
    return lattice.child_faces(face, step.vertex_point, edge_point, centre)[child]


def _side_points(mesh: PolygonMesh, f: int):
    """``edge_point(a, b)`` on the sides of face f (``edge_point_index`` of each side's own edge): with
    edge instances, parallel edges elsewhere join the same two vertices, and each has its point."""
    sides = mesh.side_edges(f)
    return lambda a, b: edge_point_of(mesh, sides[(a, b)])


def face_tiles(mesh: PolygonMesh, scheme: SchemeLike, f: int, n: int, subface: int | None = None,
               features: SharpFeatures = NO_FEATURES, resolutions: frozenset[int] | None = None) -> tuple[list[Tile], int]:
    """The tiles covering face f's samples at resolution n, and the number of samples.

    For a non-quad face of a quad scheme, ``subface`` c selects the corner
    sub-face of conventions.md (required there, refused elsewhere).
    ``features`` are the mesh's sharp features (a hole has no samples: refused).
    ``resolutions`` (optional, containing n): every resolution the caller will ask for, so that
    refinement covers only the faces that hold their samples (a layout's; the hierarchy is shared
    by the calls with the same set).
    """
    scheme = surface_scheme(scheme)
    lattice = scheme.lattice
    face = mesh.faces[f]
    size = lattice.face_size
    if resolutions is not None and n not in resolutions:
        raise ValueError(f"resolution {n} is not among the resolutions {sorted(resolutions)} given")
    hierarchy = _hierarchy(mesh, scheme, features, resolutions)
    if f in hierarchy.features[0].holes:
        raise ValueError(f"face {f} is a hole: it has no surface")
    samples = lattice.samples(n)
    start_level = 0
    start_face = face
    if len(face) != size:
        if lattice.triangular:
            raise ValueError(f"scheme {scheme.name!r} needs triangles; face {f} has {len(face)} corners")
        if subface is None or not 0 <= subface < len(face):
            raise ValueError(f"face {f} has {len(face)} corners: choose its corner sub-face 0..{len(face) - 1}")
        hierarchy.mesh(1)
        start_face, start_level = _child_face(hierarchy.steps[0], face, lattice, subface), 1
    elif subface is not None:
        raise ValueError(f"face {f} is a {'triangle' if size == 3 else 'quad'}; it has no sub-faces")
    items = [(k, a, b) for k, (a, b) in enumerate(samples)]
    if scheme.quad_net_first and start_level == 0 and mesh.has_non_quads:
        # The Kobbelt net of a mixed cage is its midpoint split: start one level down.
        hierarchy.mesh(1)
        work = [(_child_face(hierarchy.steps[0], face, lattice, c), 1, jac, child_items)
                for c, (jac, child_items) in _by_child(lattice, n, None, items).items()]
    else:
        work = [(start_face, start_level, None, items)]
    tiles: list[Tile] = []
    while work:
        current, level, jacobian, items = work.pop()
        if level > 8 + hierarchy.semi_sharp_levels:
            raise RuntimeError(f"face {f}: no configuration matched after {level - 1} refinement steps")
        matched = _match(hierarchy.mesh(level), hierarchy.features[level], scheme, current, n)
        if matched is not None:
            table, mapping = matched
            index = {s: r for r, s in enumerate(table.samples)}
            tiles.append(Tile(level, table, tuple(mapping[c] for c in table.support), jacobian,
                              tuple((k, index[(a, b)]) for k, a, b in items)))
            continue
        hierarchy.mesh(level + 1)
        if hierarchy.meshes[level].face_of(current) not in hierarchy.steps[level].children:
            raise RuntimeError(f"internal: face {f}: a level-{level} face to refine lies outside the refined part")
        for child, (composed, child_items) in _by_child(lattice, n, jacobian, items).items():
            work.append((_child_face(hierarchy.steps[level], current, lattice, child), level + 1, composed, child_items))
    return tiles, len(samples)


def _by_child(lattice: Lattice, n: int, jacobian, items) -> dict[int, tuple[tuple, list]]:
    """Samples (k, a, b) of a face by the child holding them: child -> (its Jacobian composed with ``jacobian``, samples there).

    A child's Jacobian depends on the child alone (see :meth:`~subdiv_jax.rules.parameterisation.Lattice.child_sample`).
    """
    children: dict[int, tuple[tuple, list]] = {}
    for k, a, b in items:
        child, a2, b2, local = lattice.child_sample(n, a, b)
        if child not in children:
            children[child] = (local if jacobian is None else _compose(local, jacobian), [])
        children[child][1].append((k, a2, b2))
    return children


def mesh_face_rows(
    mesh: PolygonMesh, scheme: SchemeLike, f: int, n: int, subface: int | None = None, only: set | None = None,
    features: SharpFeatures = NO_FEATURES, resolutions: frozenset[int] | None = None,
) -> FaceRows:
    """Exact rows of face f's samples at resolution n over the mesh's vertices (see :func:`face_tiles`).

    ``only`` (a set of sample numerators (i, j)) restricts the work to those
    samples; the others get ``{}`` rows (values) and None (derivatives).
    ``features``: the mesh's sharp features (e.g. ``cage.features``); ``resolutions`` as for :func:`face_tiles`.
    """
    scheme = surface_scheme(scheme)
    tiles, count = face_tiles(mesh, scheme, f, n, subface, features, resolutions)
    hierarchy = _hierarchy(mesh, scheme, features, resolutions)
    samples = scheme.lattice.samples(n)
    values: list = [{}] * count
    du: list = [None] * count
    dv: list = [None] * count
    for tile in tiles:
        table, columns = tile.table, list(tile.columns)
        jac = tile.jacobian or ((1, 0), (0, 1))
        for k, r in tile.items:
            if only is not None and samples[k] not in only:
                continue
            values[k] = _to_base(hierarchy, tile.level, columns, table.values[r])
            if table.du[r] is not None:
                gu = _to_base(hierarchy, tile.level, columns, table.du[r])
                gv = _to_base(hierarchy, tile.level, columns, table.dv[r])
                du[k] = _mix(jac[0][0], gu, jac[1][0], gv)
                dv[k] = _mix(jac[0][1], gu, jac[1][1], gv)
    return FaceRows(tuple(samples), tuple(values), tuple(du), tuple(dv), max(t.level for t in tiles))


def _to_base(hierarchy: _Hierarchy, level: int, columns: list[int], weights) -> Row:
    row: Row = {}
    for v, w in zip(columns, weights):
        if w:
            for t, x in hierarchy.to_base(level, v).items():
                row[t] = row.get(t, Fraction(0)) + w * x
    return {t: x for t, x in row.items() if x != 0}


def _mix(a: int, first: Row, b: int, second: Row) -> Row:
    row: Row = {}
    for source, scale in ((first, a), (second, b)):
        if scale:
            for t, x in source.items():
                row[t] = row.get(t, Fraction(0)) + scale * x
    return {t: x for t, x in row.items() if x != 0}


def _hierarchy(mesh: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures = NO_FEATURES,
               resolutions: frozenset[int] | None = None) -> _Hierarchy:
    """The mesh's refinement hierarchy for a scheme, features and resolutions, kept with the mesh (freed with it)."""
    key = ("hierarchy", scheme, features, resolutions)
    if key not in mesh._cache:
        mesh._cache[key] = _Hierarchy(mesh, scheme, features, resolutions)
    return mesh._cache[key]


class _Located(NamedTuple):
    """Faces of an interpolatory scheme located in one EV disk, before a table's support is walked (see
    :meth:`ArrayMatches.at`): the faces, per face its first half-edge, the disk's valence, the face in
    the disk and its corners' disk coordinates (None: the disk's corner face, which the table names so)."""

    faces: np.ndarray
    starts: np.ndarray
    valence: int
    disk_face: tuple[int, ...]
    corners: tuple[tuple[int, int, int], ...] | None


class ArrayMatches:
    """Faces of a mesh whose level-0 configuration is found with arrays, in groups of one configuration.

    For the schemes with sharp rules (Catmull-Clark, Loop), :func:`_find_structure` matches a face at
    level 0 when each of its corners is a smooth interior vertex (one closed fan of faces of the
    scheme's size, as many edges, no sharp edge, no vertex sharpness), all of them regular but at most
    one (of valence K >= 3 at corner c), and the walk over the faces around the corners meets no vertex
    twice. The faces of one (K, c) (or the regular faces) have the same neighbourhood, so walks by
    ``next`` and ``twin`` half-edges found on one of them (one whose own match reaches exactly the
    vertices they reach) reach the same places on every one that meets as many distinct vertices:
    :meth:`columns` maps the first face's table support onto the others. Such a group is
    (faces, per face the vertices its walks reach, the first face's vertices there).

    For Butterfly and Kobbelt (interpolatory: every valence in a support matters), on a mesh of the
    scheme's faces only, :func:`_match_smooth` takes a face with no boundary corner and at most one
    irregular one as the regular face (centre its corner 0) or the face at corner c of an EV of valence
    K; off corner 0 its first walk locates it in the EV's disk (sector s). Here the same walks are
    followed on every face at once (:func:`_walk_steps`: which faces a walk visits depends on the disk
    alone until it fails), one group per (K, c, s): a :class:`_Located`, whose faces :meth:`at`
    checks over the support of a resolution's table (the support walk), as the face's own match does.
    ``groups`` is empty where the scheme matches otherwise.
    """

    def __init__(self, mesh: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures, within: int | None = None):
        self.groups: list = []
        self._group_of = None  # interpolatory: per face its group (-1: none) and its row there
        self._checked: dict = {}
        lattice = scheme.lattice
        if _corners_only(scheme) or (scheme.quad_net_first and mesh.has_non_quads):
            return
        if not scheme.sharp_features:
            if not scheme.valence_only_in_vertex_rule and len(mesh.faces) and not mesh.has_edge_instances:
                self._locate(mesh, scheme, features, within)
            return
        size, regular = lattice.face_size, lattice.regular_valence
        corners, sizes, first, following, twin, face_of, *_ = half_edges(mesh)
        previous = np.empty_like(following)
        previous[following] = np.arange(len(corners))
        V = mesh.num_vertices
        # Smooth vertices: one closed fan of faces of the scheme's size, as many edges, no features.
        valence = np.bincount(corners, minlength=V)  # faces at each vertex (once per corner)
        smooth = np.zeros(V, dtype=bool)
        smooth[corners] = True
        smooth &= valence == np.bincount(np.array(mesh.edges, dtype=np.int64).reshape(-1), minlength=V)  # its edges
        smooth[corners[sizes[face_of] != size]] = False
        smooth[[v for edge in features.edges for v in edge]] = False
        smooth[list(features.vertices)] = False
        smooth[list(mesh.boundary_vertices)] = False
        start = np.zeros(V, dtype=np.int64)
        start[corners] = np.arange(len(corners))
        h, fan = start.copy(), np.zeros(V, dtype=np.int64)
        for step in range(1, int(valence.max()) + 1):
            h = np.where(h >= 0, twin[previous[np.maximum(h, 0)]], -1)
            fan[(fan == 0) & (h == start)] = step
            h[fan > 0] = -1
        smooth &= fan == valence
        fewest = SectorKind.SMOOTH.smallest(lattice.triangular)
        irregular = smooth & (valence != regular) & (valence >= fewest)
        smooth &= (valence == regular) | irregular
        holes = np.zeros(len(sizes), dtype=bool)
        holes[list(features.holes)] = True
        faces = np.flatnonzero((sizes == size) & ~holes)
        at_corners = corners[first[faces][:, None] + np.arange(size)]
        faces_ok = smooth[at_corners].all(axis=1) & (irregular[at_corners].sum(axis=1) <= 1)
        faces, at_corners = faces[faces_ok], at_corners[faces_ok]
        centre = np.argmax(irregular[at_corners], axis=1)  # 0 where every corner is regular
        centre_valence = valence[at_corners[np.arange(len(faces)), centre]]
        configuration = np.where(irregular[at_corners].any(axis=1), centre_valence, 0)
        for key in np.unique(configuration * size + centre).tolist():
            members = faces[configuration * size + centre == key]
            self._add_group(mesh, scheme, features, members, corners, first, following, twin, face_of)

    def _add_group(self, mesh, scheme, features, members, corners, first, following, twin, face_of) -> None:
        """Walks from a member's first half-edge over the faces around its corners, applied to all.

        The member walked first is one whose own match (:func:`_structure`) maps the faces around its
        corners onto exactly the vertices its walks reach, so that the walks' vertex count is the
        configuration's: a member whose walks reach fewer distinct vertices wraps around the mesh.
        """
        for template in members.tolist():
            region = {g for v in mesh.faces[template] for g in mesh.vertex_faces[v]}
            paths: dict[int, tuple] = {}
            queue, seen = deque([(int(first[template]), ())]), {int(first[template])}
            while queue:
                e, path = queue.popleft()
                paths.setdefault(int(corners[e]), path)
                for op, target in (("next", int(following[e])), ("twin", int(twin[e]))):
                    if target >= 0 and int(face_of[target]) in region and target not in seen:
                        seen.add(target)
                        queue.append((target, path + (op,)))
            found = _structure(mesh, features, scheme, mesh.faces[template])
            if found is not None and len(found[3]) == len(paths) and set(found[3].values()) == set(paths):
                break
        else:
            return
        steps = {"next": following, "twin": twin}
        reached = np.empty((len(members), len(paths)), dtype=np.int64)
        for column, path in enumerate(paths.values()):
            e = first[members]
            for op in path:
                e = np.where(e >= 0, steps[op][np.maximum(e, 0)], -1)
            reached[:, column] = np.where(e >= 0, corners[np.maximum(e, 0)], -1)
        ordered = np.sort(reached, axis=1)
        distinct = (ordered[:, 0] >= 0) & (np.diff(ordered, axis=1) != 0).all(axis=1)
        if distinct.any():
            self.groups.append((members[distinct], reached[distinct], reached[distinct][0].tolist()))

    def _locate(self, mesh: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures, within: int | None) -> None:
        """The interpolatory groups (:class:`_Located`), as :func:`_match_smooth` and :func:`_match_centre` decide;
        with ``within``, of the faces within that many rings of an irregular or boundary vertex only."""
        lattice = scheme.lattice
        size, regular = lattice.face_size, lattice.regular_valence
        corners, sizes, first, following, twin, *_ = half_edges(mesh)
        if (sizes != size).any():
            return
        self._scheme, self._arrays = scheme, (corners, following, twin)
        self._valence = np.bincount(corners, minlength=mesh.num_vertices)
        self._boundary = np.zeros(mesh.num_vertices, dtype=bool)
        self._boundary[list(mesh.boundary_vertices)] = True
        # The half-edge of each vertex in its first face (vertex_faces' order): where a first walk starts.
        _, first_corner = np.unique(corners, return_index=True)
        own = np.full(mesh.num_vertices, -1, dtype=np.int64)
        own[corners[first_corner]] = first_corner
        holes = np.zeros(len(sizes), dtype=bool)
        holes[list(features.holes)] = True
        at_corners = corners[first[:, None] + np.arange(size)]
        irregular = self._valence[at_corners] != regular
        candidate = ~self._boundary[at_corners].any(axis=1) & (irregular.sum(axis=1) <= 1) & ~holes
        if within is not None:
            near = self._boundary | (self._valence != regular)
            for _ in range(within):  # a ring of faces around the vertices so far, and their corners
                touching = near[at_corners].any(axis=1)
                near[at_corners[touching]] = True
            candidate &= near[at_corners].any(axis=1)
        faces = np.flatnonzero(candidate)
        self._group_of = np.full((len(sizes), 2), -1, dtype=np.int64)
        centre = np.argmax(irregular[faces], axis=1)  # 0 where every corner is regular: the regular face
        centre_vertex = at_corners[faces, centre]
        valence = self._valence[centre_vertex]
        fewest = SectorKind.SMOOTH.smallest(lattice.triangular)
        for k, c in np.unique(np.stack([valence, centre], axis=1), axis=0).tolist():
            if k < fewest:
                continue  # the face's own match refuses the disk
            chosen = (valence == k) & (centre == c)
            members = faces[chosen]
            disk = ev_disk(scheme, k)
            if c == 0:  # the face is the disk's corner face
                self._add_located(_Located(members, first[members], k, disk.corner_face, None))
                continue
            near = _disk_within(scheme, k, scheme.support_rings + 1)
            starts = own[centre_vertex[chosen]]
            for f in disk.mesh.vertex_faces[0]:
                cycle = _cycle_from(disk.mesh.faces[f], 0)
                disk_face = tuple(cycle[(i - c) % size] for i in range(size))
                steps = _walk_steps(scheme, k, disk.corner_face, near, disk_face)
                visited, images, ok = self._follow(disk.corner_face, steps, starts)
                if not set(disk_face) <= set(visited):
                    continue
                ok &= (images[:, [visited.index(d) for d in disk_face]] == at_corners[members]).all(axis=1)
                if ok.any():
                    corners_at = tuple(disk.coordinates[d] for d in disk_face)
                    self._add_located(_Located(members[ok], first[members[ok]], k, disk_face, corners_at))

    def _add_located(self, group: _Located) -> None:
        self._group_of[group.faces] = np.stack([np.full(len(group.faces), len(self.groups)),
                                                np.arange(len(group.faces))], axis=1)
        self.groups.append(group)

    def _follow(self, disk_face: tuple[int, ...], steps: tuple, starts: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
        """:func:`_walk`'s steps from each start half-edge (mesh face = ``disk_face``): the disk vertices in
        the order found, their mesh vertices (F, visited) and whether the walk holds (no boundary
        crossed, every disk vertex met on one mesh vertex, no mesh vertex twice)."""
        corners, following, twin = self._arrays
        where: dict[int, int] = {}
        images: list[np.ndarray] = []
        ok = np.ones(len(starts), dtype=bool)
        here = [starts]

        def see(cycle, e):
            for d in cycle:
                if d in where:
                    ok[images[where[d]] != corners[e]] = False
                else:
                    where[d] = len(images)
                    images.append(corners[e])
                e = following[e]

        see(disk_face, starts)
        for parent, side, cycle in steps:
            e = here[parent]
            for _ in range(side):
                e = following[e]
            e = twin[e]
            ok[e < 0] = False
            e = np.maximum(e, 0)
            here.append(e)
            see(cycle, e)
        images = np.stack(images, axis=1)
        ok &= (np.diff(np.sort(images, axis=1), axis=1) != 0).all(axis=1)
        return list(where), images, ok

    def at(self, group, n: int):
        """(which of the group's faces match at resolution n, (those faces, their vertices, the first one's)).

        A group of the schemes with sharp rules matches whatever n. A :class:`_Located` group's faces
        match where the walk over the disk out to the farthest ring of its table's support holds and
        maps the support onto interior vertices of the disk's valences (the centre K, the others
        regular), as in :func:`_match_centre`; none match where the support leaves the walk's faces.
        """
        if not isinstance(group, _Located):
            return np.ones(len(group[0]), dtype=bool), group
        _, ok, images = self._check(group, n)
        return ok, (group.faces[ok], images[ok], images[ok][0].tolist() if ok.any() else [])

    def _check(self, group: _Located, n: int) -> tuple:
        """(the table, which faces match, per face the mesh vertices of the table's support), kept per group and n."""
        key = (id(group), n)
        if key not in self._checked:
            scheme, k = self._scheme, group.valence
            table = ev_face_table(scheme, k, n, corners=group.corners)
            disk = ev_disk(scheme, k)
            support = [disk.index[c] for c in table.support]
            ring = max(scheme.lattice.ring(i, j) for _, i, j in table.support)
            region = _disk_within(scheme, k, ring) | set(group.disk_face)
            visited, images, ok = self._follow(group.disk_face, _walk_steps(scheme, k, group.disk_face, region, None),
                                               group.starts)
            if not set(support) <= set(visited):
                ok[:] = False
                images = images[:, :0]
            else:
                images = images[:, [visited.index(d) for d in support]]
                for d, m in zip(support, images.T):
                    ok &= ~self._boundary[m] & (self._valence[m] == (k if d == 0 else scheme.lattice.regular_valence))
            self._checked[key] = (table, ok, images)
        return self._checked[key]

    def match(self, f: int, n: int):
        """:func:`_match_smooth` of face f at n where the groups decide it: (table, support -> mesh vertex) or None;
        else ``False`` (a face of no group: the face's own match decides)."""
        if self._group_of is None or self._group_of[f, 0] < 0:
            return False
        g, row = self._group_of[f].tolist()
        table, ok, images = self._check(self.groups[g], n)
        if not ok[row]:
            return None
        return table, dict(zip(table.support, images[row].tolist()))

    @property
    def matched(self) -> frozenset[int]:
        """Every face of every group of the schemes with sharp rules (whatever the resolution)."""
        return frozenset(int(f) for group in self.groups if not isinstance(group, _Located) for f in group[0])

    @staticmethod
    def columns(group, tile: Tile) -> np.ndarray:
        """(F, m) per face of the group (as :meth:`at` gives it), its vertices at ``tile.columns`` of the
        group's first face's tile."""
        _, reached, vertices = group
        where = {v: k for k, v in enumerate(vertices)}
        return reached[:, [where[v] for v in tile.columns]]


# Rings around the irregular vertices within which a refined level's faces are matched with arrays: the faces
# refined on the level above see such a vertex within their support (3 rings), their children within 8.
_ARRAY_RINGS = 8


@lru_cache(maxsize=1024)
def _walk_steps(scheme: SurfaceScheme, valence: int, disk_face: tuple[int, ...], needed: frozenset[int],
                until: tuple[int, ...] | None) -> tuple[tuple[int, int, tuple[int, ...]], ...]:
    """:func:`_disk_walk`'s faces in the smooth disk of that valence while every check on the mesh holds,
    stopping where :func:`_walk` does once the disk vertices ``until`` are mapped (breadth first; else
    depth first, to the end)."""
    mapped, steps = set(disk_face), []
    for step in _disk_walk(ev_disk(scheme, valence), disk_face, needed, until is not None):
        if step is None:
            if until is not None and mapped.issuperset(until):
                break
            continue
        mapped.update(step[2])
        steps.append(step)
    return tuple(steps)


def array_matches(mesh: PolygonMesh, scheme: SurfaceScheme, features: SharpFeatures,
                  within: int | None = None) -> ArrayMatches:
    """:class:`ArrayMatches` of a mesh for a scheme and its (sharpened) features, kept with the mesh."""
    if within is None:
        return _kept(mesh, "array matches", scheme, features, ArrayMatches)
    return _kept(mesh, ("array matches", within), scheme, features,
                 lambda mesh, scheme, features: ArrayMatches(mesh, scheme, features, within))
