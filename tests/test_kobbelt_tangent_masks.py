"""Kobbelt's EV tangent masks exactly in ``F(lambda)`` (a sextic over ``F = Q(cos 2 pi / K)``), correctly rounded."""

from __future__ import annotations

from fractions import Fraction

import mpmath
import numpy as np
import pytest
import sympy

from subdiv_jax.exact.extension import ExtensionElement, ExtensionField
from subdiv_jax.exact.extraordinary import ev_disk
from subdiv_jax.exact.fields import field
from subdiv_jax.tables.rounding import round_weight
from subdiv_jax.tables.tangents import ev_tangent_masks, exact_ev_tangent_masks, exact_tangent_rows

VALENCES = (3, 5, 6, 7, 8)
DIGITS = 80


def _step(K: int, coordinates) -> list[dict[int, Fraction]]:
    """S's rows over ``coordinates`` from the disk itself (Kobbelt's weights are rational)."""
    disk = ev_disk("kobbelt", K)
    position = {c: i for i, c in enumerate(coordinates)}
    rows = []
    for c in coordinates:
        row = {position[disk.coordinates[u]]: w for u, w in disk.step[disk.index[c]].items()}
        assert all(isinstance(w, Fraction) for w in row.values())
        rows.append(row)
    return rows


def _nearest(x: mpmath.mpf) -> float:
    """The float64 nearest to x (Fraction's correctly rounded division), checked to be far from a tie."""
    negative, mantissa, exponent, _ = mpmath.mpf(x)._mpf_
    exact = (-1) ** negative * Fraction(int(mantissa)) * Fraction(2) ** int(exponent)
    blur = Fraction(1, 10 ** (DIGITS - 20))
    assert float(exact * (1 - blur)) == float(exact * (1 + blur)), "the reference is too near a rounding tie"
    return float(exact)


def _reference(K: int, coordinates):
    """(lambda, (u_1, u_2)) at DIGITS digits, independent of the exact code: block inverse iteration on the
    exact S with the float eigenvalue as shift, then the vectors of the eigenspace that are 1 on ray 0
    (ray 1) and equal on its two neighbouring rays."""
    rows = _step(K, coordinates)
    n = len(coordinates)
    position = {c: i for i, c in enumerate(coordinates)}
    ray = [position[(t % K, 1, 0)] for t in range(K + 2)]
    with mpmath.workdps(DIGITS):
        S = mpmath.zeros(n, n)
        for i, row in enumerate(rows):
            for j, w in row.items():
                S[i, j] = mpmath.mpf(w.numerator) / w.denominator
        values = np.linalg.eigvals(np.array(S.tolist(), dtype=float))
        shift = mpmath.mpf(float(values[np.argsort(-np.abs(values))[1]].real))
        lu, pivots = mpmath.mp.LU_decomp((S - shift * mpmath.eye(n)).T)
        rng = np.random.default_rng(K)
        space = [mpmath.matrix(rng.normal(size=n).tolist()) for _ in range(2)]
        for _ in range(8):  # about 15 digits a step: |lambda - shift| / |lambda_3 - shift| ~ 1e-15
            space = [mpmath.mp.U_solve(lu, mpmath.mp.L_solve(lu, v, pivots)) for v in space]
            space = [v / mpmath.norm(v) for v in space]
        lam = (space[0].T * S)[ray[0]] / space[0][ray[0]]
        for v in space:
            assert mpmath.norm(v.T * S - lam * v.T) < mpmath.mpf(10) ** (20 - DIGITS)

        def normalised(centre: int):
            system = mpmath.matrix([[v[ray[centre]] for v in space],
                                    [v[ray[centre + 1]] - v[ray[centre - 1]] for v in space]])
            a, b = mpmath.lu_solve(system, mpmath.matrix([1, 0]))
            return a * space[0] + b * space[1]

        return lam, (normalised(0 + K), normalised(1))  # ray[K] is ray 0: its neighbours are ray[K +- 1]


def _rounded(vector) -> np.ndarray:
    tiny = mpmath.mpf(10) ** (20 - DIGITS)  # the exact masks' zeros are 0 exactly; the reference's are tiny
    return np.array([0.0 if abs(x) < tiny else _nearest(x) for x in vector])


# ----------------------------------------------------------------- the extension field


def test_a_reducible_polynomial_keeps_the_factor_over_f_that_holds_the_root():
    # sqrt(5) = 4 cos(2 pi / 5) + 1 lies in F = Q(cos 2 pi / 5): x^2 - 5 splits there. Its norm over Q is
    # (x^2 - 5)^2, not squarefree, so this takes a shifted norm (Trager).
    F = field(5)
    E = ExtensionField(F, [-5, 0, 1], float(mpmath.sqrt(5)))
    assert E.degree == 1 and E.generator.in_base()
    assert E.generator.base_value() == 4 * F.generator + 1
    assert ExtensionField(F, [-5, 0, 1], -float(mpmath.sqrt(5))).generator.base_value() == -4 * F.generator - 1


def test_a_product_keeps_the_factor_of_the_root_and_rounds_correctly():
    # (x^3 - 3 x + 1)(x^2 - 2) over Q: the cubic's roots are 2 cos(2 pi k / 9), k = 1, 2, 4.
    Q = field(1)
    product = [-2, 6, 1, -5, 0, 1]
    nine = mpmath.mpf(2) * mpmath.cos(2 * mpmath.pi / 9)
    E = ExtensionField(Q, product, float(nine))
    assert E.degree == 3
    lam = E.generator
    assert lam * lam * lam - 3 * lam + 1 == 0 and lam * lam - 2 != 0
    assert (lam + 1) * (1 / (lam + 1)) == 1
    with mpmath.workdps(DIGITS):
        assert float(lam.to_float()) == _nearest(nine)
        assert float((lam * lam - 2).to_float()) == _nearest(2 * mpmath.cos(4 * mpmath.pi / 9))
        assert float((Fraction(1, 3) / lam).to_float()) == _nearest(1 / (3 * nine))
    assert (lam * lam * lam - 3 * lam + 1).to_float() == 0
    root = ExtensionField(Q, product, float(mpmath.sqrt(2))).generator
    assert root.field.degree == 2 and root * root == 2


def test_elements_meet_field_elements_of_other_cosine_fields_in_the_widening():
    # lambda = 2 cos(2 pi / 9) over Q(cos 2 pi / 4) = Q; c5 = cos(2 pi / 5) lies in no field E holds: the
    # product lives in Q(cos 2 pi / 20)(lambda), where lambda keeps the factor of degree 3 (as the refined
    # masks of a Butterfly boundary sector meet the weights of a valence-5 vertex).
    E = ExtensionField(field(4), [1, -3, 0, 1], float(2 * mpmath.cos(2 * mpmath.pi / 9)))
    lam, c5 = E.generator, field(5).generator
    product = lam * c5
    assert product.field.base.K == 20 and product.field.origin is E and product.field.degree == 3
    assert product / c5 == lam and product - lam * c5 == 0 and c5 * lam == product
    assert (product + lam).field is product.field  # the widening is shared, and E's elements lift into it
    with mpmath.workdps(DIGITS):
        exact = 2 * mpmath.cos(2 * mpmath.pi / 9) * mpmath.cos(2 * mpmath.pi / 5)
        assert float(product.to_float()) == _nearest(exact)
    other = ExtensionField(field(4), [1, -3, 0, 1], float(2 * mpmath.cos(2 * mpmath.pi / 9))).generator
    with pytest.raises(ValueError, match="cannot combine"):
        other + product


def test_no_root_near_the_float_is_an_error():
    with pytest.raises(ValueError, match="near"):
        ExtensionField(field(1), [-2, 0, 1], 1.5)
    with pytest.raises(ValueError, match="degree"):
        ExtensionField(field(1), [3], 1.5)


# ----------------------------------------------------------------- Kobbelt's masks


@pytest.mark.parametrize("K", (3, 5, 6, 8))
def test_lambda_is_a_root_of_a_sextic_irreducible_over_the_cosine_field(K):
    """sympy's factorisation over F (Q, Q(sqrt 5), Q(sqrt 2)) of the modulus the code keeps."""
    lam = exact_ev_tangent_masks("kobbelt", K)[1]
    assert isinstance(lam, ExtensionElement) and not lam.in_base()
    c, extension = {3: (sympy.Rational(-1, 2), None), 5: ((sympy.sqrt(5) - 1) / 4, sympy.sqrt(5)),
                    6: (sympy.Rational(1, 2), None), 8: (sympy.sqrt(2) / 2, sympy.sqrt(2))}[K]
    x = sympy.Symbol("x")
    modulus = sympy.expand(sum(sum(sympy.Rational(a.numerator, a.denominator) * c ** i
                                   for i, a in enumerate(coefficient.coefficients())) * x ** k
                               for k, coefficient in enumerate(lam.field.modulus)))
    factors = sympy.factor_list(modulus, x, **({"extension": extension} if extension else {}))[1]
    assert [(sympy.degree(f, x), e) for f, e in factors] == [(6, 1)]


@pytest.mark.parametrize("K", VALENCES)
def test_masks_are_exact_left_eigenvectors_in_the_extension(K):
    coordinates, lam, (u1, u2) = exact_ev_tangent_masks("kobbelt", K)
    rows = _step(K, coordinates)
    position = {c: i for i, c in enumerate(coordinates)}
    for u in (u1, u2):
        product = [lam * 0] * len(u)
        for i, x in enumerate(u):
            for j, w in rows[i].items():
                product[j] = product[j] + x * w
        assert product == [lam * x for x in u]
    assert any(isinstance(x, ExtensionElement) and not x.in_base() for x in u1)  # not a float or F in disguise
    assert u1[position[(0, 1, 0)]] == 1
    for (s, i, j), x in zip(coordinates, u1):  # u_2 is u_1 turned by one sector
        assert u2[position[(0, 0, 0) if (i, j) == (0, 0) else ((s + 1) % K, i, j)]] == x
    ray0, ray1 = position[(0, 1, 0)], position[(1, 1, 0)]
    assert u1[ray0] * u2[ray1] - u1[ray1] * u2[ray0] != 0


@pytest.mark.parametrize("K", VALENCES)
def test_rounded_masks_are_the_nearest_floats_to_a_high_precision_reference(K):
    coordinates, masks = ev_tangent_masks("kobbelt", K)
    lam, reference = _reference(K, coordinates)
    assert float(exact_ev_tangent_masks("kobbelt", K)[1].to_float()) == _nearest(lam)
    expected = np.stack([_rounded(u) for u in reference])
    assert masks.dtype == np.float64 and np.array_equal(masks.view(np.int64), expected.view(np.int64))


@pytest.mark.parametrize("K", VALENCES)
def test_masks_span_the_float_eigenvectors(K, capsys):
    """The former float path (LAPACK's eigenvectors of the rounded S, an orthonormal basis) spans the same
    plane: written in the exact masks' basis it differs from them by float64 noise."""
    coordinates, masks = ev_tangent_masks("kobbelt", K)
    matrix = np.zeros((len(coordinates), len(coordinates)))
    for i, row in enumerate(_step(K, coordinates)):
        for j, w in row.items():
            matrix[i, j] = float(w)
    eigenvalues, vectors = np.linalg.eig(matrix.T)
    lam = float(exact_ev_tangent_masks("kobbelt", K)[1].to_float())
    pair = np.argsort(np.abs(eigenvalues - lam))[:2]
    basis = np.linalg.svd(np.concatenate([vectors[:, pair].real, vectors[:, pair].imag], axis=1),
                          full_matrices=False)[0][:, :2].T
    float_masks = (masks @ basis.T) @ basis
    scale = np.spacing(np.abs(masks).max(axis=1, keepdims=True))
    ulps = np.abs(float_masks - masks) / scale
    with capsys.disabled():
        print(f"\nK={K}: {np.count_nonzero(float_masks != masks)} of {masks.size} weights differ from the float "
              f"path, by at most {ulps.max():.0f} ulp of the row's largest weight")
    assert ulps.max() < 256


def test_exact_rows_compose_exactly_and_round_once():
    """Products with rational refinement weights are summed in the extension and rounded once."""
    K = 5
    coordinates, (row, _) = exact_tangent_rows("kobbelt", K)
    _, (reference, _) = _reference(K, coordinates)
    position = {c: i for i, c in enumerate(coordinates)}
    a, b = position[(0, 2, 0)], position[(1, 1, 1)]
    combined = row[a] * Fraction(1, 3) + row[b] * Fraction(-2, 7) + Fraction(1, 9)
    assert isinstance(combined, ExtensionElement) and not combined.in_base()
    with mpmath.workdps(DIGITS):
        expected = _nearest(reference[a] / 3 - 2 * reference[b] / 7 + mpmath.mpf(1) / 9)
    assert round_weight(combined) == expected
