"""Regular face tables of surface schemes (exact, with first derivatives).

A regular face's limit patch is ``x(u, v) = sum_d N(phi(u, v) - d) P_d`` over
the lattice points d of its support, with the lattice map phi of the face:
quads ``(0,0), (1,0), (1,1), (0,1)`` use ``phi(u, v) = (u, v)``; triangles
``(0,0), (1,0), (1,1)`` of the three-direction lattice use
``phi(u, v) = (u + v, v)`` (so ``(1,0)`` is v1 and ``(0,1)`` is v2, as in
``conventions.md``). Derivatives follow by the chain rule:
quads ``d/du = D1, d/dv = D2``; triangles ``d/du = D1, d/dv = D1 + D2``.
"""

from __future__ import annotations

import base64
import json
import weakref
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache

import flint
import numpy as np

from subdiv_jax.exact._rationals import cyclic_gc_paused, fraction
from subdiv_jax.exact.extraordinary import SectorKind, _compose, _ev_disk, _face_mirror, _flint_step, ev_disk, ev_face_rows
from subdiv_jax.exact.fields import FieldElement, field
from subdiv_jax.exact.interpolatory_boundary import BOUNDARY_RINGS, boundary_face_rows, clear_half_planes
from subdiv_jax.exact.lattice import LatticeMask, check_resolution, lattice_values, lattice_values_fmpq
from subdiv_jax.exact.refinement import _scaled_virtual_weights
from subdiv_jax.rules.parameterisation import Jacobian, Lattice, Point
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.tables.cache import TableCache
from subdiv_jax.tables.rounding import round_array, round_to_float

__all__ = [
    "EVFaceTable",
    "MissingTable",
    "RegularFaceTable",
    "TableRequest",
    "TensorFactors",
    "compute_table",
    "ev_face_table",
    "face_support",
    "face_table",
    "regular_face_table",
    "regular_lattice_mask",
    "tables_on_disk",
    "tensor_factors",
]

def regular_lattice_mask(scheme: SchemeLike) -> LatticeMask:
    """The scheme's regular mask as a :class:`LatticeMask`."""
    return _regular_lattice_mask(surface_scheme(scheme))


@lru_cache(maxsize=32)
def _regular_lattice_mask(scheme: SurfaceScheme) -> LatticeMask:
    return LatticeMask.from_mapping(scheme.rules.regular_mask(), scheme.arity, scheme.name)


@dataclass(frozen=True, eq=False)
class RegularFaceTable:
    """Exact table of a regular face: rows are samples, columns support points.

    Attributes:
        scheme: the surface scheme.
        lattice: its split (quads or triangles).
        n: resolution; samples are ``(u, v) = (i/n, j/n)``.
        samples: the numerators ``(i, j)``, one per row.
        support: lattice points d of the control points, one per column.
        values, du, dv: exact rows (``None`` for derivatives of a C^0 scheme).
    """

    scheme: SurfaceScheme
    lattice: Lattice
    n: int
    samples: tuple[Point, ...]
    support: tuple[Point, ...]
    values: tuple[tuple[Fraction, ...], ...]
    du: tuple[tuple[Fraction, ...], ...] | None
    dv: tuple[tuple[Fraction, ...], ...] | None

    def array(self, kind: str = "values", dtype=np.float64) -> np.ndarray:
        """A correctly rounded float matrix of ``values``, ``du`` or ``dv``."""
        if getattr(self, kind) is None:
            raise ValueError(f"scheme {self.scheme.name!r} is only C^0: no derivative tables")
        return _regular_array(self, kind, np.dtype(dtype).name)


@lru_cache(maxsize=1024)
def _regular_array(table: "RegularFaceTable", kind: str, dtype_name: str) -> np.ndarray:
    out = round_array(getattr(table, kind), dtype_name)
    out.setflags(write=False)
    return out


def _separated(first: list, second: list) -> bool:
    """Whether a line separates two convex polygons (touching counts as separated)."""
    for polygon in (first, second):
        for p, q in zip(polygon, polygon[1:] + polygon[:1]):
            normal = (q[1] - p[1], p[0] - q[0])
            top = max(normal[0] * x + normal[1] * y for x, y in first)
            bottom = min(normal[0] * x + normal[1] * y for x, y in second)
            other_top = max(normal[0] * x + normal[1] * y for x, y in second)
            other_bottom = min(normal[0] * x + normal[1] * y for x, y in first)
            if top <= bottom or other_top <= other_bottom:
                return True
    return False


def face_support(scheme: SchemeLike) -> tuple[Point, ...]:
    """Lattice points d whose basis function's open support meets the closed regular face."""
    return _face_support(surface_scheme(scheme))


@lru_cache(maxsize=32)
def _face_support(scheme: SurfaceScheme) -> tuple[Point, ...]:
    face = list(scheme.lattice.unit_face)
    hull = _regular_lattice_mask(scheme).support_polygon()
    radius = max(max(abs(x), abs(y)) for x, y in hull)
    span = range(-int(radius) - 2, int(radius) + 3)
    return tuple(
        (a, b) for a in span for b in span if not _separated(face, [(x + a, y + b) for x, y in hull])
    )


def _argument_index(values, points: list[Point], support: tuple[Point, ...]) -> list[list[int]]:
    """Where ``N((x - n d) / n)`` sits in the flattened residue vectors of ``values``, -1 outside the support.

    One row per sample numerator x (``points``), one column per support point
    d. Found through a grid over the integer numerators ``k = r + n e`` of the
    residue vectors: a dict lookup per entry, keyed by a fresh tuple, used to
    be most of the regular table's time.
    """
    n = values.n
    residues = list(values.points)
    sizes = [len(values.points[r]) for r in residues]
    offsets = np.array([e for r in residues for e in values.points[r]], dtype=np.int64).reshape(-1, 2)
    keys = np.repeat(np.array(residues, dtype=np.int64).reshape(-1, 2), sizes, axis=0) + n * offsets
    low = keys.min(axis=0)
    shape = keys.max(axis=0) - low + 1
    grid = np.full(tuple(shape), -1, dtype=np.int64)
    grid[tuple((keys - low).T)] = np.arange(len(keys))
    wanted = np.array(points, dtype=np.int64)[:, None, :] - n * np.array(support, dtype=np.int64)[None, :, :] - low
    inside = ((wanted >= 0) & (wanted < shape)).all(axis=-1)
    wanted[~inside] = 0
    return np.where(inside, grid[wanted[..., 0], wanted[..., 1]], -1).tolist()


def _face_rows(values, alpha: Point, index: list[list[int]]) -> tuple[tuple, ...]:
    """The rows of ``D^alpha N`` at the positions of :func:`_argument_index`."""
    flat = [v for r in values.points for v in values.values[alpha][r]]
    flat.append(flint.fmpq(0))  # what index -1 (outside the support) picks
    return tuple(tuple(map(flat.__getitem__, row)) for row in index)


@dataclass(frozen=True, eq=False)
class _RegularWeights:
    """A regular face table with flint ``fmpq`` entries, laid out as :class:`RegularFaceTable`.

    EV tables compute with the regular rows in flint: building them as
    Fractions only to convert them back was a large part of an EV table's time.
    """

    lattice: Lattice
    samples: tuple[Point, ...]
    support: tuple[Point, ...]
    values: tuple[tuple[flint.fmpq, ...], ...]
    du: tuple[tuple[flint.fmpq, ...], ...] | None
    dv: tuple[tuple[flint.fmpq, ...], ...] | None


@lru_cache(maxsize=64)
def _regular_weights(scheme: SurfaceScheme, n: int) -> _RegularWeights:
    lattice = scheme.lattice
    mask = _regular_lattice_mask(scheme)
    values = lattice_values_fmpq(mask, n, 0)
    gradients = lattice_values_fmpq(mask, n, 1) if scheme.regular_smoothness >= 1 else None
    samples = lattice.samples(n)

    # Work on integer numerators k = n x: hashing tuples of Fractions dominates otherwise.
    points = [lattice.lattice_point(i, j) for i, j in samples]
    support = _face_support(scheme)
    value_rows = _face_rows(values, (0, 0), _argument_index(values, points, support))
    du = dv = None
    if gradients is not None:
        index = _argument_index(gradients, points, support)  # both first derivatives share their points
        d1, d2 = _face_rows(gradients, (1, 0), index), _face_rows(gradients, (0, 1), index)
        du = d1
        dv = tuple(lattice.dv_from_lattice(r1, r2) for r1, r2 in zip(d1, d2))
    return _RegularWeights(lattice, tuple(samples), tuple(support), value_rows, du, dv)


def regular_face_table(scheme: SchemeLike, n: int) -> RegularFaceTable:
    """The exact regular-face table of a surface scheme at resolution n."""
    return _regular_face_table(surface_scheme(scheme), n)


@lru_cache(maxsize=64)
def _regular_face_table(scheme: SurfaceScheme, n: int) -> RegularFaceTable:
    weights = _regular_weights(scheme, n)
    zero = Fraction(0)

    def fractions(rows):
        return None if rows is None else tuple(tuple(fraction(q) if q else zero for q in row) for row in rows)

    return RegularFaceTable(scheme, weights.lattice, n, weights.samples, weights.support,
                            fractions(weights.values), fractions(weights.du), fractions(weights.dv))


@dataclass(frozen=True, eq=False)
class TensorFactors:
    r"""A quad face table as a tensor product, exactly: column k is ``N_k(u, v) = X_(a_k)(u) Y_(b_k)(v)``.

    Rows of the table are the samples (i, j) at ``(u, v) = (i/n, j/n)``; so
    ``values = X(u_i) Y(v_j)``, ``du = X'(u_i) Y(v_j)``, ``dv = X(u_i) Y'(v_j)``
    in every column. Every pair (a, b) is at most one column; a pair without
    one has ``X_a Y_b``, ``X_a' Y_b`` and ``X_a Y_b'`` zero at every sample
    (tables leave out basis functions that vanish at all their samples).

    Attributes:
        first, second: ``a_k`` and ``b_k`` of each column (indices into the factors).
        x, x_du: exact ``X_a(i/n)`` and ``X_a'(i/n)``, shape (n + 1, A).
        y, y_dv: exact ``Y_b(j/n)`` and ``Y_b'(j/n)``, shape (n + 1, B).
    """

    first: tuple[int, ...]
    second: tuple[int, ...]
    x: tuple[tuple, ...]
    x_du: tuple[tuple, ...]
    y: tuple[tuple, ...]
    y_dv: tuple[tuple, ...]

    def arrays(self, dtype=np.float64) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``x, x_du, y, y_dv`` correctly rounded to dtype (read-only)."""
        return _factor_arrays(self, np.dtype(dtype).name)


@lru_cache(maxsize=64)
def _factor_arrays(factors: TensorFactors, dtype_name: str) -> tuple[np.ndarray, ...]:
    out = tuple(round_array(rows, dtype_name) for rows in (factors.x, factors.x_du, factors.y, factors.y_dv))
    for array in out:
        array.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _regular_factors(scheme: SurfaceScheme, n: int) -> tuple[TensorFactors, RegularFaceTable] | None:
    """The factors of the regular table over its support (a, b), with that table; None if not a product.

    Partition of unity, ``sum_b Y_b = 1``, gives ``X_a(u_i) = sum_b N_(a,b)(u_i, 0)``
    (``X'`` from ``du``) and likewise ``Y_b(v_j) = sum_a N_(a,b)(0, v_j)``.
    """
    table = _regular_face_table(scheme, n)
    if table.lattice.triangular or table.du is None:
        return None
    first = sorted({a for a, _ in table.support})
    second = sorted({b for _, b in table.support})
    if sorted(table.support) != [(a, b) for a in first for b in second]:
        return None
    column_first = tuple(first.index(a) for a, _ in table.support)
    column_second = tuple(second.index(b) for _, b in table.support)
    row_of = {sample: r for r, sample in enumerate(table.samples)}

    def marginal(rows, fixed_row, columns, count):
        sums = [Fraction(0)] * count
        for k, c in enumerate(columns):
            sums[c] += rows[fixed_row][k]
        return tuple(sums)

    x = tuple(marginal(table.values, row_of[(i, 0)], column_first, len(first)) for i in range(n + 1))
    x_du = tuple(marginal(table.du, row_of[(i, 0)], column_first, len(first)) for i in range(n + 1))
    y = tuple(marginal(table.values, row_of[(0, j)], column_second, len(second)) for j in range(n + 1))
    y_dv = tuple(marginal(table.dv, row_of[(0, j)], column_second, len(second)) for j in range(n + 1))
    factors = TensorFactors(column_first, column_second, x, x_du, y, y_dv)
    return (factors, table) if _is_product(table, factors) else None


def _is_product(table, factors: TensorFactors) -> bool:
    """Whether every entry of the table's values, du and dv is exactly the product of its factors."""
    if table.du is None or table.dv is None:
        return False
    for rows, u_factor, v_factor in ((table.values, factors.x, factors.y), (table.du, factors.x_du, factors.y),
                                     (table.dv, factors.x, factors.y_dv)):
        for (i, j), row in zip(table.samples, rows):
            if row is None or any(w != u_factor[i][a] * v_factor[j][b]
                                  for w, a, b in zip(row, factors.first, factors.second)):
                return False
    return True


def tensor_factors(table) -> TensorFactors | None:
    r"""The exact tensor-product factors of a quad face table, or None if it is not a product.

    Products are the regular configuration of a tensor-product scheme
    (Catmull-Clark, Kobbelt): its :class:`RegularFaceTable`, and the valence-4
    :class:`EVFaceTable`, whose columns are the same basis functions in disk
    order (matched exactly, column by column, against the regular table's;
    it may leave out columns that vanish at every sample). The factors come
    from the regular table by partition of unity, checked against all of it,
    and every entry of the given table's values, du and dv is then checked
    exactly against them. Remembered per table.
    """
    if table in _FACTORS:
        return _FACTORS[table]
    result = None
    smooth = getattr(table, "kind", SectorKind.SMOOTH) is SectorKind.SMOOTH
    regular = None if getattr(table, "valence", 4) != 4 or not smooth else _regular_factors(table.scheme, table.n)
    if regular is not None:
        base, reference = regular
        columns = None if table is reference else _column_order(table, reference)
        if table is reference:
            result = base  # already checked against the whole of it
        elif columns is not None:  # (a copy of the regular table is matched by its support alone: checked here)
            factors = TensorFactors(tuple(base.first[c] for c in columns), tuple(base.second[c] for c in columns),
                                    base.x, base.x_du, base.y, base.y_dv)
            result = factors if _is_product(table, factors) else None
    _FACTORS[table] = result
    return result


def _column_order(table, reference: RegularFaceTable) -> list[int] | None:
    """For each column of ``table``, the column of ``reference`` with the same values, du and dv at every sample.

    None unless the columns of ``reference`` left unmatched vanish at every sample.
    """
    if isinstance(table, RegularFaceTable):
        return list(range(len(table.support))) if table.support == reference.support else None
    if sorted(table.samples) != sorted(reference.samples) or len(table.values[0]) > len(reference.support):
        return None
    if any(row is None for row in table.du) or any(row is None for row in table.dv):
        return None

    def keys(t):
        row_of = {sample: r for r, sample in enumerate(t.samples)}
        order = [row_of[sample] for sample in reference.samples]
        return [tuple((t.values[r][k], t.du[r][k], t.dv[r][k]) for r in order) for k in range(len(t.values[0]))]

    unused: dict = {}
    for c, key in enumerate(keys(reference)):
        unused.setdefault(key, []).append(c)
    columns = []
    for key in keys(table):
        if not unused.get(key):
            return None
        columns.append(unused[key].pop())
    if any(any(w != 0 for entry in key for w in entry) for key, left in unused.items() if left):
        return None
    return columns


_FACTORS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


@dataclass(frozen=True, eq=False)
class EVFaceTable:
    """Exact table of the face with an extraordinary vertex of valence K at its corner 0 (or a sector's centre).

    Columns are control points of the configuration, named by their position
    ``(sector, i, j)`` around the EV: the EV is ``(0, 0, 0)``, ``(s, i, j)`` is
    ``i a_s + j a_(s+1)`` in sector s (the edge rays a_0 .. a_(K-1) counter-
    clockwise, a_0 along the face's edge v0 -> v1). For a crease or corner
    sector (``kind``) of k faces the rays a_0 .. a_k are not glued: a_k is
    ``(k, i, 0)``. Rows are the samples
    ``(i/n, j/n)`` as in :meth:`~subdiv_jax.rules.parameterisation.Lattice.samples`. ``du``/``dv`` rows are None at
    the EV itself, where the face's parameterisation has no derivative unless
    the subdominant eigenvalue is 1/2.

    ``exact_rows`` is ``(values, du, dv)``, or a function returning them: a
    table read from the disk cache decodes its exact rows only when they are
    first used (layouts need only the support and the float matrices).
    ``turn``, where set, says how the table re-indexes another face's (see
    :func:`ev_face_table`); its float matrices are then that table's, permuted.
    """

    scheme: SurfaceScheme
    valence: int
    n: int
    samples: tuple[Point, ...]
    support: tuple[tuple[int, int, int], ...]
    exact_rows: object
    cache_key: str = ""
    kind: SectorKind = SectorKind.SMOOTH
    turn: "_Turned | None" = None

    def _rows(self) -> tuple:
        rows = self.__dict__.get("_loaded")
        if rows is None:
            rows = self.exact_rows() if callable(self.exact_rows) else self.exact_rows
            object.__setattr__(self, "_loaded", rows)
        return rows

    @property
    def values(self) -> tuple[tuple, ...]:
        """Exact value rows, one per sample, over :attr:`support`."""
        return self._rows()[0]

    @property
    def du(self) -> tuple[tuple | None, ...]:
        """Exact d/du rows (None where undefined)."""
        return self._rows()[1]

    @property
    def dv(self) -> tuple[tuple | None, ...]:
        """Exact d/dv rows (None where undefined)."""
        return self._rows()[2]

    def _direction_rows(self, kind: str) -> tuple:
        """``values``, ``du``, ``dv`` or :data:`_THIRD` (``dv - du``: triangles' third edge direction)."""
        if kind != _THIRD:
            return getattr(self, kind)
        return tuple(None if u is None else tuple(_combined(-1, x, 1, y) for x, y in zip(u, v))
                     for u, v in zip(self.du, self.dv))

    def array(self, kind: str = "values", dtype=np.float64) -> np.ndarray:
        """Correctly rounded float matrix of ``values``, ``du`` or ``dv`` (NaN rows where undefined).

        Certified rounding of field elements is slow, so the rounded matrix of a
        cached table is itself kept in the disk cache, next to the exact table.
        """
        if kind != "values" and self.scheme.regular_smoothness < 1:
            raise ValueError(f"scheme {self.scheme.name!r} is only C^0: no derivative tables")
        if kind not in ("values", "du", "dv"):
            raise ValueError(f"kind must be 'values', 'du' or 'dv', got {kind!r}")
        return _ev_array(self, kind, np.dtype(dtype).name)


@lru_cache(maxsize=4096)
def _ev_array(table: "EVFaceTable", kind: str, dtype_name: str) -> np.ndarray:
    if table.turn is not None:
        return table.turn.array(kind, dtype_name)

    def compute() -> np.ndarray:
        rows = table._direction_rows(kind)
        out = np.full((len(rows), len(table.support)), np.nan, dtype=dtype_name)
        for r, row in enumerate(rows):
            if row is not None:
                out[r] = [_round_exact(x, dtype_name) for x in row]
        return out

    out = None
    if table.cache_key:
        key = dict(json.loads(table.cache_key), kind=kind, dtype=dtype_name)
        cache = TableCache()
        payload = cache.load("face-array", key)
        if payload is not None:
            out = _decode_array(payload, dtype_name, (len(table.samples), len(table.support)))
        if out is None:
            out = compute()
            cache.try_store("face-array", key, _encode_array(out))  # a read-only cache: recomputed, one warning
    else:
        out = compute()
    out.setflags(write=False)
    return out


def _encode_array(array: np.ndarray) -> dict:
    """A float array as its exact bits (payloads hold no floats)."""
    return {"shape": list(array.shape), "bits": base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")}


def _decode_array(payload, dtype_name: str, shape: tuple[int, int]) -> np.ndarray | None:
    """The array, or None when the payload is not one we wrote for this shape (then it is recomputed)."""
    try:
        bits = base64.b64decode(payload["bits"], validate=True)
        array = np.frombuffer(bits, dtype=np.dtype(dtype_name).newbyteorder("<")).astype(dtype_name)
        if list(payload["shape"]) != list(shape) or array.size != shape[0] * shape[1]:
            return None
    except (KeyError, TypeError, ValueError):
        return None
    return array.reshape(shape)


def _round_exact(x, dtype):
    return x.to_float(dtype) if isinstance(x, FieldElement) else round_to_float(x, dtype)


# Bump when rules or table layout change, so that old cache files are not reused.
TABLE_VERSION = 1


def _encode(x):
    if isinstance(x, FieldElement):
        return {"K": x.field.K, "c": list(x.coefficients())}
    return x


def _decode(x):
    if isinstance(x, dict):
        return field(x["K"]).from_coefficients(x["c"])
    return x


def _encode_table(table: "EVFaceTable") -> dict:
    def rows(kind):
        return [None if row is None else [_encode(x) for x in row] for row in getattr(table, kind)]

    return {"samples": [list(s) for s in table.samples], "support": [list(c) for c in table.support],
            "values": rows("values"), "du": rows("du"), "dv": rows("dv")}


def _decode_table(scheme: SurfaceScheme, valence: int, n: int, payload: dict, key: str = "",
                  kind: SectorKind = SectorKind.SMOOTH) -> "EVFaceTable":
    def rows(kind):
        return tuple(None if row is None else tuple(_decode(x) for x in row) for row in payload[kind])

    return EVFaceTable(scheme, valence, n, tuple(tuple(s) for s in payload["samples"]),
                       tuple(tuple(c) for c in payload["support"]), (rows("values"), rows("du"), rows("dv")), key, kind)


def ev_face_table(
    scheme: SchemeLike, valence: int, n: int, use_cache: bool = True, corners: tuple[tuple[int, int, int], ...] | None = None,
    kind: SectorKind | str = SectorKind.SMOOTH,
) -> EVFaceTable:
    """The exact table of a face near an EV of valence K, at resolution n.

    By default the face with the EV at its corner 0. ``corners`` names any
    other face of the configuration by the positions ``(sector, i, j)`` of
    its corners in parameter order (counter-clockwise), e.g. a face that sees
    the EV in its support but not at a corner. ``kind`` (a
    :class:`~subdiv_jax.exact.extraordinary.SectorKind` or its name: ``"dart"``,
    ``"crease"``, ``"corner"``, ``"corner-disk"``, ``"corner-dart"``) asks for a sector around a sharp vertex instead,
    ``valence`` being its number of faces; for Butterfly and Kobbelt's scheme ``"crease"`` is the
    boundary sector of their own boundary rules
    (:func:`~subdiv_jax.exact.interpolatory_boundary.boundary_face_rows`). Read from the disk cache
    (:mod:`subdiv_jax.tables.cache`) when present, else computed and stored
    there; ``use_cache=False`` always computes.

    Faces that are one another's images under a turn of the disk by whole
    sectors (a full disk without sharp rays, whose refinement commutes with
    the turn) and a turn of their corners share one table: the one computed
    (and cached) is the EV-corner face where it is among them, and the others
    re-index it exactly (:func:`_canonical_face`).
    """
    scheme = surface_scheme(scheme)
    check_resolution(n, 0)
    kind = SectorKind(kind)
    _table_disk(scheme, valence, kind)  # checks the valence (and builds the disk that locates the face)
    corners = None if corners is None else tuple(tuple(int(x) for x in c) for c in corners)
    return _ev_face_table(scheme, valence, n, use_cache, corners, kind)


def _table_disk(scheme: SurfaceScheme, valence: int, kind: SectorKind):
    """The disk a table's rows are computed on (a boundary sector of Butterfly or Kobbelt: its own rings)."""
    rings = BOUNDARY_RINGS if scheme.boundary_rules and kind is SectorKind.CREASE else None
    return ev_disk(scheme, valence, rings, kind)


def _turn_coordinate(coordinate: tuple[int, int, int], sectors: int, valence: int) -> tuple[int, int, int]:
    """A closed disk's vertex turned by whole sectors counter-clockwise (the centre stays)."""
    s, i, j = coordinate
    return coordinate if sectors == 0 or i == j == 0 else ((s + sectors) % valence, i, j)


@lru_cache(maxsize=64)
def _sector_turn(disk) -> bool:
    """Whether turning the disk by one sector (vertex ``(s, i, j)`` to ``(s + 1, i, j)``) commutes with its refinement S.

    Only full disks without sharp rays turn; every scheme here has rotation-invariant rules, which is checked
    on all of S (a failure means a scheme that has not: its faces are then computed one by one).
    """
    if not disk.kind.closed or disk.kind.rays:
        return False
    image = [disk.index[_turn_coordinate(c, 1, disk.valence)] for c in disk.coordinates]
    return all({image[u]: w for u, w in row.items()} == disk.step[image[v]] for v, row in enumerate(disk.step))


def _canonical_face(scheme: SurfaceScheme, valence: int, corners, kind: SectorKind) -> tuple:
    """(source, sectors, turns): the face whose table gives the face ``corners``'s, and how.

    The face's corners are ``g(D[turns]), g(D[turns + 1]), ...`` for the source's corners D and the disk's
    turn g by ``sectors`` sectors. The source is the EV-corner face (``None``) where it is among the images
    of the face, else the least image (``corners`` where the face is its own source).
    """
    disk = _table_disk(scheme, valence, kind)
    face = disk.corner_face if corners is None else _disk_face(disk, corners)  # checks the corners
    named = tuple(disk.coordinates[v] for v in face)
    corner = tuple(disk.coordinates[v] for v in disk.corner_face)
    best = None
    for sectors in range(valence) if _sector_turn(disk) else (0,):
        back = tuple(_turn_coordinate(c, -sectors, valence) for c in named)
        for turns in range(len(back)):
            source = back[len(back) - turns:] + back[:len(back) - turns]  # source[k] = back[k - turns]
            rank = (source != corner, source)
            if best is None or rank < best[0]:
                best = (rank, source, sectors, turns)
    _, source, sectors, turns = best
    return (None if source == corner else source), sectors, turns


def _turned_samples(lattice: Lattice, n: int, turns: int) -> tuple[tuple[int, ...], Jacobian]:
    """For a face whose corners are the source's turned by ``turns`` (its corner c is the source's c + turns):
    the source's row of each of its samples, and its (d/du, d/dv) as combinations of the source's.

    One turn: quads ``(u, v) = (1 - v', u')``, so ``d/du' = d/dv``, ``d/dv' = -d/du``; triangles
    ``(u, v) = (1 - u' - v', u')``, so ``d/du' = d/dv - d/du``, ``d/dv' = -d/du``.
    """
    samples = lattice.samples(n)
    position = {sample: k for k, sample in enumerate(samples)}
    one = ((-1, 1), (-1, 0)) if lattice.triangular else ((0, 1), (-1, 0))
    mix: Jacobian = ((1, 0), (0, 1))
    for _ in range(turns):
        mix = _compose(one, mix)
    rows = []
    for i, j in samples:
        for _ in range(turns):
            i, j = (n - i - j, i) if lattice.triangular else (n - j, i)
        rows.append(position[(i, j)])
    return tuple(rows), mix


# The third edge direction of a triangle, d/dv - d/du: turned triangles' derivatives are +-du, +-dv and +-this.
_THIRD = "dv-du"
_DIRECTIONS = {(1, 0): ("du", 1), (0, 1): ("dv", 1), (-1, 1): (_THIRD, 1)}


def _combined(a: int, x, b: int, y):
    """``a x + b y`` for exact entries and a, b in {-1, 0, 1}; a rational field element as a Fraction (as tables hold them)."""
    if b == 0:
        z = x if a == 1 else -x
    elif a == 0:
        z = y if b == 1 else -y
    else:
        z = a * x + b * y
    return z.as_fraction() if isinstance(z, FieldElement) and z.is_rational() else z


@dataclass(frozen=True, eq=False)
class _Turned:
    """A table as ``source`` re-indexed (:func:`_canonical_face`): its row q is the source's row ``rows[q]``,
    its column k the source's column ``columns[k]``, and its d/du, d/dv are ``mix[0]``, ``mix[1]`` (coefficients
    of the source's d/du, d/dv) there. Exact because the turned disk is the same disk and the turned face's
    samples are the source's, reparameterised."""

    source: EVFaceTable
    rows: tuple[int, ...]
    columns: tuple[int, ...]
    mix: Jacobian

    def exact_rows(self) -> tuple:
        source, columns = self.source, self.columns
        values = tuple(tuple(source.values[r][c] for c in columns) for r in self.rows)

        def derivative(a: int, b: int) -> tuple:
            return tuple(None if source.du[r] is None else
                         tuple(_combined(a, source.du[r][c], b, source.dv[r][c]) for c in columns) for r in self.rows)

        return values, derivative(*self.mix[0]), derivative(*self.mix[1])

    def array(self, kind: str, dtype_name: str) -> np.ndarray:
        """The source's correctly rounded matrix permuted: rounding commutes with permutations and with -x."""
        if kind not in ("values", "du", "dv"):
            raise ValueError(f"a turned table permutes values, du and dv, not {kind!r}")  # sources carry the rest
        base, sign = ("values", 1) if kind == "values" else _signed_direction(self.mix[0 if kind == "du" else 1])
        out = _ev_array(self.source, base, dtype_name)[np.ix_(self.rows, self.columns)]
        if sign < 0:
            out = np.subtract(0, out, dtype=out.dtype)  # 0 - x: rounding 0 gives +0.0, and NaN rows stay NaN
        out.setflags(write=False)
        return out


def _signed_direction(coefficients: tuple[int, int]) -> tuple[str, int]:
    if coefficients in _DIRECTIONS:
        return _DIRECTIONS[coefficients]
    name, _ = _DIRECTIONS[(-coefficients[0], -coefficients[1])]
    return name, -1


@lru_cache(maxsize=256)
def _ev_face_table(scheme: SurfaceScheme, valence: int, n: int, use_cache: bool, corners,
                   kind: SectorKind = SectorKind.SMOOTH) -> EVFaceTable:
    source, sectors, turns = _canonical_face(scheme, valence, corners, kind)
    if source == corners:
        return _computed_or_cached(scheme, valence, n, use_cache, corners, kind)
    table = _ev_face_table(scheme, valence, n, use_cache, source, kind)
    if (sectors, turns) == (0, 0):  # the EV-corner face named by its corners
        return table
    turned = tuple(_turn_coordinate(c, sectors, valence) for c in table.support)
    support = tuple(sorted(turned))  # in the order a computed table's support has: by coordinate
    column_of = {c: k for k, c in enumerate(turned)}
    rows, mix = _turned_samples(scheme.lattice, n, turns)
    turn = _Turned(table, rows, tuple(column_of[c] for c in support), mix)
    name = json.dumps({"turned": json.loads(table.cache_key or "{}"), "sectors": sectors, "corners": turns},
                      sort_keys=True)
    return EVFaceTable(scheme, valence, n, table.samples, support, turn.exact_rows, name, kind, turn)


def _computed_or_cached(scheme: SurfaceScheme, valence: int, n: int, use_cache: bool, corners,
                        kind: SectorKind) -> EVFaceTable:
    """A face's own table: computed (``use_cache=False``), or read from the disk cache, else computed and stored."""
    if not use_cache:
        return _compute_ev_face_table(scheme, valence, n, corners, kind)
    configuration = "ev-corner" if corners is None else [list(c) for c in corners]
    key = {"scheme": scheme.name, "configuration": configuration, "valence": valence, "n": n, "version": TABLE_VERSION}
    if kind is not SectorKind.SMOOTH:  # smooth keys as before, so that existing cache files stay valid
        key["sector"] = kind.value  # ("kind" names values / du / dv in the float arrays' keys)
    cache, name = TableCache(), json.dumps(key, sort_keys=True)

    def load() -> EVFaceTable:
        payload = cache.get_or_compute(
            "face-table", key, lambda: _encode_table(_compute_ev_face_table(scheme, valence, n, corners, kind))
        )
        return _decode_table(scheme, valence, n, payload, name, kind)

    header = cache.load("face-header", key)
    try:
        samples = tuple(tuple(int(x) for x in s) for s in header["samples"])
        support = tuple(tuple(int(x) for x in c) for c in header["support"])
    except (KeyError, TypeError, ValueError):
        header = None
    if header is None:
        exempt = _ON_DISK.get()
        if exempt is not None:
            request = TableRequest(scheme, valence, n, corners, kind)
            if request not in exempt and not cache.path_for("face-table", key).exists():
                raise MissingTable(request)
        table = load()
        cache.try_store("face-header", key, {"samples": [list(s) for s in table.samples],
                                             "support": [list(c) for c in table.support]})
        return table

    def rows() -> tuple:
        table = load()
        if (table.samples, table.support) != (samples, support):
            raise RuntimeError(f"cached table {name} does not match its cached header")
        return table.exact_rows

    return EVFaceTable(scheme, valence, n, samples, support, rows, name, kind)


@dataclass(frozen=True)
class TableRequest:
    """The arguments of one :func:`ev_face_table` (``corners`` and ``kind`` normalised as it does)."""

    scheme: SurfaceScheme
    valence: int
    n: int
    corners: tuple[tuple[int, int, int], ...] | None = None
    kind: SectorKind = SectorKind.SMOOTH


class MissingTable(LookupError):
    """Raised within :func:`tables_on_disk` for a table neither in memory nor in the disk cache."""

    def __init__(self, request: TableRequest):
        super().__init__(f"exact table {request} is not in the disk cache")
        self.request = request


# Within tables_on_disk: the requests that may still be computed here (else None: compute any).
_ON_DISK: ContextVar[frozenset | None] = ContextVar("subdiv_jax_tables_on_disk", default=None)


@contextmanager
def tables_on_disk(exempt=frozenset()):
    """Within: :func:`ev_face_table` of a table neither in memory nor on disk raises :class:`MissingTable`
    (for :mod:`subdiv_jax.tables.parallel` to compute it), except for the requests in ``exempt``."""
    token = _ON_DISK.set(frozenset(exempt))
    try:
        yield
    finally:
        _ON_DISK.reset(token)


def table_kinds(scheme: SurfaceScheme) -> tuple[str, ...]:
    """The table rows a layout reads: values, and du, dv where the scheme is C^1 on regular faces."""
    return ("values", "du", "dv") if scheme.regular_smoothness >= 1 else ("values",)


def compute_table(request: TableRequest, arrays: bool = True) -> EVFaceTable:
    """The request's table, computed where missing and stored in the disk cache, with its float64 and float32
    matrices where ``arrays`` (else they are rounded when first asked for, as any table's): for triangles also
    of ``dv - du``, which its turned faces read.

    What a worker of :mod:`subdiv_jax.tables.parallel` does; outside :func:`tables_on_disk` whatever the caller's mode.
    """
    token = _ON_DISK.set(None)
    try:
        table = _ev_face_table(request.scheme, request.valence, request.n, True, request.corners, request.kind)
        kinds = table_kinds(request.scheme)
        if request.scheme.lattice.triangular and "du" in kinds:
            kinds += (_THIRD,)  # what the turned faces' d/du or d/dv read
        for kind in kinds if arrays else ():
            for dtype in ("float64", "float32"):  # what layouts read
                _ev_array(table, kind, dtype)
    finally:
        _ON_DISK.reset(token)
    return table


def _disk_face(disk, corners) -> tuple[int, ...]:
    """The disk face with these corner positions, as a vertex tuple in the given order."""
    index = disk.index
    try:
        face = tuple(index[disk.coordinate(*c)] for c in corners)
    except KeyError:
        raise ValueError(f"corners {corners} are not vertices of the valence-{disk.valence} configuration") from None
    n = len(face)
    if not any(face == f[i:] + f[:i] for f in disk.mesh.faces if len(f) == n for i in range(n)):
        raise ValueError(f"corners {corners} are not a face of the configuration in counter-clockwise order")
    return face


def _compute_ev_face_table(scheme: SurfaceScheme, valence: int, n: int, corners=None,
                           kind: SectorKind = SectorKind.SMOOTH) -> EVFaceTable:
    with cyclic_gc_paused():
        return _build_ev_face_table(scheme, valence, n, corners, kind)


def _build_ev_face_table(scheme: SurfaceScheme, valence: int, n: int, corners, kind: SectorKind) -> EVFaceTable:
    regular = _regular_weights(scheme, n)
    index = {s: r for r, s in enumerate(regular.samples)}

    def regular_rows(i, j):
        r = index[(i, j)]
        if regular.du is None:
            return regular.values[r], None, None
        return regular.values[r], regular.du[r], regular.dv[r]

    samples = scheme.lattice.samples(n)
    disk = _table_disk(scheme, valence, kind)
    if scheme.boundary_rules and kind is SectorKind.CREASE:
        # A boundary sector of an interpolatory scheme: no phantom points, its own disk and recursion.
        values, du, dv = boundary_face_rows(scheme, valence, n, samples, regular_rows, regular.support, corners)
    else:
        face = None if corners is None else _disk_face(disk, corners)
        values, du, dv = ev_face_rows(scheme, valence, n, samples, regular_rows, regular.support, face, kind)
    used = sorted({v for rows in (values, du, dv) for row in rows if row for v in row}, key=lambda v: disk.coordinates[v])

    # One shared Fraction(0) for the ~10^5 missing entries, and map() keeps the loop over them in C.
    zeros = [Fraction(0)] * len(used)

    def dense(row):
        return None if row is None else tuple(map(row.get, used, zeros))

    if regular.du is None:
        du = dv = [None] * len(samples)
    return EVFaceTable(
        scheme, valence, n, tuple(samples), tuple(disk.coordinates[v] for v in used),
        (tuple(dense(r) for r in values), tuple(dense(r) for r in du), tuple(dense(r) for r in dv)), "", kind,
    )


def face_table(scheme: SchemeLike, n: int, *, sides: int | None = None, valence: int | None = None):
    """The table of one face configuration: regular (``valence`` None) or with an EV at corner 0.

    ``sides`` (optional) is the face's number of corners, checked against the
    scheme: triangle schemes take triangles, quad schemes quads. Non-quad
    faces of quad schemes, and faces with two or more EVs, are handled by
    one refinement step in the topology layer, not by a table of their own.
    """
    scheme = surface_scheme(scheme)
    expected = scheme.face_size
    if sides is not None and sides != expected:
        kind = scheme.lattice.name
        raise ValueError(
            f"scheme {scheme.name!r} is a {kind} scheme; it has no table for a face with {sides} sides"
            + ("" if expected == 3 else " (non-quads are split by one refinement step first)")
        )
    if valence is None:
        return regular_face_table(scheme, n)
    return ev_face_table(scheme, valence, n)


def clear_memory_caches() -> None:
    """Empty every in-memory cache that computing a surface table fills (not the disk cache).

    For timing tables from scratch, as the benchmarks in experiments/ do.
    """
    _FACTORS.clear()
    for cached in (_ev_face_table, _regular_face_table, _regular_factors, _factor_arrays, _regular_weights, lattice_values,
                   _ev_disk, _face_mirror, _flint_step, _scaled_virtual_weights, _sector_turn):
        cached.cache_clear()
    clear_half_planes()

