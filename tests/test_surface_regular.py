"""Regular surface tables against closed forms and reproduction properties."""

from __future__ import annotations

from fractions import Fraction
from itertools import product

import pytest
from references import box_spline, bspline_closed_form

from subdiv_jax.exact import curve_basis
from subdiv_jax.exact.lattice import dense_lattice_values, lattice_values
from subdiv_jax.rules.surfaces import SURFACE_SCHEMES, surface_scheme
from subdiv_jax.tables.surfaces import ev_face_table, regular_face_table, regular_lattice_mask, tensor_factors

LOOP_DIRECTIONS = [(1, 0), (1, 0), (0, 1), (0, 1), (1, 1), (1, 1)]
RESOLUTIONS = [1, 2, 3, 5, 6]


def _phi(lattice: str, i: int, j: int, n: int) -> tuple[Fraction, Fraction]:
    return (Fraction(i, n), Fraction(j, n)) if lattice == "quad" else (Fraction(i + j, n), Fraction(j, n))


@pytest.mark.parametrize("n", RESOLUTIONS)
def test_loop_regular_face_equals_box_spline(n):
    table = regular_face_table("loop", n)
    assert len(table.support) == 12
    for row, (i, j) in enumerate(table.samples):
        x = _phi("triangle", i, j, n)
        for col, d in enumerate(table.support):
            y = (x[0] - d[0] + 2, x[1] - d[1] + 2)  # M_222 is centred on (2, 2)
            assert table.values[row][col] == box_spline(LOOP_DIRECTIONS, y)
            # D_xi M_X = M_{X - xi}(y) - M_{X - xi}(y - xi); d/du = D_e1, d/dv = D_e1 + D_e2.
            d1 = box_spline(LOOP_DIRECTIONS[1:], y) - box_spline(LOOP_DIRECTIONS[1:], (y[0] - 1, y[1]))
            rest = LOOP_DIRECTIONS[:2] + LOOP_DIRECTIONS[3:]
            d2 = box_spline(rest, y) - box_spline(rest, (y[0], y[1] - 1))
            assert table.du[row][col] == d1 and table.dv[row][col] == d1 + d2


@pytest.mark.parametrize("n", RESOLUTIONS)
def test_catmull_clark_regular_face_equals_bicubic_bspline(n):
    table = regular_face_table("catmull-clark", n)
    assert len(table.support) == 16
    for row, (i, j) in enumerate(table.samples):
        u, v = Fraction(i, n), Fraction(j, n)
        for col, (a, b) in enumerate(table.support):
            bu = [bspline_closed_form(3, -2, u - a, k) for k in (0, 1)]
            bv = [bspline_closed_form(3, -2, v - b, k) for k in (0, 1)]
            assert table.values[row][col] == bu[0] * bv[0]
            assert table.du[row][col] == bu[1] * bv[0] and table.dv[row][col] == bu[0] * bv[1]


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_kobbelt_regular_face_equals_tensor_four_point(n):
    table = regular_face_table("kobbelt", n)
    values = [curve_basis("four-point", n=n, derivative=k) for k in (0, 1)]

    def basis(t: Fraction, k: int) -> Fraction:
        return values[k].get(t, Fraction(0))

    assert len(table.support) == 36
    for row, (i, j) in enumerate(table.samples):
        u, v = Fraction(i, n), Fraction(j, n)
        for col, (a, b) in enumerate(table.support):
            assert table.values[row][col] == basis(u - a, 0) * basis(v - b, 0)
            assert table.du[row][col] == basis(u - a, 1) * basis(v - b, 0)
            assert table.dv[row][col] == basis(u - a, 0) * basis(v - b, 1)


@pytest.mark.parametrize("scheme, n", [("catmull-clark", 1), ("catmull-clark", 4), ("kobbelt", 1), ("kobbelt", 2),
                                     ("kobbelt", 3), ("kobbelt", 4)])
def test_tensor_factors_are_the_curve_bases(scheme, n):
    """X_a(u) Y_b(v) of the regular table and of the valence-4 configuration are B-spline / four-point values, exactly."""
    if scheme == "catmull-clark":
        def basis(t: Fraction, k: int) -> Fraction:
            return bspline_closed_form(3, -2, t, k)
    else:
        values = [curve_basis("four-point", n=n, derivative=k) for k in (0, 1)]

        def basis(t: Fraction, k: int) -> Fraction:
            return values[k].get(t, Fraction(0))

    regular = regular_face_table(scheme, n)
    factors = tensor_factors(regular)
    first = sorted({a for a, _ in regular.support})
    assert [first[a] for a in factors.first] == [a for a, _ in regular.support]
    assert [first[b] for b in factors.second] == [b for _, b in regular.support]
    for i in range(n + 1):
        for a, point in enumerate(first):
            assert factors.x[i][a] == basis(Fraction(i, n) - point, 0) and factors.x_du[i][a] == basis(Fraction(i, n) - point, 1)
            assert factors.y[i][a] == basis(Fraction(i, n) - point, 0) and factors.y_dv[i][a] == basis(Fraction(i, n) - point, 1)
    # The valence-4 configuration is the same patch with its columns in disk order: the same factors, permuted.
    def columns(f):
        """Per column, its u-profile (X, X') and v-profile (Y, Y') over the samples."""
        return sorted((tuple((f.x[i][a], f.x_du[i][a]) for i in range(n + 1)), tuple((f.y[j][b], f.y_dv[j][b]) for j in range(n + 1)))
                      for a, b in zip(f.first, f.second))

    disk = tensor_factors(ev_face_table(scheme, 4, n))
    assert len(set(zip(disk.first, disk.second))) == len(disk.first)
    if scheme == "catmull-clark" or n >= 3:
        assert columns(disk) == columns(factors)
    else:  # at n = 1, 2 the four-point basis vanishes at every sample for a in {-2, 3}: such columns are left out
        assert set(columns(disk)) < set(columns(factors))


def test_tables_that_are_not_tensor_products_have_no_factors():
    from dataclasses import replace

    assert tensor_factors(regular_face_table("loop", 3)) is None  # triangles
    assert tensor_factors(ev_face_table("catmull-clark", 5, 3)) is None  # an extraordinary vertex
    assert tensor_factors(regular_face_table("bilinear", 3)) is None  # C^0: no derivative tables
    table = regular_face_table("kobbelt", 3)
    assert tensor_factors(table) is not None
    for kind in ("values", "du", "dv"):  # one entry moved by 1/1024: no longer a product, found by the exact check
        rows = [list(row) for row in getattr(table, kind)]
        rows[5][7] += Fraction(1, 1024)
        assert tensor_factors(replace(table, **{kind: tuple(map(tuple, rows))})) is None


def _reproduces(scheme: str, n: int, degree: int) -> bool:
    """sum_d p(d) N(x - d) == p(x) at every sample, for all monomials of total degree `degree`."""
    table = regular_face_table(scheme, n)
    for row, (i, j) in enumerate(table.samples):
        x = _phi(table.lattice.name, i, j, n)
        for a in range(degree + 1):
            def p(y):
                return y[0] ** a * y[1] ** (degree - a)
            if sum(w * p(d) for w, d in zip(table.values[row], table.support)) != p(x):
                return False
    return True


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_butterfly_interpolates_and_reproduces_cubics(n):
    table = regular_face_table("butterfly", n)
    for row, (i, j) in enumerate(table.samples):
        if i % n == 0 and j % n == 0:  # a face corner: the control point itself
            corner = _phi("triangle", i // n, j // n, 1)
            assert table.values[row] == tuple(Fraction(int(d == corner)) for d in table.support)
    assert all(_reproduces("butterfly", n, k) for k in range(4))
    assert not _reproduces("butterfly", n, 4)


@pytest.mark.parametrize("scheme", list(SURFACE_SCHEMES))
@pytest.mark.parametrize("n", [1, 2, 3, 4, 7])
def test_partition_of_unity_and_linear_precision(scheme, n):
    table = regular_face_table(scheme, n)
    assert len(table.samples) == len(table.lattice.samples(n))
    for row in range(len(table.samples)):
        assert sum(table.values[row]) == 1
        if table.du is not None:
            assert sum(table.du[row]) == 0 and sum(table.dv[row]) == 0
    assert _reproduces(scheme, n, 1)


@pytest.mark.parametrize("scheme", list(SURFACE_SCHEMES))
def test_cycle_method_equals_dense_system_in_2d(scheme):
    mask = regular_lattice_mask(scheme)
    for n in (1, 2, 3):
        for order in range(min(surface_scheme(scheme).regular_smoothness, 1) + 1):
            assert lattice_values(mask, n, order).values == dense_lattice_values(mask, n, order).values


def test_dyadic_values_equal_refinement_for_interpolatory_schemes():
    """Refining a delta L times gives N(k/2^L) directly for Butterfly and Kobbelt."""
    for scheme in ("butterfly", "kobbelt"):
        mask = regular_lattice_mask(scheme).as_dict()
        coefficients = {(0, 0): Fraction(1)}
        for level in (1, 2):
            refined: dict = {}
            for (i, j), c in coefficients.items():
                for (a, b), s in mask.items():
                    key = (2 * i + a, 2 * j + b)
                    refined[key] = refined.get(key, Fraction(0)) + c * s
            coefficients = refined
            n = 2**level
            values = lattice_values(regular_lattice_mask(scheme), n, 0).as_dict((0, 0))
            for (k1, k2), value in values.items():
                assert coefficients.get((int(k1 * n), int(k2 * n)), Fraction(0)) == value


def test_unknown_scheme_and_bad_resolution():
    with pytest.raises(ValueError, match="unknown surface scheme 'doo-sabin'"):
        regular_face_table("doo-sabin", 2)
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        regular_face_table("loop", 0)
    with pytest.raises(ValueError, match="only C\\^0"):
        regular_face_table("bilinear", 2).array("du")


def test_float_tables_are_correctly_rounded():
    from test_rounding import _is_correctly_rounded

    import numpy as np

    table = regular_face_table("butterfly", 3)
    for kind in ("values", "du", "dv"):
        for dtype in (np.float32, np.float64):
            array = table.array(kind, dtype)
            exact = getattr(table, kind)
            assert all(
                _is_correctly_rounded(exact[r][c], array[r, c]) for r, c in product(range(array.shape[0]), range(array.shape[1]))
            )
