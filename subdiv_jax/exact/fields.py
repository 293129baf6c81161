"""Exact arithmetic in the real cyclotomic field Q(c), c = cos(2 pi / K).

Subdivision weights at an extraordinary vertex of valence K involve cosines:
Loop's ``beta(K) = (5/8 - (3/8 + cos(2 pi/K)/4)^2) / K`` or the modified
Butterfly stencil ``(1/4 + cos(2 pi j/K) + cos(4 pi j/K)/2) / K``. All of them
lie in ``Q(c)``, a number field of degree ``phi(K)/2`` (``K >= 3``) in which

    cos(2 pi j / K) = T_j(c)        (Chebyshev polynomial of the first kind).

An element is stored as its unique representative ``p(c)`` with
``deg p < degree``, reduced modulo the minimal polynomial ``m`` of ``c``;
inverses come from the extended Euclidean algorithm (``s p + t m = 1`` gives
``p^-1 = s``). Signs and floats are certified with ball arithmetic (``arb``):
``c`` is enclosed as ``cos(2 pi / K)`` at increasing precision until the ball
decides the question. :meth:`FieldElement.to_float` is correctly rounded
(round to nearest, ties to even).

``flint.fmpz_poly.cos_minpoly(K)`` (python-flint 0.9.0) is the minimal
polynomial of ``2 cos(2 pi / K)``, e.g. ``x^2 + x - 1`` for ``K = 5``; the
minimal polynomial of ``c`` is ``cos_minpoly(K)(2 x) / 2^degree``.
"""

from __future__ import annotations

import math
import operator
from fractions import Fraction
from functools import lru_cache
from numbers import Rational
from typing import Optional, Sequence, Union

import flint
import numpy as np

from subdiv_jax.exact._rationals import coprime_fraction, nearest_float

__all__ = [
    "CosineField",
    "FieldElement",
    "certified_float",
    "field",
    "field_matmul",
    "field_nullspace",
    "field_solve",
]

Scalar = Union["FieldElement", int, Fraction]

_START_PRECISION = 80
_MAX_PRECISION = 1 << 14
# dtype -> (significand bits p, minimum normal exponent, maximum exponent).
_FORMATS = {np.dtype(np.float64): (53, -1022, 1023), np.dtype(np.float32): (24, -126, 127)}


def _check_valence(K) -> int:
    """``K`` as a Python int, or ValueError unless it is an integer >= 1."""
    if isinstance(K, bool):
        raise ValueError(f"K must be an integer >= 1, got {K!r}")
    try:
        value = operator.index(K)
    except TypeError:
        raise ValueError(f"K must be an integer >= 1, got {K!r}") from None
    if value < 1:
        raise ValueError(f"K must be an integer >= 1, got {K!r}")
    return value


def _to_fraction(value) -> Fraction:
    """Exact rational from int, Fraction, fmpz, fmpq or a string such as ``"3/8"``."""
    if isinstance(value, bool):
        return Fraction(int(value))
    if isinstance(value, (int, Fraction)):
        return Fraction(value)
    if isinstance(value, flint.fmpz):
        return Fraction(int(value))
    if isinstance(value, flint.fmpq):
        return Fraction(int(value.p), int(value.q))
    if isinstance(value, Rational):
        return Fraction(value.numerator, value.denominator)
    if isinstance(value, str):
        try:
            return Fraction(value)
        except (ValueError, ZeroDivisionError) as error:
            raise ValueError(f"cannot read {value!r} as a rational number") from error
    raise TypeError(f"expected an exact rational (int, Fraction, fmpq or str), got {type(value).__name__}")


def _fmpq(value: Fraction) -> flint.fmpq:
    return flint.fmpq(value.numerator, value.denominator)


def _as_fmpq(value) -> flint.fmpq:
    """An exact rational as fmpq; fmpq, int and Fraction skip the detour through ``_to_fraction``."""
    # Field arithmetic meets fmpq and Fraction scalars in every inner loop of the EV tables,
    # where a round trip fmpq -> Fraction -> fmpq used to cost more than the arithmetic.
    if isinstance(value, flint.fmpq):
        return value
    if isinstance(value, Fraction):
        return flint.fmpq(value.numerator, value.denominator)
    if isinstance(value, int) and not isinstance(value, bool):
        return flint.fmpq(value)
    return _fmpq(_to_fraction(value))


def _arb_to_interval(ball: flint.arb) -> tuple[Fraction, Fraction]:
    """Exact endpoints ``(mid - rad, mid + rad)`` of a finite ball."""
    mantissa, exponent = ball.mid().man_exp()
    mid = Fraction(int(mantissa)) * Fraction(2) ** int(exponent)
    mantissa, exponent = ball.rad().man_exp()
    rad = Fraction(int(mantissa)) * Fraction(2) ** int(exponent)
    return mid - rad, mid + rad


def _float_format(dtype) -> tuple[int, int, int]:
    try:
        return _FORMATS[np.dtype(dtype)]
    except (KeyError, TypeError) as error:
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}") from error


def _round_fraction(x: Fraction, fmt: tuple[int, int, int]) -> Fraction:
    """The binary float nearest to x (ties to even) as an exact rational (see :func:`nearest_float`).

    Raises:
        OverflowError: if x rounds beyond the largest finite value.
    """
    return Fraction(nearest_float(x, np.float64 if fmt[0] == 53 else np.float32))


def _numpy_float(value: Fraction, x_negative: bool, dtype) -> np.floating:
    """``value`` (exactly representable in dtype) as a numpy scalar, keeping the sign of zero."""
    result = np.dtype(dtype).type(float(value))
    if value == 0 and x_negative:
        result = -result
    return result


class CosineField:
    """The real cyclotomic field ``Q(c)``, ``c = cos(2 pi / K)``.

    Args:
        K: the valence, an integer >= 1 (``K = 1, 2`` give ``c = 1, -1`` and ``Q``).

    Attributes:
        K: the valence.
        degree: degree of the minimal polynomial of c, ``phi(K)/2`` for ``K >= 3``
            (1 for ``K = 1, 2, 3, 4, 6``).
        minimal_polynomial: the monic minimal polynomial of c over Q (``fmpq_poly``),
            ``cos_minpoly(K)(2 x) / 2^degree``.

    Raises:
        ValueError: if K is not an integer >= 1.
    """

    __slots__ = ("_K", "_degree", "_minpoly", "_cos_cache", "_arb_cache")

    def __init__(self, K: int) -> None:
        K = _check_valence(K)
        # cos_minpoly(K) is the minimal polynomial of 2 cos(2 pi/K); substitute x -> 2x.
        coefficients = [int(a) for a in flint.fmpz_poly.cos_minpoly(K).coeffs()]
        degree = len(coefficients) - 1
        scaled = [Fraction(a * 2**i, 2**degree) for i, a in enumerate(coefficients)]
        self._K = K
        self._degree = degree
        self._minpoly = flint.fmpq_poly([_fmpq(a) for a in scaled])
        self._cos_cache: dict[int, FieldElement] = {}
        self._arb_cache: dict[int, flint.arb] = {}

    @property
    def K(self) -> int:
        """The valence K of ``c = cos(2 pi / K)``."""
        return self._K

    @property
    def degree(self) -> int:
        """``[Q(c) : Q]``, the degree of the minimal polynomial of c."""
        return self._degree

    @property
    def minimal_polynomial(self) -> flint.fmpq_poly:
        """Monic minimal polynomial of c over Q (a fresh copy)."""
        return flint.fmpq_poly(self._minpoly)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CosineField):
            return NotImplemented
        return self._K == other._K

    def __hash__(self) -> int:
        return hash((CosineField, self._K))

    def __repr__(self) -> str:
        return f"CosineField(K={self._K})"

    def __reduce__(self):
        return (CosineField, (self._K,))

    def _wrap(self, poly: flint.fmpq_poly) -> FieldElement:
        """Element ``poly(c)`` for an already reduced polynomial (internal, no copy)."""
        element = object.__new__(FieldElement)
        object.__setattr__(element, "_field", self)
        object.__setattr__(element, "_poly", poly)
        return element

    def _reduce(self, poly: flint.fmpq_poly) -> flint.fmpq_poly:
        return poly % self._minpoly if poly.degree() >= self._degree else poly

    @property
    def zero(self) -> FieldElement:
        """The additive identity 0."""
        return self._wrap(flint.fmpq_poly([]))

    @property
    def one(self) -> FieldElement:
        """The multiplicative identity 1."""
        return self._wrap(flint.fmpq_poly([1]))

    @property
    def generator(self) -> FieldElement:
        """``c = cos(2 pi / K)`` itself."""
        return self.cos(1)

    def element(self, value) -> FieldElement:
        """The rational ``value`` (int, Fraction, fmpq or str such as ``"3/8"``) as an element.

        A FieldElement of this field is returned unchanged, one of a subfield ``Q(cos 2 pi / k)``,
        k | K, lifted (:meth:`FieldElement.lift`).

        Raises:
            ValueError: for an unreadable string or an element of a field this one does not contain.
            TypeError: for inexact input such as floats.
        """
        if isinstance(value, FieldElement):
            return value.lift(self)
        return self._wrap(flint.fmpq_poly([_as_fmpq(value)]))

    def from_coefficients(self, coefficients: Sequence) -> FieldElement:
        """``sum_i a_i c^i`` for rationals ``a_i`` (any length; reduced mod the minimal polynomial)."""
        poly = flint.fmpq_poly([_as_fmpq(a) for a in coefficients])
        return self._wrap(self._reduce(poly))

    def cos(self, j: int) -> FieldElement:
        """``cos(2 pi j / K) = T_j(c)`` reduced mod the minimal polynomial, for any integer j."""
        j = operator.index(j) % self._K
        j = min(j, self._K - j)  # cos is even and K-periodic in j
        cached = self._cos_cache.get(j)
        if cached is not None:
            return cached
        x = flint.fmpq_poly([0, 1])
        previous, current = flint.fmpq_poly([1]), self._reduce(x)
        if j == 0:
            current = previous
        for _ in range(j - 1):  # T_{n+1} = 2 c T_n - T_{n-1}
            previous, current = current, self._reduce(2 * x * current - previous)
        element = self._wrap(current)
        self._cos_cache[j] = element
        return element

    def c_arb(self, prec: int) -> flint.arb:
        """Ball enclosing ``cos(2 pi / K)`` computed at ``prec`` bits with ``arb.pi()`` and ``cos``."""
        prec = operator.index(prec)
        ball = self._arb_cache.get(prec)
        if ball is None:
            with flint.ctx.workprec(prec):
                ball = (2 * flint.arb.pi() / self._K).cos()
            self._arb_cache[prec] = ball
        return ball


@lru_cache(maxsize=None)
def field(K: int) -> CosineField:
    """The shared :class:`CosineField` for valence K (cached)."""
    return CosineField(K)


class FieldElement:
    """Immutable element ``p(c)`` of a :class:`CosineField`, ``deg p < degree``.

    Build elements with :meth:`CosineField.element`, :meth:`CosineField.cos` or
    arithmetic; ``FieldElement(field, coefficients)`` takes power-basis
    coefficients (or an ``fmpq_poly``) and reduces them.

    Args:
        field: the field ``Q(c)``.
        poly: ``fmpq_poly`` or sequence of rationals ``a_0, a_1, ...`` meaning ``sum a_i c^i``.
    """

    __slots__ = ("_field", "_poly")

    def __init__(self, field: CosineField, poly: Union[flint.fmpq_poly, Sequence] = ()) -> None:
        if not isinstance(field, CosineField):
            raise TypeError(f"field must be a CosineField, got {type(field).__name__}")
        if isinstance(poly, flint.fmpq_poly):
            reduced = field._reduce(flint.fmpq_poly(poly))
        else:
            reduced = field.from_coefficients(poly)._poly
        object.__setattr__(self, "_field", field)
        object.__setattr__(self, "_poly", reduced)

    def __setattr__(self, name, value):
        raise AttributeError("FieldElement is immutable")

    def __delattr__(self, name):
        raise AttributeError("FieldElement is immutable")

    def __reduce__(self):
        return (FieldElement, (self._field, self.coefficients()))

    @property
    def field(self) -> CosineField:
        """The field this element belongs to."""
        return self._field

    @property
    def poly(self) -> flint.fmpq_poly:
        """The reduced representative p with ``self = p(c)`` (a fresh copy)."""
        return flint.fmpq_poly(self._poly)

    # -- coercion -----------------------------------------------------------------

    def lift(self, target: CosineField) -> FieldElement:
        """This element in a larger field ``Q(cos 2 pi / L)``, L a multiple of K.

        ``cos(2 pi / K) = cos(2 pi (L / K) / L)``, so ``p(c_K) = p(T_(L/K)(c_L))``.
        """
        if target == self._field:
            return self
        if target.K % self._field.K:
            raise ValueError(f"{target!r} does not contain {self._field!r}")
        generator = target.cos(target.K // self._field.K)
        result = target.zero
        for coefficient in reversed(self._poly.coeffs()):
            result = result * generator + coefficient
        return result

    def _in_common_field(self, other) -> Optional[tuple["FieldElement", "FieldElement"]]:
        """``(self, other)`` lifted to the smallest cosine field containing both, if their fields differ."""
        if isinstance(other, FieldElement) and other._field != self._field:
            common = field(math.lcm(self._field.K, other._field.K))
            return self.lift(common), other.lift(common)
        return None

    def _coerce(self, other) -> Optional[flint.fmpq_poly]:
        """Polynomial of ``other`` in this field, None if the type is not supported."""
        if isinstance(other, FieldElement):
            if other._field != self._field:
                raise ValueError(f"cannot combine elements of {self._field!r} and {other._field!r} here")
            return other._poly
        if isinstance(other, (int, Fraction, flint.fmpz, flint.fmpq)) or (
            isinstance(other, Rational) and not isinstance(other, float)
        ):
            return flint.fmpq_poly([_as_fmpq(other)])
        return None

    # -- arithmetic ---------------------------------------------------------------

    def __add__(self, other: Scalar) -> FieldElement:
        common = self._in_common_field(other)
        if common is not None:
            a, b = common
            return a + b
        poly = self._coerce(other)
        return NotImplemented if poly is None else self._field._wrap(self._poly + poly)

    __radd__ = __add__

    def __sub__(self, other: Scalar) -> FieldElement:
        common = self._in_common_field(other)
        if common is not None:
            a, b = common
            return a - b
        poly = self._coerce(other)
        return NotImplemented if poly is None else self._field._wrap(self._poly - poly)

    def __rsub__(self, other: Scalar) -> FieldElement:
        common = self._in_common_field(other)
        if common is not None:
            a, b = common
            return b - a
        poly = self._coerce(other)
        return NotImplemented if poly is None else self._field._wrap(poly - self._poly)

    def __mul__(self, other: Scalar) -> FieldElement:
        common = self._in_common_field(other)
        if common is not None:
            a, b = common
            return a * b
        poly = self._coerce(other)
        return NotImplemented if poly is None else self._field._wrap(self._field._reduce(self._poly * poly))

    __rmul__ = __mul__

    def __neg__(self) -> FieldElement:
        return self._field._wrap(-self._poly)

    def __pos__(self) -> FieldElement:
        return self

    def inverse(self) -> FieldElement:
        """``1 / self``: from ``s p + t m = g`` (extended Euclid, g a nonzero constant), ``p^-1 = s / g``.

        Raises:
            ZeroDivisionError: if self is zero.
        """
        if self._poly.is_zero():
            raise ZeroDivisionError("division by zero in " + repr(self._field))
        if self._poly.degree() == 0:
            return self._field._wrap(flint.fmpq_poly([1 / self._poly[0]]))
        g, s, _ = self._poly.xgcd(self._field._minpoly)
        if g.degree() != 0:  # impossible: the minimal polynomial is irreducible
            raise ArithmeticError(f"gcd {g} with the minimal polynomial is not constant")
        return self._field._wrap(self._field._reduce(s * (1 / g[0])))

    def __truediv__(self, other: Scalar) -> FieldElement:
        common = self._in_common_field(other)
        if common is not None:
            a, b = common
            return a / b
        poly = self._coerce(other)
        if poly is None:
            return NotImplemented
        return self * self._field._wrap(poly).inverse()

    def __rtruediv__(self, other: Scalar) -> FieldElement:
        common = self._in_common_field(other)
        if common is not None:
            a, b = common
            return b / a
        poly = self._coerce(other)
        if poly is None:
            return NotImplemented
        return self._field._wrap(poly) * self.inverse()

    def __pow__(self, exponent: int) -> FieldElement:
        """``self^n`` by repeated squaring; negative n uses the inverse."""
        n = operator.index(exponent)
        base = self.inverse() if n < 0 else self
        n = abs(n)
        result = self._field.one
        while n:
            if n & 1:
                result = result * base
            n >>= 1
            if n:
                base = base * base
        return result

    # -- equality, hashing, rational parts -----------------------------------------

    def __eq__(self, other: object) -> bool:
        if isinstance(other, FieldElement):
            common = self._in_common_field(other)
            if common is not None:
                return common[0]._poly == common[1]._poly
            return self._poly == other._poly
        if isinstance(other, float):
            return NotImplemented
        try:
            poly = self._coerce(other)
        except ValueError:
            return False
        if poly is None:
            return NotImplemented
        return self._poly == poly

    def __hash__(self) -> int:
        if self.is_rational():
            return hash(self.as_fraction())
        # Equal elements of different fields (one lifted into the other) have the same correctly rounded value.
        return hash(float(self.to_float(np.float64)))

    def is_zero(self) -> bool:
        """Whether the element is 0."""
        return self._poly.is_zero()

    def __bool__(self) -> bool:
        return not self._poly.is_zero()

    def is_rational(self) -> bool:
        """Whether the element lies in Q (its representative is constant)."""
        return self._poly.degree() <= 0

    def as_fraction(self) -> Fraction:
        """The element as a Fraction.

        Raises:
            ValueError: if the element is irrational.
        """
        if not self.is_rational():
            raise ValueError(f"{self!r} is not rational")
        return self.coefficients()[0] if not self._poly.is_zero() else Fraction(0)

    def coefficients(self) -> tuple[Fraction, ...]:
        """Power-basis coordinates ``(a_0, ..., a_{degree-1})`` with ``self = sum a_i c^i``."""
        values = [coprime_fraction(int(a.p), int(a.q)) for a in self._poly.coeffs()]
        return tuple(values + [Fraction(0)] * (self._field.degree - len(values)))

    def __repr__(self) -> str:
        text = str(self.as_fraction()) if self.is_rational() else self._poly.str(var="c")
        return f"FieldElement(K={self._field.K}, {text})"

    # -- real embedding ----------------------------------------------------------

    def to_arb(self, prec: int = 128) -> flint.arb:
        """Ball enclosing ``p(cos(2 pi / K))``, Horner's rule in arb at ``prec`` bits."""
        prec = operator.index(prec)
        c = self._field.c_arb(prec)
        with flint.ctx.workprec(prec):
            result = flint.arb(0)
            for a in reversed(self._poly.coeffs()):
                result = result * c + flint.arb(a)
        return result

    def sign(self) -> int:
        """-1, 0 or 1: exact for rationals, otherwise certified by arb at increasing precision.

        Raises:
            ArithmeticError: if the sign is still undecided at the maximum precision.
        """
        if self.is_rational():
            value = self.as_fraction()
            return (value > 0) - (value < 0)
        prec = _START_PRECISION
        while prec <= _MAX_PRECISION:
            ball = self.to_arb(prec)
            if ball > 0:
                return 1
            if ball < 0:
                return -1
            prec *= 2
        raise ArithmeticError(f"sign of {self!r} undecided at {_MAX_PRECISION} bits")

    def _compare(self, other) -> int:
        difference = self - other
        if difference is NotImplemented:
            return NotImplemented
        return difference.sign()

    def __lt__(self, other: Scalar) -> bool:
        s = self._compare(other)
        return s if s is NotImplemented else s < 0

    def __le__(self, other: Scalar) -> bool:
        s = self._compare(other)
        return s if s is NotImplemented else s <= 0

    def __gt__(self, other: Scalar) -> bool:
        s = self._compare(other)
        return s if s is NotImplemented else s > 0

    def __ge__(self, other: Scalar) -> bool:
        s = self._compare(other)
        return s if s is NotImplemented else s >= 0

    def to_float(self, dtype=np.float64) -> np.floating:
        """The float32/float64 value nearest to the element (round to nearest, ties to even).

        Rationals are rounded exactly on integers. For irrational elements the
        arb enclosure is refined (80 bits, doubling) until both of its endpoints
        round to the same float; an irrational number is never a rounding tie,
        so this terminates.

        Raises:
            ValueError: for a dtype other than float32/float64.
            OverflowError: if the value rounds beyond the largest finite float.
            ArithmeticError: if undecided at the maximum precision.
        """
        fmt = _float_format(dtype)
        if self.is_rational():
            value = self.as_fraction()
            return _numpy_float(_round_fraction(value, fmt), value < 0, dtype)
        return certified_float(self.to_arb, dtype, repr(self))

    def __float__(self) -> float:
        return float(self.to_float(np.float64))


def certified_float(to_arb, dtype=np.float64, name: str = "the value") -> np.floating:
    """The float nearest to a nonzero real number that is not a rounding tie, given by its balls.

    ``to_arb(prec)`` encloses the number at ``prec`` bits (an irrational number is never a tie, so
    the refinement, 80 bits and doubling, ends once both endpoints of a ball round alike).

    Raises:
        ValueError: for a dtype other than float32/float64.
        OverflowError: if the value rounds beyond the largest finite float.
        ArithmeticError: if undecided at the maximum precision (``name`` says which number).
    """
    fmt = _float_format(dtype)
    ball = to_arb(_START_PRECISION)
    quick = _round_ball(ball, np.dtype(dtype).type)
    if quick is not None:
        return quick
    prec = _START_PRECISION
    while prec <= _MAX_PRECISION:
        if prec > _START_PRECISION:
            ball = to_arb(prec)
        if ball.is_finite():
            low, high = _arb_to_interval(ball)
            if (low > 0 or high < 0) and _round_interval(low, high, fmt) is not None:
                return _numpy_float(_round_interval(low, high, fmt), high < 0, dtype)
        prec *= 2
    raise ArithmeticError(f"rounding of {name} undecided at {_MAX_PRECISION} bits")


def _round_ball(ball: flint.arb, scalar) -> Optional[np.floating]:
    """The nonzero finite float nearest to every point of the ball, or None where that is not certain.

    A guess from the ball's midpoint is checked, not trusted: the ball must lie strictly between the
    midpoints from the guess to its two neighbours (exact in arb), where everything rounds to it.
    """
    if not ball.is_finite():
        return None
    with np.errstate(over="ignore"):
        guess = scalar(float(ball.mid()))
    if guess == 0 or not np.isfinite(guess):
        return None
    below, above = np.nextafter(guess, scalar(-np.inf)), np.nextafter(guess, scalar(np.inf))
    with flint.ctx.workprec(128):  # sums of two adjacent floats are exact at 55 bits
        low = (flint.arb(float(below)) + flint.arb(float(guess))) / 2
        high = (flint.arb(float(guess)) + flint.arb(float(above))) / 2
    return guess if (ball > low and ball < high) else None


def _round_interval(low: Fraction, high: Fraction, fmt: tuple[int, int, int]) -> Optional[Fraction]:
    """The common rounding of all of ``[low, high]`` (same sign), or None if the endpoints differ."""
    try:
        low_rounded = _round_fraction(low, fmt)
    except OverflowError:
        low_rounded = None
    try:
        high_rounded = _round_fraction(high, fmt)
    except OverflowError:
        if low_rounded is None:
            raise
        return None
    return low_rounded if low_rounded == high_rounded else None


# -- linear algebra over Q(c) ---------------------------------------------------------


def _common_field(entries, field_: Optional[CosineField]) -> CosineField:
    """The field of the FieldElements among ``entries`` (``field_``, else Q = field(1) if none)."""
    found = field_
    for entry in entries:
        if isinstance(entry, FieldElement):
            if found is None:
                found = entry.field
            elif entry.field != found:
                raise ValueError(f"entries from {found!r} and {entry.field!r}")
    return found if found is not None else field(1)


def _as_matrix(matrix, field_: Optional[CosineField]) -> tuple[CosineField, list[list[FieldElement]]]:
    rows = [list(row) for row in matrix]
    if rows and any(len(row) != len(rows[0]) for row in rows):
        raise ValueError("matrix rows have different lengths")
    F = _common_field((x for row in rows for x in row), field_)
    return F, [[F.element(x) for x in row] for row in rows]


def _rref(rows: list[list[FieldElement]], n_columns: int) -> list[int]:
    """Gauss-Jordan elimination in place (first nonzero pivot); returns the pivot columns."""
    pivots: list[int] = []
    r = 0
    for col in range(n_columns):
        pivot = next((i for i in range(r, len(rows)) if rows[i][col]), None)
        if pivot is None:
            continue
        rows[r], rows[pivot] = rows[pivot], rows[r]
        inverse = rows[r][col].inverse()
        rows[r] = [x * inverse for x in rows[r]]
        for i in range(len(rows)):
            factor = rows[i][col]
            if i != r and factor:
                rows[i] = [x - factor * y for x, y in zip(rows[i], rows[r])]
        pivots.append(col)
        r += 1
        if r == len(rows):
            break
    return pivots


def field_solve(
    matrix: Sequence[Sequence[Scalar]], rhs: Sequence[Scalar], field: Optional[CosineField] = None
) -> list[FieldElement]:
    """Exact solution x of ``A x = b`` over Q(c) by Gauss-Jordan elimination.

    Args:
        matrix: square matrix A, rows of FieldElements, ints or Fractions.
        rhs: right-hand side b.
        field: the field to work in; by default that of the FieldElement entries (Q if none).

    Returns:
        The solution as a list of FieldElements.

    Raises:
        ValueError: if A is singular, not square, or sizes or fields do not match.
    """
    rhs = list(rhs)
    F, rows = _as_matrix(matrix, field)
    F = _common_field(rhs, F)
    n = len(rows)
    if any(len(row) != n for row in rows) or len(rhs) != n:
        raise ValueError(f"need a square matrix and a matching right-hand side, got {n} rows and {len(rhs)} values")
    augmented = [row + [F.element(b)] for row, b in zip(rows, rhs)]
    if len(_rref(augmented, n)) < n:
        raise ValueError("singular matrix in field_solve")
    return [row[n] for row in augmented]


def field_nullspace(
    matrix: Sequence[Sequence[Scalar]], field: Optional[CosineField] = None
) -> list[list[FieldElement]]:
    """Basis of the right null space ``{v : A v = 0}`` over Q(c).

    One vector per free column f of the reduced row echelon form: ``v_f = 1`` and
    ``v_p = -R[p, f]`` on the pivot columns, zero elsewhere.

    Args:
        matrix: m x n matrix (rows of FieldElements, ints or Fractions).
        field: the field to work in; by default that of the entries (Q if none).

    Returns:
        ``n - rank(A)`` basis vectors, each a list of n FieldElements.
    """
    F, rows = _as_matrix(matrix, field)
    if not rows:
        return []
    n = len(rows[0])
    pivots = _rref(rows, n)
    basis = []
    for free in (col for col in range(n) if col not in pivots):
        vector = [F.zero] * n
        vector[free] = F.one
        for r, p in enumerate(pivots):
            vector[p] = -rows[r][free]
        basis.append(vector)
    return basis


def field_matmul(a: Sequence[Sequence[Scalar]], b, field: Optional[CosineField] = None):
    """Exact product ``A B`` over Q(c); B may be a matrix (list of rows) or a vector.

    Returns:
        List of rows of FieldElements, or a list of FieldElements if B is a vector.

    Raises:
        ValueError: if the inner dimensions or the fields do not match.
    """
    a = [list(row) for row in a]
    b = list(b)
    is_vector = bool(b) and not isinstance(b[0], (list, tuple))
    b = [[x] for x in b] if is_vector else [list(row) for row in b]
    F = _common_field([x for row in a + b for x in row], field)
    _, rows_a = _as_matrix(a, F)
    _, rows_b = _as_matrix(b, F)
    if any(len(row) != len(rows_b) for row in rows_a):
        raise ValueError(f"inner dimensions differ: {len(rows_a[0]) if rows_a else 0} vs {len(rows_b)}")
    n_columns = len(rows_b[0]) if rows_b else 0
    product = []
    for row in rows_a:
        out = []
        for j in range(n_columns):
            total = F.zero
            for x, b_row in zip(row, rows_b):
                total = total + x * b_row[j]
            out.append(total)
        product.append(out)
    return [row[0] for row in product] if is_vector else product
