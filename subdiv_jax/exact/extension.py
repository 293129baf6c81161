"""Exact arithmetic in ``E = F[x]/(m)``: a cosine field ``F = Q(cos 2 pi / K)`` extended by a real root lambda of m.

Kobbelt's subdominant eigenvalue at an EV of valence K != 4 is a root of a
sextic over F (:mod:`subdiv_jax.exact.subdominant`), neither in F nor in a
quadratic extension of it. An element of E is ``p(lambda)`` with p in F[x],
stored as its representative reduced modulo m (``deg p < deg m``).

m is irreducible over F, so E is a field and ``p(lambda) = 0`` exactly when
the reduced p is 0 (a nonzero p of lower degree vanishing at lambda would
divide m). :class:`ExtensionField` takes any polynomial f over F with a simple
real root near a float and keeps the irreducible factor holding it, found by
Trager's algorithm (B. Trager, "Algebraic factoring and rational function
integration", SYMSAC 1976): f is made squarefree (``f / gcd(f, f')``); for the
first shift s = 0, 1, -1, 2, -2, ... whose norm ``N(x) = Res_y(g(x, y), min_c(y))``
of ``g(x) = f(x - s c)`` (coefficients written as polynomials in ``y = c``) is
squarefree over Q, the irreducible factors of g over F are ``gcd_F(g, N_i)``
for the irreducible factors ``N_i`` of N over Q; shifted back, the one with a
root within ``1e-9`` of the float is m.

lambda's real value is a ball certified by interval Newton: on a ball X with
``m'(X)`` away from 0, ``N(X) = mid X - m(mid X) / m'(X)`` inside the interior
of X proves that X holds exactly one root of m, and it lies in ``N(X)``;
iterating shrinks the ball to the working precision. Floats are correctly
rounded: an element of degree 0 is an element of F (rounded by
:meth:`FieldElement.to_float`, exact zeros and rationals included), any other
is not in F, hence irrational and never a rounding tie, and its Horner ball
refines until it rounds one way (:func:`~subdiv_jax.exact.fields.certified_float`).
"""

from __future__ import annotations

import operator
from fractions import Fraction
from math import lcm
from typing import Sequence

import flint
import numpy as np

from subdiv_jax.exact.fields import CosineField, FieldElement, certified_float, field as cosine_field

__all__ = ["ExtensionElement", "ExtensionField"]

_TOLERANCE = 1e-9  # how near the float the chosen factor's root must be (relative, as in subdominant)
_MAX_SHIFT = 8  # Trager shifts tried before giving up on a squarefree norm


class ExtensionField:
    """``E = F(lambda)``, lambda the real root near ``approximate`` of a polynomial over a cosine field F.

    Args:
        base: the cosine field F.
        poly: coefficients of a polynomial over F, constant first (FieldElements of F or a subfield, rationals).
        approximate: a float within ``1e-9`` (relative) of the wanted root, which must be simple.

    Attributes:
        base: F.
        modulus: the minimal polynomial m of lambda over F, monic, constant first (FieldElements).

    Elements of two instances never combine, even for the same m (they may hold different roots),
    but those of a field and of its widenings (:meth:`widened`: the same lambda over a larger cosine
    field) do, in the widening over both bases.

    Raises:
        ValueError: if no irreducible factor of ``poly`` over F has a real root near ``approximate``,
            or that root cannot be isolated (a cluster of roots there).
    """

    __slots__ = ("base", "modulus", "origin", "_approximate", "_isolating", "_balls", "_widenings")

    def __init__(self, base: CosineField, poly: Sequence, approximate: float, *, _origin=None) -> None:
        f = _trim([base.element(a) for a in poly])
        if len(f) < 2:
            raise ValueError(f"need a polynomial of degree >= 1 over {base!r}, got {f!r}")
        self.base = base
        self.modulus = _factor_near(base, f, float(approximate))
        self.origin = self if _origin is None else _origin  # the field whose lambda this is
        self._approximate = float(approximate)
        self._isolating = _isolate(self.modulus, float(approximate))  # holds lambda and no other root of m
        self._balls: dict[int, flint.arb] = {}
        self._widenings: dict[int, ExtensionField] = {}

    def widened(self, base: CosineField) -> "ExtensionField":
        """``F'(lambda)`` for a cosine field F' containing F (lambda's minimal polynomial over F' is
        the factor of m holding it); cached on the origin, so widenings of one lambda are shared."""
        origin = self.origin
        if base.K % origin.base.K:
            raise ValueError(f"{base!r} does not contain {origin.base!r}")
        if base == origin.base:
            return origin
        found = origin._widenings.get(base.K)
        if found is None:
            found = ExtensionField(base, origin.modulus, origin._approximate, _origin=origin)
            origin._widenings[base.K] = found
        return found

    def __repr__(self) -> str:
        return f"ExtensionField(K={self.base.K}, {_poly_str(self.modulus)})"

    @property
    def degree(self) -> int:
        """``[E : F]``, the degree of m."""
        return len(self.modulus) - 1

    def __call__(self, coefficients: Sequence) -> "ExtensionElement":
        """``sum_i a_i lambda^i`` for ``a_i`` in F (or rationals), reduced mod m."""
        return ExtensionElement(self, _reduce([self.base.element(a) for a in coefficients], self.modulus))

    @property
    def zero(self) -> "ExtensionElement":
        return self([])

    @property
    def one(self) -> "ExtensionElement":
        return self([1])

    @property
    def generator(self) -> "ExtensionElement":
        """lambda itself."""
        return self([0, 1])

    def root_arb(self, prec: int) -> flint.arb:
        """Ball enclosing lambda at about ``prec`` bits (interval Newton from the isolating ball)."""
        prec = operator.index(prec)
        ball = self._balls.get(prec)
        if ball is None:
            ball = _newton(self.modulus, self._isolating, prec)
            self._balls[prec] = ball
        return ball


class ExtensionElement:
    """Immutable ``p(lambda)`` of an :class:`ExtensionField`, ``deg p < deg m`` (build with ``E(coefficients)``)."""

    __slots__ = ("field", "coefficients")

    def __init__(self, field: ExtensionField, coefficients: list) -> None:
        object.__setattr__(self, "field", field)
        object.__setattr__(self, "coefficients", tuple(coefficients))

    def __setattr__(self, name, value):
        raise AttributeError("ExtensionElement is immutable")

    def lift(self, target: ExtensionField) -> "ExtensionElement":
        """This element in a widening ``target`` of its field (coefficients lifted, reduced mod its m)."""
        if target is self.field:
            return self
        if target.origin is not self.field.origin:
            raise ValueError(f"{target!r} is not a widening of {self.field!r}")
        return target([a.lift(target.base) for a in self.coefficients])

    def _common(self, other) -> "ExtensionElement":
        """self in the widening that also holds ``other`` (a field element of a cosine field F does not
        contain, or an element of another widening of the same lambda); self where F holds other."""
        if isinstance(other, ExtensionElement):
            if other.field.origin is not self.field.origin:
                raise ValueError(f"cannot combine elements of {self.field!r} and {other.field!r}")
            K = other.field.base.K
        elif isinstance(other, FieldElement):
            K = other.field.K
        else:
            return self
        if self.field.base.K % K == 0:
            return self
        return self.lift(self.field.widened(cosine_field(lcm(self.field.base.K, K))))

    def _other(self, other):
        """``other``'s coefficients over F, or None for an unsupported type."""
        if isinstance(other, ExtensionElement):
            return list(other.lift(self.field).coefficients)
        if isinstance(other, (FieldElement, int, Fraction, flint.fmpq, flint.fmpz)) and not isinstance(other, bool):
            return _trim([self.field.base.element(other)])
        return None

    def _wrap(self, coefficients: list) -> "ExtensionElement":
        return ExtensionElement(self.field, coefficients)

    def _combine(self, other, combine):
        """``combine(field, self's coefficients, other's)`` as an element (in the widening that holds both),
        NotImplemented for an unsupported type."""
        common = self._common(other)
        parts = common._other(other)
        return NotImplemented if parts is None else common._wrap(combine(common.field, list(common.coefficients), parts))

    def __add__(self, other):
        return self._combine(other, lambda field, p, q: _add(p, q))

    __radd__ = __add__

    def __neg__(self):
        return self._wrap([-a for a in self.coefficients])

    def __sub__(self, other):
        return self._combine(other, lambda field, p, q: _add(p, [-a for a in q]))

    def __rsub__(self, other):
        return self._combine(other, lambda field, p, q: _add(q, [-a for a in p]))

    def __mul__(self, other):
        return self._combine(other, _times)

    __rmul__ = __mul__

    def inverse(self) -> "ExtensionElement":
        """``1 / self``: ``s p + t m = 1`` (extended Euclid over F; m irreducible, p not 0) gives ``s``.

        Raises:
            ZeroDivisionError: if self is zero.
        """
        if not self.coefficients:
            raise ZeroDivisionError(f"division by zero in {self.field!r}")
        return self._wrap(_inverse_mod(list(self.coefficients), self.field.modulus))

    def __truediv__(self, other):
        common = self._common(other)
        parts = common._other(other)
        if parts is None:
            return NotImplemented
        return common * common._wrap(parts).inverse()

    def __rtruediv__(self, other):
        common = self._common(other)
        parts = common._other(other)
        if parts is None:
            return NotImplemented
        return common._wrap(parts) * common.inverse()

    def is_zero(self) -> bool:
        """Exact: the reduced representative is 0 (m is irreducible)."""
        return not self.coefficients

    def __bool__(self) -> bool:
        return bool(self.coefficients)

    def __eq__(self, other) -> bool:
        common = self._common(other)
        parts = common._other(other)
        if parts is None:
            return NotImplemented
        return list(common.coefficients) == parts

    def __hash__(self) -> int:
        # Equal elements have equal representatives, and those round to the same float.
        return hash(self.coefficients[0]) if self.in_base() and self.coefficients else hash(float(self.to_float()))

    def in_base(self) -> bool:
        """Whether the element lies in F (its representative has degree <= 0)."""
        return len(self.coefficients) <= 1

    def base_value(self) -> FieldElement:
        """The element as an element of F.

        Raises:
            ValueError: if it is not in F.
        """
        if not self.in_base():
            raise ValueError(f"{self!r} is not in {self.field.base!r}")
        return self.coefficients[0] if self.coefficients else self.field.base.zero

    def to_arb(self, prec: int = 128) -> flint.arb:
        """Ball enclosing ``p(lambda)``, Horner's rule in arb at ``prec`` bits."""
        root = self.field.root_arb(prec)
        with flint.ctx.workprec(prec):
            return _evaluate([a.to_arb(prec) for a in self.coefficients], root)

    def sign(self) -> int:
        """-1, 0 or 1: exact in F, else from balls (a nonzero element's ball leaves 0 as it refines)."""
        if self.in_base():
            return self.base_value().sign()
        return 1 if self.to_float() > 0 else -1

    def to_float(self, dtype=np.float64) -> np.floating:
        """The float32/float64 value nearest to the element (round to nearest, ties to even)."""
        if self.in_base():
            return self.base_value().to_float(dtype)
        return certified_float(self.to_arb, dtype, repr(self))

    def __float__(self) -> float:
        return float(self.to_float(np.float64))

    def __repr__(self) -> str:
        return f"ExtensionElement({_poly_str(list(self.coefficients), 'lambda')} in {self.field!r})"


# -- polynomials over F: lists of FieldElements, constant first, no trailing zeros ----------------------


def _times(field: ExtensionField, p: list, q: list) -> list:
    if len(q) <= 1:  # scaling by F, the common case (Krylov combinations, S's weights)
        return _trim([a * q[0] for a in p]) if q else []
    return _reduce(_mul(p, q), field.modulus)


def _trim(p: list) -> list:
    while p and not p[-1]:
        p.pop()
    return p


def _add(p: list, q: list) -> list:
    if len(p) < len(q):
        p, q = q, p
    return _trim([a + b for a, b in zip(p, q)] + p[len(q):])


def _mul(p: list, q: list) -> list:
    if not p or not q:
        return []
    product = [None] * (len(p) + len(q) - 1)
    for i, a in enumerate(p):
        for j, b in enumerate(q):
            product[i + j] = a * b if product[i + j] is None else product[i + j] + a * b
    return _trim(product)


def _divmod(p: list, q: list) -> tuple[list, list]:
    """``p = q quotient + remainder`` with ``deg remainder < deg q`` (q not 0)."""
    remainder = list(p)
    lead = q[-1].inverse()
    quotient = [q[0] * 0] * max(len(p) - len(q) + 1, 0)
    while len(remainder) >= len(q):
        factor = remainder[-1] * lead
        shift = len(remainder) - len(q)
        quotient[shift] = factor
        for i, b in enumerate(q):
            remainder[shift + i] = remainder[shift + i] - factor * b
        remainder.pop()  # its leading term is now 0
        _trim(remainder)
    return _trim(quotient), remainder


def _reduce(p: list, m: list) -> list:
    return _divmod(_trim(p), m)[1] if len(p) >= len(m) else _trim(p)


def _monic(p: list) -> list:
    lead = p[-1].inverse()
    return [a * lead for a in p]


def _gcd(p: list, q: list) -> list:
    """The monic gcd over F (p, q not both 0)."""
    while q:
        p, q = q, _divmod(p, q)[1]
    return _monic(p)


def _inverse_mod(p: list, m: list) -> list:
    """s with ``s p = 1 mod m`` (extended Euclid; ArithmeticError if p and m are not coprime)."""
    r0, r1, s0, s1 = list(m), _reduce(list(p), m), [], [m[-1]]  # m is monic: [1]
    while r1:
        quotient, remainder = _divmod(r0, r1)
        r0, r1 = r1, remainder
        s0, s1 = s1, _add(s0, [-a for a in _mul(quotient, s1)])
    if len(r0) != 1:  # impossible for an irreducible m
        raise ArithmeticError(f"{_poly_str(p)} is not invertible modulo {_poly_str(m)}")
    return _reduce([a * r0[0].inverse() for a in s0], m)


def _derivative(p: list) -> list:
    return _trim([a * i for i, a in enumerate(p)][1:])


def _shifted(p: list, t) -> list:
    """``p(x + t)`` (Horner)."""
    result: list = []
    for a in reversed(p):
        result = _add(_mul(result, [t, t ** 0]), [a])
    return result


def _factor_near(F: CosineField, f: list, approximate: float) -> list:
    """The monic irreducible factor of f over F with a simple real root near ``approximate`` (Trager)."""
    f = _divmod(f, _gcd(f, _derivative(f)))[0]  # squarefree: the same roots, each simple
    tolerance = _TOLERANCE * max(1.0, abs(approximate))
    for shift in [0] + [s * sign for s in range(1, _MAX_SHIFT + 1) for sign in (1, -1)]:
        t = F.generator * shift
        g = _shifted(f, -t)  # g(x) = f(x - t): its roots are f's plus t
        norm = _norm(F, g)
        if norm.gcd(norm.derivative()).degree() > 0:
            continue  # not squarefree: Trager's correspondence needs another shift
        near = []
        for factor, _ in norm.factor()[1]:
            h = _shifted(_gcd(g, [F.element(Fraction(int(a.p), int(a.q))) for a in factor.coeffs()]), t)
            roots = np.roots([float(a.to_float()) for a in reversed(h)]) if len(h) > 1 else []
            if any(abs(r.imag) < tolerance and abs(r.real - approximate) < tolerance for r in roots):
                near.append(h)
        if len(near) != 1:
            raise ValueError(f"{len(near)} irreducible factors of {_poly_str(f)} over {F!r} have a root "
                             f"near {approximate!r} (need exactly one)")
        return near[0]
    raise ValueError(f"no shift up to {_MAX_SHIFT} gives {_poly_str(f)} a squarefree norm over {F!r}")


def _norm(F: CosineField, g: list) -> flint.fmpq_poly:
    """``Res_y(g(x, y), min_c(y))`` over Q: the product of g's conjugates over the embeddings of F."""
    ctx = flint.fmpq_mpoly_ctx.get(("x", "y"))
    lifted = ctx.from_dict({(k, i): flint.fmpq(a.numerator, a.denominator)
                            for k, c in enumerate(g) for i, a in enumerate(c.coefficients()) if a})
    minimal = ctx.from_dict({(0, i): a for i, a in enumerate(F.minimal_polynomial.coeffs()) if a})
    resultant = lifted.resultant(minimal, "y")
    terms = resultant.to_dict()  # (degree in x, 0) -> coefficient
    coefficients = [flint.fmpq(0)] * (max((k for k, _ in terms), default=0) + 1)
    for (k, _), a in terms.items():
        coefficients[k] = a
    return flint.fmpq_poly(coefficients)


def _balls(m: list, prec: int) -> list:
    return [a.to_arb(prec) for a in m]


def _evaluate(balls: list, x: flint.arb) -> flint.arb:
    total = flint.arb(0)
    for a in reversed(balls):
        total = total * x + a
    return total


def _newton_step(m: list, slope_of: list, ball: flint.arb, prec: int):
    """The interval Newton image of ``ball`` at ``prec`` bits, or None where it does not prove a root inside
    (``m`` and ``slope_of``: the balls of m's and m''s coefficients at ``prec``)."""
    with flint.ctx.workprec(prec):
        slope = _evaluate(slope_of, ball)
        if 0 in slope:
            return None
        middle = ball.mid()
        image = middle - _evaluate(m, middle) / slope
        return image if ball.contains_interior(image) else None


def _isolate(m: list, approximate: float) -> flint.arb:
    """A ball holding exactly one root of m, that near ``approximate`` (ValueError if none is certified)."""
    radius = 1e-6 * max(1.0, abs(approximate))
    coefficients, slope_of = _balls(m, 128), _balls(_derivative(m), 128)
    for _ in range(6):  # a ball a thousand times smaller each try: past neighbouring roots, into Newton's reach
        ball = flint.arb(approximate, radius)
        image = _newton_step(coefficients, slope_of, ball, 128)
        if image is not None:
            return image
        radius *= 1e-3
    raise ValueError(f"no root of {_poly_str(m)} isolated near {approximate!r}")


def _newton(m: list, ball: flint.arb, prec: int) -> flint.arb:
    """``ball`` (holding one root of m) shrunk by interval Newton at ``prec`` bits until it stops shrinking."""
    coefficients, slope_of = _balls(m, prec), _balls(_derivative(m), prec)
    while True:
        image = _newton_step(coefficients, slope_of, ball, prec)
        if image is None or not image.rad() < ball.rad():
            return ball
        ball = image


def _poly_str(p: list, name: str = "x") -> str:
    """``p`` as text, its coefficients as polynomials in c."""
    texts = [str(a.as_fraction()) if a.is_rational() else a.poly.str(var="c") for a in p]
    return " + ".join(f"({t})*{name}^{i}" for i, t in enumerate(texts) if t != "0") or "0"
