"""Exact subdominant left eigenvectors of the local subdivision matrix at an EV (the limit tangent masks).

At an EV of valence K the local matrix S (on a set of disk vertices it maps
into itself) commutes with the rotation R by one sector. Its subdominant
eigenvalue lambda belongs to the frequency-1 part: left eigenvectors ``u``
with ``u R + u R^-1 = 2 cos(2 pi / K) u``. We find lambda and one eigenvector
without a full eigen-decomposition (Fourier route, Krylov form):

1. ``w = sum_t cos(2 pi t / K) e_(ray t)`` over the first vertex of each ray is
   a frequency-1 vector symmetric about ray 0, with entries in ``F = Q(cos 2 pi / K)``;
   the Krylov vectors ``w S^j`` stay in that part (of dimension p, the number
   of vertex orbits per sector), so their first exact linear dependency gives
   the minimal polynomial ``mu`` of S on w, of degree at most p, over F.
2. lambda is the root of ``mu`` next to the float subdominant eigenvalue:
   rational roots are found by guessing from the floats and checking exactly,
   and what is left of ``mu`` around lambda must be linear (lambda in F: Loop,
   Butterfly) or quadratic (lambda in ``F(sqrt disc)``,
   :class:`~subdiv_jax.exact.quadratic.QuadraticField`: Catmull-Clark,
   ``lambda = (5 + c + sqrt((1 + c)(9 + c))) / 16``). A larger one (Kobbelt's
   scheme at K != 4: a sextic, irreducible over F) gives lambda in
   ``E = F[x]/(m)``, m the irreducible factor over F holding it
   (:class:`~subdiv_jax.exact.extension.ExtensionField`: Trager's factorisation,
   lambda isolated by interval Newton).
3. ``u_1 = w (mu / (x - lambda))(S)``, a combination of the Krylov vectors, is a
   left eigenvector (``u_1 (S - lambda) = w mu(S) = 0``), scaled to 1 on ray 0;
   ``u_2 = u_1 R`` (rotated by one sector) is the second. Both are checked
   exactly, ``u_k S = lambda u_k``, and independent.

A crease sector of k faces (:func:`crease_cross_eigenvector`) has no
rotation but a reflection swapping its two crease rays; its cross tangent is
symmetric under it, and the same Krylov form from ``sin(pi t / k)`` on ray t
(0 on the crease rays, in ``Q(cos 2 pi / 4k)``) finds it: the minimal
polynomial there has degree at most 4 for Catmull-Clark (roots 1, 1/4 and a
quadratic pair) and 3 for Loop (1, 1/4 and lambda = 3/8 + cos(pi/k)/4).
(Darts have neither symmetry to reduce S with: their masks stay float.)

Why this route rather than the null space of ``S^T - lambda I`` over the
extension: it needs no elimination over ``F(sqrt disc)`` (only p + 1 vectors
over F and one combination), finds lambda from S itself rather than from a
closed form per scheme, and gives the masks OpenSubdiv's shape (``u_1``
symmetric about edge 0, ``u_2`` its rotation).
"""

from __future__ import annotations

from fractions import Fraction
from math import isqrt

import numpy as np

from subdiv_jax.exact.extension import ExtensionElement, ExtensionField
from subdiv_jax.exact.fields import CosineField, FieldElement, field, field_nullspace
from subdiv_jax.exact.quadratic import QuadraticElement, QuadraticField

__all__ = ["crease_cross_eigenvector", "left_eigenvector", "subdominant_eigenvectors"]

_MAX_DEGREE = 8  # Krylov vectors tried before giving up (p is at most 6 for the schemes here)


def subdominant_eigenvectors(disk, members: list[int], approximate: float):
    """``(lambda, (u_1, u_2))`` exactly, or None where lambda's field is not built here (see the module).

    Args:
        disk: a smooth :class:`~subdiv_jax.exact.extraordinary.EVDisk` of valence K >= 3.
        members: disk vertices that S maps into itself, containing the centre's ring.
        approximate: the float subdominant eigenvalue (a double real one), to pick the root.

    Returns:
        lambda (Fraction, FieldElement, QuadraticElement or ExtensionElement) and two lists over
        ``members`` with ``u_k S = lambda u_k`` exactly.
    """
    K = disk.valence
    F = field(K)
    position = {v: i for i, v in enumerate(members)}
    step = _lifted_step(disk, members, position, F)
    if step is None:
        return None
    rotation = _rotation(disk, members, position, step)
    if rotation is None:
        return None
    w = [F.zero] * len(members)
    for t in range(K):
        w[position[disk.index[(t, 1, 0)]]] = F.cos(t)
    found = left_eigenvector(step, w, approximate, F)
    if found is None:
        return None
    root, u1 = found
    ray, next_ray = position[disk.index[(0, 1, 0)]], position[disk.index[(1, 1, 0)]]
    if u1[ray]:
        scale = 1 / u1[ray]  # one inverse: in a sextic extension each costs an extended Euclid
        u1 = [x * scale for x in u1]
    u2 = [None] * len(members)
    for i, x in enumerate(u1):
        u2[rotation[i]] = x
    if not (u1[ray] * u2[next_ray] - u1[next_ray] * u2[ray]):
        return None
    if _times(u2, step, root) != [root * x for x in u2]:
        return None
    return _simplified(root), ([_simplified(x) for x in u1], [_simplified(x) for x in u2])


def crease_cross_eigenvector(disk, members: list[int], approximate: float):
    """``(lambda, u)`` for the cross tangent of a crease sector of k faces, exactly, or None (as above).

    The start vector is ``sin(pi t / k)`` on the first vertex of ray t (``cos(2 pi (k - 2t) / 4k)``,
    in ``Q(cos 2 pi / 4k)``; 0 on the two crease rays), symmetric under the sector's reflection like
    the cross tangent; for k = 1, where it vanishes, the vertices off the rays.
    """
    k = disk.valence
    F = field(4 * k)
    position = {v: i for i, v in enumerate(members)}
    step = _lifted_step(disk, members, position, F)
    if step is None:
        return None
    w = [F.zero] * len(members)
    for t in range(k + 1):
        w[position[disk.index[(t, 1, 0)]]] = F.cos(k - 2 * t)
    if not any(w):
        w = [F.zero if disk.coordinates[v][2] == 0 else F.one for v in members]
    found = left_eigenvector(step, w, approximate, F)
    if found is None:
        return None
    root, u = found
    pivot = next(x for x in u if x)
    return _simplified(root), [_simplified(x / pivot) for x in u]


def left_eigenvector(step: list[dict], w: list, approximate: float, F: CosineField):
    """``(lambda, u)``: lambda the root of w's minimal polynomial under S next to ``approximate``, exactly
    (steps 1 and 2 of the module), and ``u = w (mu / (x - lambda))(S)``, checked: ``u S = lambda u``.

    ``step[i]`` is row i of S over positions (weights in F); None where lambda is not found.
    """
    if not any(w):
        return None
    krylov, mu = _krylov(step, w, F)
    if mu is None:
        return None
    root = _root_near(mu, approximate, F)
    if root is None:
        return None
    quotient, remainder = _divide_by_root(mu, root)
    if remainder:
        return None
    u = [sum((q * vector[i] for q, vector in zip(quotient, krylov)), root * 0) for i in range(len(w))]
    if not any(u) or _times(u, step, root) != [root * x for x in u]:
        return None
    return root, u


def _lifted_step(disk, members, position, F):
    """S's rows over positions in ``members``, weights in F; None if a row leaves them or a weight is not in F."""
    try:
        return [{position[u]: _lift(F, w) for u, w in disk.step[v].items()} for v in members]
    except (KeyError, ValueError):
        return None


def _lift(F: CosineField, w):
    return w.lift(F) if isinstance(w, FieldElement) else F.element(w)


def _rotation(disk, members, position, step) -> list[int] | None:
    """``rotation[i]``: the position of member i turned by one sector; None unless S commutes with it."""
    k = disk.valence
    rotation = []
    for v in members:
        s, i, j = disk.coordinates[v]
        image = disk.index.get((0, 0, 0) if (i, j) == (0, 0) else ((s + 1) % k, i, j))
        if image not in position:
            return None
        rotation.append(position[image])
    for i, row in enumerate(step):
        if step[rotation[i]] != {rotation[u]: x for u, x in row.items()}:
            return None
    return rotation


def _times(vector: list, step: list[dict], zero) -> list:
    """The row vector ``vector S`` (``zero`` fixes the type of empty sums)."""
    result = [zero * 0] * len(vector)
    for i, x in enumerate(vector):
        if x:
            for u, weight in step[i].items():
                result[u] = result[u] + x * weight
    return result


def _krylov(step, w, F):
    """``([w, w S, ..., w S^(d-1)], mu)`` with mu (coefficients, constant first, monic) the first dependency."""
    vectors = [w]
    while len(vectors) <= _MAX_DEGREE:
        vectors.append(_times(vectors[-1], step, F.zero))
        columns = [[vector[i] for vector in vectors] for i in range(len(w))]
        null = field_nullspace(columns, F)
        if null:
            relation = null[0]
            lead = relation[-1]
            return vectors[:-1], [x / lead for x in relation]
    return vectors, None


def _evaluate(poly: list, x):
    total = x * 0
    for coefficient in reversed(poly):
        total = total * x + coefficient
    return total


def _divide_by_root(poly: list, root) -> tuple[list, object]:
    """Synthetic division: ``poly = (x - root) quotient + remainder``."""
    quotient = [None] * (len(poly) - 1)
    carry = root * 0
    for k in range(len(poly) - 1, 0, -1):
        carry = carry * root + poly[k]
        quotient[k - 1] = carry
    return quotient, carry * root + poly[0]


def _floats(poly: list) -> np.ndarray:
    return np.array([float(x.to_float()) for x in poly])


def _root_near(mu: list, approximate: float, F: CosineField):
    """The exact root of mu at ``approximate``: rational, in F, in a quadratic extension, or in the extension
    by a larger factor's root; else None."""
    tolerance = 1e-9 * max(1.0, abs(approximate))
    rest = list(mu)
    while len(rest) > 1:  # take out the rational roots that the floats point at
        found = None
        for guess in np.roots(_floats(rest)[::-1]):
            if abs(guess.imag) > 1e-9:
                continue
            candidate = Fraction(float(guess.real)).limit_denominator(1 << 20)
            if not _evaluate(rest, F.element(candidate)):
                found = candidate
                break
        if found is None:
            break
        if abs(float(found) - approximate) < tolerance:
            return F.element(found)
        rest, _ = _divide_by_root(rest, F.element(found))
    if len(rest) == 2:
        root = -rest[0] / rest[1]
        return root if abs(float(root.to_float()) - approximate) < tolerance else None
    if len(rest) > 3:  # lambda in F(lambda), the factor of mu over F holding it (Kobbelt's scheme: a sextic)
        try:
            return ExtensionField(F, rest, approximate).generator
        except ValueError:
            return None
    if len(rest) != 3:
        return None
    p, q = rest[1] / rest[2], rest[0] / rest[2]
    disc = p * p - 4 * q
    if disc.sign() <= 0:
        return None
    root = _rational_sqrt(disc)
    if root is not None:
        candidates = [(-p + root) / 2, (-p - root) / 2]
    else:
        L = QuadraticField(F, disc)
        candidates = [(L.root - p) / 2, (-L.root - p) / 2]
    near = [x for x in candidates if abs(float(x.to_float()) - approximate) < tolerance]
    return near[0] if len(near) == 1 else None


def _rational_sqrt(x: FieldElement):
    """``sqrt(x)`` when x is the square of a rational, else None."""
    if not x.is_rational():
        return None
    value = x.as_fraction()
    top, bottom = isqrt(value.numerator), isqrt(value.denominator)
    return Fraction(top, bottom) if top * top == value.numerator and bottom * bottom == value.denominator else None


def _simplified(x):
    """Elements of an extension that lie in F as FieldElements, rationals as Fractions."""
    if isinstance(x, QuadraticElement) and x.in_base():
        x = x.a
    if isinstance(x, ExtensionElement) and x.in_base():
        x = x.base_value()
    if isinstance(x, FieldElement) and x.is_rational():
        return x.as_fraction()
    return x
