"""Exact arithmetic in a real quadratic extension ``L = F(sqrt d)`` of a cosine field ``F = Q(cos 2 pi / K)``.

Catmull-Clark's subdominant eigenvalue at an EV of valence K,
``lambda = (5 + c + sqrt((1 + c)(9 + c))) / 16`` (``c = cos 2 pi / K``), is not in F
but in ``F(sqrt d)``, ``d = (1 + c)(9 + c)``: a root of a quadratic over F. An element
is ``a + b sqrt(d)`` with ``a, b`` in F, ``d > 0`` in F and ``sqrt(d) > 0``.

Everything is decided exactly in F, without knowing whether d is a square there:

* ``a + b sqrt(d) = 0``  iff  ``a = b = 0``, or ``a b < 0`` and ``a^2 = b^2 d``;
* its sign is that of a and b where they agree (or one is 0), else
  ``sign(a) sign(a^2 - b^2 d)``;
* ``1 / (a + b sqrt d) = (a - b sqrt d) / (a^2 - b^2 d)`` where ``a^2 != b^2 d``;
  otherwise the conjugate vanishes, ``sqrt d = a / b``, and the element is ``2 a``.

Floats are correctly rounded (:func:`subdiv_jax.exact.fields.certified_float`) from the arb
ball ``a + b sqrt(d)`` at increasing precision.
"""

from __future__ import annotations

import operator
from fractions import Fraction

import flint
import numpy as np

from subdiv_jax.exact.fields import CosineField, FieldElement, certified_float

__all__ = ["QuadraticElement", "QuadraticField"]


class QuadraticField:
    """``F(sqrt d)`` for a cosine field F and an element ``d > 0`` of it.

    Args:
        base: the cosine field F.
        d: the radicand, an element of F (or a rational), positive.

    Raises:
        ValueError: if d is not positive or not in F.
    """

    __slots__ = ("base", "d")

    def __init__(self, base: CosineField, d: FieldElement | Fraction | int) -> None:
        d = base.element(d)
        if d.sign() <= 0:
            raise ValueError(f"the radicand must be positive, got {d!r}")
        self.base = base
        self.d = d

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, QuadraticField):
            return NotImplemented
        return self.base == other.base and self.d == other.d

    def __hash__(self) -> int:
        return hash((QuadraticField, self.base, tuple(self.d.coefficients())))

    def __repr__(self) -> str:
        return f"QuadraticField(K={self.base.K}, sqrt({self.d!r}))"

    def __call__(self, a, b=0) -> "QuadraticElement":
        """``a + b sqrt(d)`` for a, b in F (or rationals)."""
        return QuadraticElement(self, self.base.element(a), self.base.element(b))

    def element(self, value) -> "QuadraticElement":
        """``value`` (an element of L, of F or a subfield of F, or a rational) as an element of L."""
        if isinstance(value, QuadraticElement):
            if value.field != self:
                raise ValueError(f"element of {value.field!r} used in {self!r}")
            return value
        return self(value)

    @property
    def zero(self) -> "QuadraticElement":
        return self(0)

    @property
    def one(self) -> "QuadraticElement":
        return self(1)

    @property
    def root(self) -> "QuadraticElement":
        """``sqrt(d)`` itself."""
        return self(0, 1)


class QuadraticElement:
    """Immutable ``a + b sqrt(d)`` of a :class:`QuadraticField` (build with ``L(a, b)``)."""

    __slots__ = ("field", "a", "b")

    def __init__(self, field: QuadraticField, a: FieldElement, b: FieldElement) -> None:
        object.__setattr__(self, "field", field)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)

    def __setattr__(self, name, value):
        raise AttributeError("QuadraticElement is immutable")

    def _other(self, other):
        """``other`` as ``(a, b)`` over F, or None for an unsupported type."""
        if isinstance(other, QuadraticElement):
            if other.field != self.field:
                raise ValueError(f"cannot combine elements of {self.field!r} and {other.field!r}")
            return other.a, other.b
        if isinstance(other, (FieldElement, int, Fraction, flint.fmpq, flint.fmpz)) and not isinstance(other, bool):
            return self.field.base.element(other), self.field.base.zero
        return None

    def __add__(self, other):
        parts = self._other(other)
        return NotImplemented if parts is None else QuadraticElement(self.field, self.a + parts[0], self.b + parts[1])

    __radd__ = __add__

    def __neg__(self):
        return QuadraticElement(self.field, -self.a, -self.b)

    def __sub__(self, other):
        parts = self._other(other)
        return NotImplemented if parts is None else QuadraticElement(self.field, self.a - parts[0], self.b - parts[1])

    def __rsub__(self, other):
        return -(self - other)

    def __mul__(self, other):
        parts = self._other(other)
        if parts is None:
            return NotImplemented
        a, b = parts
        if b.is_zero():  # scaling by F, the common case in elimination
            return QuadraticElement(self.field, self.a * a, self.b * a)
        return QuadraticElement(self.field, self.a * a + self.b * b * self.field.d, self.a * b + self.b * a)

    __rmul__ = __mul__

    def conjugate(self) -> "QuadraticElement":
        """``a - b sqrt(d)``."""
        return QuadraticElement(self.field, self.a, -self.b)

    def inverse(self) -> "QuadraticElement":
        """``1 / self`` (see the module docstring).

        Raises:
            ZeroDivisionError: if self is zero.
        """
        if self.is_zero():
            raise ZeroDivisionError(f"division by zero in {self.field!r}")
        if self.b.is_zero():
            return QuadraticElement(self.field, self.a.inverse(), self.b)
        norm = self.a * self.a - self.b * self.b * self.field.d
        if norm.is_zero():  # the conjugate is 0: sqrt(d) = a / b and self = 2 a
            return QuadraticElement(self.field, (2 * self.a).inverse(), self.field.base.zero)
        return QuadraticElement(self.field, self.a / norm, -self.b / norm)

    def __truediv__(self, other):
        parts = self._other(other)
        if parts is None:
            return NotImplemented
        return self * QuadraticElement(self.field, *parts).inverse()

    def __rtruediv__(self, other):
        parts = self._other(other)
        if parts is None:
            return NotImplemented
        return QuadraticElement(self.field, *parts) * self.inverse()

    def __pow__(self, exponent: int):
        n = operator.index(exponent)
        base = self.inverse() if n < 0 else self
        result = self.field.one
        for _ in range(abs(n)):
            result = result * base
        return result

    def sign(self) -> int:
        """-1, 0 or 1, decided exactly in F."""
        sa, sb = self.a.sign(), self.b.sign()
        if sb == 0 or sa == sb:
            return sa
        if sa == 0:
            return sb
        gap = (self.a * self.a - self.b * self.b * self.field.d).sign()
        return sa * gap

    def is_zero(self) -> bool:
        return self.sign() == 0

    def __bool__(self) -> bool:
        return not self.is_zero()

    def __eq__(self, other) -> bool:
        parts = self._other(other)
        if parts is None:
            return NotImplemented
        return (self - QuadraticElement(self.field, *parts)).is_zero()

    def _compare(self, other):
        parts = self._other(other)
        return NotImplemented if parts is None else (self - QuadraticElement(self.field, *parts)).sign()

    def __lt__(self, other):
        s = self._compare(other)
        return s if s is NotImplemented else s < 0

    def __le__(self, other):
        s = self._compare(other)
        return s if s is NotImplemented else s <= 0

    def __gt__(self, other):
        s = self._compare(other)
        return s if s is NotImplemented else s > 0

    def __ge__(self, other):
        s = self._compare(other)
        return s if s is NotImplemented else s >= 0

    def __hash__(self) -> int:
        # Equal elements round to the same float.
        return hash(float(self.to_float()))

    def in_base(self) -> bool:
        """Whether ``b = 0`` (then the element is ``a``, in F)."""
        return self.b.is_zero()

    def to_arb(self, prec: int = 128) -> flint.arb:
        """Ball enclosing ``a + b sqrt(d)`` at ``prec`` bits."""
        a, b, d = self.a.to_arb(prec), self.b.to_arb(prec), self.field.d.to_arb(prec)
        with flint.ctx.workprec(prec):
            return a + b * d.sqrt()

    def to_float(self, dtype=np.float64) -> np.floating:
        """The float32/float64 value nearest to the element (round to nearest, ties to even)."""
        if self.b.is_zero():
            return self.a.to_float(dtype)
        if self.is_zero():
            return np.dtype(dtype).type(0)
        return certified_float(self.to_arb, dtype, repr(self))

    def __float__(self) -> float:
        return float(self.to_float(np.float64))

    def __repr__(self) -> str:
        return f"QuadraticElement({self.a!r} + {self.b!r} sqrt({self.field.d!r}))"
