"""Exact tables of faces at a boundary of the interpolatory schemes (Butterfly, Kobbelt), at any n.

These schemes have boundary rules of their own (the four-point rule along the
boundary polygon, reflected or extrapolated points off it: see
:mod:`subdiv_jax.rules.butterfly` and :mod:`subdiv_jax.rules.kobbelt`) and no
phantom-point closed form for a regular boundary face. Two configurations
cover an open cage:

* the *half-plane* H: the regular lattice cut along one lattice line (the
  sector of 3 triangles or 2 quads at a boundary vertex, taken as the plane
  ``y >= 0`` in axial coordinates, triangles ``e_s = (1,0), (0,1), (-1,1),
  (-1,0)``, quads ``(1,0), (0,1), (-1,0)``). It is invariant under the
  translations ``x -> x + t`` along the boundary. A state is a face near the
  origin (translated so that its smallest x is 0) and a sample (a/n, b/n);
  its child holding the sample, translated back, is another state, and the
  rows satisfy ``row_F(x) = sum_q row_G'(x')[q] S[q + t]`` (S the one-step
  matrix of H, t the translation). Every path of states ends at a regular
  face (regular table, unfolded) or runs into a cycle X_0 -> ... -> X_m =
  X_0, on which the rows are fixed vectors ``r = A(r)``, A the composed maps,
  and the first derivatives ``g = 2^m A(g)`` (the cycle's Jacobians multiply
  to ``2^m I``). Linear reproduction (the boundary rules reproduce linear
  functions of the lattice) singles them out: ``sum r = 1``,
  ``sum r_q q = p(x)``; ``sum g = 0``, ``sum g_q q = dp/du``.
* the *boundary sector* D_k: k faces between two boundary rays around a
  boundary vertex (the :class:`~subdiv_jax.exact.extraordinary.SectorKind`
  CREASE disk, refined with the scheme's own rules). The recursion is that of
  the EV tables (children on the disk, one matrix S per step, the limit mask at
  the centre); it stops at a face whose neighbourhood is a piece of the
  half-plane: a chart maps sectors s .. s+2 of D_k onto the half-plane's
  (rotating by whole sectors), and the face's ball (every point within
  :data:`CHECK_RINGS` of it: its support and the stencils that make it) must
  avoid the centre and meet the boundary rays exactly where the half-plane
  has its boundary. The half-plane rows, mapped back through the chart, are
  the face's rows.

Every weight is rational (the only irregular vertex of these configurations is
a boundary vertex, whose valence no rule reads), so rows are Fractions.
"""

from __future__ import annotations

from fractions import Fraction

import flint

from subdiv_jax.exact._rationals import fraction
from subdiv_jax.exact.extraordinary import EVDisk, SectorKind, _children, _compose, _ev_disk
from subdiv_jax.rules.parameterisation import Lattice
from subdiv_jax.rules.surfaces import SurfaceScheme

__all__ = ["boundary_face_rows", "clear_half_planes", "BOUNDARY_RINGS", "CHECK_RINGS"]

Row = dict
Planar = tuple[int, int]

# Rings of the boundary disks: in a sector of one face, faces within CHECK_RINGS of both rays reach
# ring 2 CHECK_RINGS + 1 and recurse once more (to twice that), their balls CHECK_RINGS further.
BOUNDARY_RINGS = 32
# A face's limit depends on the points within its support (3 rings for both schemes) and on the
# rules that make them (2 rings more).
CHECK_RINGS = 5
# Rows of a half-plane state live on the points within this many rings of its face.
ROW_RINGS = 4

def _ball(lattice: Lattice, face: tuple[Planar, ...], rings: int) -> list[Planar]:
    """The half-plane points (y >= 0) within ``rings`` of a face's corners."""
    xs, ys = [p[0] for p in face], [p[1] for p in face]
    return [(x, y) for x in range(min(xs) - rings, max(xs) + rings + 1) for y in range(max(0, min(ys) - rings), max(ys) + rings + 1)
            if min(lattice.distance((x, y), p) for p in face) <= rings]


class _Chart:
    """Sectors of D_k onto the half-plane's: D_k sector s is half-plane sector s + shift."""

    def __init__(self, disk: EVDisk, shift: int):
        self.disk, self.shift = disk, shift
        self.lattice = disk.scheme.lattice
        self.last = len(self.lattice.half_plane_rays) - 1  # the half-plane's second boundary ray

    def planar(self, v: int) -> Planar | None:
        """The half-plane point of disk vertex v, or None outside the chart."""
        s, i, j = self.disk.coordinates[v]
        if i == 0 and j == 0:
            return (0, 0)
        h = s + self.shift
        if not 0 <= h <= (self.last if j == 0 else self.last - 1):
            return None
        e = self.lattice.half_plane_rays
        first, second = e[h], e[h + 1] if j else (0, 0)
        return (i * first[0] + j * second[0], i * first[1] + j * second[1])

    def vertex(self, q: Planar, centre: bool) -> int | None:
        """The disk vertex at half-plane point q where the disk there is the half-plane's, else None.

        The centre only with ``centre`` (D_k is H); a ray must be a boundary ray in both or in neither.
        """
        where, s, i, j = self.lattice.half_plane_position(q)
        k = self.disk.valence
        if where == "centre":
            return 0 if centre else None
        if where == "ray":
            r = s - self.shift
            if not 0 <= r <= k or (s in (0, self.last)) != (r in (0, k)):
                return None
            return self.disk.index.get((r, i, 0))
        d = s - self.shift
        if not 0 <= d < k:
            return None
        return self.disk.index.get((d, i, j))


class _HalfPlane:
    """The half-plane's states and their exact rows at resolution n (values, d/du, d/dv over planar points)."""

    def __init__(self, scheme: SurfaceScheme, n: int, regular_rows, regular_support):
        self.scheme, self.n = scheme, n
        self.lattice = lattice = scheme.lattice
        self.regular_rows, self.regular_support = regular_rows, regular_support
        disk = _ev_disk(scheme, lattice.regular_valence // 2, BOUNDARY_RINGS, SectorKind.CREASE)
        chart = _Chart(disk, 0)
        planar = [chart.planar(v) for v in range(len(disk.coordinates))]
        self.step = {planar[v]: {planar[u]: w for u, w in row.items()} for v, row in enumerate(disk.step) if row}
        self.margin = 2  # regular once the support is this deep: its rules then read no boundary rule
        self.memo: dict = {}

    # -- faces

    def children(self, face: tuple[Planar, ...]) -> list[tuple[Planar, ...]]:
        def add(a, b):
            return (a[0] + b[0], a[1] + b[1])
        centre = None if self.lattice.triangular else add(face[0], face[2])
        return self.lattice.child_faces(face, lambda p: add(p, p), add, centre)

    def _affine(self, face: tuple[Planar, ...]):
        """The face's map from its regular table's lattice points (the unit face) to the half-plane."""
        p0, p1 = face[0], face[1]
        second = (face[2][0] - face[1][0], face[2][1] - face[1][1]) if self.lattice.triangular else \
            (face[3][0] - p0[0], face[3][1] - p0[1])
        first = (p1[0] - p0[0], p1[1] - p0[1])
        return lambda a, b: (p0[0] + a * first[0] + b * second[0], p0[1] + a * first[1] + b * second[1])

    def _position(self, face, a: int, b: int) -> tuple[Fraction, Fraction]:
        """The half-plane point of sample (a/n, b/n) of the face, and dp/du, dp/dv."""
        p0, p1, last = face[0], face[1], face[-1]
        n = self.n
        du = (p1[0] - p0[0], p1[1] - p0[1])
        dv = (last[0] - p0[0], last[1] - p0[1])
        point = tuple(p0[c] + Fraction(a, n) * du[c] + Fraction(b, n) * dv[c] for c in range(2))
        return point, du, dv

    # -- rows

    def rows(self, face: tuple[Planar, ...], a: int, b: int):
        """(values, du, dv) of sample (a, b) of a half-plane face (any translation), over planar points."""
        shift = min(p[0] for p in face)
        canonical = tuple((p[0] - shift, p[1]) for p in face)
        result = self._state((canonical, a, b))
        if shift == 0:
            return result
        return tuple({(q[0] + shift, q[1]): w for q, w in row.items()} for row in result)

    def _regular(self, state):
        face, a, b = state
        to_plane = self._affine(face)
        points = [to_plane(*d) for d in self.regular_support]
        if min(p[1] for p in points) < self.margin:
            return None
        values, du, dv = self.regular_rows(a, b)
        return tuple({p: fraction(w) for p, w in zip(points, row) if w} for row in (values, du, dv))

    def _successor(self, state):
        face, a, b = state
        child, a2, b2, jacobian = self.lattice.child_sample(self.n, a, b)
        kid = self.children(face)[child]
        shift = min(p[0] for p in kid)
        return (tuple((p[0] - shift, p[1]) for p in kid), a2, b2), jacobian, shift

    def _state(self, state):
        path, on_path = [], {}
        current = state
        while current not in self.memo:
            regular = self._regular(current)
            if regular is not None:
                self.memo[current] = regular
                break
            if current in on_path:
                self._solve_cycle(path[on_path[current]:])
                break
            on_path[current] = len(path)
            successor, jacobian, shift = self._successor(current)
            path.append((current, successor, jacobian, shift))
            current = successor
        for current, successor, jacobian, shift in reversed(path):
            if current not in self.memo:
                self.memo[current] = self._pull(self.memo[successor], jacobian, shift)
        return self.memo[state]

    def _back(self, row: Row, shift: int) -> Row:
        """A row over the child's (translated) fine points as a row over the parent level's points."""
        out: Row = {}
        for q, w in row.items():
            stencil = self.step.get((q[0] + shift, q[1]))
            if stencil is None:
                raise ValueError(f"internal: the half-plane disk of {BOUNDARY_RINGS} rings is too small for "
                                 f"{self.scheme.name!r} at n = {self.n}")
            for u, x in stencil.items():
                out[u] = out.get(u, 0) + w * x
        return {u: x for u, x in out.items() if x != 0}

    def _pull(self, rows, jacobian, shift):
        values, du, dv = (self._back(row, shift) for row in rows)
        return values, _mix(jacobian[0][0], du, jacobian[1][0], dv), _mix(jacobian[0][1], du, jacobian[1][1], dv)

    def _solve_cycle(self, cycle):
        """Rows of the cycle's first state: the fixed vectors of the composed maps, with linear reproduction."""
        start = cycle[0][0]
        face, a, b = start
        domain = _ball(self.lattice, face, ROW_RINGS)
        total = ((1, 0), (0, 1))
        for _, _, jacobian, _ in cycle:
            total = _compose(jacobian, total)
        scale = 2 ** len(cycle)
        if total != ((scale, 0), (0, scale)):
            raise ValueError(f"internal: a half-plane cycle of {len(cycle)} steps has Jacobian {total}")
        images = []
        for q in domain:  # A(e_q): through the cycle's maps, the last first
            row = {q: Fraction(1)}
            for _, _, _, shift in reversed(cycle):
                row = self._back(row, shift)
            images.append(row)
        point, dpu, dpv = self._position(face, a, b)
        values = _fixed_vector(domain, images, 1, Fraction(1), point)
        du = _fixed_vector(domain, images, scale, Fraction(0), dpu)
        dv = _fixed_vector(domain, images, scale, Fraction(0), dpv)
        self.memo[start] = (values, du, dv)


def _fixed_vector(domain: list[Planar], images: list[Row], scale: int, total: Fraction, moment) -> Row:
    """The row r over ``domain`` with ``r = scale A(r)``, ``sum r = total``, ``sum r_q q = moment`` (unique, else raise)."""
    position = {q: k for k, q in enumerate(domain)}
    targets = sorted({u for image in images for u in image} | set(domain))
    equations = []
    for u in targets:
        coefficients = [scale * image.get(u, 0) for image in images]
        if u in position:
            coefficients[position[u]] -= 1
        equations.append((coefficients, 0))
    equations.append(([1] * len(domain), total))
    for c in range(2):
        equations.append(([q[c] for q in domain], moment[c]))
    size = len(domain)
    matrix = flint.fmpq_mat(len(equations), size + 1)
    for r, (coefficients, right) in enumerate(equations):
        for k, x in enumerate(coefficients):
            if x:
                matrix[r, k] = flint.fmpq(x.numerator, x.denominator) if isinstance(x, Fraction) else x
        if right:
            right = Fraction(right)
            matrix[r, size] = flint.fmpq(right.numerator, right.denominator)
    reduced, rank = matrix.rref()
    if rank != size or any(reduced[r, size] != 0 and all(reduced[r, k] == 0 for k in range(size)) for r in range(rank)):
        raise ValueError(f"internal: a half-plane cycle's fixed vector is not unique (rank {rank} of {size})")
    return {q: fraction(reduced[k, size]) for k, q in enumerate(domain) if reduced[k, size] != 0}


def _mix(a: int, first: Row, b: int, second: Row) -> Row:
    """``a first + b second`` for rows (the chain rule through a child's Jacobian)."""
    out: Row = {}
    for row, scale in ((first, a), (second, b)):
        if scale:
            for u, x in row.items():
                out[u] = out.get(u, 0) + scale * x
    return {u: x for u, x in out.items() if x != 0}


_HALF_PLANES: dict = {}


def _half_plane(scheme: SurfaceScheme, n: int, regular_rows, regular_support) -> _HalfPlane:
    """The half-plane states of (scheme, n), shared by every boundary table (the regular rows depend on them only)."""
    key = (scheme, n)
    if key not in _HALF_PLANES:
        _HALF_PLANES[key] = _HalfPlane(scheme, n, regular_rows, regular_support)
    return _HALF_PLANES[key]


def clear_half_planes() -> None:
    """Forget the half-plane states (for timing tables from scratch)."""
    _HALF_PLANES.clear()


def boundary_face_rows(scheme: SurfaceScheme, k: int, n: int, samples: list[tuple[int, int]], regular_rows, regular_support,
                       face: tuple[tuple[int, int, int], ...] | None = None):
    """Exact rows (values, d/du, d/dv) over the boundary sector's vertices for samples (i, j) of one of its faces.

    The sector: k faces between two boundary rays (``ev_disk(scheme, k, BOUNDARY_RINGS, "crease")``);
    ``face`` its corners' coordinates (default: the corner face at the centre). ``regular_rows(i, j)``
    and ``regular_support`` as for :func:`~subdiv_jax.exact.extraordinary.ev_face_rows`. Derivative
    rows are None at the centre of a sector of other than the regular count (3 triangles, 2 quads).
    Returns three lists of rows ``{disk vertex: Fraction}``.
    """
    lattice = scheme.lattice
    disk = _ev_disk(scheme, k, BOUNDARY_RINGS, SectorKind.CREASE)
    corner = disk.corner_face if face is None else tuple(disk.index[disk.coordinate(*c)] for c in face)
    half = _half_plane(scheme, n, regular_rows, regular_support)
    regular_count = lattice.regular_valence // 2
    charts = [_Chart(disk, shift) for shift in range(len(lattice.half_plane_rays) - 1, -k - 1, -1)]
    corners = lattice.corners(n)
    memo: dict = {}
    found_charts: dict = {}  # a face's chart depends on the face alone, not on the sample

    def chart_of(current: tuple[int, ...]):
        if current not in found_charts:
            found_charts[current] = _find_chart(current)
        return found_charts[current]

    def _find_chart(current: tuple[int, ...]):
        for chart in charts:
            planar = [chart.planar(v) for v in current]
            if any(p is None for p in planar):
                continue
            if all(chart.vertex(q, k == regular_count) is not None for q in _ball(lattice, tuple(planar), CHECK_RINGS)):
                return chart, tuple(planar)
        return None

    def rows(current: tuple[int, ...], a: int, b: int):
        key = (current, a, b)
        if key in memo:
            return memo[key]
        found = chart_of(current)
        if found is not None:
            chart, planar = found
            result = []
            for row in half.rows(planar, a, b):
                mapped = {}
                for q, w in row.items():
                    v = chart.vertex(q, k == regular_count)
                    if v is None:
                        raise ValueError(f"internal: a half-plane row leaves the chart of the {k}-face boundary sector")
                    mapped[v] = w
                result.append(mapped)
            memo[key] = tuple(result)
            return memo[key]
        if (a, b) in corners and current[corners.index((a, b))] == 0:
            memo[key] = (dict(disk.limit), None, None)  # the centre: its limit mask; no derivative in (u, v)
            return memo[key]
        child, a2, b2, jacobian = lattice.child_sample(n, a, b)
        sub = _children(disk, current, lattice)[child]
        if sub is None:
            raise ValueError(f"internal: the boundary disk of {BOUNDARY_RINGS} rings is too small for {scheme.name!r} at n = {n}")
        values, du, dv = rows(sub, a2, b2)
        pulled = [_through_step(disk, values)]
        if du is None:
            pulled += [None, None]
        else:
            du, dv = _through_step(disk, du), _through_step(disk, dv)
            pulled += [_mix(jacobian[0][0], du, jacobian[1][0], dv), _mix(jacobian[0][1], du, jacobian[1][1], dv)]
        memo[key] = tuple(pulled)
        return memo[key]

    out = [rows(corner, a, b) for a, b in samples]
    return [r[0] for r in out], [r[1] for r in out], [r[2] for r in out]


def _through_step(disk: EVDisk, row: Row) -> Row:
    """A row over the disk's vertices one level finer as a row over its vertices (S)."""
    out: Row = {}
    for v, w in row.items():
        stencil = disk.step[v]
        if not stencil:
            raise ValueError(f"internal: the boundary disk of {disk.rings} rings is too small ({disk.coordinates[v]})")
        for u, x in stencil.items():
            out[u] = out.get(u, 0) + w * x
    return {u: x for u, x in out.items() if x != 0}
