"""Exact arithmetic in Q(cos(2 pi / K)): subdiv_jax.exact.fields."""

from __future__ import annotations

import math
import pickle
import random
from fractions import Fraction

import flint
import numpy as np
import pytest

from subdiv_jax.exact.fields import (
    CosineField,
    FieldElement,
    field,
    field_matmul,
    field_nullspace,
    field_solve,
)


def _phi(n: int) -> int:
    return sum(1 for k in range(1, n + 1) if math.gcd(k, n) == 1)


def _random_fraction(rng: random.Random) -> Fraction:
    return Fraction(rng.randint(-20, 20), rng.randint(1, 12))


def _random_element(F: CosineField, rng: random.Random, nonzero: bool = False) -> FieldElement:
    while True:
        x = F.from_coefficients([_random_fraction(rng) for _ in range(F.degree)])
        if not (nonzero and x == 0):
            return x


def _exact(value) -> Fraction:
    return Fraction(float(value))


def _assert_nearest(x: FieldElement, f: np.floating) -> None:
    """x - f lies strictly inside the half-gaps to f's neighbours: f is the nearest float."""
    dtype = type(f)
    above = np.nextafter(f, dtype(np.inf))
    below = np.nextafter(f, dtype(-np.inf))
    half_up = (_exact(above) - _exact(f)) / 2
    half_down = (_exact(f) - _exact(below)) / 2
    with flint.ctx.workprec(2000):
        error = x.to_arb(2000) - flint.arb(flint.fmpq(*_exact(f).as_integer_ratio()))
        assert error < flint.arb(flint.fmpq(*half_up.as_integer_ratio()))
        assert error > -flint.arb(flint.fmpq(*half_down.as_integer_ratio()))


def _loop_beta(F: CosineField) -> FieldElement:
    return (Fraction(5, 8) - (Fraction(3, 8) + F.cos(1) / 4) ** 2) / F.K


# -- the field itself ------------------------------------------------------------------


def test_cos_minpoly_is_the_minimal_polynomial_of_twice_the_cosine():
    # Documents python-flint's convention the module relies on.
    assert flint.fmpz_poly.cos_minpoly(5) == flint.fmpz_poly([-1, 1, 1])
    assert field(5).minimal_polynomial == flint.fmpq_poly([flint.fmpq(-1, 4), flint.fmpq(1, 2), 1])


@pytest.mark.parametrize("K", range(3, 25))
def test_minimal_polynomial_vanishes_at_c_has_degree_phi_half_and_is_irreducible(K):
    F = field(K)
    m = F.minimal_polynomial
    assert m.degree() == F.degree == _phi(K) // 2
    assert m.coeffs()[-1] == 1
    with flint.ctx.workprec(1000):
        c = (2 * flint.arb.pi() / K).cos()
        value = flint.arb(0)
        for a in reversed(m.coeffs()):
            value = value * c + flint.arb(a)
        assert value.contains(0) and value.rad() < flint.arb(2) ** -900
    _, factors = m.factor()
    assert len(factors) == 1 and factors[0][1] == 1 and factors[0][0].degree() == m.degree()


def test_rational_fields_and_trivial_valences():
    for K, c in [(1, 1), (2, -1), (3, Fraction(-1, 2)), (4, 0), (6, Fraction(1, 2))]:
        F = field(K)
        assert F.degree == 1
        assert F.cos(1).is_rational() and F.cos(1).as_fraction() == c


def test_field_identity_and_cache():
    assert field(7) is field(7)
    assert CosineField(7) == field(7) and hash(CosineField(7)) == hash(field(7))
    assert CosineField(7) != CosineField(8)
    assert pickle.loads(pickle.dumps(field(7).cos(2))) == field(7).cos(2)


@pytest.mark.parametrize("bad", [0, -3, 2.5, 3.0, "5", True])
def test_bad_valence_raises(bad):
    with pytest.raises(ValueError):
        CosineField(bad)


def test_bad_element_input():
    F = field(5)
    with pytest.raises(ValueError):
        F.element("x")
    with pytest.raises(TypeError):
        F.element(0.5)
    with pytest.raises(ValueError):
        F.element(field(7).cos(1))
    assert F.element("3/8") == Fraction(3, 8) == F.element(flint.fmpq(3, 8))


# -- cosines ---------------------------------------------------------------------------


def test_k5_golden_ratio_relation():
    F = field(5)
    c = F.cos(1)
    assert 4 * c * c + 2 * c - 1 == 0
    assert c.coefficients() == (Fraction(0), Fraction(1))
    assert F.cos(2) == 2 * c * c - 1 == -c - Fraction(1, 2)
    assert abs(float(c) - (math.sqrt(5) - 1) / 4) < 1e-16


@pytest.mark.parametrize("K", range(3, 17))
def test_cosines_sum_to_zero_and_match_floats(K):
    F = field(K)
    cosines = [F.cos(j) for j in range(K)]
    assert sum(cosines, F.zero) == 0
    for j, value in enumerate(cosines):
        assert abs(float(value) - math.cos(2 * math.pi * j / K)) < 4e-15
        assert F.cos(j + K) == value == F.cos(-j)
        with flint.ctx.workprec(300):
            independent = flint.arb.cos_pi_fmpq(flint.fmpq(2 * j, K))
        enclosure = value.to_arb(300)
        assert enclosure.overlaps(independent) and enclosure.rad() < flint.arb(2) ** -280


@pytest.mark.parametrize("K", [4, 8, 12, 16, 20])
def test_pythagoras_with_quarter_turn(K):
    F = field(K)
    for j in range(K):
        assert F.cos(j) ** 2 + F.cos(j + K // 4) ** 2 == 1


def test_product_to_sum():
    rng = random.Random(1)
    for K in range(3, 14):
        F = field(K)
        for _ in range(6):
            a, b = rng.randint(-2 * K, 2 * K), rng.randint(-2 * K, 2 * K)
            assert 2 * F.cos(a) * F.cos(b) == F.cos(a + b) + F.cos(a - b)


@pytest.mark.parametrize("K", range(5, 13))
def test_butterfly_stencil_sums_to_one_quarter(K):
    F = field(K)
    weights = [(Fraction(1, 4) + F.cos(j) + F.cos(2 * j) / 2) / K for j in range(K)]
    assert sum(weights, F.zero) == Fraction(1, 4)


# -- field axioms ----------------------------------------------------------------------


@pytest.mark.parametrize("K", [5, 7, 9, 11, 16])
def test_field_axioms(K):
    F = field(K)
    rng = random.Random(K)
    for _ in range(8):
        x, y, z = (_random_element(F, rng) for _ in range(3))
        w = _random_element(F, rng, nonzero=True)
        assert (x + y) + z == x + (y + z)
        assert (x * y) * z == x * (y * z)
        assert x * (y + z) == x * y + x * z
        assert x * y == y * x and x + y == y + x
        assert w * w.inverse() == 1 == w * w**-1
        assert (x / w) * w == x
        assert (x - y) + y == x and x - x == F.zero and -x + x == 0
        assert float(x * y) == pytest.approx(float(x) * float(y), rel=1e-12, abs=1e-12)
        q = _random_fraction(rng)
        assert x + q == q + x == F.element(q) + x
        assert x * q == q * x == F.element(q) * x
        assert x - 3 == -(3 - x) and 2 * x == x + x
        if q:
            assert (q / w) * w == q and (w / q) * q == w
        assert all(isinstance(a, Fraction) for a in x.coefficients()) and len(x.coefficients()) == F.degree


def test_division_by_zero():
    F = field(7)
    with pytest.raises(ZeroDivisionError):
        F.cos(1) / 0
    with pytest.raises(ZeroDivisionError):
        F.cos(1) / (F.cos(1) - F.cos(1))
    with pytest.raises(ZeroDivisionError):
        F.zero.inverse()
    with pytest.raises(ZeroDivisionError):
        1 / field(4).cos(1)  # cos(pi/2) = 0


def test_equality_hash_and_rational_parts():
    F = field(7)
    half = F.element(Fraction(1, 2))
    assert half == Fraction(1, 2) and hash(half) == hash(Fraction(1, 2))
    assert F.element(3) == 3 and hash(F.element(3)) == hash(3)
    assert {F.element(Fraction(3, 8)), Fraction(3, 8)} == {Fraction(3, 8)}
    assert F.cos(1) != Fraction(1, 2) and not F.cos(1).is_rational()
    with pytest.raises(ValueError):
        F.cos(1).as_fraction()
    assert hash(F.cos(2)) == hash(2 * F.cos(1) ** 2 - 1)
    assert F.cos(1) + F.cos(2) + F.cos(3) == Fraction(-1, 2)
    assert (F.cos(1) + F.cos(2) + F.cos(3)).as_fraction() == Fraction(-1, 2)
    with pytest.raises(AttributeError):
        F.cos(1)._poly = flint.fmpq_poly([1])
    assert "K=7" in repr(F.cos(1))


# -- Loop's beta and correct rounding --------------------------------------------------


def test_loop_beta_rational_valences():
    assert _loop_beta(field(3)) == Fraction(3, 16)
    assert _loop_beta(field(4)) == Fraction(31, 256)
    assert _loop_beta(field(6)) == Fraction(1, 16)
    for K in (3, 4, 6):
        assert _loop_beta(field(K)).is_rational()
    for K in (5, 7, 8, 9, 10, 11, 12):
        assert not _loop_beta(field(K)).is_rational()


@pytest.mark.parametrize("K", range(3, 13))
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_loop_beta_to_float_is_correctly_rounded(K, dtype):
    beta = _loop_beta(field(K))
    f = beta.to_float(dtype)
    assert type(f) is dtype
    # math.cos, then exact arithmetic and one rounding (plain float arithmetic can be 2 ulp off).
    reference = float((Fraction(5, 8) - (Fraction(3, 8) + Fraction(math.cos(2 * math.pi / K)) / 4) ** 2) / K)
    assert abs(float(f) - reference) <= float(np.spacing(dtype(reference)))
    _assert_nearest(beta, f)


def test_to_float_rational_ties_to_even_and_nearest():
    F = field(7)
    assert F.element(1 + Fraction(1, 2**53)).to_float() == 1.0
    assert F.element(1 + Fraction(3, 2**53)).to_float() == 1 + 2.0**-51
    assert F.element(1 + Fraction(1, 2**24)).to_float(np.float32) == np.float32(1.0)
    assert F.element(1 + Fraction(3, 2**24)).to_float(np.float32) == np.float32(1 + 2.0**-22)
    third = F.element(Fraction(-1, 3))
    for dtype in (np.float64, np.float32):
        _assert_nearest(third, third.to_float(dtype))
    assert np.signbit(F.element(0).to_float()) == False  # noqa: E712
    with pytest.raises(ValueError):
        third.to_float(np.int32)
    with pytest.raises(OverflowError):
        F.element(2**1100).to_float()


@pytest.mark.parametrize("K", [5, 7, 11])
def test_to_float_near_a_tie_needs_more_than_the_start_precision(K):
    # x = (1 + 2^-53) + (c - q) with |c - q| ~ 2^-120: within 2^-120 of a float64 tie.
    F = field(K)
    c = F.cos(1)
    with flint.ctx.workprec(400):
        mantissa, exponent = c.to_arb(400).mid().man_exp()
    q = Fraction(int(mantissa)) * Fraction(2) ** int(exponent)
    q = Fraction(math.floor(q * 2**120), 2**120)
    x = (c - q) + 1 + Fraction(1, 2**53)
    with flint.ctx.workprec(1000):
        gap = flint.arb.cos_pi_fmpq(flint.fmpq(2, K)) - flint.arb(flint.fmpq(q.numerator, q.denominator))
    assert gap.rad() < abs(gap).lower() < flint.arb(2) ** -110  # sign certified, tie within 2^-110
    expected = 1.0 if gap < 0 else 1 + 2.0**-52
    assert x.to_float() == expected
    _assert_nearest(x, x.to_float())
    assert (-x).to_float() == -expected


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_quick_rounding_is_the_certified_one(dtype, monkeypatch):
    import random

    import subdiv_jax.exact.fields as fields_module

    rng = random.Random(1)
    F = field(7)
    elements = [F.from_coefficients([Fraction(rng.randint(-10**30, 10**30), rng.randint(1, 10**30))
                                     for _ in range(F.degree)]) * Fraction(1, 2 ** rng.randint(0, 140))
                for _ in range(300)]
    quick = [fields_module._round_ball(x.to_arb(80), dtype) for x in elements]
    assert sum(q is not None for q in quick) >= 290  # the quick path decides nearly always at 80 bits
    monkeypatch.setattr(fields_module, "_round_ball", lambda ball, scalar: None)
    for x, q in zip(elements, quick):
        certified = x.to_float(dtype)
        _assert_nearest(x, certified)
        if q is not None:
            assert type(q) is dtype and q.tobytes() == certified.tobytes()


# -- sign and ordering -----------------------------------------------------------------


def test_sign_and_comparisons():
    F = field(5)
    assert F.cos(1) > 0 and F.cos(1).sign() == 1
    assert F.cos(2) < 0 and F.cos(2).sign() == -1
    assert (F.cos(1) - F.cos(1)).sign() == 0
    assert F.cos(1) < Fraction(1, 3) and F.cos(1) >= Fraction(3, 10)
    assert F.cos(1) <= F.cos(1) and F.cos(1) >= F.cos(-1)
    assert not F.cos(1) > F.cos(1)
    assert field(4).cos(1).sign() == 0


@pytest.mark.parametrize("K", range(3, 17))
def test_cosines_decrease_on_half_turn(K):
    F = field(K)
    values = [F.cos(j) for j in range(K // 2 + 1)]
    for a, b in zip(values, values[1:]):
        assert a > b and b < a and not a <= b
    assert sorted(reversed(values)) == values[::-1]


# -- linear algebra --------------------------------------------------------------------


def test_field_solve_random_systems():
    F = field(7)
    rng = random.Random(7)
    for _ in range(3):
        A = [[_random_element(F, rng) for _ in range(4)] for _ in range(4)]
        b = [_random_element(F, rng) for _ in range(4)]
        x = field_solve(A, b)
        assert field_matmul(A, x) == b
        assert field_matmul(A, [[v] for v in x]) == [[v] for v in b]


def test_field_solve_rational_entries_and_mixing():
    x = field_solve([[2, 1], [1, 3]], [Fraction(1), Fraction(2)])
    assert x == [Fraction(1, 5), Fraction(3, 5)]
    F = field(5)
    c = F.cos(1)
    x = field_solve([[1, c], [c, 1]], [1, 0])
    assert field_matmul([[1, c], [c, 1]], x) == [1, 0]
    with pytest.raises(ValueError):
        field_solve([[F.cos(1), 1], [1, field(7).cos(1)]], [0, 0])


def test_field_solve_singular_raises():
    F = field(7)
    c = F.cos(1)
    A = [[1, c, 2], [c, c * c, 2 * c], [0, 1, F.cos(2)]]  # row 2 = c * row 1
    with pytest.raises(ValueError, match="singular"):
        field_solve(A, [1, 2, 3])
    with pytest.raises(ValueError):
        field_solve([[1, 2, 3], [4, 5, 6]], [1, 2])


def test_field_nullspace_of_rank_deficient_matrix():
    F = field(7)
    rng = random.Random(3)
    B = [[_random_element(F, rng) for _ in range(2)] for _ in range(4)]
    C = [[_random_element(F, rng) for _ in range(5)] for _ in range(2)]
    A = field_matmul(B, C)  # 4 x 5 of rank 2
    basis = field_nullspace(A)
    assert len(basis) == 3
    for v in basis:
        assert len(v) == 5 and field_matmul(A, v) == [0] * 4
    # Independent: the basis vectors stacked as rows have a trivial null space complement.
    assert len(field_nullspace(basis)) == 5 - 3
    assert field_nullspace([[F.one, F.zero], [F.zero, F.one]]) == []


def test_elements_of_different_fields_combine_in_the_compositum():
    # Rows of a face near two EVs of valences 8 and 9 mix Q(cos 2pi/8) and Q(cos 2pi/9).
    a, b = field(8).generator, field(9).generator
    for value, expected in ((a + b, math.cos(math.pi / 4) + math.cos(2 * math.pi / 9)),
                            (a * b, math.cos(math.pi / 4) * math.cos(2 * math.pi / 9)),
                            (a / b, math.cos(math.pi / 4) / math.cos(2 * math.pi / 9)),
                            (b - a, math.cos(2 * math.pi / 9) - math.cos(math.pi / 4))):
        assert value.field == field(72)
        assert abs(float(value) - expected) < 1e-15
    assert a.lift(field(72)) == a and (a + b) - b == a and hash(a.lift(field(72))) == hash(a)
    assert field(8).element(Fraction(1, 3)) == field(9).element(Fraction(1, 3))
    with pytest.raises(ValueError, match="does not contain"):
        a.lift(field(12))
