"""The (u, v) parameterisation of faces and the child-face maps of one split (conventions.md).

One :class:`Lattice` per split type, the single home of every convention
that depends on it:

* triangles ``(v0, v1, v2)``: ``(u, v)`` with ``u, v >= 0``, ``u + v <= 1``,
  ``(0,0)`` at v0, ``(1,0)`` at v1, ``(0,1)`` at v2; the three-direction
  lattice map ``phi(u, v) = (u + v, v)``; the 1 -> 4 split
  ``(a, b, c) -> (a, ab, ca), (ab, b, bc), (ca, bc, c), (bc, ca, ab)``.
* quads ``(v0 .. v3)``: ``(u, v)`` in ``[0, 1]^2``, ``(0,0)`` at v0, ``(1,0)``
  at v1, ``(1,1)`` at v2, ``(0,1)`` at v3; ``phi(u, v) = (u, v)``; a k-gon
  splits into ``(v_c, e_c, F, e_(c-1))``, c = 0 .. k-1 (e_c the point of edge
  ``(v_c, v_(c+1))``, F the face point).

Samples of resolution n are the numerators ``(i, j)`` of ``(i/n, j/n)``.
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache
from typing import Callable, Optional

__all__ = ["Lattice", "QUAD", "TRIANGLE", "Jacobian", "Point"]

Point = tuple[int, int]
Jacobian = tuple[tuple[int, int], tuple[int, int]]

_IDENTITY_2: Jacobian = ((2, 0), (0, 2))


class Lattice:
    """A face type with its parameterisation: one instance each, :data:`TRIANGLE` and :data:`QUAD`."""

    def __init__(self, name: str, face_size: int, regular_valence: int):
        self.name = name
        self.face_size = face_size
        self.regular_valence = regular_valence

    def __repr__(self) -> str:
        return f"Lattice({self.name!r})"

    def __reduce__(self):  # one instance per lattice, also across pickling
        return (_lattice_named, (self.name,))

    @property
    def triangular(self) -> bool:
        return self is TRIANGLE

    @property
    def unit_face(self) -> tuple[Point, ...]:
        """The face's corners on the lattice (images of the parameter corners under phi)."""
        return ((0, 0), (1, 0), (1, 1)) if self.triangular else ((0, 0), (1, 0), (1, 1), (0, 1))

    def lattice_point(self, i: int, j: int) -> Point:
        """``phi`` on numerators: the lattice point of the sample ``(i, j)``."""
        return (i + j, j) if self.triangular else (i, j)

    def dv_from_lattice(self, d1, d2):
        """``d/dv`` from the lattice derivatives ``D1``, ``D2`` (chain rule through phi): D1 + D2, or D2."""
        return tuple(a + b for a, b in zip(d1, d2)) if self.triangular else d2

    @property
    def grid_directions(self) -> tuple[Point, ...]:
        """The three directions of the sample grid's edges, in numerators."""
        return ((1, 0), (0, 1), (-1, 1)) if self.triangular else ((1, 0), (0, 1), (1, 1))

    def ring(self, i: int, j: int) -> int:
        """The ring of the lattice point (i, j) of a sector around its corner."""
        return i + j if self.triangular else max(i, j)

    def distance(self, p: Point, q: Point) -> int:
        """Rings between two points of the plane's lattice: ``max(|dx|, |dy|, |dx + dy|)``, or ``max(|dx|, |dy|)``."""
        dx, dy = p[0] - q[0], p[1] - q[1]
        return max(abs(dx), abs(dy), abs(dx + dy)) if self.triangular else max(abs(dx), abs(dy))

    @property
    def half_plane_rays(self) -> tuple[Point, ...]:
        """The lattice directions from the origin in the half-plane y >= 0, counter-clockwise from +x."""
        return ((1, 0), (0, 1), (-1, 1), (-1, 0)) if self.triangular else ((1, 0), (0, 1), (-1, 0))

    def half_plane_position(self, q: Point) -> tuple[str, int, int, int]:
        """Where a point of the half-plane y >= 0 lies around the origin: ``("centre", 0, 0, 0)``,
        ``("ray", r, distance, 0)`` on ray r of :attr:`half_plane_rays`, or ``("sector", s, i, j)``
        with (i, j) its coordinates in sector s (between rays s and s + 1)."""
        x, y = q
        if x == 0 and y == 0:
            return ("centre", 0, 0, 0)
        if self.triangular:
            if y == 0:
                return ("ray", 0, x, 0) if x > 0 else ("ray", 3, -x, 0)
            if x == 0:
                return ("ray", 1, y, 0)
            if x + y == 0:
                return ("ray", 2, y, 0)
            if x > 0:
                return ("sector", 0, x, y)
            if x + y > 0:
                return ("sector", 1, x + y, -x)
            return ("sector", 2, y, -x - y)
        if y == 0:
            return ("ray", 0, x, 0) if x > 0 else ("ray", 2, -x, 0)
        if x == 0:
            return ("ray", 1, y, 0)
        return ("sector", 0, x, y) if x > 0 else ("sector", 1, y, -x)

    def samples(self, n: int) -> list[Point]:
        """Sample numerators (i, j) of a face at resolution n, row-major in j then i."""
        return list(_samples(self, n))

    def corners(self, n: int) -> tuple[Point, ...]:
        """The samples at the face's corners, in corner order."""
        return ((0, 0), (n, 0), (0, n)) if self.triangular else ((0, 0), (n, 0), (n, n), (0, n))

    def side_sample(self, side: int, n: int, t: int) -> Point:
        """Sample t (0 .. n) of side ``side`` (from its first corner, counter-clockwise)."""
        if self.triangular:
            return ((t, 0), (n - t, t), (0, n - t))[side]
        return ((t, 0), (n, t), (n - t, n), (0, n - t))[side]

    def on_sides(self, n: int, i: int, j: int) -> tuple[bool, ...]:
        """Whether the sample lies on each side, counter-clockwise from corner 0."""
        if self.triangular:
            return (j == 0, i + j == n, i == 0)
        return (j == 0, i == n, j == n, i == 0)

    def boundary_position(self, n: int, i: int, j: int) -> tuple[int, Fraction] | None:
        """``(side, t)`` of a sample on the face's boundary (t in [0, 1] from the side's first corner), else None."""
        for side, on in enumerate(self.on_sides(n, i, j)):
            if on:
                along = (i, j, n - i, n - j)[side] if not self.triangular else (i, j, n - j)[side]
                return side, Fraction(along, n)
        return None

    def strictly_inside(self, n: int, i: int, j: int) -> bool:
        return not any(self.on_sides(n, i, j))

    def metric(self, du: Fraction, dv: Fraction) -> Fraction:
        """Squared parameter length; the triangle is measured as equilateral (its grid edges all 1/n)."""
        return du * du + dv * dv + (du * dv if self.triangular else 0)

    def child_sample(self, n: int, a: int, b: int) -> tuple[int, int, int, Jacobian]:
        """(child, numerators in the child, Jacobian d(u', v')/d(u, v)) of the sample (a/n, b/n) after one split."""
        if self.triangular:
            if 2 * (a + b) <= n:
                return 0, 2 * a, 2 * b, _IDENTITY_2
            if 2 * a >= n:
                return 1, 2 * a - n, 2 * b, _IDENTITY_2
            if 2 * b >= n:
                return 2, 2 * a, 2 * b - n, _IDENTITY_2
            return 3, n - 2 * a, n - 2 * b, ((-2, 0), (0, -2))
        left, low = 2 * a <= n, 2 * b <= n
        if left and low:
            return 0, 2 * a, 2 * b, _IDENTITY_2
        if not left and low:
            return 1, 2 * b, 2 * n - 2 * a, ((0, 2), (-2, 0))
        if not left and not low:
            return 2, 2 * n - 2 * a, 2 * n - 2 * b, ((-2, 0), (0, -2))
        return 3, 2 * n - 2 * b, 2 * a, ((0, -2), (2, 0))

    def child_faces(
        self,
        face: tuple[int, ...],
        vertex_point: Callable[[int], Optional[int]],
        edge_point: Callable[[int, int], Optional[int]],
        face_point: Optional[int] = None,
    ) -> list[tuple]:
        """The children of ``face`` in split order, from the names of its fine vertices.

        ``vertex_point(v)``, ``edge_point(a, b)`` and ``face_point`` (quads) give
        the fine vertices; a child may hold None where the caller has no name.
        """
        vp, ep = vertex_point, edge_point
        if self.triangular:
            a, b, c = face
            return [(vp(a), ep(a, b), ep(c, a)), (ep(a, b), vp(b), ep(b, c)), (ep(c, a), ep(b, c), vp(c)),
                    (ep(b, c), ep(c, a), ep(a, b))]
        k = len(face)
        edges = [ep(face[c], face[(c + 1) % k]) for c in range(k)]
        return [(vp(face[c]), edges[c], face_point, edges[c - 1]) for c in range(k)]


@lru_cache(maxsize=256)
def _samples(lattice: Lattice, n: int) -> tuple[Point, ...]:
    if lattice.triangular:
        return tuple((i, j) for j in range(n + 1) for i in range(n + 1 - j))
    return tuple((i, j) for j in range(n + 1) for i in range(n + 1))


TRIANGLE = Lattice("triangle", 3, 6)
QUAD = Lattice("quad", 4, 4)


def _lattice_named(name: str) -> Lattice:
    return {"triangle": TRIANGLE, "quad": QUAD}[name]
