"""Limit tangent masks at an extraordinary vertex and at the centre of a sector, exact where their field is built.

At an EV the face parameterisation has no derivative, but the limit surface
has a tangent plane: it is spanned by ``l_1 . P`` and ``l_2 . P`` where
``l_1, l_2`` span the left eigenspace of the local subdivision matrix S for
its subdominant eigenvalue lambda (a double one for Loop, Catmull-Clark and
the interpolatory schemes). S acts on the smallest set of disk vertices that
contains the centre's ring and that S maps into itself (the ring, not the
centre alone: an interpolatory scheme's centre row reads only itself).

What is exact (:func:`exact_ev_tangent_masks`, :mod:`subdiv_jax.exact.subdominant`):
lambda and ``l_1, l_2`` with ``l_k S = lambda l_k`` in exact arithmetic, for
Loop (lambda = 3/8 + cos(2 pi/K)/4 in ``Q(cos 2 pi/K)``), Butterfly (lambda =
1/2), Catmull-Clark (lambda in the quadratic extension of ``Q(cos 2 pi/K)``
by ``sqrt((1 + c)(9 + c))``, :mod:`subdiv_jax.exact.quadratic`) and Kobbelt's
scheme (at K != 4 lambda is a root of a sextic irreducible over
``Q(cos 2 pi/K)``; the masks are in the field it generates,
:mod:`subdiv_jax.exact.extension`), each weight correctly rounded to float64
in :func:`ev_tangent_masks`; ``l_1`` is symmetric about ray 0 and 1 on its
first vertex, ``l_2`` is ``l_1`` turned by one sector (OpenSubdiv's shape).
What stays float64 (eigenvectors of the exact S rounded to float64, an
orthonormal basis checked by its residual): any configuration whose lambda
is not found exactly.

At the centre of a sector of a sharp vertex (:class:`~subdiv_jax.exact.extraordinary.SectorKind`:
a dart, a crease or a corner sector; Butterfly's and Kobbelt's boundary vertices are crease
sectors) the tangent plane of that side is spanned likewise by the left eigenvectors of the
sector's own matrix for its two largest eigenvalues below 1 (:func:`sector_tangent_masks`): for a
crease they are the sharp curve's tangent (eigenvalue 1/2, rational, :func:`curve_tangent_mask`)
and the sector's cross tangent (exact, :func:`exact_crease_tangent_masks`, in ``Q(cos 2 pi/4k)``
or its quadratic extension, correctly rounded), for a corner the two sharp rays' end tangents
(integers); a dart's are a float64 orthonormal basis of the plane (no rotation symmetry,
eigenvalues in fields not built here). :func:`sector_normal_masks` gives the masks normals use,
also where that plane does not exist: the curve's osculating plane at one-face creases, and
OpenSubdiv's limit tangent masks as the convention where Catmull-Clark's and Loop's sectors have
no tangent plane.
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from subdiv_jax.exact.extraordinary import SectorKind, ev_disk
from subdiv_jax.exact.fields import FieldElement, field, field_nullspace
from subdiv_jax.exact.subdominant import crease_cross_eigenvector, subdominant_eigenvectors
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.tables.rounding import round_weight

__all__ = ["curve_tangent_mask", "ev_tangent_masks", "exact_crease_tangent_masks", "exact_ev_tangent_masks",
           "exact_tangent_rows", "sector_normal_masks", "sector_tangent_masks"]


def _sector_members(disk) -> list[int]:
    """The smallest set of disk vertices that holds the centre's ring and that S maps into itself
    (a crease centre's own row reads only the crease)."""
    closed = {u for f in disk.mesh.vertex_faces[0] for u in disk.mesh.faces[f]}
    while True:
        grown = closed | {u for v in closed for u in disk.step[v]}
        if grown == closed:
            return sorted(closed)
        closed = grown


def _float_step(disk, members: list[int]) -> np.ndarray:
    """S restricted to ``members`` (a set S maps into itself), its exact weights rounded to float64."""
    position = {v: i for i, v in enumerate(members)}
    matrix = np.zeros((len(members), len(members)))
    for v in members:
        for u, w in disk.step[v].items():
            matrix[position[v], position[u]] = round_weight(w)
    return matrix


def ev_tangent_masks(scheme: SchemeLike, valence: int) -> tuple[tuple[tuple[int, int, int], ...], np.ndarray] | None:
    """``(coordinates, masks)``: two rows (2, m) over disk vertices whose products with P span the tangent plane.

    The rows are the exact masks of :func:`exact_ev_tangent_masks` correctly rounded to float64 where
    those exist, else float64 eigenvectors of the exact S (an orthonormal basis of the eigenspace,
    checked by residual). None when the subdominant eigenvalue is not a double real one (no tangent
    plane from it).
    """
    return _ev_tangent_masks(surface_scheme(scheme), valence)


def exact_ev_tangent_masks(scheme: SchemeLike, valence: int):
    """``(coordinates, lambda, (u_1, u_2))``: the subdominant eigenvalue and two left eigenvectors of S, exactly.

    ``u_k S = lambda u_k`` with entries (and lambda) rational, in ``Q(cos 2 pi / K)``, in a
    quadratic extension of it or in its extension by lambda (Kobbelt's scheme; see
    :mod:`subdiv_jax.exact.subdominant`); ``u_1`` is symmetric about ray 0 and 1 on its first vertex,
    ``u_2`` is ``u_1`` turned by one sector. None where the configuration has no tangent plane from S
    or lambda is not found exactly.
    """
    return _exact_ev_tangent_masks(surface_scheme(scheme), valence)


@lru_cache(maxsize=64)
def _ev_neighbourhood(scheme: SurfaceScheme, valence: int):
    """(disk, members, float S on them, float subdominant eigenvalue) where that is a double real one, else None."""
    disk = ev_disk(scheme, valence)
    members = _sector_members(disk)  # from the ring, not the centre: an interpolatory centre's row reads only itself
    matrix = _float_step(disk, members)
    eigenvalues = np.linalg.eigvals(matrix)
    order = np.argsort(-np.abs(eigenvalues))
    magnitudes = np.abs(eigenvalues[order])
    if len(order) < 4 or abs(magnitudes[1] - magnitudes[2]) > 1e-9 or magnitudes[2] - magnitudes[3] < 1e-6:
        return None
    subdominant = eigenvalues[order[1]]
    if abs(subdominant.imag) > 1e-9 or abs(eigenvalues[order[2]] - subdominant) > 1e-9:
        return None
    return disk, members, matrix, float(subdominant.real)


@lru_cache(maxsize=64)
def _exact_ev_tangent_masks(scheme: SurfaceScheme, valence: int):
    found = _ev_neighbourhood(scheme, valence)
    if found is None:
        return None
    disk, members, _, subdominant = found
    exact = subdominant_eigenvectors(disk, members, subdominant)
    if exact is None:
        return None
    return tuple(disk.coordinates[v] for v in members), exact[0], exact[1]


@lru_cache(maxsize=64)
def _ev_tangent_masks(scheme: SurfaceScheme, valence: int):
    exact = _exact_ev_tangent_masks(scheme, valence)
    if exact is not None:
        return exact[0], np.array([[round_weight(x) for x in u] for u in exact[2]])
    found = _ev_neighbourhood(scheme, valence)  # the float path: lambda's field is not built
    if found is None:
        return None
    disk, members, matrix, subdominant = found
    eigenvalues, vectors = np.linalg.eig(matrix.T)  # left eigenvectors of S
    pair = np.argsort(np.abs(eigenvalues - subdominant))[:2]
    space = np.concatenate([vectors[:, pair].real, vectors[:, pair].imag], axis=1)
    basis, singular, _ = np.linalg.svd(space, full_matrices=False)
    masks = basis[:, :2].T
    residual = np.abs(masks @ matrix - subdominant * masks).max()
    if singular[1] < 1e-9 * singular[0] or residual > 1e-9:
        return None
    return tuple(disk.coordinates[v] for v in members), masks


def exact_tangent_rows(scheme: SchemeLike, faces: int, kind: SectorKind | str = SectorKind.SMOOTH):
    """``(coordinates, (row_1, row_2))``: the rows of :func:`ev_tangent_masks` (``kind`` smooth) or
    :func:`sector_normal_masks` with each weight's exact value, where the weight is exact (a field
    element or a Fraction), else the float64 weight itself as a Fraction; None where those give None.

    Rounding each weight to float64 gives those functions' rows: products with exact refinement
    rows (the masks of a vertex of a refined level over the cage) are summed exactly and rounded once.
    """
    return _exact_tangent_rows(surface_scheme(scheme), faces, SectorKind(kind))


@lru_cache(maxsize=64)
def _exact_tangent_rows(scheme: SurfaceScheme, faces: int, kind: SectorKind):
    if kind is SectorKind.SMOOTH:
        found, exact = ev_tangent_masks(scheme, faces), _exact_ev_tangent_masks(scheme, faces)
        if found is None:
            return None
        return found[0], tuple(exact[2]) if exact is not None else tuple(tuple(map(Fraction, row)) for row in found[1])
    found = _sector_rows(scheme, kind, faces)
    return None if found is None else (found.coordinates, found.rows)


def sector_tangent_masks(scheme: SchemeLike, kind: SectorKind | str, faces: int
                         ) -> tuple[tuple[tuple[int, int, int], ...], np.ndarray] | None:
    """``(coordinates, masks)`` at the centre of a dart, crease or corner sector of ``faces`` faces, as
    :func:`ev_tangent_masks`: two rows (2, m) over the sector disk's vertices spanning the left
    eigenvectors of its one-step matrix S for the two largest eigenvalues ``|lambda| < 1``.

    The span is the side's tangent plane when it contains the sharp rays' tangents (the sharp
    curve's limit tangent, :func:`curve_tangent_mask`; a corner's ``e_0 - c`` and ``e_k - c``, each a
    left eigenvector of eigenvalue 1/2); None where it does not, or where the eigenvalues do not
    single out a plane (complex, or a tie with the third). The rows are then exact where the plane
    allows: a corner's are its two ray tangents (integers), a crease's first is the curve tangent
    (rationals) and its second the cross tangent, the exact left eigenvector of
    :func:`exact_crease_tangent_masks` correctly rounded (where its eigenvalue is not found exactly,
    the unit vector orthogonal to the crease tangent in the float plane); a dart's are an
    orthonormal basis of the plane. :func:`sector_normal_masks` adds the sectors without this plane.
    """
    kind = _sector_kind(kind)
    found = _sector_rows(surface_scheme(scheme), kind, faces)
    return None if found is None or found.source != "eigenvectors" else (found.coordinates, found.masks)


def sector_normal_masks(scheme: SchemeLike, kind: SectorKind | str, faces: int):
    """``(coordinates, masks, source)``: the masks whose ``t1 x t2`` is the normal at a sector's centre.

    ``source`` says what they are:

    * ``"eigenvectors"``: those of :func:`sector_tangent_masks` (the limit tangent plane);
    * ``"curve"``: a crease sector of one face (Catmull-Clark, Loop, Loop-Warren; Butterfly's boundary
      vertex of one triangle), whose 1/4 eigenvalue has one left eigenvector, the sharp curve's second
      difference D (defective for Catmull-Clark and Butterfly: one Jordan chain, the generalised right
      vector's limit function growing like ``4 log2(1/|p|)`` times the eigenvector's, whose Jacobian
      with the tangent's has one sign on the face): the limit normal is ``a x D`` from every direction,
      with ``a`` the curve tangent, reached like one over the level where the chain is defective. The
      rows are the curve's tangent and D (exact, rational; Butterfly's the four-point curve's; for the
      cubic B-spline crease also OpenSubdiv's plane, its one-face masks being ``(e_0 - e_1) / 2`` and
      ``3 D``). Kobbelt's one-face boundary vertex ends both curves: ``"eigenvectors"``, the two rays'
      tangents (1/2 twice, semisimple, above 1/4);
    * ``"opensubdiv"``: Catmull-Clark and Loop sectors whose matrix has no tangent plane (for general
      control points the normal has no limit there), OpenSubdiv's limit tangent masks as the
      convention: a crease's ``Sdc::Scheme::assignCreaseLimitTangentMasks`` (Biermann et al.'s
      closed form with theta = pi/k, exact in ``Q(cos 2 pi/4k)``, correctly rounded), a corner's
      ``assignCornerLimitTangentMasks``, its two ray tangents.

    * ``"frequency-one"``: Butterfly's boundary sectors without a tangent plane (4 to 8 faces at
      least: a mode of higher frequency among the top two folds the sector), by the same rule as
      OpenSubdiv's cross tangent: the curve tangent and the exact left eigenvector of the largest
      eigenvalue whose eigenvector is the cross component of an injective characteristic map.

    None where none of these applies (darts without a plane).
    """
    kind = _sector_kind(kind)
    found = _sector_rows(surface_scheme(scheme), kind, faces)
    return None if found is None else (found.coordinates, found.masks, found.source)


def _sector_kind(kind) -> SectorKind:
    kind = SectorKind(kind)
    if kind not in (SectorKind.DART, SectorKind.CREASE, SectorKind.CORNER):
        raise ValueError(f"sector tangent masks are for dart, crease and corner sectors, got {kind.value}")
    return kind


def exact_crease_tangent_masks(scheme: SchemeLike, faces: int):
    """``(coordinates, lambda, u)``: the cross tangent of a crease sector of ``faces`` faces exactly.

    ``u S = lambda u`` (:func:`subdiv_jax.exact.subdominant.crease_cross_eigenvector`), u symmetric
    under the sector's reflection and 1 on its first nonzero entry; it is the second row of
    :func:`sector_tangent_masks` (rounded) where that has a tangent plane. None where it has none or
    lambda lies in a field not built here.
    """
    found = _sector_rows(surface_scheme(scheme), SectorKind.CREASE, faces)
    if found is None or found.source != "eigenvectors" or found.cross is None:
        return None
    return found.coordinates, found.cross, found.rows[1]


def curve_tangent_mask(scheme: SchemeLike, faces: int):
    """``(coordinates, t)``: the sharp curve's limit tangent at a crease centre, exactly (Fractions).

    t is the left eigenvector for 1/2 of S restricted to the curve's own vertices (the centre and
    the two sharp rays' vertices, which the crease or boundary rule reads alone), scaled to 1 on
    ``(k, 1, 0)``: ``e_k - e_0`` for the cubic B-spline crease (Catmull-Clark, Loop), the
    four-point curve's ``e_k1 - e_01 - (e_k2 - e_02) / 8`` for Butterfly's and Kobbelt's
    boundaries. None where the curve block has no single such vector.
    """
    scheme = surface_scheme(scheme)
    disk = ev_disk(scheme, faces, kind=SectorKind.CREASE)
    members = _sector_members(disk)
    found = _curve_eigenvectors(disk, members, Fraction(1, 2))
    return None if len(found) != 1 else (tuple(disk.coordinates[v] for v in members), tuple(found[0]))


class _SectorRows(NamedTuple):
    coordinates: tuple[tuple[int, int, int], ...]
    rows: tuple[tuple, ...]  # exact where exact, floats as Fractions
    masks: np.ndarray  # rows correctly rounded (a dart's float rows as they are)
    source: str  # "eigenvectors", "curve" or "opensubdiv" (see sector_normal_masks)
    cross: object = None  # a crease's exact cross eigenvalue, where its row is the exact eigenvector


@lru_cache(maxsize=64)
def _sector_rows(scheme: SurfaceScheme, kind: SectorKind, faces: int) -> _SectorRows | None:
    disk = ev_disk(scheme, faces, kind=kind)
    members = _sector_members(disk)
    coordinates = tuple(disk.coordinates[v] for v in members)
    position = {c: i for i, c in enumerate(coordinates)}
    matrix = _float_step(disk, members)
    plane = _float_plane(matrix)

    def result(rows, source, cross=None, masks=None):
        rows = tuple(tuple(row) for row in rows)
        if masks is None:
            masks = np.array([[round_weight(x) for x in row] for row in rows])
        return _SectorRows(coordinates, rows, masks, source, cross)

    def in_plane(vector) -> bool:
        tangent = np.array([float(x) for x in vector])
        return plane is not None and np.abs(tangent - (tangent @ plane[0].T) @ plane[0]).max() <= (
            1e-9 * np.abs(tangent).max())

    def unit(coordinate):
        return [Fraction(int(c == coordinate)) for c in coordinates]

    convention = scheme.sharp_features and scheme.regular_smoothness >= 1  # OpenSubdiv's schemes
    if kind is SectorKind.DART:
        return None if plane is None else result(plane[0], "eigenvectors", masks=plane[0])
    if kind is SectorKind.CORNER:
        rays = [[a - b for a, b in zip(unit(ray), unit((0, 0, 0)))] for ray in ((0, 1, 0), (faces, 1, 0))]
        if all(in_plane(ray) for ray in rays):
            return result(rays, "eigenvectors")
        return result(rays, "opensubdiv") if convention else None
    tangents = _curve_eigenvectors(disk, members, Fraction(1, 2))
    if len(tangents) == 2:  # the centre ends both curves: their two tangents, as at a corner
        return result(tangents, "eigenvectors") if all(in_plane(t) for t in tangents) else None
    if len(tangents) != 1:
        return None
    tangent = tangents[0]
    top = None if plane is None else plane[1]
    cross_eigenvalue = None if top is None else (top[0] if abs(top[1] - 0.5) < 1e-9 else top[1])
    if in_plane(tangent) and _frequency_one(disk, members, matrix, cross_eigenvalue):
        exact = _exact_crease_cross(disk, members, tangent, cross_eigenvalue)
        if exact is not None:
            return result([tangent, exact[1]], "eigenvectors", cross=exact[0])
        along = np.array([float(x) for x in tangent])
        along /= np.linalg.norm(along)
        cross = plane[0][np.argmin(np.abs(plane[0] @ along))]
        cross = cross - (cross @ along) * along
        cross /= np.linalg.norm(cross)
        return result([tangent, map(Fraction, cross)], "eigenvectors",
                      masks=np.stack([[round_weight(x) for x in tangent], cross]))
    if faces == 1 and _curve_rules_the_plane(matrix):
        second = _curve_eigenvectors(disk, members, Fraction(1, 4))
        if len(second) == 1:
            return result([tangent, second[0]], "curve")
    if convention:
        return result(_opensubdiv_crease_rows(scheme.lattice.triangular, faces, position), "opensubdiv")
    if not scheme.boundary_rules:
        return None
    eigenvalues = np.linalg.eigvals(matrix)
    below = sorted((x.real for x in eigenvalues if abs(x.imag) < 1e-12 and abs(x) < 1 - 1e-9), key=abs, reverse=True)
    smooth = next((x for x in below if _frequency_one(disk, members, matrix, x)), None)  # the cross of a smooth sector
    if smooth is None:
        return None
    found = crease_cross_eigenvector(disk, members, float(smooth))
    if found is not None:
        return result([tangent, found[1]], "frequency-one", cross=found[0])
    # smooth's field is not built: its float left eigenvector
    _, singular, vh = np.linalg.svd(matrix.T - smooth * np.eye(len(members)))
    if np.sum(singular < 1e-9 * singular[0]) != 1:
        return None
    cross = vh[-1] / np.abs(vh[-1]).max()
    return result([tangent, map(Fraction, cross)], "frequency-one",
                  masks=np.stack([[round_weight(x) for x in tangent], cross]))


def _float_plane(matrix: np.ndarray):
    """``(masks, eigenvalues)``: an orthonormal basis (2, m) of the left eigenvectors of S (``matrix``) for
    its two largest eigenvalues below 1 in modulus, and those two, where they are real, independent and
    apart from the third; else None."""
    eigenvalues, vectors = np.linalg.eig(matrix.T)  # left eigenvectors of S
    below = np.flatnonzero(np.abs(eigenvalues) < 1 - 1e-9)
    order = below[np.argsort(-np.abs(eigenvalues[below]), kind="stable")]
    if len(order) < 3 or np.abs(eigenvalues[order[:2]].imag).max() > 1e-9:
        return None  # (a third to be apart from: with two, any S-invariant plane would pass)
    magnitudes = np.abs(eigenvalues[order])
    if magnitudes[1] - magnitudes[2] < 1e-6:
        return None
    basis, singular, _ = np.linalg.svd(vectors[:, order[:2]].real, full_matrices=False)
    if singular[1] < 1e-9 * singular[0]:
        return None
    for k in order[:2]:  # each eigenvector's residual
        vector = vectors[:, k].real / np.linalg.norm(vectors[:, k].real)
        if np.abs(vector @ matrix - eigenvalues[k].real * vector).max() > 1e-9:
            return None
    return basis[:, :2].T, eigenvalues[order[:2]].real


def _frequency_one(disk, members, matrix: np.ndarray, eigenvalue: float) -> bool:
    """Whether S has a right eigenvector for ``eigenvalue`` that vanishes on the sharp curve and has one
    sign on the first vertex of every interior ray (``sin(pi t / k)``'s pattern): the cross component
    of an injective characteristic map. A mode of higher frequency among the top two (Butterfly's
    boundary sectors of 4 to 8 faces) folds the sector: no tangent plane."""
    _, singular, vh = np.linalg.svd(matrix - eigenvalue * np.eye(len(members)))
    space = vh[singular < 1e-9 * max(1.0, singular[0])].T  # right eigenvectors
    curve = _curve_block(disk, members)
    if not space.shape[1] or curve is None:
        return False
    _, s_curve, v_curve = np.linalg.svd(space[curve], full_matrices=True)
    rank = int(np.sum(s_curve > 1e-9))
    if space.shape[1] - rank != 1:
        return False
    r = space @ v_curve[rank:].T[:, 0]
    interior = np.array([r[members.index(disk.index[(t, 1, 0)])] for t in range(1, disk.valence)])
    scale = np.abs(r).max()
    return bool(np.all(interior > 1e-9 * scale) or np.all(interior < -1e-9 * scale))


def _curve_block(disk, members) -> list[int] | None:
    """Positions in ``members`` of the sharp curve's vertices (the centre and the two sharp rays'),
    where S maps them into themselves (the crease or boundary rule reads only the curve)."""
    k = disk.valence
    curve = [i for i, v in enumerate(members)
             if disk.coordinates[v][1:] == (0, 0) or (disk.coordinates[v][2] == 0 and disk.coordinates[v][0] in (0, k))]
    inside = {members[i] for i in curve}
    return curve if all(set(disk.step[members[i]]) <= inside for i in curve) else None


def _curve_eigenvectors(disk, members, eigenvalue: Fraction) -> list[list[Fraction]]:
    """A basis of the left eigenvectors of S on the curve's vertices for ``eigenvalue`` (rational
    weights), zero off them: one for a curve through the centre, scaled to 1 on ``(k, 1, 0)`` (1/2) or
    on the centre (1/4); two where the centre ends both rays' curves (Kobbelt's one-face boundary
    vertex, a corner of its boundary polygon); for 1/4 the second difference, -2 on the centre. Empty where the
    curve block is not closed or not rational."""
    curve = _curve_block(disk, members)
    if curve is None:
        return []
    Q = field(1)
    try:  # rows of (S_c - eigenvalue)^T: u (S_c - eigenvalue) = 0
        rows = [[Q.element(disk.step[members[i]].get(members[j], 0)) - (eigenvalue if i == j else 0) for i in curve]
                for j in curve]
    except ValueError:  # a weight outside Q
        return []
    pivot = members.index(disk.index[(disk.valence, 1, 0) if eigenvalue == Fraction(1, 2) else (0, 0, 0)])
    found = []
    for vector in field_nullspace(rows, Q):
        u = [Fraction(0)] * len(members)
        for i, x in zip(curve, vector):
            u[i] = x.as_fraction()
        scale = (u[pivot] if eigenvalue == Fraction(1, 2) else -u[pivot] / 2) or next(x for x in u if x)
        found.append([x / scale for x in u])
    return found


def _curve_rules_the_plane(matrix: np.ndarray) -> bool:
    """Whether S's eigenvalues below 1 are 1/2 (simple, the curve tangent a), then 1/4 with one left
    eigenvector (the curve's second difference D; simple, or one Jordan chain whose interior mode's
    coefficient grows like ``n 4^-n D``), then the rest below 1/4: the limit normal is then ``a x D``.
    (Butterfly's one-face members are the curve alone; the tests check the face's whole support.)"""
    eigenvalues = np.linalg.eigvals(matrix)
    moduli = np.sort(np.abs(eigenvalues[np.abs(eigenvalues) < 1 - 1e-9]))[::-1]
    half, quarter = np.abs(moduli - 0.5) < 1e-6, np.abs(moduli - 0.25) < 1e-6
    rest = moduli[~half & ~quarter]
    geometric = len(matrix) - np.linalg.matrix_rank(matrix.T - np.eye(len(matrix)) / 4, tol=1e-9)
    return half.sum() == 1 and quarter.sum() in (1, 2) and geometric == 1 and bool(np.all(rest < 0.25 - 1e-6))


def _opensubdiv_crease_rows(triangular: bool, k: int, position: dict) -> tuple[list, list]:
    """OpenSubdiv's crease limit tangent masks (``sdc/loopScheme.h``, ``sdc/catmarkScheme.h``,
    ``assignCreaseLimitTangentMasks``) at a crease of k faces, exactly, over ``position``'s coordinates:
    edge i is ray i (creaseEnds = (0, k)), face i the vertex ``(i, 1, 1)`` opposite the centre.

    Catmull-Clark, k >= 3 (Biermann et al., theta = pi/k): ``4 R (cos theta - 1)`` at the vertex,
    ``-R (1 + 2 cos theta)`` on both crease edges, ``4 sin(i theta)`` on edge i, ``sin(i theta) +
    sin((i+1) theta)`` on face i, all over ``k (3 + cos theta)``, ``R = (1 + cos theta) / sin theta``;
    Loop, k >= 4: ``-3 sin theta`` on the crease edges, ``-6 (cos theta - 1) sin(i theta)`` on edge i;
    the smaller k their written-out cases. ``sin(i pi/k) = cos(2 pi (k - 2i)/4k)``: in ``Q(cos 2 pi/4k)``.
    """
    F = field(4 * k)
    cos, sin = F.cos(2), (lambda i: F.cos(k - 2 * i))
    size = len(position)
    along, cross = [Fraction(0)] * size, [Fraction(0)] * size
    scale = Fraction(3, 2) if triangular else Fraction(1, 2)
    along[position[(0, 1, 0)]], along[position[(k, 1, 0)]] = scale, -scale
    weights: dict = {}
    vertex, edges = (0, 0, 0), [(i, 1, 0) for i in range(k + 1)]
    if k == 1:
        weights = {vertex: -6, edges[0]: 3, edges[1]: 3}
    elif triangular and k == 2:
        weights = {vertex: -3, edges[1]: 3}
    elif triangular and k == 3:
        root3 = 2 * F.cos(1)  # 2 cos(pi/6)
        weights = {vertex: -root3, edges[0]: -root3 / 2, edges[3]: -root3 / 2, edges[1]: root3, edges[2]: root3}
    elif triangular:
        weights = {edges[0]: -3 * sin(1), edges[k]: -3 * sin(1)}
        weights.update({edges[i]: -6 * (cos - 1) * sin(i) for i in range(1, k)})
    elif k == 2:
        weights = {vertex: Fraction(-4, 6), edges[0]: Fraction(-1, 6), edges[1]: Fraction(4, 6),
                   edges[2]: Fraction(-1, 6), (0, 1, 1): Fraction(1, 6), (1, 1, 1): Fraction(1, 6)}
    else:
        denominator = k * (3 + cos)
        R = (1 + cos) / sin(1)
        weights = {vertex: 4 * R * (cos - 1) / denominator, edges[0]: -R * (1 + 2 * cos) / denominator,
                   edges[k]: -R * (1 + 2 * cos) / denominator}
        weights.update({edges[i]: 4 * sin(i) / denominator for i in range(1, k)})
        weights.update({(i, 1, 1): (sin(i) + sin(i + 1)) / denominator for i in range(k)})
    for coordinate, w in weights.items():
        cross[position[coordinate]] = _simplified(w)
    return along, cross


def _simplified(x):
    """Rational field elements as Fractions."""
    if isinstance(x, FieldElement) and x.is_rational():
        return x.as_fraction()
    return Fraction(x) if isinstance(x, int) else x


def _exact_crease_cross(disk, members, tangent, cross: float):
    """The exact cross eigenvector for the float eigenvalue ``cross`` (of the two top ones, the one that
    is not the crease's 1/2, or 1/2 itself where both are), or None; it must not be a multiple of the
    crease tangent."""
    found = crease_cross_eigenvector(disk, members, float(cross))
    if found is None:
        return None
    u = found[1]
    ratio = next(u[i] / t for i, t in enumerate(tangent) if t)
    if all(u[i] == ratio * t for i, t in enumerate(tangent)):
        return None  # a multiple of the crease tangent
    return found
