"""Limit tangent masks at an extraordinary vertex (float64 eigenvectors of the exact local matrix).

At an EV the face parameterisation has no derivative, but the limit surface
has a tangent plane: it is spanned by ``l_1 . P`` and ``l_2 . P`` where
``l_1, l_2`` span the left eigenspace of the local subdivision matrix S for
its subdominant eigenvalue (a double one for Loop, Catmull-Clark and the
interpolatory schemes). The eigenvalue is generally not in Q(cos 2 pi/K)
(Catmull-Clark's involves a square root), so these masks are the one float
table of the library: float64 eigenvectors of the exact S, checked by their
residual.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from subdiv_jax.exact.extraordinary import ev_disk
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme

__all__ = ["ev_tangent_masks"]


def _closed_neighbourhood(step) -> list[int]:
    """The smallest set of disk vertices containing the EV that S maps into itself."""
    closed = {0}
    while True:
        grown = closed | {u for v in closed for u in step[v]}
        if grown == closed:
            return sorted(closed)
        closed = grown


def ev_tangent_masks(scheme: SchemeLike, valence: int) -> tuple[tuple[tuple[int, int, int], ...], np.ndarray] | None:
    """``(coordinates, masks)``: two rows (2, m) over disk vertices whose products with P span the tangent plane.

    None when the subdominant eigenvalue is not a double real one (no tangent plane from it).
    """
    return _ev_tangent_masks(surface_scheme(scheme), valence)


@lru_cache(maxsize=64)
def _ev_tangent_masks(scheme: SurfaceScheme, valence: int):
    disk = ev_disk(scheme, valence)
    members = _closed_neighbourhood(disk.step)
    position = {v: i for i, v in enumerate(members)}
    matrix = np.zeros((len(members), len(members)))
    for v in members:
        for u, w in disk.step[v].items():
            matrix[position[v], position[u]] = float(w.to_float()) if hasattr(w, "to_float") else float(w)
    eigenvalues, vectors = np.linalg.eig(matrix.T)  # left eigenvectors of S
    order = np.argsort(-np.abs(eigenvalues))
    magnitudes = np.abs(eigenvalues[order])
    if len(order) < 4 or abs(magnitudes[1] - magnitudes[2]) > 1e-9 or magnitudes[2] - magnitudes[3] < 1e-6:
        return None
    subdominant = eigenvalues[order[1]]
    if abs(subdominant.imag) > 1e-9 or abs(eigenvalues[order[2]] - subdominant) > 1e-9:
        return None
    space = np.concatenate([vectors[:, order[1:3]].real, vectors[:, order[1:3]].imag], axis=1)
    basis, singular, _ = np.linalg.svd(space, full_matrices=False)
    masks = basis[:, :2].T
    residual = np.abs(masks @ matrix - subdominant.real * masks).max()
    if singular[1] < 1e-9 * singular[0] or residual > 1e-9:
        return None
    return tuple(disk.coordinates[v] for v in members), masks
