"""The sample layout of a whole cage: patches, shared points, triangles, float tables.

A *patch* is a face, or a corner sub-face of a non-quad face in a quad
scheme (conventions.md). Uniform resolution n: every patch of a triangle
scheme and of an all-quad cage uses n; when a quad scheme's cage has
non-quads, sub-faces use n and whole quads 2n, so that every cage edge gets
2n segments from both sides and the tessellation stays watertight.

Adaptive resolution (one count per face): a face's patches use its own count
for their interior grids; every cage edge carries the largest count its two
faces ask for (see :func:`_patch_sides`), so both faces sample it at the same
exact parameters k/e; a strip of triangles joins each side to the interior
grid (see :func:`_patch_samples`). A patch's samples then come from tables at
several resolutions (its own, and each side's), all exact limit points.

Every boundary sample gets a key that names its limit point exactly (a cage
vertex, a rational position on a cage edge or on a spoke of an n-gon, the
centre of an n-gon); samples with equal keys are one global point, and a
patch's interior samples are points of their own. A point's first sample
(its owner) evaluates it; the global points are the groups' outputs in
order, so evaluation needs no permutation.

Every piece of a patch that one table covers (a whole patch, or a tile of a
patch that needed refinement steps) is that table's rows over its support's
control points: cage vertices, or vertices of the refined meshes. Those
refined vertices are gathered as *extended control points*, columns
``V + k`` after the cage's V, formed level by level: each from the points of
the level above by its refinement row (``refined_gather``,
``refined_weights``: the exact step weights correctly rounded), so that a
row stays as narrow as one step's stencil. Pieces with the same table rows
share one float matrix and differ only in gather indices, whatever their
level; no matrix is composed per patch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache

import numpy as np
from tqdm import tqdm

from subdiv_jax.exact.extraordinary import SectorKind, ev_disk
from subdiv_jax.exact.refinement import sharpened_features
from subdiv_jax.rules.parameterisation import Lattice
from subdiv_jax.rules.sharpness import is_infinite, is_semi_sharp
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.topology.cage import Cage
from subdiv_jax.tables.tangents import ev_tangent_masks, sector_tangent_masks
from subdiv_jax.topology.patches import _corner, _cycle_from, _hierarchy, _walk, ev_neighbourhood, face_tiles

__all__ = ["Group", "NormalEstimates", "SurfaceLayout", "surface_layout"]


@dataclass(frozen=True, eq=False)
class Group:
    """Samples of patches evaluated by one batched product.

    Either a shared matrix ``values`` (S, m) with ``gather`` (F, m), or a
    bank of matrices ``values`` (K, S, m), zero-padded, member f using
    ``values[bank_index[f]]`` (pieces whose table rows few others share). ``du``/``dv``
    likewise (NaN rows where undefined). ``gather`` indexes the extended
    control points (see :class:`SurfaceLayout`). A shared group's rows are
    ``table``'s ``rows``, its derivatives taken to the patch's parameters by
    the integer ``jacobian`` of its refinement steps (see
    :class:`~subdiv_jax.topology.patches.Tile`; None for the identity). ``patches`` are the members' patch
    indices, in order; ``valid`` picks the real rows of the flattened (F S)
    output (identity for shared groups), and ``samples`` names the output
    sample of each output row.

    Output order: a stacked group's rows are face-major, (F, S) flattened then
    ``valid``. A shared group runs in blocks of ``faces_per_block`` consecutive
    faces (the last block takes the remainder; one block when F is small), each
    block sample-major: its (S, faces) rows flattened, so that one block's
    products stay in cache and come out in the product's natural layout.
    """

    patches: np.ndarray
    gather: np.ndarray
    values: np.ndarray
    du: np.ndarray | None
    dv: np.ndarray | None
    shared: bool
    valid: np.ndarray
    samples: np.ndarray
    table: object = None
    rows: tuple = ()
    single: dict | None = None
    faces_per_block: int = 0
    jacobian: tuple | None = None
    bank_index: np.ndarray | None = None
    _stacked: dict = field(default_factory=dict, repr=False)

    def stacked(self, kinds: tuple[str, ...], dtype) -> tuple[np.ndarray, bool]:
        """The kinds' matrices stacked along the rows with NaN rows zeroed, and whether any row was NaN (cached)."""
        key = (kinds, np.dtype(dtype).name)
        if key not in self._stacked:
            matrices = [self.matrix(kind, dtype) for kind in kinds]
            self._stacked[key] = (np.concatenate([np.nan_to_num(m, nan=0.0) for m in matrices], axis=-2),
                                  any(np.isnan(m).any() for m in matrices))
        return self._stacked[key]

    @property
    def block_faces(self) -> int:
        """Faces per block as the group runs (the last block takes the remainder); all of them when per face."""
        return _evaluated_block(len(self.gather), self.faces_per_block)

    def output_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(member, matrix row) of each output row, in output order."""
        rows = self.values.shape[-2]
        if not self.shared:
            return np.divmod(np.arange(len(self.gather) * rows)[self.valid], rows)
        face, row = np.meshgrid(np.arange(len(self.gather)), np.arange(rows), indexing="ij")
        return _block_order(face, self.faces_per_block), _block_order(row, self.faces_per_block)

    def matrix(self, kind: str, dtype) -> np.ndarray:
        """The group's matrix of ``values``, ``du`` or ``dv`` in float32 or float64.

        Values are the table's correctly rounded values in that dtype, and so
        are derivatives where no refinement step turned the parameters;
        turned derivatives are float64 sums, rounded.
        """
        if np.dtype(dtype) == np.float32:
            if self.shared:
                return _table_rows(self.table, self.rows, self.jacobian, kind, np.float32)
            if self.single is not None:
                return self.single[kind]
        return np.asarray(getattr(self, kind), dtype=dtype)


@dataclass(frozen=True, eq=False)
class NormalEstimates:
    """Normals of rows without ``du x dv`` (rows of a normals array: points, or sides).

    Attributes:
        rows: the rows without a derivative in their patch's parameters.
        triangles: (F, 3) point triangles around them on their side, rotated to start at the point.
        owner: per triangle, its row in ``rows``.
        tangent_rows, tangent_gather, tangent_weights: the rows of ``rows`` that have limit tangent
            masks, the masks (U, 2, m) and the cage vertices (U, m) they weigh (None when none do).
    """

    rows: np.ndarray
    triangles: np.ndarray
    owner: np.ndarray
    tangent_rows: np.ndarray | None = None
    tangent_gather: np.ndarray | None = None
    tangent_weights: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class SurfaceLayout:
    """Everything about a cage's tessellation that does not depend on positions.

    Attributes:
        scheme, n: the scheme and nominal resolution (the largest per-face count when adaptive).
        patch_face, patch_subface, patch_n: per patch, the input face, the sub-face (-1 for
            whole faces) and the resolution of its interior grid.
        patch_sides: per patch, the segments on each of its sides (counter-clockwise from
            side j = 0), equal to ``patch_n`` everywhere in a uniform layout.
        sample_patch, sample_ij, sample_n: per output sample (patch order), its patch and
            its parameter ``(i, j) / n``.
        sample_point: per output sample, its global point.
        point_source: per global point, the output sample it is evaluated from (its owner:
            the first sample of that point).
        triangles: (T, 3) global point indices, counter-clockwise.
        triangle_patch: per triangle, its patch.
        groups: the batched products of the owner samples; their valid outputs concatenated,
            in group order, are the global points in order (``point_source`` lists their samples).
        repeat_groups: the products of the other samples (a point seen again by another patch),
            needed only for per-patch derivatives.
        sample_row: per output sample, its row in the concatenated outputs of ``groups`` then
            ``repeat_groups``.
        num_vertices: number of cage vertices.
        sample_undefined: per output sample, True where its patch has no derivative there.
        undefined: global points whose derivatives do not exist in their owner's parameters (EVs,
            sector centres), and those on a degenerate cage edge (v, v), where ``du x dv`` vanishes:
            the points whose normals are estimated.
        fallback_triangles: the triangles around those points on the owner's side (see
            ``normal_triangles``), the point first, for their normals.
        fallback_owner: for each fallback triangle, its row in ``undefined``.
        adaptive: True when built from per-face counts.
        tangent_rows, tangent_gather, tangent_weights: for the rows of ``undefined`` that are
            extraordinary cage vertices of an approximating scheme or centres of its dart, crease
            and corner sectors (on the owner's side), their two limit tangent masks (U, 2, m) over
            the cage vertices ``tangent_gather`` (U, m); see
            :func:`subdiv_jax.tables.tangents.ev_tangent_masks` and
            :func:`~subdiv_jax.tables.tangents.sector_tangent_masks`.
        refined_gather, refined_weights, refined_blocks: the extended control points X after
            the cage's (None when no piece needed refinement): ``X[V + k]`` is
            ``refined_weights[k] . X[refined_gather[k]]`` (R, w), zero-padded, a vertex of a
            refined mesh from the points of the level above, all earlier in X; the
            refined levels start at rows ``refined_blocks[:-1]`` and a level's rows read only
            points before its first (``refined_blocks[-1]`` is R; see :meth:`extension`).
        normal_triangles: (T, 3) per triangle corner, its *side* row: a side of a point is a set of
            faces around it joined across edges that are not infinitely sharp (one side off sharp
            features: the row is the point; the side of the point's owner is row ``point`` too,
            further sides rows ``num_points + k``), like OBJ's ``f v//vn``.
        side_point: per side row (N,), its global point (``side_point[:num_points]`` is the identity).
        side_sample: per side row, the output sample whose patch's normal is the side's: the
            point's owner for the first ``num_points``, else the side's first sample.
        side_estimates: the normals of the sides beyond ``num_points`` without a derivative
            (rows counted in the side rows); None when there are none.
        side_groups, side_rows: the products of the derivatives at the samples of the sides beyond
            ``num_points`` (repeats, evaluated again here so that side normals cost those rows only),
            and per such side its row in their concatenated outputs.
    """

    scheme: SurfaceScheme
    n: int
    patch_face: np.ndarray
    patch_subface: np.ndarray
    patch_n: np.ndarray
    patch_sides: np.ndarray
    sample_patch: np.ndarray
    sample_ij: np.ndarray
    sample_n: np.ndarray
    sample_point: np.ndarray
    point_source: np.ndarray
    triangles: np.ndarray
    triangle_patch: np.ndarray
    groups: tuple[Group, ...]
    repeat_groups: tuple[Group, ...]
    sample_row: np.ndarray
    num_vertices: int
    sample_undefined: np.ndarray
    undefined: np.ndarray
    fallback_triangles: np.ndarray
    fallback_owner: np.ndarray
    adaptive: bool = False
    tangent_rows: np.ndarray | None = None
    tangent_gather: np.ndarray | None = None
    tangent_weights: np.ndarray | None = None
    refined_gather: np.ndarray | None = None
    refined_weights: np.ndarray | None = None
    refined_blocks: np.ndarray | None = None
    normal_triangles: np.ndarray | None = None
    side_point: np.ndarray | None = None
    side_sample: np.ndarray | None = None
    side_estimates: NormalEstimates | None = None
    side_groups: tuple[Group, ...] = ()
    side_rows: np.ndarray | None = None

    @property
    def num_points(self) -> int:
        return len(self.point_source)

    @property
    def num_sides(self) -> int:
        return self.num_points if self.side_point is None else len(self.side_point)

    @property
    def point_estimates(self) -> NormalEstimates:
        """The normals of the points without a derivative (``undefined`` and its fallbacks), as one record."""
        return NormalEstimates(self.undefined, self.fallback_triangles, self.fallback_owner, self.tangent_rows,
                               self.tangent_gather, self.tangent_weights)

    def extension(self):
        """E (V + R, V) sparse, with the extended control points ``E @ P`` (the groups' columns)."""
        from scipy.sparse import csr_matrix, identity, vstack

        extension = identity(self.num_vertices, format="csr")
        if self.refined_gather is None:
            return extension
        width = self.refined_gather.shape[1]
        for start, stop in zip(self.refined_blocks[:-1], self.refined_blocks[1:]):
            count = stop - start
            rows = csr_matrix((self.refined_weights[start:stop].ravel(),
                               (np.repeat(np.arange(count), width), self.refined_gather[start:stop].ravel())),
                              shape=(count, self.num_vertices + start))
            extension = vstack([extension, rows @ extension], format="csr")
        return extension


def _edge_key(a: int, b: int, t: Fraction):
    """The point at parameter t from a towards b on the cage edge (a, b)."""
    if t == 0:
        return ("v", a)
    if t == 1:
        return ("v", b)
    return ("e", a, b, t) if a < b else ("e", b, a, 1 - t)


def _boundary_keys(face: tuple[int, ...], subface: int | None, lattice: Lattice, r: int, edges=None):
    """A function (i, j) -> key for samples on the patch boundary, or None inside.

    ``edges``: per side of the face, the cage edge it lies on (:attr:`~subdiv_jax.topology.cage.ManifoldCover.sides`),
    where edges are not named by their two vertices alone (a degenerate edge (v, v), an edge twice in
    one face): its keys then name the edge too; None: they are.
    """
    k = len(face)
    f_id = face  # faces are unique tuples; use them as the face's name

    def side_key(side: int, t: Fraction):
        """The point at t along the face's side from face[side]."""
        key = _edge_key(face[side], face[(side + 1) % k], t)
        return key if edges is None or key[0] == "v" else key + (edges[side],)

    if subface is None:

        def key(i, j):
            position = lattice.boundary_position(r, i, j)
            if position is None:
                return None
            return side_key(*position)

        return key
    c = subface

    def spoke(edge: int, t: Fraction):
        """Point at t from the midpoint of edge (v_edge, v_edge+1) towards the face centre."""
        if t == 0:
            return side_key(edge, Fraction(1, 2))
        if t == 1:
            return ("c", f_id)
        return ("s", f_id, edge, t)

    def key(i, j):
        if j == 0:  # v_c -> e_c: first half of edge (c, c+1)
            return side_key(c, Fraction(i, 2 * r))
        if i == r:  # e_c -> F
            return spoke(c, Fraction(j, r))
        if j == r:  # F -> e_{c-1}
            return spoke((c - 1) % k, Fraction(i, r))
        if i == 0:  # e_{c-1} -> v_c: second half of edge (c-1, c)
            return side_key((c - 1) % k, Fraction(1, 2) + Fraction(r - j, 2 * r))
        return None

    return key


def _grid_triangles(lattice: Lattice, r: int, index, offset: int = 0) -> list[tuple[int, int, int]]:
    """The regular triangulation of a size-r grid whose point (i, j) is ``index[(i + offset, j + offset)]``."""
    out = []

    def at(i, j):
        return index[(i + offset, j + offset)]

    for j in range(r):
        for i in range(r - j if lattice.triangular else r):
            if not lattice.triangular:
                out += [(at(i, j), at(i + 1, j), at(i + 1, j + 1)), (at(i, j), at(i + 1, j + 1), at(i, j + 1))]
            else:
                out.append((at(i, j), at(i + 1, j), at(i, j + 1)))
                if i + j + 2 <= r:
                    out.append((at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)))
    return out


def _inner_ring(lattice: Lattice, r: int) -> tuple[list[list[tuple[int, int, int]]], int]:
    """Per side, the inner ring's samples ``(resolution, i, j)`` that a stitching strip joins to the side.

    The ring is the patch grid one step in from the boundary; when the grid has no
    such ring (quads with r = 1, triangles with r <= 2) it is the patch centre.
    """
    if not lattice.triangular:
        if r <= 2:
            return [[(2, 1, 1)]] * 4, 0
        m = r - 2
        sides = [[(1 + t, 1) for t in range(m + 1)], [(r - 1, 1 + t) for t in range(m + 1)],
                 [(r - 1 - t, r - 1) for t in range(m + 1)], [(1, r - 1 - t) for t in range(m + 1)]]
    else:
        if r <= 3:
            return [[(3, 1, 1)]] * 3, 0
        m = r - 3
        sides = [[(1 + t, 1) for t in range(m + 1)], [(r - 2 - t, 1 + t) for t in range(m + 1)],
                 [(1, r - 2 - t) for t in range(m + 1)]]
    return [[(r, i, j) for i, j in side] for side in sides], m


def _metric(lattice: Lattice, sample_a, sample_b) -> Fraction:
    """Squared parameter distance of two samples ``(resolution, i, j)`` (:meth:`Lattice.metric`)."""
    du = Fraction(sample_a[1], sample_a[0]) - Fraction(sample_b[1], sample_b[0])
    dv = Fraction(sample_a[2], sample_a[0]) - Fraction(sample_b[2], sample_b[0])
    return lattice.metric(du, dv)


def _strip(lattice: Lattice, outer, inner) -> list[tuple]:
    """Triangles joining two parallel polylines (outer on a patch side, inner one ring in).

    Both run the same way. Each step adds the triangle whose new edge across the
    strip is shorter (:func:`_metric`); every triangle has one edge on one
    polyline and its third corner on the other, so none is degenerate.
    """
    out, a, b = [], 0, 0
    while a < len(outer) - 1 or b < len(inner) - 1:
        if b == len(inner) - 1 or (
            a < len(outer) - 1 and _metric(lattice, outer[a + 1], inner[b]) <= _metric(lattice, outer[a], inner[b + 1])
        ):
            out.append((outer[a], outer[a + 1], inner[b]))
            a += 1
        else:
            out.append((outer[a], inner[b + 1], inner[b]))
            b += 1
    return out


def _patch_samples(lattice: Lattice, r: int, sides: tuple[int, ...]):
    """A patch's samples ``(resolution, i, j)`` and its triangles over them, for sides not all at r.

    The grid keeps its interior at r, side k carries ``sides[k]`` segments, and a strip joins each
    side to the grid's inner ring (:func:`_strip`). At a corner C, with A and
    B the side samples about 1/r from C on its two sides and I the inner
    ring's corner, a strip fills the wedge C-A-B and (A, B, I) joins it to the
    ring: no edge is much longer than the grid's own 1/r, and with equal
    counts these are the grid's corner triangles.
    """
    ring, m = _inner_ring(lattice, r)
    if m == 0:
        interior, triangles = ring[0], []
    else:
        interior = [(r, i, j) for i, j in lattice.samples(r) if lattice.strictly_inside(r, i, j)]
        triangles = _grid_triangles(lattice, m, {(i, j): (r, i, j) for _, i, j in interior}, offset=1)
    count = len(sides)
    outer = []
    for k, s in enumerate(sides):
        # A corner is named by the side that starts there, so both sides meeting there use one sample.
        following = sides[(k + 1) % count]
        outer.append([(s, *lattice.side_sample(k, s, t)) for t in range(s)]
                     + [(following, *lattice.side_sample((k + 1) % count, following, 0))])
    if m == 0:
        for k in range(count):
            triangles += _strip(lattice, outer[k], ring[k])
    else:
        # On each side, the samples about 1/r from its corners; sides have at least r >= 3 segments.
        step = [max(1, round(Fraction(s, r))) for s in sides]
        for k in range(count):
            before = outer[k - 1][::-1][: step[k - 1] + 1]  # from the corner back along the previous side
            after = outer[k][: step[k] + 1]
            triangles.append((after[0], after[1], before[1]))
            triangles += _strip(lattice, after[1:], before[1:])
            triangles.append((before[-1], after[-1], ring[k][0]))
            triangles += _strip(lattice, outer[k][step[k]: sides[k] - step[k] + 1], ring[k])
    return interior + [sample for side in outer for sample in side[:-1]], triangles


def _patch_sides(faces: list[tuple[int, ...]], patches) -> list[tuple[int, ...]]:
    """Segments on every patch side; a cage edge takes the largest demand of its two faces.

    A whole face at r asks for r segments on each of its edges; a split non-quad
    face at r has two sub-face sides on each edge and asks for 2r, and an edge
    next to a split face gets an even count so that its midpoint is a sample.
    Spokes inside a split face carry the sub-faces' own r.
    """
    demand: dict = {}
    split: set = set()
    for f, c, r in patches:
        face = faces[f]
        k = len(face)
        for e in range(k) if c is None else (c, (c - 1) % k):
            edge = frozenset((face[e], face[(e + 1) % k]))
            demand[edge] = max(demand.get(edge, 0), r if c is None else 2 * r)
            if c is not None:
                split.add(edge)
    count = {edge: d + d % 2 if edge in split else d for edge, d in demand.items()}
    sides = []
    for f, c, r in patches:
        face = faces[f]
        k = len(face)
        if c is None:
            sides.append(tuple(count[frozenset((face[e], face[(e + 1) % k]))] for e in range(k)))
        else:
            first = count[frozenset((face[c], face[(c + 1) % k]))] // 2
            last = count[frozenset((face[c - 1], face[c]))] // 2
            sides.append((first, r, r, last))
    return sides


def _face_levels(cage: Cage, n) -> tuple[int, np.ndarray | None]:
    """Validate n: an integer, or one integer >= 1 per cage face."""
    if isinstance(n, (int, np.integer)) and not isinstance(n, bool):
        if n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        return int(n), None
    levels = np.asarray(n)
    if levels.shape != (len(cage.faces),) or not np.issubdtype(levels.dtype, np.integer):
        raise ValueError(
            f"n must be an integer or an integer array with one count per face ({len(cage.faces)},), "
            f"got {getattr(levels, 'dtype', type(n))} of shape {levels.shape}"
        )
    if (levels < 1).any():
        raise ValueError(f"per-face counts must be >= 1; face {int(np.argmin(levels))} has {int(levels.min())}")
    return int(levels.max()), levels.astype(np.int64)


def surface_layout(cage: Cage, scheme: SchemeLike, n, progress: bool = True) -> SurfaceLayout:
    """Build the layout of a cage's limit surface (exact tables, then floats).

    ``n`` is an integer (uniform resolution) or one integer per face (adaptive:
    each face's patches at their own count, edges shared as in :func:`_patch_sides`).
    """
    scheme = surface_scheme(scheme)
    lattice = scheme.lattice
    nominal, levels = _face_levels(cage, n)
    cage.check(scheme)
    cover = cage.manifold_cover(scheme)
    num_vertices = len(cage.vertices)
    if cover is not None:  # evaluated on the cut cage; keys and gathers name the original vertices
        cage = cover.cage
    origin = np.arange(len(cage.vertices)) if cover is None else cover.origin
    key_faces = [tuple(int(origin[v]) for v in face) for face in cage.faces]
    size = lattice.face_size
    mixed = not lattice.triangular and cage.mesh.has_non_quads
    holes = sharpened_features(cage.mesh, scheme, cage.features).holes  # given, and made by the boundary options
    patches = []
    for f, face in enumerate(cage.faces):
        if f in holes:
            continue  # no surface: no samples (its vertices still support the faces around it)
        r = nominal if levels is None else int(levels[f])
        if len(face) == size:
            patches.append((f, None, 2 * r if mixed and levels is None else r))
        else:
            patches += [(f, c, r) for c in range(len(face))]
    if not patches:
        raise ValueError("every face of the cage is a hole: there is no surface to evaluate")
    sides = _patch_sides(key_faces, patches)
    # Interior vertices of two faces, whose corner cells must not both be cut along the same two side samples.
    two_faced = {v for v in range(len(cage.vertices)) if len(cage.mesh.vertex_faces[v]) == 2
                 and v not in cage.mesh.boundary_vertices}
    joined: dict[int, set[int]] = {}  # per such vertex's point, the points its patches' triangles join to it
    derivative = scheme.regular_smoothness >= 1
    kinds = ("values", "du", "dv") if derivative else ("values",)
    samples = _Samples()
    pieces: dict[tuple[int, int], list] = {}  # (resolution, patch) -> [(owned, sample indices, table rows)]
    triangles, triangle_patch = [], []
    for p, (f, c, r) in enumerate(patches):
        start = samples.count
        edges = None if cover is None else cover.sides[f]
        local_triangles = samples.add_patch(p, key_faces[f], c, lattice, r, sides[p], edges)
        corners = [v for v in (cage.faces[f] if c is None else cage.faces[f][c:c + 1]) if v in two_faced]
        if corners:
            local_triangles = _spread_corners(local_triangles, samples.last_points(),
                                              {samples.keys[("v", int(origin[v]))] for v in corners}, joined)
        triangles.append(local_triangles + start)
        triangle_patch.append(np.full(len(local_triangles), p, dtype=np.int64))
        for resolution, owned, chosen, rows in samples.last_pieces():
            pieces.setdefault((resolution, p), []).append((owned, chosen, rows))
    # One hierarchy for every piece, refining only the faces that hold the pieces' samples.
    resolutions = frozenset(s for s, _ in pieces)
    hierarchy = _hierarchy(cage.mesh, scheme, cage.features, resolutions)
    owned_work, repeated_work = _ShareGroups(), _ShareGroups()
    refined = _RefinedVertices(hierarchy, origin, num_vertices)
    rows_of_table: dict = {}  # level-0 tables: the table row of each face sample
    # Resolution by resolution, so that each resolution's tables stay in the in-memory table cache.
    for s, p in tqdm(sorted(pieces), desc=f"{scheme.name} patch tables", unit="piece", disable=not progress):
        f, c, _ = patches[p]
        tiles, count = face_tiles(cage.mesh, scheme, f, s, c, cage.features, resolutions)
        lookups = [_sample_rows(tile, count, rows_of_table) for tile in tiles]
        for owned, work in ((True, owned_work), (False, repeated_work)):
            if not owned and not derivative:
                continue  # repeated samples only serve per-patch derivatives
            classes = [(chosen, rows) for is_owned, chosen, rows in pieces[(s, p)] if is_owned == owned]
            for tile, lookup in zip(tiles, lookups):
                parts = []
                for chosen, rows in classes:
                    table_rows = lookup[rows]
                    inside = table_rows >= 0
                    if inside.any():
                        parts.append((table_rows[inside], chosen[inside]))
                if parts:
                    work.add_piece(tile.table, parts, p, refined.columns(tile.level, tile.columns), tile.jacobian)
    *extension, final_columns = refined.arrays()
    groups, row_sample = owned_work.groups(kinds, final_columns)
    repeat_groups, repeat_sample = repeated_work.groups(kinds, final_columns)
    arrays = samples.arrays()
    old_point = arrays["point"]
    if len(row_sample) != samples.num_points or len(np.unique(old_point[row_sample])) != samples.num_points:
        raise AssertionError("every limit point must be evaluated exactly once")
    renumber = np.empty(samples.num_points, dtype=np.int64)
    renumber[old_point[row_sample]] = np.arange(len(row_sample))
    sample_point = renumber[old_point]
    triangles = sample_point[np.concatenate(triangles)]
    sample_row = np.full(len(sample_point), -1, dtype=np.int64)  # -1: no row (C^0 schemes skip repeats)
    sample_row[row_sample] = np.arange(len(row_sample))
    sample_row[repeat_sample] = len(row_sample) + np.arange(len(repeat_sample))
    sample_undefined = np.ones(len(sample_point), dtype=bool)
    if derivative:
        sample_undefined[row_sample] = _nan_rows(groups)
        sample_undefined[repeat_sample] = _nan_rows(repeat_groups)
    undefined = np.flatnonzero(sample_undefined[row_sample])
    point_keys = {int(renumber[point]): key for key, point in samples.keys.items() if key[0] in "ve"}
    # Along a degenerate edge (v, v) the limit is the point v: du x dv vanishes there, so estimate.
    undefined = np.union1d(undefined, [p for p, key in point_keys.items() if key[0] == "e" and key[1] == key[2]])
    undefined = undefined.astype(np.int64)
    patch_face = np.array([f for f, _, _ in patches])
    normal_triangles, side_point, side_sample = _sides(
        cage, hierarchy.features[0], point_keys, patch_face, arrays["patch"], sample_point, row_sample, triangles,
        np.concatenate(triangle_patch), origin)
    fallback, owners = _fallback_triangles(triangles, undefined, normal_triangles)
    vertex_points = {point: key[1] for point, key in point_keys.items() if key[0] == "v"}
    side_face = patch_face[arrays["patch"][side_sample]]
    tangents = _ev_tangents(cage, scheme, vertex_points, undefined, hierarchy.features[0], origin,
                            side_face[undefined])
    side_estimates = None
    if len(side_point) > len(row_sample):
        rows = len(row_sample) + np.flatnonzero(sample_undefined[side_sample[len(row_sample):]])
        if len(rows):
            side_fallback, side_owners = _fallback_triangles(triangles, rows, normal_triangles)
            side_tangents = _ev_tangents(cage, scheme, vertex_points, side_point[rows], hierarchy.features[0],
                                         origin, side_face[rows])
            side_estimates = NormalEstimates(rows, side_fallback, side_owners, *side_tangents)
    side_groups, side_rows = _side_groups(repeated_work, side_sample[len(row_sample):], len(sample_point),
                                          final_columns) if derivative else ((), None)
    return SurfaceLayout(
        scheme, nominal, patch_face, np.array([-1 if c is None else c for _, c, _ in patches]),
        np.array([r for _, _, r in patches]), np.array(sides, dtype=np.int64).reshape(len(patches), -1),
        arrays["patch"], arrays["ij"], arrays["n"], sample_point, row_sample, triangles, np.concatenate(triangle_patch),
        tuple(groups), tuple(repeat_groups), sample_row, num_vertices, sample_undefined, undefined,
        fallback, owners, levels is not None, *tangents, *extension, normal_triangles, side_point, side_sample,
        side_estimates, tuple(side_groups), side_rows,
    )


def _spread_corners(triangles: np.ndarray, point: np.ndarray, corners: set, joined: dict) -> np.ndarray:
    """The patch's triangles with the edge opposite each of ``corners`` (global points) flipped where that
    corner lies in one triangle only.

    An interior vertex of two faces is a corner of both, between the same two cage edges: were each
    face's only triangle there (C, A, B) on the two side samples next to C, the two triangles would be
    glued along all three edges. Flipping A-B to C-X (X across A-B in the patch) joins C to the inside.
    ``joined[C]`` holds the points that earlier patches join to C (updated here): a flip that would join
    them again is skipped, as is a second flip of the same triangles (a one-cell patch: two faces on the
    same four corners, whose diagonals must then differ).
    """
    out = triangles.copy()
    flipped: set[int] = set()
    alone = [c for c in corners if (point[out] == c).any(axis=1).sum() == 1]
    for corner in alone:
        t = int(np.flatnonzero((point[out] == corner).any(axis=1))[0])
        c = int(np.flatnonzero(point[out[t]] == corner)[0])
        a, b = int(out[t][(c + 1) % 3]), int(out[t][(c + 2) % 3])
        across = np.flatnonzero(((out == b) & (np.roll(out, -1, axis=1) == a)).any(axis=1))  # the edge b -> a
        if not len(across) or t in flipped or int(across[0]) in flipped:
            continue
        u = int(across[0])
        x = next(int(v) for v in out[u] if v not in (a, b))
        if int(point[x]) in joined.get(corner, ()):
            continue
        apex = int(out[t][c])
        out[t], out[u] = (apex, a, x), (apex, x, b)
        flipped |= {t, u}
    for corner in corners:
        joined.setdefault(corner, set()).update(point[out[(point[out] == corner).any(axis=1)]].ravel().tolist())
    return out


def _side_groups(repeated: "_ShareGroups", samples: np.ndarray, count: int, renumber):
    """The groups of the repeated pieces cut down to ``samples`` (du, dv), and each sample's output row."""
    if not len(samples):
        return (), None
    wanted = np.zeros(count, dtype=bool)
    wanted[samples] = True
    work = _ShareGroups()
    for table, parts, patch, columns, jacobian in repeated.pieces:
        kept = [(rows[wanted[chosen]], chosen[wanted[chosen]]) for rows, chosen in parts if wanted[chosen].any()]
        if kept:
            work.add_piece(table, kept, patch, columns, jacobian)
    groups, order = work.groups(("du", "dv"), renumber)
    row = np.full(count, -1, dtype=np.int64)
    row[order] = np.arange(len(order))
    return groups, row[samples]


# Sample classes: 0 inside a patch, then its corners, then its sides (both counter-clockwise from corner 0).
def _sample_class(lattice: Lattice, s: int, i: int, j: int) -> int:
    corners = lattice.corners(s)
    if (i, j) in corners:
        return 1 + corners.index((i, j))
    on_side = lattice.on_sides(s, i, j)
    return 1 + len(corners) + on_side.index(True) if any(on_side) else 0


@lru_cache(maxsize=64)
def _grid_template(lattice: Lattice, r: int):
    """A plain grid patch at r: its samples (S, 2) in table order, its triangles (T, 3) and its sample classes."""
    ij = lattice.samples(r)
    triangles = np.array(_grid_triangles(lattice, r, _sample_index(lattice, r)), dtype=np.int64).reshape(-1, 3)
    classes = np.array([_sample_class(lattice, r, i, j) for i, j in ij], dtype=np.int64)
    members = {int(k): np.flatnonzero(classes == k) for k in np.unique(classes) if k != 0}
    return np.array(ij, dtype=np.int64).reshape(-1, 2), triangles, classes, members


class _Samples:
    """Output samples, patch by patch: each names a global point; a point's first sample owns it (evaluates it)."""

    def __init__(self):
        self.keys: dict = {}  # boundary key -> point
        self.num_points = 0
        self.count = 0
        self._parts = []  # per patch: (patch, n, ij, point, owned, classes, table rows)

    def _point(self, key) -> tuple[int, bool]:
        point = self.keys.get(key)
        if point is not None:
            return point, False
        self.keys[key] = self.num_points
        self.num_points += 1
        return self.num_points - 1, True

    def add_patch(self, patch: int, face, subface, lattice: Lattice, r: int, sides, edges=None) -> np.ndarray:
        """Add a patch's samples; its triangles (T, 3) over its own sample indices (``edges`` as for
        :func:`_boundary_keys`)."""
        if all(s == r for s in sides):
            ij, triangles, classes, members = _grid_template(lattice, r)
            n = np.full(len(ij), r, dtype=np.int64)
            rows = np.arange(len(ij))
            owned = classes == 0
            point = np.empty(len(ij), dtype=np.int64)
            point[owned] = self.num_points + np.arange(int(owned.sum()))
            self.num_points += int(owned.sum())
            key_of = _boundary_keys(face, subface, lattice, r, edges)
            for indices in members.values():
                for k in indices:
                    point[k], owned[k] = self._point(key_of(int(ij[k, 0]), int(ij[k, 1])))
        else:
            listed, listed_triangles = _patch_samples(lattice, r, sides)
            position = {sample: k for k, sample in enumerate(listed)}
            triangles = np.array([[position[x] for x in t] for t in listed_triangles], dtype=np.int64).reshape(-1, 3)
            n = np.array([x[0] for x in listed], dtype=np.int64)
            ij = np.array([x[1:] for x in listed], dtype=np.int64).reshape(-1, 2)
            classes = np.array([_sample_class(lattice, *x) for x in listed], dtype=np.int64)
            rows = np.array([_sample_index(lattice, x[0])[x[1:]] for x in listed], dtype=np.int64)
            point = np.empty(len(listed), dtype=np.int64)
            owned = np.empty(len(listed), dtype=bool)
            key_of: dict = {}
            for k, (s, i, j) in enumerate(listed):
                if s not in key_of:
                    key_of[s] = _boundary_keys(face, subface, lattice, s, edges)
                key = key_of[s](i, j)
                if key is None:
                    point[k], owned[k] = self.num_points, True
                    self.num_points += 1
                else:
                    point[k], owned[k] = self._point(key)
        self._parts.append((patch, n, ij, point, owned, classes, rows))
        self.count += len(n)
        return triangles

    def last_points(self) -> np.ndarray:
        """The last patch's samples' global points."""
        return self._parts[-1][3]

    def last_pieces(self):
        """The last patch's samples split by (resolution, class, owned): (resolution, owned, sample indices, table rows)."""
        _, n, _, _, owned, classes, rows = self._parts[-1]
        start = self.count - len(n)
        codes = (n * 16 + classes) * 2 + owned
        for code in np.unique(codes):
            chosen = np.flatnonzero(codes == code)
            yield int(n[chosen[0]]), bool(owned[chosen[0]]), start + chosen, rows[chosen]

    def arrays(self) -> dict[str, np.ndarray]:
        parts = self._parts
        return {
            "patch": np.concatenate([np.full(len(n), p, dtype=np.int64) for p, n, *_ in parts]),
            "n": np.concatenate([part[1] for part in parts]),
            "ij": np.concatenate([part[2] for part in parts]).reshape(-1, 2),
            "point": np.concatenate([part[3] for part in parts]),
        }


class _ShareGroups:
    """Pieces collected for batched products, by (table, rows, Jacobian).

    A piece is one patch's samples on one tile, in parts by sample class
    (interior, each corner, each side). The whole piece is one key where enough
    patches share it to make a shared group (one gather and one longer product
    for all its rows); otherwise
    its parts are keys of their own, which small cages share more often.
    """

    def __init__(self):
        self.pieces: list = []  # (table, [(table rows, output samples)], patch, columns, jacobian)

    def add_piece(self, table, parts, patch: int, columns, jacobian=None) -> None:
        self.pieces.append((table, parts, patch, columns, jacobian))

    def _keys(self) -> dict:
        """Per key, its (table, rows, Jacobian, patches, columns, outputs)."""
        def whole(table, parts, jacobian):
            return id(table), b"".join(order.tobytes() for order, _ in parts), jacobian

        sharing: dict = {}
        for table, parts, _, _, jacobian in self.pieces:
            key = whole(table, parts, jacobian)
            sharing[key] = sharing.get(key, 0) + 1
        keys: dict = {}

        def add(table, order, patch, columns, outputs, jacobian):
            key = (id(table), order.tobytes(), jacobian)
            if key not in keys:
                keys[key] = (table, [int(x) for x in order], jacobian, [], [], [])
            entry = keys[key]
            entry[3].append(patch)
            entry[4].append(columns)
            entry[5].append(outputs)

        for table, parts, patch, columns, jacobian in self.pieces:
            members = sharing[whole(table, parts, jacobian)]
            rows = sum(len(order) for order, _ in parts)
            if len(parts) > 1 and members >= _SHARED_MEMBERS and members * rows >= _SHARED_ROWS:
                parts = [tuple(np.concatenate(arrays) for arrays in zip(*parts))]
            for order, outputs in parts:
                add(table, order, patch, columns, outputs, jacobian)
        return keys

    def groups(self, kinds, renumber: np.ndarray | None) -> tuple[list, np.ndarray]:
        """The groups, and the output sample of each row of their concatenated (valid) outputs.

        ``renumber`` maps the gathered columns to their final extended indices (None: nothing was refined).
        """
        def final(columns) -> np.ndarray:
            columns = np.array(columns, dtype=np.int64)
            return columns if renumber is None else renumber[columns]

        groups = []
        blocks = []  # pieces stacked with others: (patch, outputs, support, {kind: (float64, float32)})
        for table, order, jacobian, members, columns, outputs in self._keys().values():
            if len(members) >= _SHARED_MEMBERS and len(members) * len(order) >= _SHARED_ROWS:
                arrays = [_table_rows(table, order, jacobian, kind, np.float64) if kind in kinds else None
                          for kind in ("values", "du", "dv")]
                per_block = max(1, _BLOCK_ROWS // len(order))
                outputs = _block_order(np.stack(outputs), per_block)
                groups.append(Group(np.array(members), final(columns), *arrays, True,
                                    np.arange(len(outputs)), outputs, table, tuple(order), faces_per_block=per_block,
                                    jacobian=jacobian))
                continue
            matrices = {kind: tuple(_table_rows(table, order, jacobian, kind, dtype) for dtype in (np.float64, np.float32))
                        for kind in kinds}
            for p, support, chosen in zip(members, columns, outputs):
                blocks.append((p, chosen, list(final(support)), matrices))
        buckets: dict = {}
        for block in blocks:
            buckets.setdefault((_padded(len(block[1])), _padded(len(block[2]))), []).append(block)
        for (height, width), members in sorted(buckets.items()):
            groups.append(_stacked_group(members, height, width, kinds))
        return groups, np.concatenate([group.samples for group in groups]) if groups else np.zeros(0, np.int64)


def _sample_rows(tile, count: int, rows_of_table: dict) -> np.ndarray:
    """Per face sample, its row in the tile's table, or -1 outside the tile.

    A level-0 tile covers every sample, the same way for every face of its
    table (see :func:`~subdiv_jax.topology.patches.face_tiles`): kept in ``rows_of_table``.
    """
    if tile.level == 0 and tile.table in rows_of_table:
        return rows_of_table[tile.table]
    lookup = np.full(count, -1, dtype=np.int64)
    samples, rows = np.array(tile.items, dtype=np.int64).reshape(-1, 2).T
    lookup[samples] = rows
    if tile.level == 0:
        rows_of_table[tile.table] = lookup
    return lookup


def _table_rows(table, rows, jacobian, kind: str, dtype) -> np.ndarray:
    """A table's ``rows`` of one kind in dtype; derivatives turned by ``jacobian`` (d/du, d/dv = J^T (d/du', d/dv')).

    Untouched rows are the table's correctly rounded values; turned ones are
    float64 sums of them (integer multiples, exact up to one rounding), rounded to dtype.
    """
    rows = list(rows)
    if kind == "values" or jacobian is None:
        return table.array(kind, dtype)[rows]
    du, dv = table.array("du", np.float64)[rows], table.array("dv", np.float64)[rows]
    column = 0 if kind == "du" else 1
    return (jacobian[0][column] * du + jacobian[1][column] * dv).astype(dtype)


class _RefinedVertices:
    """The vertices of refined meshes that tiles gather, as extended control points ``V + k``.

    :meth:`columns` hands out provisional indices in the order asked;
    :meth:`arrays` adds the coarser vertices their refinement rows read,
    orders them all level by level and gives the renumbering.
    """

    def __init__(self, hierarchy, origin: np.ndarray, num_vertices: int):
        self.hierarchy, self.origin, self.num_vertices = hierarchy, origin, num_vertices
        self.slots: dict[tuple[int, int], int] = {}

    def columns(self, level: int, vertices) -> tuple[int, ...]:
        """Provisional extended control-point indices of a level's mesh vertices (level 0: the cage's own,
        through ``origin`` when the hierarchy's cage is a cut copy)."""
        if level == 0:
            return tuple(int(self.origin[v]) for v in vertices)
        return tuple(self.num_vertices + self.slots.setdefault((level, v), len(self.slots)) for v in vertices)

    def arrays(self) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """(gather, weights, blocks, renumber); all None when no tile needed refinement.

        Row k of ``gather``/``weights`` (R, w), zero-padded, is the refinement
        row of extended point ``V + k`` over the extended points of the level
        above (cage vertices for level 1), which come earlier: the weights are
        each step's exact weights correctly rounded, and the points are formed
        in order (``blocks``: the first row of each level, then R; a level's
        rows read only points before its first row). ``renumber`` maps the
        provisional indices of :meth:`columns` to the final ones.
        """
        if not self.slots:
            return None, None, None, None
        needed = set(self.slots)
        frontier = [key for key in needed if key[0] > 1]
        while frontier:  # the coarser vertices that the rows read
            level, vertex = frontier.pop()
            for u in self.hierarchy.steps[level - 1].rows[vertex]:
                if (level - 1, u) not in needed:
                    needed.add((level - 1, u))
                    if level - 1 > 1:
                        frontier.append((level - 1, u))
        order = sorted(needed)  # level-major: a level's rows after the rows they read
        index = {key: self.num_vertices + k for k, key in enumerate(order)}
        rows = [self.hierarchy.step_row_float(level, vertex) for level, vertex in order]
        gather = np.zeros((len(rows), max(len(vertices) for vertices, _ in rows)), dtype=np.int64)
        weights = np.zeros(gather.shape)
        for k, ((level, _), (vertices, row)) in enumerate(zip(order, rows)):
            gather[k, : len(vertices)] = self.origin[list(vertices)] if level == 1 else [index[(level - 1, u)] for u in vertices]
            weights[k, : len(vertices)] = row
        levels = np.array([level for level, _ in order])
        blocks = np.append(np.flatnonzero(np.diff(levels, prepend=0)), len(order))
        renumber = np.arange(self.num_vertices + len(self.slots))
        for key, slot in self.slots.items():
            renumber[self.num_vertices + slot] = index[key]
        return gather, weights, blocks, renumber


# Rows per block of a large shared group: one block's products (values, du, dv) stay in the L3 cache
# (about 2.5 MB in float32). In experiments/bench_surface.py's setting 2^16..2^18 rows were equally fast, one block 2x
# slower; with whole pieces as keys (groups of 1-2 blocks of 2^17 rows, run as one) XLA's points and normals of
# Loop n = 16 took 1.1-1.24x the time of the per-class layout, at 2^16 rows 0.95-1.06x.
_BLOCK_ROWS = 1 << 16


def _block_order(per_face: np.ndarray, faces_per_block: int) -> np.ndarray:
    """(F, S) per-face rows flattened in a shared group's output order (see :class:`Group`)."""
    block = _evaluated_block(len(per_face), faces_per_block)
    count = len(per_face) // block
    head = per_face[: count * block].reshape(count, block, -1).transpose(0, 2, 1).reshape(-1)
    return np.concatenate([head, per_face[count * block :].T.reshape(-1)])


def _evaluated_block(faces: int, faces_per_block: int) -> int:
    """Faces per block as a shared group runs: ``faces_per_block`` when that makes two or more blocks, else all."""
    return faces_per_block if faces_per_block and faces // faces_per_block > 1 else max(faces, 1)


def _nan_rows(groups) -> np.ndarray:
    """Per output row of the groups, in order: True where the derivative tables have NaN (no derivative)."""
    if not groups:
        return np.zeros(0, dtype=bool)
    parts = []
    for group in groups:
        member, row = group.output_rows()
        nan = np.isnan(group.du).any(axis=-1)
        parts.append(nan[row] if group.shared else nan[group.bank_index[member], row])
    return np.concatenate(parts)


def _fallback_triangles(triangles: np.ndarray, undefined: np.ndarray,
                        corners: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangles around each undefined row, rotated to start at it, and the row's place in ``undefined``.

    Rows are points, or with ``corners`` (the triangles' side rows, ``normal_triangles``) sides: a side's
    triangles are those whose corner at the point is on that side.
    """
    corners = triangles if corners is None else corners
    row_of = np.full(max(int(corners.max(initial=-1)), int(undefined.max(initial=-1))) + 1, -1, dtype=np.int64)
    row_of[undefined] = np.arange(len(undefined))
    fallback, owners = [], []
    for corner in range(3):
        hit = np.flatnonzero(row_of[corners[:, corner]] >= 0)
        fallback.append(np.roll(triangles[hit], -corner, axis=1))
        owners.append(row_of[corners[hit, corner]])
    order = np.argsort(np.concatenate(owners), kind="stable")
    return np.concatenate(fallback).reshape(-1, 3)[order], np.concatenate(owners)[order]


def _ev_tangents(cage: Cage, scheme: SurfaceScheme, vertex_of: dict[int, int], undefined: np.ndarray, features,
                 origin: np.ndarray, faces: np.ndarray | None = None):
    """Limit tangent masks of the undefined points that are EVs or sector centres matched at level 0
    (others keep None).

    ``vertex_of`` maps the global points at cage vertices to those vertices (of the original cage: a
    cut cage's vertices map to them by ``origin``); ``faces`` (per row, a face of the row's side; needed
    where the vertex is sharp or was cut) picks the sector. Smooth vertices take
    :func:`~subdiv_jax.tables.tangents.ev_tangent_masks`; vertices with infinitely sharp edges take
    their dart, crease or corner sector's :func:`~subdiv_jax.tables.tangents.sector_tangent_masks`.
    Vertices with semi-sharp features or vertex sharpness, sectors without masks and those not matched
    at level 0 keep None: their normals are the area-weighted normals of their side's triangles.
    """
    found = []
    copies = np.bincount(origin, minlength=int(origin.max()) + 1)
    copy_of = {int(o): c for c, o in enumerate(origin) if copies[o] == 1}
    for row, point in enumerate(undefined):
        v = _copy(cage, origin, copy_of, vertex_of.get(int(point)), None if faces is None else int(faces[row]))
        if v is None:
            continue
        around = [features.edge(*cage.mesh.edges[e]) for e in cage.mesh.vertex_edges[v]]
        if features.vertex(v) > 0 or any(is_semi_sharp(s) for s in around):
            continue
        if any(s > 0 for s in around):
            if faces is None or not scheme.sharp_features or scheme.regular_smoothness < 1:
                continue  # C^0 schemes (bilinear) have no tangent plane to take
            found_sector = _sector_tangents(cage, scheme, features, v, cage.faces[int(faces[row])])
            if found_sector is not None:
                found.append((row, [int(origin[u]) for u in found_sector[0]], found_sector[1]))
            continue
        valence = len(cage.mesh.vertex_faces[v])
        masks = ev_tangent_masks(scheme, valence) if valence >= 3 else None
        if masks is None:
            continue
        mapping = ev_neighbourhood(cage.mesh, scheme, v)
        coordinates, weights = masks
        if mapping is None or not all(c in mapping for c in coordinates):
            continue
        found.append((row, [int(origin[mapping[c]]) for c in coordinates], weights))
    if not found:
        return None, None, None
    width = max(len(g) for _, g, _ in found)
    gather = np.zeros((len(found), width), dtype=np.int64)
    weights = np.zeros((len(found), 2, width))
    for k, (_, g, w) in enumerate(found):
        gather[k, : len(g)] = g
        weights[k, :, : len(g)] = w
    return np.array([row for row, _, _ in found], dtype=np.int64), gather, weights


def _copy(cage: Cage, origin: np.ndarray, copy_of: dict[int, int], vertex: int | None, face: int | None) -> int | None:
    """The cut cage's vertex for an original ``vertex``: its only copy, else the copy in ``face``."""
    if vertex is None:
        return None
    if vertex in copy_of:
        return copy_of[vertex]
    return None if face is None else next((u for u in cage.faces[face] if origin[u] == vertex), None)


def _sector_tangents(cage: Cage, scheme: SurfaceScheme, features, v: int, face) -> tuple[list[int], np.ndarray] | None:
    """(cage vertices, masks (2, m)) of the limit tangents at v on the side of ``face``, or None."""
    try:
        corner = _corner(cage.mesh, features, scheme, tuple(face), v)
    except ValueError:  # a sector too small for exact evaluation: no masks either
        return None
    if corner is None or corner.kind not in (SectorKind.DART, SectorKind.CREASE, SectorKind.CORNER):
        return None
    masks = sector_tangent_masks(scheme, corner.kind, corner.faces)
    if masks is None:
        return None
    disk = ev_disk(scheme, corner.faces, kind=corner.kind)
    points = ((0, 0), (1, 0), (0, 1)) if scheme.lattice.triangular else ((0, 0), (1, 0), (1, 1), (0, 1))
    disk_face = tuple(disk.index[disk.coordinate(corner.index, i, j)] for i, j in points)
    needed = {u for f in disk.mesh.vertex_faces[0] for u in disk.mesh.faces[f]}
    pairs = _walk(disk, disk_face, cage.mesh, _cycle_from(tuple(face), v), needed)
    coordinates, weights = masks
    if pairs is None or not needed <= set(pairs):
        return None
    mapping = {disk.coordinates[d]: m for d, m in pairs.items()}
    if not all(c in mapping for c in coordinates):
        return None
    return [mapping[c] for c in coordinates], weights


def _sides(cage: Cage, features, point_keys: dict, patch_face: np.ndarray, sample_patch: np.ndarray,
           sample_point: np.ndarray, point_source: np.ndarray, triangles: np.ndarray,
           triangle_patch: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(normal_triangles, side_point, side_sample)`` (see :class:`SurfaceLayout`).

    Only points at cage vertices and on cage edges can have several sides: those of an edge are its
    faces when it is infinitely sharp, those of a vertex the faces around it joined across its edges
    that are not (a face with no samples, a hole, joins nothing). Keys name the original vertices; a
    cut cage's copies of one (``origin``) are one point, whose fans are sides apart.
    """
    num_points = len(point_source)
    sharp = {edge for edge, s in features.edges.items() if is_infinite(s)}
    identity = (triangles, np.arange(num_points), np.asarray(point_source))
    if not sharp:
        return identity
    mesh = cage.mesh
    copies: dict[int, list[int]] = {}
    for copy, vertex in enumerate(origin.tolist()):
        copies.setdefault(vertex, []).append(copy)
    sharp_keys = {(min(origin[a], origin[b]), max(origin[a], origin[b])) for a, b in sharp}
    candidates = {}
    for point, key in point_keys.items():
        if key[0] == "v" and any(mesh.edges[e] in sharp for c in copies[key[1]] for e in mesh.vertex_edges[c]):
            candidates[point] = key
        elif key[0] == "e" and (key[1], key[2]) in sharp_keys:
            candidates[point] = key
    first: dict = {}  # (point, face) -> its first sample
    is_candidate = np.zeros(num_points, dtype=bool)
    is_candidate[list(candidates)] = True
    for s in np.flatnonzero(is_candidate[sample_point]):
        first.setdefault((int(sample_point[s]), int(patch_face[sample_patch[s]])), int(s))
    faces_of: dict = {}
    for point, face in first:
        faces_of.setdefault(point, []).append(face)
    side_of: dict = {}  # (point, face) -> side row
    side_point, side_sample = [], []
    for point, faces in faces_of.items():
        parent = {f: f for f in faces}

        def root(f):
            while parent[f] != f:
                f = parent[f]
            return f

        key = candidates[point]
        if key[0] == "v":
            for e in (e for c in copies[key[1]] for e in mesh.vertex_edges[c]):
                a, b = mesh.edges[e]
                ends = [mesh.halfedges.get(pair, (None,))[0] for pair in ((a, b), (b, a))]
                if (a, b) not in sharp and all(f in parent for f in ends):
                    parent[root(ends[0])] = root(ends[1])
        owner = int(patch_face[sample_patch[point_source[point]]])
        components: dict = {}
        for f in sorted(faces, key=lambda f: first[(point, f)]):
            components.setdefault(root(f), []).append(f)
        for members in components.values():
            if root(owner) == root(members[0]):
                row = point
            else:
                row = num_points + len(side_point)
                side_point.append(point)
                side_sample.append(first[(point, members[0])])
            for f in members:
                side_of[(point, f)] = row
    if not side_point:
        return identity
    normal_triangles = triangles.copy()
    face_of_triangle = patch_face[triangle_patch]
    for t, c in zip(*np.nonzero(is_candidate[triangles])):
        normal_triangles[t, c] = side_of[(int(triangles[t, c]), int(face_of_triangle[t]))]
    return (normal_triangles, np.concatenate([np.arange(num_points), side_point]),
            np.concatenate([point_source, side_sample]).astype(np.int64))


@lru_cache(maxsize=128)
def _sample_index(lattice: Lattice, n: int) -> dict[tuple[int, int], int]:
    return {ij: k for k, ij in enumerate(lattice.samples(n))}


# Shared groups with fewer members are stacked with other small pieces, to keep the number of products small.
_SHARED_MEMBERS = 8
# ... and so are groups with fewer output rows: a product of its own costs more than a few rows in a stacked one.
_SHARED_ROWS = 4096


def _padded(size: int) -> int:
    """Bucket sizes: powers of two, so that stacked pieces waste at most half their rows and columns."""
    return 1 << max(0, size - 1).bit_length()


def _stacked_group(blocks, rows: int, width: int, kinds) -> Group:
    """Pieces evaluated by one batched product, each by its matrix in a bank of the distinct ones, zero-padded.

    ``blocks`` come key by key, so the pieces on one matrix are consecutive
    members, each with the leading rows of its bank entry valid: the fused call
    runs such runs (of at least half its SIMD lanes) with the faces in lanes.
    """
    gather = np.zeros((len(blocks), width), dtype=np.int64)
    bank: dict[int, int] = {}  # id of a piece's matrices -> bank row (pieces of one key share them)
    bank_index = np.array([bank.setdefault(id(block[3]), len(bank)) for block in blocks], dtype=np.int64)
    first = {k: block[3] for block, k in zip(blocks, bank_index)}
    arrays = {(kind, dtype): np.zeros((len(bank), rows, width), dtype=dtype)
              for kind in kinds for dtype in (np.float64, np.float32)}
    for k, matrices in first.items():
        for kind in kinds:
            for which, dtype in enumerate((np.float64, np.float32)):
                matrix = matrices[kind][which]
                arrays[kind, dtype][k, : len(matrix), : matrix.shape[1]] = matrix
    for b, (_, _, support, _) in enumerate(blocks):
        gather[b, : len(support)] = support
    valid = np.concatenate([b * rows + np.arange(len(block[1])) for b, block in enumerate(blocks)])
    samples = np.concatenate([np.asarray(block[1], dtype=np.int64) for block in blocks])
    return Group(np.array([block[0] for block in blocks]), gather, *(arrays.get((kind, np.float64)) for kind in ("values", "du", "dv")),
                 False, valid, samples, single={kind: arrays[kind, np.float32] for kind in kinds}, bank_index=bank_index)
