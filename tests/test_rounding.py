"""Float tables are the correctly rounded exact tables."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from subdiv_jax.tables import curve_table, round_to_float


def _is_correctly_rounded(x: Fraction, f: np.floating) -> bool:
    """f is nearest to x among its neighbours, and an exact tie picks the even mantissa."""
    dtype = type(f)
    error = abs(Fraction(float(f)) - x)
    for neighbour in (np.nextafter(f, dtype(np.inf)), np.nextafter(f, dtype(-np.inf))):
        other = abs(Fraction(float(neighbour)) - x)
        if other < error:
            return False
        if other == error:  # a tie: the chosen one must have an even last bit
            bits = np.array(f).view(np.uint64 if dtype == np.float64 else np.uint32)
            if int(bits) & 1:
                return False
    return True


rationals = st.fractions(max_denominator=10**30).filter(lambda x: abs(x) < 10**30)


@settings(max_examples=400, deadline=None)
@given(rationals)
def test_round_to_float64_is_correct(x):
    f = round_to_float(x, np.float64)
    assert f == float(x)  # CPython's int/int division is correctly rounded
    assert _is_correctly_rounded(x, f)


@settings(max_examples=400, deadline=None)
@given(rationals)
def test_round_to_float32_is_correct(x):
    assert _is_correctly_rounded(x, round_to_float(x, np.float32))


def test_float32_avoids_double_rounding():
    # Just above the float32 midpoint between 1 and 1 + 2^-23: float64 rounds it
    # onto the midpoint, and float32 then rounds that tie down to 1.
    x = 1 + Fraction(1, 2**24) + Fraction(1, 2**60)
    assert np.float32(float(x)) == np.float32(1.0)
    assert round_to_float(x, np.float32) == np.float32(1 + 2.0**-23)


def test_ties_go_to_even_and_subnormals_round():
    assert round_to_float(1 + Fraction(1, 2**24), np.float32) == np.float32(1.0)
    assert round_to_float(1 + Fraction(3, 2**24), np.float32) == np.float32(1 + 2.0**-22)
    tiny = Fraction(3, 2**150)  # 1.5 x the smallest float32 subnormal: a tie, to even (2 x)
    assert round_to_float(tiny, np.float32) == np.float32(2.0**-148)
    assert round_to_float(Fraction(3, 2**151), np.float32) == np.float32(2.0**-149)
    assert round_to_float(Fraction(-1, 3), np.float32) == -round_to_float(Fraction(1, 3), np.float32)
    with pytest.raises(OverflowError):
        round_to_float(Fraction(2**129), np.float32)
    with pytest.raises(ValueError, match="float32 or float64"):
        round_to_float(Fraction(1, 3), np.float16)


@pytest.mark.parametrize("name", ["four-point", "six-point", "bspline3", "ternary-four-point"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_curve_tables_are_correctly_rounded(name, dtype):
    for n in (3, 7, 10):
        for derivative in (0, 1):
            table = curve_table(name, n, derivative)
            array = table.array(dtype)
            assert array.dtype == dtype and array.shape == (n, table.width)
            assert not array.flags.writeable
            for r, row in enumerate(table.exact):
                for c, value in enumerate(row):
                    assert _is_correctly_rounded(value, array[r, c])
                    assert array[r, c] == round_to_float(value, dtype)


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e30, max_value=1e30, allow_nan=False, allow_infinity=False).map(np.float32), st.sampled_from([-1, 0, 1]),
       st.integers(1, 200))
def test_float32_rounding_at_and_near_midpoints(a, side, exponent):
    # Rounding through float64 can only go wrong on an exact float32 midpoint: decided on x itself.
    low = np.float32(a)
    high = np.nextafter(low, np.float32(np.inf))
    midpoint = (Fraction(float(low)) + Fraction(float(high))) / 2
    x = midpoint + side * Fraction(1, 2**exponent) * abs(midpoint - Fraction(float(low)))
    f = round_to_float(x, np.float32)
    assert type(f) is np.float32 and _is_correctly_rounded(x, f)
