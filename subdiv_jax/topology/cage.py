"""Control cages: loading with polygon faces and sharp features intact, and topology checks.

``load_cage(path)`` reads OBJ (``v``/``f`` records, negative indices
counting back; texture and normal indices are ignored, so vertices are never
split at seams; comments, ``\\`` continuations and records without cage data
are skipped, unknown records warn once; ``t`` tag lines
give the sharp features, see :mod:`subdiv_jax.topology.features`), OFF and
PLY (via plyfile; no features), and USD (``.usda``/``.usdc``/``.usd``, a
UsdGeomMesh with its creases, corners, holes and boundary interpolation; needs
the ``usd`` extra) without triangulating polygons. ``Cage.from_arrays``
takes arrays (and ``features`` from ``sharp_features``). Non-manifold cages
load, faces that repeat a vertex too (OpenSubdiv's degenerate edges);
``Cage.manifold_cover`` cuts them into a manifold cage with the same limit
surface. Loading refuses out-of-range indices, faces of fewer than three
vertices, faces without area (unless they repeat a vertex) and non-finite
coordinates; ``Cage.check(scheme)`` raises a ValueError that names the
problem: sharp features (and, for the interpolatory schemes, non-manifold
cages and faces that repeat a vertex) for schemes without rules for them, a
non-manifold cut that would change a rule, or faces the scheme cannot take.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from subdiv_jax.exact.meshes import PolygonMesh, half_edges
from subdiv_jax.exact.refinement import sharpened_edge_instances, sharpened_features
from subdiv_jax.rules import bilinear
from subdiv_jax.rules.sharpness import INFINITELY_SHARP, NO_FEATURES, BoundaryInterpolation, CreaseMethod, SharpFeatures
from subdiv_jax.rules.surfaces import SHARP_SCHEMES, SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.topology.features import describe_features, parse_obj_tags

__all__ = ["Cage", "ManifoldCover", "load_cage"]


@dataclass(frozen=True, eq=False)
class Cage:
    """A control mesh: vertex positions, polygon faces (counter-clockwise) and sharp features.

    Attributes:
        vertices: float64 array (V, 3).
        mesh: the connectivity (faces as vertex-index tuples).
        features: edge and vertex sharpness, holes and options (default: none, OBJ's default options).
        scheme_hint: the scheme a file names (USD's ``subdivisionScheme``: ``"catmull-clark"``,
            ``"loop"``, ``"bilinear"`` or ``"none"``), else None. Only a hint: evaluation always
            takes the scheme as an argument.
    """

    vertices: np.ndarray
    mesh: PolygonMesh
    features: SharpFeatures = NO_FEATURES
    scheme_hint: str | None = None
    _covers: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # scheme name -> cover
    _plans: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # the last layout plan

    @property
    def faces(self) -> tuple[tuple[int, ...], ...]:
        return self.mesh.faces

    @classmethod
    def from_arrays(cls, vertices, faces: Sequence[Sequence[int]], *, features: SharpFeatures | None = None,
                    scheme_hint: str | None = None) -> "Cage":
        """A cage from (V, 3) positions, a list of faces (any polygon sizes) and optional sharp features.

        A face may repeat a vertex, as OpenSubdiv allows: (a, b, c, c) has a degenerate edge (c, c),
        an infinitely sharp edge of its own, and c becomes an infinitely sharp corner (see
        :meth:`manifold_cover`). ``features`` (e.g. from :func:`subdiv_jax.topology.features.sharp_features`)
        is checked against the mesh: a crease on a vertex pair that is not an edge, or a vertex or face
        index out of range, is a ValueError.
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"vertices must have shape (V, 3) with V >= 1, got {vertices.shape}")
        bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
        if bad.size:
            raise ValueError(f"vertex {bad[0]} has a non-finite coordinate {vertices[bad[0]].tolist()} ({bad.size} such vertices)")
        faces = [tuple(int(v) for v in face) for face in faces]
        if not faces:
            raise ValueError("the cage has no faces")
        for index, face in enumerate(faces):
            out = [v for v in face if not 0 <= v < len(vertices)]
            if out:
                raise ValueError(f"face {index} refers to vertex {out[0]}, outside 0..{len(vertices) - 1}")
        # Faces may repeat a vertex, as in OpenSubdiv: manifold_cover gives each such corner a copy of its own.
        mesh = PolygonMesh.from_faces(faces, len(vertices), manifold=False)  # Cage.check decides what a scheme takes
        cage = cls(vertices, mesh, scheme_hint=scheme_hint)
        cage._check_geometry()
        return cage if features is None else cage.with_features(features)

    def with_features(self, features: SharpFeatures) -> "Cage":
        """The same cage with other sharp features (checked against the mesh)."""
        self.mesh.check_features(features)
        return replace(self, features=features)

    def without_features(self) -> "Cage":
        """The same cage with no creases, corners or holes and default options: the explicit way to
        evaluate the smooth surface of a tagged cage."""
        return replace(self, features=NO_FEATURES)

    def _check_geometry(self) -> None:
        """Refuse faces without area, except those that repeat a vertex: OpenSubdiv's degenerate edges
        (v, v) give a face with fewer corners, possibly a curve or a point (its limit is one too)."""
        for index, face in enumerate(self.mesh.faces):
            if len(set(face)) != len(face):
                continue
            points = self.vertices[list(face)]
            normal = np.zeros(3)
            for k in range(len(face)):  # Newell's normal: zero for a face without area
                normal += np.cross(points[k], points[(k + 1) % len(face)])
            scale = np.ptp(points, axis=0).max()
            if scale == 0 or np.linalg.norm(normal) <= 1e-14 * scale**2:
                raise ValueError(f"face {index} {face} is degenerate (no area)")

    def check(self, scheme: SchemeLike) -> None:
        """Raise ValueError unless the scheme can evaluate this cage.

        Catmull-Clark, Loop, Loop-Warren and bilinear evaluate boundaries and sharp features (creases,
        corners and holes, infinitely sharp or semi-sharp, uniform or Chaikin) as OpenSubdiv defines
        them, and Catmull-Clark also its smooth triangles (``t smoothtriangles smooth``: one exact step
        with face weight 47/100 beside a triangle, all quads after it) and interior vertices of two
        faces (a smooth disk of K = 2 quads: S's eigenvalues 1, 1/4, 1/4, -1/4, 1/8, ..., so the limit
        exists, with mask 2/7, 2/7, 1/14 on the vertex, its two neighbours and the two opposite corners).
        Loop (and Loop-Warren) evaluate interior vertices of two triangles, a pillow of two faces on the
        same three vertices, with a disk whose edge between the centre's neighbours exists once per
        sector (Loop: beta(2) = 39/128, limit mask 8/21, 13/42, 13/42). (The option changes Catmull-Clark only, as in OpenSubdiv; like the other options it is no feature
        for the other schemes.) Non-manifold cages, faces that repeat a vertex included, are evaluated
        through their :meth:`manifold_cover`. Butterfly and Kobbelt's scheme evaluate open cages with
        their own boundary rules (the boundary limit curve is the four-point curve of the boundary
        polygon; :mod:`subdiv_jax.rules.butterfly`, :mod:`subdiv_jax.rules.kobbelt`) but have no rules
        for sharp features: creases, corners, holes, boundary interpolation ``none`` (holes at the
        boundary) and non-manifold cages (faces that repeat a vertex too) are refused for them;
        :meth:`without_features` drops features explicitly.
        """
        scheme = surface_scheme(scheme)
        cover = self.manifold_cover(scheme)
        (self if cover is None else cover.cage)._check_manifold(scheme)

    def manifold_cover(self, scheme: SchemeLike) -> "ManifoldCover | None":
        """The cage cut apart where it is not a manifold surface; None where there is nothing to cut.

        The edges are OpenSubdiv's (``mesh.face_edges``, see
        :meth:`~subdiv_jax.exact.meshes.PolygonMesh.from_faces`): a degenerate edge (v, v), and an edge
        met twice in one face, get an instance per occurrence. Around each vertex the face corners fall
        into fans, corners joined through manifold edges (two faces of opposite winding; not in
        ``mesh.non_manifold_edges``); a vertex with several fans (on an edge of three or more faces, a
        bow-tie, or repeated in a face, whose corners there lie in different fans) gets one copy per
        fan, and a vertex in no face is dropped; so a degenerate edge becomes a boundary edge between
        two copies. OpenSubdiv makes every edge it cuts infinitely sharp and such vertices corners,
        except on a non-manifold crease (two edges of three or more faces), whose crease rule reads only
        those two edges' far ends, which every fan keeps: so no rule reads across a cut, and the
        cover's limit surface is the cage's. The cover carries the sharpening OpenSubdiv gives the cage
        (:func:`~subdiv_jax.exact.refinement.sharpened_edge_instances`: each side its edge's sharpness,
        each copy its vertex's, the same holes), so that its cuts are not sharpened again. ValueError
        where a cut could change a rule (never for bilinear, whose rules read no neighbour): semi-sharp
        edges at a split vertex that is no corner, Chaikin decay (which averages over edges the cut
        separates) at a split vertex; and where a fan meets one face twice.
        """
        scheme = surface_scheme(scheme)
        if scheme.name not in self._covers:  # check() and every Surface of the cage ask again
            self._covers[scheme.name] = self._cut(scheme)
        return self._covers[scheme.name]

    def _cut(self, scheme: SurfaceScheme) -> "ManifoldCover | None":
        """:meth:`manifold_cover`, computed."""
        mesh, faces = self.mesh, self.mesh.faces
        fans = corner_fans(mesh)
        count = fans.count
        if (count == 1).all():
            return None
        copies = np.concatenate([[0], np.cumsum(count)])
        origin = np.repeat(np.arange(len(self.vertices)), count)
        corners = half_edges(mesh)
        cut_faces = [tuple(face.tolist()) for face in np.split(copies[corners.vertex] + fans.number, corners.first[1:])]
        for f, (face, cut) in enumerate(zip(faces, cut_faces)):
            if len(set(cut)) != len(cut):
                v = next(v for v, w in zip(face, cut) if cut.count(w) > 1)
                raise ValueError(f"face {f} {face} meets itself around vertex {v} (one fan of faces reaches both its "
                                 "corners there); such a non-manifold cage is not evaluated")
        # OpenSubdiv's sharpening of the cage, per edge instance (a cut side has its own edge's) and per vertex.
        sharpened, sharpness = sharpened_edge_instances(mesh, scheme, self.features)
        edges = {(cut_faces[f][c], cut_faces[f][(c + 1) % len(cut_faces[f])]): sharpness[e]
                 for e, x in enumerate(mesh.edge_sides) if sharpness[e] > 0 for f, c in x}
        vertices = {int(copy): s for v, s in sharpened.vertices.items() for copy in range(copies[v], copies[v + 1])}
        # A fan is consistently wound, so two sides on one edge in one fan at both ends wind oppositely.
        cut_mesh = PolygonMesh.from_faces(cut_faces, len(origin))
        # The cover's own sharpening adds only EDGE_AND_CORNER's corner at a copy left with one face
        # (of a crease vertex: _check_cut refuses it).
        cut_features = sharpened_features(cut_mesh, scheme, SharpFeatures(edges, vertices, sharpened.holes,
                                                                          sharpened.options))
        cut_features = replace(cut_features, sharpened=True)  # (bilinear: returned as given)
        for v in np.flatnonzero(count > 1):
            v = int(v)
            corner = sharpened.vertex(v) >= INFINITELY_SHARP
            self._check_cut(v, cut_mesh, cut_features, range(copies[v], copies[v + 1]), origin, scheme, corner)
        return ManifoldCover(Cage(self.vertices[origin], cut_mesh, cut_features, self.scheme_hint), origin,
                             mesh.face_edges)

    def _check_cut(self, v: int, cut: PolygonMesh, features: SharpFeatures, copies, origin: np.ndarray,
                   scheme: SurfaceScheme, corner: bool) -> None:
        """Refuse a split of vertex v (into ``copies`` of the cover ``cut`` with ``features``) under which a
        copy's rule could differ from v's."""
        where = f"vertex {v} (where {len(copies)} fans of faces meet)"
        if not scheme.sharp_features:
            raise ValueError(f"{where}: the cage is non-manifold; scheme {scheme.name!r} has no rules for non-manifold "
                             f"cages (they are evaluated for {', '.join(SHARP_SCHEMES)})")
        if scheme.name == bilinear.NAME:
            return  # its points read their own vertex, edge or face only
        around = {(int(origin[sum(cut.edges[e]) - copy]), features.edge(*cut.edges[e]))
                  for copy in copies for e in cut.vertex_edges[copy]}
        semi = any(0 < s < INFINITELY_SHARP for _, s in around)
        if features.options.crease_method is CreaseMethod.CHAIKIN and semi:
            raise ValueError(f"{where}: Chaikin decay of its semi-sharp edges averages over edges the cut separates; "
                             "such a cage is not evaluated")
        if corner:
            return  # its rule reads no neighbour
        ends = {w for w, s in around if s > 0}
        if semi or len(ends) != 2 or any(features.vertex(copy) >= INFINITELY_SHARP for copy in copies):
            raise ValueError(f"{where}: the cut would change its rule (it is neither a corner nor on one infinitely "
                             "sharp crease); such a non-manifold cage is not evaluated")

    def _check_manifold(self, scheme: SurfaceScheme) -> None:
        """:meth:`check` of a cage whose faces form fans around every vertex (its own cover)."""
        sharp = scheme.sharp_features
        if self.features.tagged and not sharp:
            raise ValueError(
                f"the cage carries {describe_features(self.features)}; scheme {scheme.name!r} has no rules for "
                f"sharp features (they are evaluated for {', '.join(SHARP_SCHEMES)}): drop them explicitly "
                "with cage.without_features() (the CLI's --drop-features) to evaluate the smooth surface"
            )
        if scheme.lattice.triangular:
            bad = [f for f, face in enumerate(self.faces) if len(face) != 3]
            if bad:
                raise ValueError(
                    f"scheme {scheme.name!r} needs a triangle mesh; face {bad[0]} has {len(self.faces[bad[0]])} "
                    f"vertices ({len(bad)} such faces): use catmull-clark (or kobbelt, bilinear), which take any "
                    "polygons, or triangulate the cage first, e.g. trimesh.load(path).export('triangles.obj')"
                )
        if self.mesh.boundary_vertices and not sharp and not scheme.boundary_rules:
            v = min(self.mesh.boundary_vertices)
            raise ValueError(
                f"the cage has a boundary (vertex {v} and {len(self.mesh.boundary_vertices) - 1} others); "
                f"scheme {scheme.name!r} has no boundary rules evaluated (boundaries are evaluated for "
                f"{', '.join(SHARP_SCHEMES)}), so only closed cages are supported: use one of those schemes, or close "
                "the cage's holes first"
            )
        if self.mesh.boundary_vertices and not sharp and self.features.options.boundary is BoundaryInterpolation.NONE:
            raise ValueError(
                f"the cage asks for boundary interpolation none (holes at its boundary); scheme {scheme.name!r} "
                "has no rules for holes, its boundaries follow its own boundary rules: drop the option with "
                "cage.without_features() (the CLI's --drop-features)"
            )
        if _closed_fans(self.mesh):
            # One fan at every vertex, each directed edge once: a ring around each interior vertex, two
            # boundary edges at each boundary vertex (the ends of its open fan).
            corners = half_edges(self.mesh)
            valence = np.bincount(corners.vertex, minlength=len(self.vertices))
            interior = np.ones(len(self.vertices), dtype=bool)
            interior[list(self.mesh.boundary_vertices)] = False
            if scheme.sharp_features or not (interior & (valence < 3)).any():
                return  # (else the loop below names the vertex)
        for v in range(len(self.vertices)):
            if v in self.mesh.boundary_vertices:
                self._check_boundary_fan(v)
            else:
                ring = self.mesh.ring(v)  # raises on non-manifold vertices
                if ring.valence < 3 and not scheme.sharp_features:  # the interpolatory stencils need three faces
                    raise ValueError(f"vertex {v} is an interior vertex of {ring.valence} faces; scheme {scheme.name!r}'s "
                                     "rules need at least 3 there (interior vertices of two faces are evaluated for "
                                     "catmull-clark and loop)")

    def _check_boundary_fan(self, v: int) -> None:
        """Refuse a boundary vertex whose faces are not one fan (a bow-tie: two boundaries meet there)."""
        mesh = self.mesh
        edges = [(a, b) for a, b in (mesh.edges[e] for e in mesh.vertex_edges[v])
                 if ((a, b) in mesh.halfedges) != ((b, a) in mesh.halfedges)]
        if len(edges) != 2:
            raise ValueError(f"vertex {v} is non-manifold: {len(edges)} boundary edges meet there (a bow-tie); "
                             "non-manifold cages are not evaluated")


@dataclass(frozen=True, eq=False)
class ManifoldCover:
    """A non-manifold cage cut into a manifold one (:meth:`Cage.manifold_cover`).

    Attributes:
        cage: the cut cage (its vertices copies of the original's), with the sharpened features.
        origin: (V',) for each of its vertices, the original vertex it copies; control points map
            as ``P[origin]``.
        sides: per face, per side (from corner c to c + 1), the cage's edge it lies on (OpenSubdiv's:
            the cage's ``mesh.face_edges``): sides on one edge are one curve of the limit surface (a
            tessellation shares their samples).
    """

    cage: Cage
    origin: np.ndarray
    sides: tuple[tuple[int, ...], ...]


# Records with no cage data: texture, normal and parameter vertices, lines, grouping, smoothing, materials.
_OBJ_IGNORED = frozenset({"vt", "vn", "vp", "l", "p", "o", "g", "s", "usemtl", "mtllib"})


def _obj_records(handle):
    """``(first line number, words)`` per record: ``#`` starts a comment, a trailing ``\\`` continues the line."""
    words, first = [], None
    for number, line in enumerate(handle, 1):
        line = line.split("#", 1)[0].rstrip()
        continued = line.endswith("\\")
        words.extend((line[:-1] if continued else line).split())
        first = number if first is None else first
        if not continued:
            if words:
                yield first, words
            words, first = [], None
    if words:
        yield first, words


def _obj_index(token: str, count: int) -> int:
    """The 0-based vertex of a face token ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``; negative ``v`` counts back."""
    index = int(token.split("/")[0])
    if index == 0:
        raise ValueError("OBJ indices start at 1")
    return index - 1 if index > 0 else count + index


def _read_obj(path: Path) -> tuple[list, list, list]:
    """Vertices, faces and the tag lines ``(line number, words after 't')``.

    Records without cage data (:data:`_OBJ_IGNORED`) are skipped; an unknown record type warns once,
    naming the line of its first use.
    """
    vertices, faces, tags, unknown = [], [], [], {}
    with open(path) as handle:
        for number, parts in _obj_records(handle):
            kind = parts[0]
            try:
                if kind == "v":
                    if len(parts) < 4:
                        raise ValueError("a vertex needs three coordinates")
                    vertices.append([float(x) for x in parts[1:4]])
                elif kind == "f":
                    faces.append([_obj_index(token, len(vertices)) for token in parts[1:]])
                elif kind == "t":
                    tags.append((number, parts[1:]))
                elif kind not in _OBJ_IGNORED:
                    unknown.setdefault(kind, number)
            except ValueError as error:
                raise ValueError(f"{path}:{number}: cannot read {' '.join(parts)!r} ({error})") from error
    for kind, number in unknown.items():
        warnings.warn(f"{path}:{number}: unknown OBJ record type {kind!r} ignored", stacklevel=3)
    return vertices, faces, tags


def _read_off(path: Path) -> tuple[list, list]:
    words = []
    with open(path) as handle:
        for line in handle:
            line = line.split("#", 1)[0]
            words.extend(line.split())
    if not words or not words[0].endswith("OFF"):
        raise ValueError(f"{path}: not an OFF file (no OFF header)")
    try:
        position = 1
        nv, nf = int(words[position]), int(words[position + 1])
        position += 3
        vertices = []
        for _ in range(nv):
            vertices.append([float(x) for x in words[position : position + 3]])
            position += 3
        faces = []
        for _ in range(nf):
            k = int(words[position])
            faces.append([int(x) for x in words[position + 1 : position + 1 + k]])
            position += 1 + k
    except (ValueError, IndexError) as error:
        raise ValueError(f"{path}: truncated or malformed OFF data") from error
    return vertices, faces


def _read_ply(path: Path) -> tuple[list, list]:
    from plyfile import PlyData

    data = PlyData.read(str(path))
    vertex = data["vertex"]
    vertices = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    names = [p.name for p in data["face"].properties]
    key = "vertex_indices" if "vertex_indices" in names else "vertex_index"
    faces = [list(map(int, face)) for face in data["face"][key]]
    return vertices.tolist(), faces


USD_SUFFIXES = (".usda", ".usdc", ".usd")


def load_cage(path: str | Path, *, prim: str | None = None) -> Cage:
    """Read a control cage from OBJ, OFF, PLY or USD, keeping quads, n-gons and sharp features intact.

    Args:
        path: ``.obj`` (with ``t`` tag lines), ``.off``, ``.ply``, or ``.usda``/``.usdc``/``.usd``
            (needs ``pip install subdiv-jax[usd]``).
        prim: for USD, the path of the UsdGeomMesh to read (default: the first mesh on the stage).

    Raises:
        ValueError: a missing or malformed file, bad topology, or a bad tag (naming ``path:line``).
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"no such file: {path}")
    suffix = path.suffix.lower()
    if prim is not None and suffix not in USD_SUFFIXES:
        raise ValueError(f"prim= is for USD files; {path} is {suffix!r}")
    if suffix in USD_SUFFIXES:
        from subdiv_jax.topology.usd import read_usd

        return read_usd(path, prim)
    readers = {".obj": _read_obj, ".off": _read_off, ".ply": _read_ply}
    if suffix not in readers:
        raise ValueError(f"unsupported cage format {path.suffix!r}; use .obj, .off, .ply, .usda, .usdc or .usd")
    vertices, faces, *tags = readers[suffix](path)
    try:
        cage = Cage.from_arrays(vertices, faces)
    except ValueError as error:  # the file's contents, not the caller's arrays: name the file
        raise ValueError(f"{path}: {error}") from None
    if not tags:  # OFF and PLY have no place for features
        return cage
    return replace(cage, features=parse_obj_tags(((str(path), n, words) for n, words in tags[0]), cage.mesh))


class CornerFans(NamedTuple):
    """Per corner (:class:`HalfEdges` order), ``number``: its fan among its vertex's fans, numbered in the
    order of their first corners; ``count`` (V,): each vertex's fans (0 for a vertex in no face)."""

    number: np.ndarray
    count: np.ndarray


def corner_fans(mesh: PolygonMesh) -> CornerFans:
    """The fans of face corners around each vertex (see :meth:`Cage.manifold_cover`): corners joined
    through manifold edges (two sides of opposite winding, not in ``mesh.non_manifold_edges``), kept
    with the mesh."""
    found = mesh._cache.get("corner fans")
    if found is not None:
        return found
    corners = half_edges(mesh)
    vertex, following = corners.vertex, corners.following
    if mesh.has_edge_instances:
        edge = np.fromiter((e for ids in mesh.face_edges for e in ids), dtype=np.int64, count=len(vertex))
        bad = np.zeros(len(mesh.edges), dtype=bool)
        bad[list(mesh.non_manifold_edges)] = True
    else:
        ends = np.sort(np.stack([vertex, vertex[following]]), axis=0)
        _, edge = np.unique(ends[0] * mesh.num_vertices + ends[1], return_inverse=True)
        edge = edge.reshape(-1)
        bad = None
    sides = np.argsort(edge, kind="stable")  # each edge's sides, face by face as ``edge_sides``
    count = np.bincount(edge)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    pair = np.flatnonzero(count == 2)
    h, g = sides[start[pair]], sides[start[pair] + 1]  # a -> b of f, b -> a of g where manifold
    rising = vertex < vertex[following]
    manifold = rising[h] != rising[g] if bad is None else ~bad[pair]
    h, g = h[manifold], g[manifold]
    # A fan's corners at a: (a of f, a of g); at b: (b of f, b of g).
    fan = connected_groups(len(vertex), np.concatenate([np.stack([h, following[g]], 1), np.stack([following[h], g], 1)]))
    _, first = np.unique(fan, return_index=True)  # each fan's first corner (labels are 0 .. L - 1)
    owner = vertex[first]
    fans = np.bincount(owner, minlength=mesh.num_vertices)
    ranked = np.lexsort((first, owner))
    number = np.empty(len(first), dtype=np.int64)
    number[ranked] = np.arange(len(first)) - np.concatenate([[0], np.cumsum(fans)[:-1]])[owner[ranked]]
    found = mesh._cache["corner fans"] = CornerFans(number[fan], fans)
    return found


def _closed_fans(mesh: PolygonMesh) -> bool:
    """Whether every vertex is in one fan of faces and no directed side repeats: the mesh is a manifold
    with ``halfedges`` and a ring (or one half disk) at each vertex."""
    found = mesh._cache.get("closed fans")
    if found is None:
        corners = half_edges(mesh)
        found = not (mesh.has_edge_instances or corners.duplicated or not (corner_fans(mesh).count == 1).all()) and (
            len(np.unique(corners.face * mesh.num_vertices + corners.vertex)) == len(corners.vertex))  # no repeats
        mesh._cache["closed fans"] = found
    return found


def closed_manifold(mesh: PolygonMesh) -> bool:
    """Whether the mesh is a manifold without boundary (:func:`_closed_fans` and every side has a twin)."""
    return _closed_fans(mesh) and bool((half_edges(mesh).twin >= 0).all())


def connected_groups(count: int, pairs) -> np.ndarray:
    """The connected component of each of ``count`` nodes joined by the index ``pairs``."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(count, count))
    return connected_components(graph, directed=False)[1]
