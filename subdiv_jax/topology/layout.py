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
centre of an n-gon), an integer (:class:`_PointCodes`: positions over each
edge's own segment count) computed with arrays for all plain-grid patches at
once; samples with equal keys are one global point, and a patch's interior
samples are points of their own. A point's first sample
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

import math
from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache

import numpy as np
from tqdm import tqdm

from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.extraordinary import SectorKind, ev_disk
from subdiv_jax.rules.parameterisation import Lattice
from subdiv_jax.rules.sharpness import NO_FEATURES, is_infinite
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.topology.cage import Cage, connected_groups
from subdiv_jax.topology.memory import AUTO, check_memory, patch_samples
from subdiv_jax.tables.parallel import TablePool
from subdiv_jax.tables.surfaces import MissingTable, table_kinds, tables_on_disk
from subdiv_jax.tables.rounding import round_weight
from subdiv_jax.tables.tangents import ev_tangent_masks, exact_tangent_rows, sector_normal_masks
from subdiv_jax.topology.patches import (_child_face, _corner, _cycle_from, _disk_within, _hierarchy,
                                         _sector_fan, _walk, array_matches, ev_neighbourhood, face_tiles, sharpened)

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
        triangles: (T, 3) global point indices, counter-clockwise (int32 where sides fit it, see
            :func:`index_dtype`; ``normal_triangles`` and ``fallback_triangles`` alike).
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
        tangent_rows, tangent_gather, tangent_weights: for the rows of ``undefined`` whose point has
            limit tangent masks on the owner's side (EVs, centres of dart, crease and corner sectors,
            at the cage or at the first refined level where the point is a vertex whose configuration
            has them: split faces' centres, EVs next to non-quads, semi-sharp vertices, Kobbelt's EVs),
            the two masks (U, 2, m) over the cage vertices ``tangent_gather`` (U, m); see
            :func:`subdiv_jax.tables.tangents.ev_tangent_masks`,
            :func:`~subdiv_jax.tables.tangents.sector_tangent_masks` and :func:`_level_tangents`.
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


class _PointCodes:
    """Integer names of the limit points on patch boundaries, equal exactly where the points are.

    A cage vertex v is v; the point k/d of the way along the cage edge (a, b), a < b, with d the
    edge's segment count (the same from both faces, see :func:`_patch_sides`), is
    ``V + ((a V + b) I + e) M + k``, e numbering the cage's edges between a and b (OpenSubdiv's edge
    instances, :attr:`~subdiv_jax.topology.cage.ManifoldCover.sides`; I of them at most, 1 without
    instances); the point k/r along the spoke from the midpoint of edge c of a split face
    towards its centre (r: the face's count) is ``spokes + (f K + c) M + k``; the face's centre
    ``centres + f``. Interior samples get -1: each is a point of its own.
    """

    def __init__(self, num_vertices: int, num_faces: int, largest_face: int, largest_count: int, instances: int = 1):
        self.V, self.K, self.M, self.I = num_vertices, largest_face, largest_count + 1, instances
        self.spokes = self.V + self.V * self.V * self.I * self.M
        self.centres = self.spokes + num_faces * self.K * self.M

    def edge(self, a, b, k, d, instance=0) -> np.ndarray:
        """The point k/d of the way from vertex a to vertex b along their edge ``instance`` (arrays); the
        vertices themselves at k = 0, d."""
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        code = self.V + ((lo * self.V + hi) * self.I + instance) * self.M + np.where(a < b, k, d - k)
        return np.where(k == 0, a, np.where(k == d, b, code))

    def whole(self, lattice: Lattice, corners: np.ndarray, counts: np.ndarray, instances, s, i, j) -> np.ndarray:
        """(P, N) codes of samples (s, i, j) (N,) of whole faces with ``corners`` (P, k), side counts (P, k)
        and their sides' edge instances (P, k; or 0 for all)."""
        if lattice.triangular:
            side = np.where(j == 0, 0, np.where(i + j == s, 1, np.where(i == 0, 2, -1)))
            along = np.choose(np.maximum(side, 0), [i, j, s - j])
        else:
            side = np.where(j == 0, 0, np.where(i == s, 1, np.where(j == s, 2, np.where(i == 0, 3, -1))))
            along = np.choose(np.maximum(side, 0), [i, j, s - i, s - j])
        at = np.maximum(side, 0)
        d = counts[:, at]
        code = self.edge(corners[:, at], corners[:, (at + 1) % corners.shape[1]], _exactly(along * d, s, side >= 0), d,
                         instances if np.isscalar(instances) else instances[:, at])
        return np.where(side >= 0, code, -1)

    def split(self, here, following, previous, face, c, before, first, last, first_instance, last_instance, r,
              s, i, j) -> np.ndarray:
        """(P, N) codes of samples (s, i, j) (N,) of corner sub-faces: per patch (P, 1) its corner's vertex, the
        next and previous ones, the face's name, c and c - 1, the counts and edge instances of its two cage
        edges (``first``, ``last``: edges (c, c + 1), (c - 1, c)) and the face's count r (see :func:`_patch_sides`)."""
        code = np.full(np.broadcast(here, s).shape, -1, dtype=np.int64)
        low = j == 0  # v_c -> e_c: first half of edge (c, c+1)
        code = np.where(low, self.edge(here, following, _exactly(i * first, 2 * s, low), first, first_instance), code)
        out = ~low & (i == s)  # e_c -> F
        spoke = self.spokes + (face * self.K + c) * self.M + _exactly(j * r, s, out)
        code = np.where(out, np.where(j == s, self.centres + face, spoke), code)
        top = ~low & ~out & (j == s)  # F -> e_{c-1}
        spoke = self.spokes + (face * self.K + before) * self.M + _exactly(i * r, s, top)
        code = np.where(top, np.where(i == 0, self.edge(previous, here, last // 2, last, last_instance), spoke), code)
        back = ~low & ~out & ~top & (i == 0)  # e_{c-1} -> v_c: second half of edge (c-1, c)
        return np.where(back, self.edge(previous, here, _exactly((2 * s - j) * last, 2 * s, back), last, last_instance),
                        code)

    def vertex_and_edge(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per code, its cage vertex (else -1) and its cage edge's two vertices (else -1, -1)."""
        vertex = np.where(codes < self.V, codes, -1)
        on_edge = (codes >= self.V) & (codes < self.spokes)
        a, b = np.divmod(np.where(on_edge, (codes - self.V) // (self.M * self.I), 0), self.V)
        return vertex, np.stack([np.where(on_edge, a, -1), np.where(on_edge, b, -1)], axis=-1)


def _side_instances(mesh: PolygonMesh, cover) -> list[tuple[int, ...]]:
    """Per face of the evaluated cage (the cover's, where there is one), per side: which of the cage's
    edges between its two ends it lies on (0 but for OpenSubdiv's edge instances: a degenerate edge
    (v, v), an edge twice in one face)."""
    if cover is None:
        return [(0,) * len(face) for face in mesh.faces]
    return [tuple(mesh.edges_between(*mesh.edges[e]).index(e) for e in face) for face in cover.sides]


def _exactly(numerator, denominator, where):
    """numerator / denominator, an integer ``where`` it is used (a boundary sample at its edge's common denominator)."""
    quotient, remainder = np.divmod(numerator, denominator)
    if np.any(remainder * where):
        raise AssertionError("internal: a boundary sample is not on its edge's segment grid")
    return quotient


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


def _metric(lattice: Lattice, sample_a, sample_b) -> tuple[int, int]:
    """Squared parameter distance of two samples ``(resolution, i, j)`` (:meth:`Lattice.metric`), as
    (numerator, denominator): the metric is a quadratic form, so that of the integer differences over the
    common denominator ``n_a n_b`` is the numerator over its square."""
    du = sample_a[1] * sample_b[0] - sample_b[1] * sample_a[0]
    dv = sample_a[2] * sample_b[0] - sample_b[2] * sample_a[0]
    return lattice.metric(du, dv), (sample_a[0] * sample_b[0]) ** 2


def _shorter(first: tuple[int, int], second: tuple[int, int]) -> bool:
    """first <= second for two (numerator, denominator) metrics, exactly."""
    return first[0] * second[1] <= second[0] * first[1]


def _strip(lattice: Lattice, outer, inner) -> list[tuple]:
    """Triangles joining two parallel polylines (outer on a patch side, inner one ring in).

    Both run the same way. Each step adds the triangle whose new edge across the
    strip is shorter (:func:`_metric`); every triangle has one edge on one
    polyline and its third corner on the other, so none is degenerate.
    """
    out, a, b = [], 0, 0
    while a < len(outer) - 1 or b < len(inner) - 1:
        if b == len(inner) - 1 or (
            a < len(outer) - 1
            and _shorter(_metric(lattice, outer[a + 1], inner[b]), _metric(lattice, outer[a], inner[b + 1]))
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


def _patch_sides(faces: list[tuple[int, ...]], patches, size: int) -> np.ndarray:
    """Segments on every patch side (P, size); a cage edge takes the largest demand of its two faces.

    A whole face at r asks for r segments on each of its edges; a split non-quad
    face at r has two sub-face sides on each edge and asks for 2r, and an edge
    next to a split face gets an even count so that its midpoint is a sample.
    Spokes inside a split face carry the sub-faces' own r.
    """
    whole = np.array([c is None for _, c, _ in patches])
    r = np.array([r for _, _, r in patches], dtype=np.int64)
    corners = np.array([faces[f] for f, c, _ in patches if c is None], dtype=np.int64).reshape(-1, size)
    # A split patch's two cage edges: (c, c + 1) and (c - 1, c).
    split = np.array([(faces[f][c], faces[f][(c + 1) % len(faces[f])], faces[f][c - 1]) for f, c, _ in patches
                      if c is not None], dtype=np.int64).reshape(-1, 3)
    a = np.concatenate([corners.ravel(), split[:, 0], split[:, 2]])
    b = np.concatenate([np.roll(corners, -1, axis=1).ravel(), split[:, 1], split[:, 0]])
    demand = np.concatenate([np.repeat(r[whole], size), np.tile(2 * r[~whole], 2)])
    width = int(max(a.max(initial=0), b.max(initial=0))) + 1
    edges, edge = np.unique(np.minimum(a, b) * width + np.maximum(a, b), return_inverse=True)
    edge = edge.reshape(-1)
    largest = np.zeros(len(edges), dtype=np.int64)
    np.maximum.at(largest, edge, demand)
    next_to_split = np.zeros(len(edges), dtype=bool)
    next_to_split[edge[len(corners.ravel()):]] = True
    count = np.where(next_to_split, largest + largest % 2, largest)
    sides = np.empty((len(patches), size), dtype=np.int64)
    sides[whole] = count[edge[: corners.size]].reshape(-1, size)
    if len(split):
        halves = count[edge[corners.size:]].reshape(2, -1) // 2
        sides[~whole] = np.stack([halves[0], r[~whole], r[~whole], halves[1]], axis=1)
    return sides


def index_dtype(count: int):
    """int32 for indices below ``count`` where it holds them, else int64."""
    return np.int32 if count <= np.iinfo(np.int32).max else np.int64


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


def _patches(cage: Cage, scheme: SurfaceScheme, nominal: int, levels) -> list[tuple[int, int | None, int]]:
    """``(face, sub-face or None, interior count)`` per patch of a (manifold) cage; holes have none."""
    size = scheme.lattice.face_size
    mixed = not scheme.lattice.triangular and cage.mesh.has_non_quads
    holes = sharpened(cage.mesh, scheme, cage.features).holes  # given, and made by the boundary options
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
    return patches


def _sample_count(patches, lattice: Lattice, sides: np.ndarray | None = None) -> int:
    """Samples of the patches: exact when uniform; adaptive, a patch's sides beyond its count add theirs."""
    count = sum(patch_samples(r, lattice.triangular) for _, _, r in patches)
    if sides is not None:  # a finer side adds at most its extra samples and a strip's worth of points
        r = np.array([r for _, _, r in patches], dtype=np.int64)
        count += 2 * int(np.maximum(sides - r[:, None], 0).sum())
    return count


def _plan(cage: Cage, scheme: SurfaceScheme, n):
    """What both :func:`layout_samples` and :func:`surface_layout` start from: the checked cage's
    ``(nominal, levels, cover, evaluated cage, origin, key faces, patches, sides)``; the sides only for
    adaptive counts (uniform ones may be too large for arrays until the memory check refuses them)."""
    nominal, levels = _face_levels(cage, n)
    key = (scheme.name, nominal, None if levels is None else levels.tobytes())
    if key not in cage._plans:  # a Surface counts its samples, then lays them out: one plan for both
        cage._plans.clear()
        cage._plans[key] = _checked_plan(cage, scheme, nominal, levels)
    return cage._plans[key]


def _checked_plan(cage: Cage, scheme: SurfaceScheme, nominal: int, levels):
    """:func:`_plan`, computed."""
    cage.check(scheme)
    cover = cage.manifold_cover(scheme)
    cut = cage if cover is None else cover.cage  # evaluated on the cut cage; keys and gathers name the original vertices
    origin = np.arange(len(cut.vertices)) if cover is None else cover.origin
    key_faces = list(cut.faces) if cover is None else [tuple(int(origin[v]) for v in face) for face in cut.faces]
    patches = _patches(cut, scheme, nominal, levels)
    sides = None if levels is None else _patch_sides(key_faces, patches, scheme.lattice.face_size)
    return nominal, levels, cover, cut, origin, key_faces, patches, sides


def layout_samples(cage: Cage, scheme: SchemeLike, n) -> int:
    """The number of output samples :func:`surface_layout` would lay out (a Python int, any ``n``)."""
    scheme = surface_scheme(scheme)
    _, levels, _, _, _, _, patches, sides = _plan(cage, scheme, n)
    return _sample_count(patches, scheme.lattice, sides)


# Samples of the tiles a look-ahead keeps for their calls' turn (a tile's items: about 64 B each).
_KEPT_ITEMS = 1 << 20


class _FaceTiles:
    """:func:`face_tiles` of a layout's calls ``(face, resolution, sub-face)``, asked for in their order by index.

    The first call that meets an exact table missing from the disk cache looks ahead over itself and
    every later call (within :func:`~subdiv_jax.tables.surfaces.tables_on_disk`: each stops at its first
    missing table), and the pool computes what they miss in parallel; then the call is made again.
    Rounds repeat where a face's later tables become known only with its first (a match that fails
    refines the face). The tiles of calls that a look-ahead completes are kept for their turn (up to
    ``_KEPT_ITEMS`` samples), so their walks are not made twice. A request computed once is computed
    in this process if asked for again (a cache the workers could not write).
    """

    def __init__(self, mesh: PolygonMesh, scheme: SurfaceScheme, features, resolutions, calls: list, pool: TablePool,
                 computed: set):
        self.mesh, self.scheme, self.features, self.resolutions = mesh, scheme, features, resolutions
        self.calls, self.pool = calls, pool
        self.kept: dict = {}
        self.kept_items = 0
        self.computed = computed  # shared with the look-ahead of the array matches (_tables_ahead)

    def _tiles(self, k: int):
        f, s, c = self.calls[k]
        return face_tiles(self.mesh, self.scheme, f, s, c, self.features, self.resolutions)

    def __call__(self, k: int):
        found = self.kept.pop(k, None)
        if found is not None:
            self.kept_items -= sum(len(tile.items) for tile in found[0])
            return found
        while True:
            try:
                with tables_on_disk(self.computed):
                    return self._tiles(k)
            except MissingTable:
                self._look_ahead(k)

    def _look_ahead(self, k: int) -> None:
        missing: dict = {}
        with tables_on_disk(self.computed):
            for j in range(k, len(self.calls)):
                if j in self.kept:
                    continue
                try:
                    found = self._tiles(j)
                except MissingTable as error:
                    missing[error.request] = None
                    continue
                except Exception:
                    break  # the pass in order raises it in its turn, after the tables before it
                items = sum(len(tile.items) for tile in found[0])
                if j > k and self.kept_items + items <= _KEPT_ITEMS:
                    self.kept[j] = found
                    self.kept_items += items
        self.computed.update(missing)
        self.pool.compute(missing)


def _tables_ahead(asks, pool: TablePool, computed: set) -> None:
    """Make each call of ``asks`` (no arguments) within :func:`tables_on_disk` and compute the tables they miss
    with the pool, in rounds until none is missing (``computed``: as :class:`_FaceTiles`' own)."""
    while True:
        missing: dict = {}
        with tables_on_disk(computed):
            for ask in asks:
                try:
                    ask()
                except MissingTable as error:
                    missing[error.request] = None
        if not missing:
            return
        computed.update(missing)
        pool.compute(missing)


def surface_layout(cage: Cage, scheme: SchemeLike, n, progress: bool = True,
                   memory_limit=AUTO) -> SurfaceLayout:
    """Build the layout of a cage's limit surface (exact tables, then floats).

    ``n`` is an integer (uniform resolution) or one integer per face (adaptive:
    each face's patches at their own count, edges shared as in :func:`_patch_sides`).
    Before any work, the samples and their memory are estimated and a ValueError raised
    when they exceed ``memory_limit`` (bytes, None for none, or ``"auto"``: see
    :mod:`subdiv_jax.topology.memory`). Exact tables missing from the disk cache are computed
    ahead of the faces that need them, in worker processes (:mod:`subdiv_jax.tables.parallel`;
    ``SUBDIV_JAX_WORKERS=1`` computes them here), with an ``exact tables`` bar where ``progress``.
    """
    scheme = surface_scheme(scheme)
    lattice = scheme.lattice
    num_vertices = len(cage.vertices)
    nominal, levels, cover, cut, origin, key_faces, patches, sides = _plan(cage, scheme, n)
    side_instances = _side_instances(cage.mesh, cover)
    cage = cut
    if memory_limit is not None:  # a Surface counted and checked before its fused build
        check_memory(_sample_count(patches, lattice, sides), memory_limit, scheme)
    if sides is None:
        sides = _patch_sides(key_faces, patches, lattice.face_size)
    kinds = table_kinds(scheme)
    derivative = "du" in kinds
    samples = _layout_samples(cage, lattice, key_faces, patches, sides, num_vertices, origin, side_instances)
    # (resolution, patch) of every piece, sorted: resolution by resolution, so that each resolution's
    # tables stay in the in-memory table cache; a piece's place in this order is its position.
    order = sorted([(patches[p][2], p) for p in np.flatnonzero(samples.template).tolist()]
                   + [(s, p) for p in np.flatnonzero(~samples.template).tolist()
                      for s in np.unique(samples.n[samples.offsets[p]:samples.offsets[p + 1]]).tolist()])
    # One hierarchy for every piece, refining only the faces that hold the pieces' samples.
    resolutions = frozenset(s for s, _ in order)
    hierarchy = _hierarchy(cage.mesh, scheme, cage.features, resolutions)
    owned_work, repeated_work = _ShareGroups(), _ShareGroups()
    refined = _RefinedVertices(hierarchy, origin, num_vertices)
    rows_of_table: dict = {}  # level-0 tables: the table row of each face sample
    batches: dict = {}  # resolution -> [(tile, ranks, patches, columns)] of plain grids on one tile each
    # Faces matched with arrays take the table of their group's first face, its support carried over by walks.
    fast = np.zeros(len(patches), dtype=bool)
    matches = array_matches(cage.mesh, scheme, hierarchy.features[0])
    grouped = []  # (a group's faces that match at one resolution, their patches, the plain grids there, it)
    with TablePool(progress) as pool:
        computed: set = set()  # the requests computed once (see _FaceTiles)
        if matches.groups:
            patch_of_face = np.full(len(cage.faces), -1, dtype=np.int64)
            patch_of_face[[f for f, c, _ in patches if c is None]] = np.flatnonzero([c is None for _, c, _ in patches])
            rank = {piece: k for k, piece in enumerate(order)}
            asked = []  # (group, its faces' patches, which are plain grids, their counts, one of those counts)
            for group in matches.groups:
                members = patch_of_face[group[0]]
                keep = samples.template[members]  # plain grids: their samples are the table's at their count
                resolution = samples.n[samples.offsets[members]]
                asked += [(group, members, keep, resolution, s) for s in np.unique(resolution[keep]).tolist()]
            # The tables that decide the interpolatory groups' matches, computed ahead with the pool's workers.
            _tables_ahead([lambda group=group, s=s: matches.at(group, s) for group, *_, s in asked], pool, computed)
            for group, members, keep, resolution, s in asked:
                matching, matched = matches.at(group, s)
                at = (keep & (resolution == s))[matching]
                if at.any():
                    fast[members[matching][at]] = True
                    grouped.append((matched, members[matching], at, s))
        slow = [position for position, (_, p) in enumerate(order) if not fast[p]]
        # Every face_tiles call in order, so that the tables they miss in the disk cache are computed ahead, in parallel.
        calls = [(int(matched[0][0]), s, None) for matched, _, _, s in grouped]
        calls += [(patches[p][0], s, patches[p][1]) for s, p in (order[position] for position in slow)]
        tiles_of = _FaceTiles(cage.mesh, scheme, cage.features, resolutions, calls, pool, computed)
        for k, (matched, members, at, s) in enumerate(grouped):
            tiles, count = tiles_of(k)
            tile = tiles[0]
            if len(tiles) != 1 or tile.level != 0 or tile.jacobian is not None or len(tile.items) != count:
                raise RuntimeError("internal: a face matched with arrays has no level-0 table")
            ranks = np.array([rank[(s, p)] for p in members[at].tolist()], dtype=np.int64)
            batches.setdefault(s, []).append((tile, ranks, members[at], origin[matches.columns(matched, tile)[at]]))
        for k, position in enumerate(tqdm(slow, desc=f"{scheme.name} patch tables", unit="piece", disable=not progress)):
            s, p = order[position]
            tiles, count = tiles_of(len(grouped) + k)
            if samples.template[p] and len(tiles) == 1 and tiles[0].jacobian is None and len(tiles[0].items) == count:
                columns = np.array([refined.columns(tiles[0].level, tiles[0].columns)], dtype=np.int64)
                batches.setdefault(s, []).append((tiles[0], np.array([position]), np.array([p]), columns))
                continue
            lookups = [_sample_rows(tile, count, rows_of_table) for tile in tiles]
            pieces = [piece for piece in samples.pieces(p) if piece[0] == s]
            for owned, work in ((True, owned_work), (False, repeated_work)):
                if not owned and not derivative:
                    continue  # repeated samples only serve per-patch derivatives
                classes = [(chosen, rows) for _, is_owned, chosen, rows in pieces if is_owned == owned]
                for t, (tile, lookup) in enumerate(zip(tiles, lookups)):
                    parts = []
                    for chosen, rows in classes:
                        table_rows = lookup[rows]
                        inside = table_rows >= 0
                        if inside.any():
                            parts.append((table_rows[inside], chosen[inside]))
                    if parts:
                        work.add_piece(tile.table, parts, p, refined.columns(tile.level, tile.columns), tile.jacobian,
                                       position * _TILES + t)
    for s, batch in batches.items():
        _add_bundles(lattice, samples, s, batch, owned_work, repeated_work if derivative else None, rows_of_table)
    *extension, final_columns = refined.arrays()
    groups, row_sample = owned_work.groups(kinds, final_columns)
    repeat_groups, repeat_sample = repeated_work.groups(kinds, final_columns)
    old_point = samples.point
    owning = old_point[row_sample]  # the points of the owner samples, in output order
    if len(row_sample) != samples.num_points or np.bincount(owning, minlength=samples.num_points).max(initial=0) > 1:
        raise AssertionError("every limit point must be evaluated exactly once")
    output_rows = np.arange(len(row_sample))
    renumber = np.empty(samples.num_points, dtype=np.int64)
    renumber[owning] = output_rows
    sample_point = renumber[old_point]
    # Sides number at most points + samples: the narrowest index type for them halves 6 M x 3 triangles,
    # written over the sample triangles (no longer needed).
    triangles = _take_in_place(sample_point.astype(samples.triangles.dtype), samples.triangles)
    sample_row = np.full(len(sample_point), -1, dtype=np.int64)  # -1: no row (C^0 schemes skip repeats)
    sample_row[row_sample] = output_rows
    sample_row[repeat_sample] = len(row_sample) + np.arange(len(repeat_sample))
    sample_undefined = np.ones(len(sample_point), dtype=bool)
    if derivative:
        sample_undefined[row_sample] = _nan_rows(groups)
        sample_undefined[repeat_sample] = _nan_rows(repeat_groups)
    undefined = np.flatnonzero(sample_undefined[row_sample])
    at_vertex, at_edge = np.flatnonzero(samples.point_vertex >= 0), np.flatnonzero(samples.point_edge[:, 0] >= 0)
    # Along a degenerate edge (v, v) the limit is the point v: du x dv vanishes there, so estimate.
    degenerate = at_edge[samples.point_edge[at_edge, 0] == samples.point_edge[at_edge, 1]]
    undefined = np.union1d(undefined, renumber[degenerate]).astype(np.int64)
    vertex_points = (renumber[at_vertex], samples.point_vertex[at_vertex])  # (points, their cage vertices)
    edge_points = (renumber[at_edge], samples.point_edge[at_edge])  # (points, their cage edges' two vertices)
    patch_face = np.array([f for f, _, _ in patches])
    normal_triangles, side_point, side_sample = _sides(
        cage, hierarchy.features[0], vertex_points, edge_points, patch_face, samples.patch, sample_point, row_sample,
        triangles, samples.triangle_patch, origin)
    near = _triangles_near(undefined, sample_point, samples.patch, samples.triangle_patch)
    fallback, owners = _fallback_triangles(triangles[near], undefined, normal_triangles[near])
    on_degenerate = renumber[degenerate]  # (their descendants' masks weigh a collapsed ring)
    tangents = _ev_tangents(scheme, hierarchy, cage, patches, samples, side_sample[undefined], origin,
                            np.isin(undefined, on_degenerate))
    side_estimates = None
    if len(side_point) > len(row_sample):
        rows = len(row_sample) + np.flatnonzero(sample_undefined[side_sample[len(row_sample):]])
        if len(rows):
            near = _triangles_near(side_point[rows], sample_point, samples.patch, samples.triangle_patch)
            side_fallback, side_owners = _fallback_triangles(triangles[near], rows, normal_triangles[near])
            side_tangents = _ev_tangents(scheme, hierarchy, cage, patches, samples, side_sample[rows], origin,
                                         np.isin(side_point[rows], on_degenerate))
            side_estimates = NormalEstimates(rows, side_fallback, side_owners, *side_tangents)
    side_groups, side_rows = _side_groups(repeated_work, side_sample[len(row_sample):], len(sample_point),
                                          final_columns) if derivative else ((), None)
    return SurfaceLayout(
        scheme, nominal, patch_face, np.array([-1 if c is None else c for _, c, _ in patches]),
        np.array([r for _, _, r in patches]), sides,
        samples.patch, samples.ij, samples.n, sample_point, row_sample, triangles, samples.triangle_patch,
        tuple(groups), tuple(repeat_groups), sample_row, num_vertices, sample_undefined, undefined,
        fallback, owners, levels is not None, *tangents, *extension, normal_triangles, side_point, side_sample,
        side_estimates, tuple(side_groups), side_rows,
    )


# Indices per chunk of _take_in_place: its intp copy of them (8 MiB) stays in memory the allocator reuses.
_TAKEN = 1 << 20


def _take_in_place(values: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """``values[indices]`` written over ``indices`` (of values' dtype), chunk by chunk: a take converts its
    indices to intp first, which for all of 6 M x 3 int32 triangles costs more in fresh pages than the take
    ("wrap" of indices in range is the identity, and 5x faster than the default "clip" check)."""
    flat = indices.reshape(-1)
    for start in range(0, len(flat), _TAKEN):
        part = flat[start:start + _TAKEN]
        np.take(values, part, out=part, mode="wrap")
    return indices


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
    for position, table, parts, patch, columns, jacobian in repeated.members():
        kept = [(rows[wanted[chosen]], chosen[wanted[chosen]]) for rows, chosen in parts if wanted[chosen].any()]
        if kept:
            work.add_piece(table, kept, patch, columns, jacobian, position)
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


@dataclass(frozen=True, eq=False)
class _LayoutSamples:
    """Output samples, patch by patch (``offsets``): each names a global point; a point's first sample
    owns it (evaluates it).

    Per sample: ``patch``, resolution ``n``, numerators ``ij``, class (see :func:`_sample_class`),
    ``rows`` (its index in ``lattice.samples(n)``), ``point`` and ``owned``. ``triangles`` (T, 3) over
    sample indices, patch by patch. Points on patch boundaries come first: per such point, its cage
    vertex (``point_vertex``, else -1) and the two vertices of its cage edge (``point_edge``, else -1).
    """

    patch: np.ndarray
    n: np.ndarray
    ij: np.ndarray
    classes: np.ndarray
    rows: np.ndarray
    point: np.ndarray
    owned: np.ndarray
    offsets: np.ndarray
    template: np.ndarray
    triangles: np.ndarray
    triangle_patch: np.ndarray
    point_vertex: np.ndarray
    point_edge: np.ndarray
    num_points: int

    def pieces(self, p: int):
        """Patch p's samples split by (resolution, class, owned): (resolution, owned, sample indices, table rows)."""
        start, stop = self.offsets[p], self.offsets[p + 1]
        n, owned = self.n[start:stop], self.owned[start:stop]
        codes = (n * 16 + self.classes[start:stop]) * 2 + owned
        for code in np.unique(codes):
            chosen = np.flatnonzero(codes == code)
            yield int(n[chosen[0]]), bool(owned[chosen[0]]), start + chosen, self.rows[start + chosen]


def _layout_samples(cage: Cage, lattice: Lattice, key_faces, patches, sides, num_vertices: int,
                    origin: np.ndarray, side_instances) -> _LayoutSamples:
    """Every patch's samples and triangles, their global points (by :class:`_PointCodes`) and owners.

    Patches whose sides all carry their own count are plain grids (:func:`_grid_template`), laid out
    group by group with array arithmetic; the others take :func:`_patch_samples` one by one.
    """
    count = len(patches)
    side_counts = sides
    resolution = np.array([r for _, _, r in patches], dtype=np.int64)
    template = (side_counts == resolution[:, None]).all(axis=1)
    listed = {p: _patch_samples(lattice, patches[p][2], tuple(sides[p].tolist()))
              for p in np.flatnonzero(~template).tolist()}
    sizes, triangle_sizes = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    for r in np.unique(resolution[template]).tolist():
        ij, triangles, _, _ = _grid_template(lattice, r)
        sizes[template & (resolution == r)], triangle_sizes[template & (resolution == r)] = len(ij), len(triangles)
    for p, (samples, triangles) in listed.items():
        sizes[p], triangle_sizes[p] = len(samples), len(triangles)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    triangle_offsets = np.concatenate([[0], np.cumsum(triangle_sizes)])
    total = int(offsets[-1])
    patch = np.repeat(np.arange(count), sizes)
    n = np.empty(total, dtype=np.int64)
    classes, rows = np.empty(total, dtype=np.int8), np.empty(total, dtype=index_dtype(total))  # (internal: narrow)
    ij = np.empty((total, 2), dtype=np.int64)
    codes = np.full(total, -1, dtype=np.int64)
    triangles = np.empty((int(triangle_offsets[-1]), 3), dtype=index_dtype(2 * total))  # (see surface_layout)
    largest = max(len(face) for face in key_faces)
    coder = _PointCodes(num_vertices, len(key_faces), largest, 2 * int(max(side_counts.max(), resolution.max())),
                        1 + max(max(face) for face in side_instances))
    whole = np.array([c is None for _, c, _ in patches])
    face_name: dict = {}  # faces are unique tuples: a split face's points are named by its first face
    split_face = np.array([-1 if c is None else face_name.setdefault(key_faces[f], f) for f, c, _ in patches])
    corner = np.array([0 if c is None else c for _, c, _ in patches])
    face_size = np.array([len(key_faces[f]) for f, _, _ in patches])

    def instances_of(members):
        """Per whole patch, its sides' edge instances (P, k), or 0 where no pair has several edges."""
        return 0 if coder.I == 1 else np.array([side_instances[patches[p][0]] for p in members], dtype=np.int64)

    def split_columns(members):
        """Per split patch (P, 1): its corner, next and previous vertices, face, c, c - 1, edge counts, r."""
        vertex = lambda shift: np.array([key_faces[patches[p][0]][(patches[p][1] + shift) % face_size[p]]
                                         for p in members])[:, None]
        c = corner[members]
        instance = lambda shift: 0 if coder.I == 1 else np.array(
            [side_instances[patches[p][0]][(patches[p][1] + shift) % face_size[p]] for p in members])[:, None]
        return (vertex(0), vertex(1), vertex(-1), split_face[members][:, None], c[:, None],
                ((c - 1) % face_size[members])[:, None], 2 * side_counts[members, :1], 2 * side_counts[members, 3:4],
                instance(0), instance(-1), resolution[members][:, None])

    for r in np.unique(resolution[template]).tolist():
        grid, grid_triangles, grid_classes, _ = _grid_template(lattice, r)
        boundary = np.flatnonzero(grid_classes != 0)
        i, j = grid[boundary, 0], grid[boundary, 1]
        for is_whole in (True, False):
            members = np.flatnonzero(template & (resolution == r) & (whole == is_whole))
            if not len(members):
                continue
            if len(members) == count:  # every patch: the arrays are (patch, sample) blocks in order
                n[:] = r
                classes.reshape(count, -1)[:] = grid_classes
                rows.reshape(count, -1)[:] = np.arange(len(grid))
                ij.reshape(count, -1, 2)[:] = grid
                np.add(grid_triangles, offsets[:-1, None, None], out=triangles.reshape(count, -1, 3))
            else:
                at = offsets[members][:, None] + np.arange(len(grid))
                n[at], classes[at], rows[at] = r, grid_classes, np.arange(len(grid))
                ij[at] = grid
                triangles[triangle_offsets[members][:, None] + np.arange(len(grid_triangles))] = (
                    grid_triangles + offsets[members][:, None, None])
            if is_whole:
                faces = np.array([key_faces[patches[p][0]] for p in members], dtype=np.int64)
                codes[offsets[members][:, None] + boundary] = coder.whole(lattice, faces, side_counts[members],
                                                                          instances_of(members), r, i, j)
            else:
                codes[offsets[members][:, None] + boundary] = coder.split(*split_columns(members), r, i, j)
    for p, (samples, patch_triangles) in listed.items():
        start = offsets[p]
        position = {sample: k for k, sample in enumerate(samples)}
        triangles[triangle_offsets[p]:triangle_offsets[p + 1]] = start + np.array(
            [[position[x] for x in t] for t in patch_triangles], dtype=np.int64).reshape(-1, 3)
        s, i, j = np.array(samples, dtype=np.int64).reshape(-1, 3).T
        at = slice(start, offsets[p + 1])
        n[at], ij[at, 0], ij[at, 1] = s, i, j
        classes[at] = [_sample_class(lattice, *x) for x in samples]
        rows[at] = [_sample_index(lattice, x[0])[x[1:]] for x in samples]
        inside = np.array([lattice.strictly_inside(*x) for x in samples])
        if whole[p]:
            found = coder.whole(lattice, np.array([key_faces[patches[p][0]]]), side_counts[p:p + 1], instances_of([p]),
                                s, i, j)[0]
        else:
            found = coder.split(*split_columns([p]), s, i, j)[0]
        codes[at] = np.where(inside, -1, found)
    boundary = np.flatnonzero(codes >= 0)
    names, first, inverse = np.unique(codes[boundary], return_index=True, return_inverse=True)
    owned = codes < 0
    point = owned.astype(np.int64)  # interior samples: points of their own after the named ones, in order
    np.cumsum(point, out=point)  # (10x faster than a cumsum of the booleans)
    point += len(names) - 1
    point[boundary] = inverse.reshape(-1)
    owned[boundary[first]] = True
    vertex, edge = coder.vertex_and_edge(names)
    triangle_patch = np.repeat(np.arange(count), triangle_sizes)
    # Interior vertices of two faces, whose corner cells must not both be cut along the same two side samples.
    mesh = cage.mesh
    two_faced = {v for v in range(len(cage.vertices))
                 if len(mesh.vertex_faces[v]) == 2 and v not in mesh.boundary_vertices}
    if two_faced:
        point_of_vertex = np.full(num_vertices, -1, dtype=np.int64)
        point_of_vertex[vertex[vertex >= 0]] = np.flatnonzero(vertex >= 0)
        joined: dict[int, set[int]] = {}  # per such vertex's point, the points its patches' triangles join to it
        for p, (f, c, _) in enumerate(patches):
            corners = [v for v in (cage.faces[f] if c is None else cage.faces[f][c:c + 1]) if v in two_faced]
            if corners:
                at = slice(triangle_offsets[p], triangle_offsets[p + 1])
                triangles[at] = offsets[p] + _spread_corners(
                    triangles[at] - offsets[p], point[offsets[p]:offsets[p + 1]],
                    {int(point_of_vertex[origin[v]]) for v in corners}, joined)
    return _LayoutSamples(patch, n, ij, classes, rows, point, owned, offsets, template, triangles, triangle_patch,
                          vertex, edge, len(names) + total - len(boundary))


class _ShareGroups:
    """Pieces collected for batched products, by (table, rows, Jacobian).

    A piece is one patch's samples on one tile, in parts by sample class
    (interior, each corner, each side). The whole piece is one key where enough
    patches share it to make a shared group (one gather and one longer product
    for all its rows); otherwise
    its parts are keys of their own, which small cages share more often.

    Pieces come in bundles of patches with the same parts (the same table rows of the same
    samples in each patch's own numbering): ``(table, parts [(table rows, samples)], jacobian,
    positions, patches, columns (F, m), offsets)``, member k's samples being ``offsets[k] + samples``.
    A piece's ``position`` orders keys and members as if the pieces had come one by one.
    """

    def __init__(self):
        self.pieces: list = []

    def add_piece(self, table, parts, patch: int, columns, jacobian=None, position: int = 0) -> None:
        self.add_pieces(table, parts, jacobian, np.array([position]), np.array([patch]),
                        np.array(columns, dtype=np.int64).reshape(1, -1), np.zeros(1, dtype=np.int64))

    def add_pieces(self, table, parts, jacobian, positions, patches, columns, offsets) -> None:
        self.pieces.append((table, parts, jacobian, positions, patches, columns, offsets))

    def members(self):
        """Every piece one by one in order: (position, table, parts over output samples, patch, columns, jacobian)."""
        out = []
        for table, parts, jacobian, positions, patches, columns, offsets in self.pieces:
            for k in range(len(positions)):
                out.append((int(positions[k]), table, [(order, offsets[k] + chosen) for order, chosen in parts],
                            int(patches[k]), columns[k], jacobian))
        return sorted(out, key=lambda piece: piece[0])

    def _keys(self) -> list:
        """Per key in order, its (table, rows, Jacobian, patches, columns (F, m), outputs (F, rows))."""
        def whole(table, parts, jacobian):
            return id(table), b"".join(order.tobytes() for order, _ in parts), jacobian

        sharing: dict = {}
        for table, parts, jacobian, positions, *_ in self.pieces:
            key = whole(table, parts, jacobian)
            sharing[key] = sharing.get(key, 0) + len(positions)
        keys: dict = {}
        for table, parts, jacobian, positions, patches, columns, offsets in self.pieces:
            members = sharing[whole(table, parts, jacobian)]
            rows = sum(len(order) for order, _ in parts)
            if len(parts) > 1 and members >= _SHARED_MEMBERS and members * rows >= _SHARED_ROWS:
                parts = [tuple(np.concatenate(arrays) for arrays in zip(*parts))]
            for index, (order, chosen) in enumerate(parts):
                key = (id(table), order.tobytes(), jacobian)
                if key not in keys:
                    keys[key] = (table, [int(x) for x in order], jacobian, [])
                keys[key][3].append((positions, index, patches, columns, offsets[:, None] + chosen))
        entries = []
        for table, order, jacobian, chunks in keys.values():
            first = min(chunks, key=lambda chunk: (int(chunk[0].min()), chunk[1]))
            positions = np.concatenate([chunk[0] for chunk in chunks])
            ranked = np.argsort(positions, kind="stable")
            entries.append(((int(first[0].min()), first[1]), table, order, jacobian,
                            *(np.concatenate([chunk[k] for chunk in chunks])[ranked] for k in (2, 3, 4))))
        entries.sort(key=lambda entry: entry[0])
        return [entry[1:] for entry in entries]

    def groups(self, kinds, renumber: np.ndarray | None) -> tuple[list, np.ndarray]:
        """The groups, and the output sample of each row of their concatenated (valid) outputs.

        ``renumber`` maps the gathered columns to their final extended indices (None: nothing was refined).
        """
        groups = []
        blocks = []  # pieces stacked with others: (patch, outputs, support, {kind: (float64, float32)})
        for table, order, jacobian, members, columns, outputs in self._keys():
            columns = columns if renumber is None else renumber[columns]
            if len(members) >= _SHARED_MEMBERS and len(members) * len(order) >= _SHARED_ROWS:
                arrays = [_table_rows(table, order, jacobian, kind, np.float64) if kind in kinds else None
                          for kind in ("values", "du", "dv")]
                per_block = max(1, _BLOCK_ROWS // len(order))
                outputs = _block_order(outputs, per_block)
                groups.append(Group(members, columns, *arrays, True,
                                    np.arange(len(outputs)), outputs, table, tuple(order), faces_per_block=per_block,
                                    jacobian=jacobian))
                continue
            matrices = {kind: tuple(_table_rows(table, order, jacobian, kind, dtype) for dtype in (np.float64, np.float32))
                        for kind in kinds}
            for p, support, chosen in zip(members, columns, outputs):
                blocks.append((p, chosen, support, matrices))
        buckets: dict = {}
        for block in blocks:
            buckets.setdefault((_padded(len(block[1])), _padded(len(block[2]))), []).append(block)
        for (height, width), members in sorted(buckets.items()):
            groups.append(_stacked_group(members, height, width, kinds))
        return groups, np.concatenate([group.samples for group in groups]) if groups else np.zeros(0, np.int64)


# A piece's position in the order of pieces one by one: (resolution, patch) rank * _TILES + its tile.
_TILES = 1 << 20


def _add_bundles(lattice: Lattice, samples: _LayoutSamples, s: int, batches, owned_work: _ShareGroups,
                 repeated_work: _ShareGroups | None, rows_of_table: dict) -> None:
    """Plain-grid patches at s on one tile each, added as bundles: patches with the same table and the
    same owned samples have the same parts.

    ``batches``: (a tile, the ranks of its patches' pieces, the patches, their provisional columns (F, m))
    for patches on tiles with that tile's table and sample rows.
    """
    classes = _grid_template(lattice, s)[2]
    by_table: dict = {}
    for batch in batches:
        by_table.setdefault(id(batch[0].table), []).append(batch)
    for same in by_table.values():
        tile = same[0][0]
        positions, patches, columns = (np.concatenate([batch[k] for batch in same]) for k in (1, 2, 3))
        positions = positions * _TILES
        owned = np.lib.stride_tricks.sliding_window_view(samples.owned, len(classes))[samples.offsets[patches]]
        _, first, inverse = np.unique(np.packbits(owned, axis=1), axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        members_of = np.argsort(inverse, kind="stable")
        bounds = np.concatenate([[0], np.cumsum(np.bincount(inverse, minlength=len(first)))])
        lookup = _sample_rows(tile, len(classes), rows_of_table)
        for k, example in enumerate(first.tolist()):
            members = members_of[bounds[k]:bounds[k + 1]]
            for flag, work in ((True, owned_work), (False, repeated_work)):
                if work is None:
                    continue
                parts = []
                for chosen in (np.flatnonzero((classes == c) & (owned[example] == flag)) for c in np.unique(classes)):
                    table_rows = lookup[chosen]
                    inside = table_rows >= 0
                    if inside.any():
                        parts.append((table_rows[inside], chosen[inside]))
                if parts:
                    work.add_pieces(tile.table, parts, None, positions[members], patches[members], columns[members],
                                    samples.offsets[patches[members]])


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
        nan = np.isnan(group.du).any(axis=-1)
        if group.shared:  # the same rows for every member
            parts.append(_block_order(np.broadcast_to(nan, (len(group.gather), len(nan))), group.faces_per_block))
        else:
            member, row = group.output_rows()
            parts.append(nan[group.bank_index[member], row])
    return np.concatenate(parts)


def _triangles_near(points: np.ndarray, sample_point: np.ndarray, sample_patch: np.ndarray,
                    triangle_patch: np.ndarray) -> np.ndarray:
    """The triangles (in order) of the patches with a sample at one of ``points``: every triangle with a
    corner there, found by scanning the samples (one index each) rather than the triangles' corners."""
    wanted = np.zeros(len(sample_point) and int(sample_point.max()) + 1, dtype=bool)
    wanted[points] = True
    patches = np.unique(sample_patch[wanted[sample_point]])
    start = np.searchsorted(triangle_patch, patches)
    length = np.searchsorted(triangle_patch, patches, side="right") - start
    before = np.cumsum(length) - length  # the triangles of the earlier patches in the result
    return np.repeat(start - before, length) + np.arange(int(length.sum()))


def _fallback_triangles(triangles: np.ndarray, undefined: np.ndarray,
                        corners: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangles around each undefined row, rotated to start at it, and the row's place in ``undefined``.

    Rows are points, or with ``corners`` (the triangles' side rows, ``normal_triangles``) sides: a side's
    triangles are those whose corner at the point is on that side.
    """
    corners = triangles if corners is None else corners
    ranked = np.argsort(undefined, kind="stable")
    ordered = undefined[ranked]
    is_row = np.zeros(max(int(corners.max(initial=-1)), int(undefined.max(initial=-1))) + 1, dtype=bool)
    is_row[undefined] = True
    found = np.flatnonzero(is_row[corners.ravel()])  # (triangle, corner) pairs at the rows: few
    fallback, owners = [], []
    for corner in range(3):
        hit = found[found % 3 == corner] // 3
        fallback.append(np.roll(triangles[hit], -corner, axis=1))
        owners.append(ranked[np.searchsorted(ordered, corners[hit, corner])])
    order = np.argsort(np.concatenate(owners), kind="stable")
    return np.concatenate(fallback).reshape(-1, 3)[order], np.concatenate(owners)[order]


def _ev_tangents(scheme: SurfaceScheme, hierarchy, cage: Cage, patches, samples: "_LayoutSamples",
                 rows: np.ndarray, origin: np.ndarray, skip: np.ndarray):
    """Limit tangent masks (U, 2, m) over the (original) cage vertices for the rows without ``du x dv``
    whose point has them, and those rows' places in ``rows`` (the others keep the area-weighted estimate).

    ``rows`` gives per row the sample whose patch's side it is; the point is followed down the
    hierarchy (:func:`_level_tangents`) from its patch's face, or for a corner sub-face c of a split
    face from child c at level 1, to the first level where it is a corner of a descendant face whose
    vertex has masks, on that face's side. Rows where ``skip`` is True (points on a degenerate edge)
    keep none.
    """
    if scheme.regular_smoothness < 1:
        return None, None, None  # C^0 schemes (bilinear) have no tangent plane to take
    found = []
    for row, sample in enumerate(rows.tolist()):
        if skip[row]:
            continue
        f, c, _ = patches[samples.patch[sample]]
        level, face = 0, cage.faces[f]
        if c is not None:
            hierarchy.mesh(1)
            level, face = 1, _child_face(hierarchy.steps[0], face, scheme.lattice, c)
        i, j = samples.ij[sample].tolist()
        masks = _level_tangents(hierarchy, scheme, level, face, i, j, int(samples.n[sample]))
        if masks is not None:
            found.append((row, [int(origin[u]) for u in masks[0]], masks[1]))
    if not found:
        return None, None, None
    width = max(len(g) for _, g, _ in found)
    gather = np.zeros((len(found), width), dtype=np.int64)
    weights = np.zeros((len(found), 2, width))
    for k, (_, g, w) in enumerate(found):
        gather[k, : len(g)] = g
        weights[k, :, : len(g)] = w
    return np.array([row for row, _, _ in found], dtype=np.int64), gather, weights


# Levels below the one where a point becomes a vertex that masks may still need: Kobbelt's midpoint
# split, then two steps to take another EV out of its two-ring.
_EXTRA_LEVELS = 4


def _level_tangents(hierarchy, scheme: SurfaceScheme, level: int, face: tuple[int, ...], i: int, j: int, n: int):
    """(level-0 vertices, masks (2, m)) of the limit tangents at the point (i, j) / n of a level-``level``
    face, on that face's side, or None.

    The point is followed into the children holding it (:meth:`Lattice.child_sample`) until it is a
    corner v of a descendant face (dyadic points only) and then while v's configuration has no masks
    at its level (faces of another size around it, semi-sharp features, for Butterfly and Kobbelt
    another EV among the vertices the masks weigh, Kobbelt's midpoint split of a mixed cage). The limit
    tangents of masks ``l`` over level-L vertices ``X_L = R P`` are ``(l R) . P``, with R the exact
    refinement rows (:meth:`_Hierarchy.to_base`). Sectors without normal masks
    (:func:`~subdiv_jax.tables.tangents.sector_normal_masks`: darts without a tangent plane), smooth
    and dart sectors at a sharp vertex (a cone point) and boundaries of schemes without sharp rules
    keep None.
    """
    lattice = scheme.lattice
    reduced = n // math.gcd(n, i, j)
    if reduced & (reduced - 1):
        return None  # a point at no level's vertex
    top = level + reduced.bit_length() + _EXTRA_LEVELS + hierarchy.semi_sharp_levels
    while level <= top:
        mesh = hierarchy.mesh(level)
        corners = ((0, 0), (n, 0), (0, n)) if lattice.triangular else ((0, 0), (n, 0), (n, n), (0, n))
        found = None
        if (i, j) in corners and not (level == 0 and scheme.quad_net_first and mesh.has_non_quads):
            # (Kobbelt's net of a mixed cage is its midpoint split.)
            v = face[corners.index((i, j))]
            found = _configuration_tangents(mesh, hierarchy.features[level], scheme, v, face)
        if found is False:
            return None
        if found is not None:
            vertices, faces, kind = found
            if level == 0:
                masks = ev_tangent_masks(scheme, faces) if kind is SectorKind.SMOOTH else sector_normal_masks(
                    scheme, kind, faces)
                return vertices, masks[1]
            try:
                return _composed(hierarchy, level, vertices, exact_tangent_rows(scheme, faces, kind)[1])
            except RuntimeError:  # a vertex outside the refined part: its rows were never formed
                return None
        if len(hierarchy.steps) <= level and hierarchy.sparse:
            return None  # a sparse hierarchy refines only the faces its tables need
        hierarchy.mesh(level + 1)
        child, i, j, _ = lattice.child_sample(n, i, j)
        try:
            face = _child_face(hierarchy.steps[level], face, lattice, child)
        except (KeyError, ValueError):  # outside the refined part
            return None
        level += 1
    return None


def _configuration_tangents(mesh: PolygonMesh, features, scheme: SurfaceScheme, v: int, face):
    """(mesh vertices, faces, kind) of the tangent masks at v on the side of ``face`` (those of
    :func:`~subdiv_jax.tables.tangents.exact_tangent_rows` for the sector's faces and kind, over the
    vertices) where this level's configuration has them, None where a finer level may (refine),
    False where none will."""
    if scheme.boundary_rules and v in mesh.boundary_vertices:  # Butterfly, Kobbelt: their boundary sectors
        return _boundary_tangents(mesh, scheme, v, face)
    try:
        corner = _corner(mesh, features, scheme, tuple(face), v)
    except ValueError:  # a sector too small for exact evaluation: no masks either
        return False
    if corner is None:
        return None
    if corner.kind is SectorKind.SMOOTH and v in mesh.boundary_vertices:
        return False  # the boundary of a scheme without sharp rules
    if corner.kind is SectorKind.SMOOTH:
        masks = exact_tangent_rows(scheme, corner.faces)
        if masks is None:
            return False
        coordinates = masks[0]
        if scheme.valence_only_in_vertex_rule:
            mapping = ev_neighbourhood(mesh, scheme, v)
        else:
            mapping = _regular_members(mesh, scheme, v, coordinates)
        if mapping is None or not all(c in mapping for c in coordinates):
            return None
        return [mapping[c] for c in coordinates], corner.faces, corner.kind
    if corner.kind not in (SectorKind.DART, SectorKind.CREASE, SectorKind.CORNER) or not scheme.sharp_features:
        return False
    masks = exact_tangent_rows(scheme, corner.faces, corner.kind)
    if masks is None:
        return False
    disk = ev_disk(scheme, corner.faces, kind=corner.kind)
    points = ((0, 0), (1, 0), (0, 1)) if scheme.lattice.triangular else ((0, 0), (1, 0), (1, 1), (0, 1))
    disk_face = tuple(disk.index[disk.coordinate(corner.index, i, j)] for i, j in points)
    needed = {u for f in disk.mesh.vertex_faces[0] for u in disk.mesh.faces[f]}
    pairs = _walk(disk, disk_face, mesh, _cycle_from(tuple(face), v), needed)
    coordinates = masks[0]
    if pairs is None or not needed <= set(pairs):
        return None
    mapping = {disk.coordinates[d]: m for d, m in pairs.items()}
    if not all(c in mapping for c in coordinates):
        return None
    return [mapping[c] for c in coordinates], corner.faces, corner.kind


def _boundary_tangents(mesh: PolygonMesh, scheme: SurfaceScheme, v: int, face):
    """As :func:`_configuration_tangents` at a boundary vertex of Butterfly or Kobbelt's scheme: the
    boundary sector's masks where the mesh is that sector over the masks' vertices and two rings more
    (as :func:`~subdiv_jax.topology.patches._match_boundary` admits a table), else None (refine)."""
    fan, s = _sector_fan(mesh, NO_FEATURES, v, tuple(face))
    if any(len(mesh.faces[f]) != scheme.face_size for f in fan):
        return None
    masks = exact_tangent_rows(scheme, len(fan), SectorKind.CREASE)
    if masks is None:
        return False
    disk = ev_disk(scheme, len(fan), kind=SectorKind.CREASE)
    points = ((0, 0), (1, 0), (0, 1)) if scheme.lattice.triangular else ((0, 0), (1, 0), (1, 1), (0, 1))
    disk_face = tuple(disk.index[disk.coordinate(s, i, j)] for i, j in points)
    region = {disk.index[c] for c in masks[0]}
    for _ in range(2):
        region |= {u for d in region for f in disk.mesh.vertex_faces[d] for u in disk.mesh.faces[f]}

    def admit(d: int, m: int) -> bool:
        return ((d in disk.mesh.boundary_vertices) == (m in mesh.boundary_vertices)
                and len(disk.mesh.vertex_faces[d]) == len(mesh.vertex_faces[m])
                and all(len(mesh.faces[f]) == scheme.face_size for f in mesh.vertex_faces[m]))

    pairs = _walk(disk, disk_face, mesh, _cycle_from(tuple(face), v), region, admit=admit)
    if pairs is None or not region <= set(pairs):
        return None
    return [pairs[disk.index[c]] for c in masks[0]], len(fan), SectorKind.CREASE


def _regular_members(mesh: PolygonMesh, scheme: SurfaceScheme, v: int, coordinates) -> dict | None:
    """Disk coordinate -> mesh vertex over the rings of ``coordinates`` around v, for the schemes whose
    stencils change next to any EV (Butterfly, Kobbelt): the masks' own vertices must be regular
    interior vertices (v of its valence), with the scheme's faces around them, as the walk of
    Kobbelt's and Butterfly's EV tables admits them; else None."""
    size, valence = scheme.face_size, len(mesh.vertex_faces[v])
    disk = ev_disk(scheme, valence)
    members = {disk.index[c] for c in coordinates}
    ring = max(scheme.lattice.ring(i, j) for _, i, j in coordinates)

    def admit(d: int, m: int) -> bool:
        return d not in members or (
            m not in mesh.boundary_vertices and all(len(mesh.faces[f]) == size for f in mesh.vertex_faces[m])
            and len(mesh.vertex_faces[m]) == (valence if d == 0 else scheme.lattice.regular_valence))

    start = _cycle_from(mesh.faces[mesh.vertex_faces[v][0]], v)
    pairs = _walk(disk, disk.corner_face, mesh, start, set(_disk_within(scheme, valence, ring)), admit=admit)
    if pairs is None or not members <= set(pairs):
        return None
    return {disk.coordinates[d]: pairs[d] for d in members}


def _composed(hierarchy, level: int, vertices: list[int], rows) -> tuple[list[int], np.ndarray]:
    """(level-0 vertices, (2, m) float64) of exact mask rows over level-``level`` vertices (level > 0) composed with the
    exact refinement rows back to level 0, summed exactly and each weight rounded once."""
    bases = [hierarchy.to_base(level, w) for w in vertices]
    columns = sorted({t for base in bases for t in base})
    weights = np.zeros((2, len(columns)))
    for r, row in enumerate(rows):
        sums: dict = {}
        for x, base in zip(row, bases):
            if x:
                for t, y in base.items():
                    sums[t] = sums[t] + x * y if t in sums else x * y
        weights[r] = [round_weight(sums[t]) if t in sums else 0.0 for t in columns]
    return columns, weights


def _sides(cage: Cage, features, vertex_points, edge_points, patch_face: np.ndarray,
           sample_patch: np.ndarray,
           sample_point: np.ndarray, point_source: np.ndarray, triangles: np.ndarray,
           triangle_patch: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(normal_triangles, side_point, side_sample)`` (see :class:`SurfaceLayout`).

    Only points at cage vertices and on cage edges can have several sides: those of an edge are its
    faces when it is infinitely sharp, those of a vertex the faces around it joined across its edges
    that are not (a face with no samples, a hole, joins nothing). ``vertex_points`` and ``edge_points``
    are the points at cage vertices and on cage edges with those (original) vertices and edges; a cut
    cage's copies of one vertex (``origin``) are one point, whose fans are sides apart.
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
    for point, v in zip(*(part.tolist() for part in vertex_points)):
        if any(mesh.edges[e] in sharp for c in copies[v] for e in mesh.vertex_edges[c]):
            candidates[point] = ("v", v)
    for point, (a, b) in zip(*(part.tolist() for part in edge_points)):
        if (a, b) in sharp_keys:
            candidates[point] = ("e", a, b)
    first: dict = {}  # (point, face) -> its first sample
    is_candidate = np.zeros(num_points, dtype=bool)
    is_candidate[list(candidates)] = True
    for s in np.flatnonzero(is_candidate[sample_point]):
        first.setdefault((int(sample_point[s]), int(patch_face[sample_patch[s]])), int(s))
    faces_of: dict = {}
    for point, face in first:
        faces_of.setdefault(point, []).append(face)
    node = {pair: k for k, pair in enumerate(first)}  # (point, face) -> graph node
    joined = []  # a vertex point's faces meet across each of its edges that is not sharp
    for point, faces in faces_of.items():
        key = candidates[point]
        if key[0] == "v":
            for e in (e for c in copies[key[1]] for e in mesh.vertex_edges[c]):
                a, b = mesh.edges[e]
                ends = [mesh.halfedges.get(pair, (None,))[0] for pair in ((a, b), (b, a))]
                if (a, b) not in sharp and all((point, f) in node for f in ends):
                    joined.append((node[point, ends[0]], node[point, ends[1]]))
    side = connected_groups(len(node), joined)
    side_of: dict = {}  # (point, face) -> side row
    side_point, side_sample = [], []
    for point, faces in faces_of.items():
        owner = int(patch_face[sample_patch[point_source[point]]])
        components: dict = {}
        for f in sorted(faces, key=lambda f: first[(point, f)]):
            components.setdefault(int(side[node[point, f]]), []).append(f)
        for members in components.values():
            if side[node[point, owner]] == side[node[point, members[0]]]:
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
