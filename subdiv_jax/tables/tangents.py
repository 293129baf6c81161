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
a dart, a crease or a corner sector) the tangent plane of that side is
spanned likewise by the left eigenvectors of the sector's own matrix for
its two largest eigenvalues below 1 (:func:`sector_tangent_masks`): for a
crease they are the crease curve's tangent (eigenvalue 1/2, integers) and
the sector's cross tangent (exact, :func:`exact_crease_tangent_masks`, in
``Q(cos 2 pi/4k)`` or its quadratic extension, correctly rounded), for a
corner the two sharp rays' end tangents (integers); a dart's are a float64
orthonormal basis of the plane (no rotation symmetry, eigenvalues in fields
not built here).
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np

from subdiv_jax.exact.extraordinary import SectorKind, ev_disk
from subdiv_jax.exact.subdominant import crease_cross_eigenvector, subdominant_eigenvectors
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.tables.rounding import round_weight

__all__ = ["ev_tangent_masks", "exact_crease_tangent_masks", "exact_ev_tangent_masks", "sector_tangent_masks"]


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
    :func:`sector_tangent_masks` with each weight's exact value, where the weight is exact (a field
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
    found = sector_tangent_masks(scheme, kind, faces)
    if found is None:
        return None
    rows = [tuple(map(Fraction, row)) for row in found[1]]  # a corner's integers, a dart's floats
    if kind is SectorKind.CREASE:
        cross = _crease_cross(scheme, faces)
        if cross is not None:
            rows[1] = tuple(cross[2])
    return found[0], tuple(rows)


def sector_tangent_masks(scheme: SchemeLike, kind: SectorKind | str, faces: int
                         ) -> tuple[tuple[tuple[int, int, int], ...], np.ndarray] | None:
    """``(coordinates, masks)`` at the centre of a dart, crease or corner sector of ``faces`` faces, as
    :func:`ev_tangent_masks`: two rows (2, m) over the sector disk's vertices spanning the left
    eigenvectors of its one-step matrix S for the two largest eigenvalues ``|lambda| < 1``.

    The span is the side's tangent plane when it contains the sharp rays' tangents (the crease
    curve's ``e_k - e_0`` over the rays' first vertices, a corner's ``e_0 - c`` and ``e_k - c``,
    each a left eigenvector of eigenvalue 1/2); None where it does not, or where the eigenvalues
    do not single out a plane (complex, or a tie with the third). The rows are then exact where the
    plane allows: a corner's are its two ray tangents (integers), a crease's first is the crease
    tangent (integers) and its second the cross tangent, the exact left eigenvector of
    :func:`exact_crease_tangent_masks` correctly rounded (where its eigenvalue is not found exactly,
    the unit vector orthogonal to the crease tangent in the float plane); a dart's are an
    orthonormal basis of the plane.
    """
    kind = SectorKind(kind)
    if kind not in (SectorKind.DART, SectorKind.CREASE, SectorKind.CORNER):
        raise ValueError(f"sector tangent masks are for dart, crease and corner sectors, got {kind.value}")
    return _sector_tangent_masks(surface_scheme(scheme), kind, faces)


@lru_cache(maxsize=64)
def _sector_tangent_masks(scheme: SurfaceScheme, kind: SectorKind, faces: int):
    disk = ev_disk(scheme, faces, kind=kind)
    members = _sector_members(disk)
    position = {v: i for i, v in enumerate(members)}
    matrix = _float_step(disk, members)
    eigenvalues, vectors = np.linalg.eig(matrix.T)  # left eigenvectors of S
    below = np.flatnonzero(np.abs(eigenvalues) < 1 - 1e-9)
    order = below[np.argsort(-np.abs(eigenvalues[below]), kind="stable")]
    if len(order) < 3 or np.abs(eigenvalues[order[:2]].imag).max() > 1e-9:
        return None
    magnitudes = np.abs(eigenvalues[order])
    if magnitudes[1] - magnitudes[2] < 1e-6:
        return None
    basis, singular, _ = np.linalg.svd(vectors[:, order[:2]].real, full_matrices=False)
    if singular[1] < 1e-9 * singular[0]:
        return None
    masks = basis[:, :2].T
    # Each eigenvector's residual, in the plane's own basis.
    for k in order[:2]:
        vector = vectors[:, k].real / np.linalg.norm(vectors[:, k].real)
        if np.abs(vector @ matrix - eigenvalues[k].real * vector).max() > 1e-9:
            return None
    rays = {SectorKind.DART: [], SectorKind.CREASE: [((faces, 1, 0), 1), ((0, 1, 0), -1)],
            SectorKind.CORNER: [((0, 1, 0), 1), ((0, 0, 0), -1), ((faces, 1, 0), 1), ((0, 0, 0), -1)]}[kind]
    tangents = []
    for start in range(0, len(rays), 2):
        tangent = np.zeros(len(members))
        for coordinate, sign in rays[start:start + 2]:
            tangent[position[disk.index[coordinate]]] += sign
        if np.abs(tangent - (tangent @ masks.T) @ masks).max() > 1e-9 * np.abs(tangent).max():
            return None  # the rays leave the plane: no tangent plane from these eigenvectors
        tangents.append(tangent)
    if kind is SectorKind.CORNER:
        masks = np.stack(tangents)
    elif kind is SectorKind.CREASE:
        exact = _exact_crease_cross(disk, members, tangents[0], eigenvalues[order[:2]].real)
        if exact is not None:
            masks = np.stack([tangents[0], [round_weight(x) for x in exact[1]]])
        else:
            along = tangents[0] / np.linalg.norm(tangents[0])
            cross = masks[np.argmin(np.abs(masks @ along))]
            cross = cross - (cross @ along) * along
            masks = np.stack([tangents[0], cross / np.linalg.norm(cross)])
    return tuple(disk.coordinates[v] for v in members), masks


def exact_crease_tangent_masks(scheme: SchemeLike, faces: int):
    """``(coordinates, lambda, u)``: the cross tangent of a crease sector of ``faces`` faces exactly.

    ``u S = lambda u`` (:func:`subdiv_jax.exact.subdominant.crease_cross_eigenvector`), u symmetric
    under the sector's reflection and 1 on its first nonzero entry; it is the second row of
    :func:`sector_tangent_masks` (rounded) where that has a tangent plane. None where it has none or
    lambda lies in a field not built here.
    """
    scheme = surface_scheme(scheme)
    if _sector_tangent_masks(scheme, SectorKind.CREASE, faces) is None:
        return None
    found = _crease_cross(scheme, faces)
    return None if found is None else (tuple(found[0]), found[1], found[2])


@lru_cache(maxsize=64)
def _crease_cross(scheme: SurfaceScheme, faces: int):
    disk = ev_disk(scheme, faces, kind=SectorKind.CREASE)
    members = _sector_members(disk)
    matrix = _float_step(disk, members)
    eigenvalues = np.linalg.eigvals(matrix)
    below = eigenvalues[np.abs(eigenvalues) < 1 - 1e-9]
    top = below[np.argsort(-np.abs(below), kind="stable")][:2].real
    tangent = np.zeros(len(members))
    position = {v: i for i, v in enumerate(members)}
    tangent[position[disk.index[(faces, 1, 0)]]], tangent[position[disk.index[(0, 1, 0)]]] = 1, -1
    exact = _exact_crease_cross(disk, members, tangent, top)
    return None if exact is None else ([disk.coordinates[v] for v in members], exact[0], exact[1])


def _exact_crease_cross(disk, members, tangent: np.ndarray, top: np.ndarray):
    """The exact cross eigenvector for the one of the two top eigenvalues that is not the crease's 1/2
    (1/2 itself where both are), or None; it must not be a multiple of the crease tangent."""
    cross = top[0] if abs(top[1] - 0.5) < 1e-9 else top[1]
    found = crease_cross_eigenvector(disk, members, float(cross))
    if found is None:
        return None
    u = found[1]
    ends = [i for i, x in enumerate(tangent) if x]
    if all(not u[i] for i in range(len(u)) if i not in ends) and not (u[ends[0]] + u[ends[1]]):
        return None  # a multiple of the crease tangent (antisymmetric on its two ends, 0 elsewhere)
    return found
