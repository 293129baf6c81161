"""Correct rounding of exact rationals to binary floating point.

``round_to_float(x, dtype)`` returns the float of that dtype nearest to x,
ties to even, computed on integers so that no intermediate rounding (such as
float64 then float32) can move it (see :func:`subdiv_jax.exact.nearest_float`).
"""

from __future__ import annotations

from fractions import Fraction
from typing import Iterable

import numpy as np

from subdiv_jax.exact import nearest_float

__all__ = ["round_to_float", "round_array", "round_weight"]

_FORMATS = {np.dtype(np.float64): (53, -1022, 1023), np.dtype(np.float32): (24, -126, 127)}


def _format(dtype) -> tuple[int, int, int]:
    try:
        return _FORMATS[np.dtype(dtype)]
    except (KeyError, TypeError) as error:
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}") from error


def round_to_float(x: Fraction, dtype=np.float64) -> np.floating:
    """The dtype value nearest to the rational x (round half to even).

    Raises ``OverflowError`` when x rounds beyond the largest finite value.
    """
    _format(dtype)
    return np.dtype(dtype).type(nearest_float(Fraction(x), dtype))


def round_array(values: Iterable[Iterable[Fraction]], dtype=np.float64) -> np.ndarray:
    """Correctly rounded array of a nested sequence of rationals (one row per item)."""
    rows = [[round_to_float(value, dtype) for value in row] for row in values]
    return np.array(rows, dtype=dtype)


def round_weight(x) -> float:
    """An exact weight (Fraction, FieldElement, QuadraticElement) correctly rounded to float64."""
    return float(x.to_float()) if hasattr(x, "to_float") else float(x)
