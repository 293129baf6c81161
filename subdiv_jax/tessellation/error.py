"""How far a tessellation is from the limit surface, measured with exact samples.

Each triangle of a patch is a triangle of the patch's parameter domain, so a
point (u, v) of the patch has a linear interpolant on the tessellation. The
*interpolation error* at (u, v) is the distance between the exact limit point
P(u, v) and that interpolant; over the exact samples of a finer uniform
surface it bounds the distance from those samples to the tessellation.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import ArrayLike, Float

from subdiv_jax.evaluation.surface import Surface

__all__ = ["interpolation_error"]


def interpolation_error(
    surface: Surface, reference: Surface, control: Float[ArrayLike, "V d"]
) -> Float[np.ndarray, " patches"]:
    """Per patch, the largest interpolation error of ``surface`` at the exact samples of ``reference``.

    Both surfaces must come from the same cage and scheme (the reference is
    typically uniform and finer). Returns one value per patch.
    """
    mine, theirs = surface.layout, reference.layout
    if (mine.scheme, len(mine.patch_face)) != (theirs.scheme, len(theirs.patch_face)) or not (
        np.array_equal(mine.patch_face, theirs.patch_face) and np.array_equal(mine.patch_subface, theirs.patch_subface)
    ):
        raise ValueError("surface and reference must be built from the same cage and scheme")
    points = np.asarray(surface.points(control), dtype=np.float64)
    exact = np.asarray(reference.sample_values(control), dtype=np.float64)
    uv = mine.sample_ij / mine.sample_n[:, None]
    # The parameters of every (patch, global point) pair, to place each triangle in its patch's domain.
    where = {(int(p), int(q)): uv[s] for s, (p, q) in enumerate(zip(mine.sample_patch, mine.sample_point))}
    ref_uv = theirs.sample_ij / theirs.sample_n[:, None]
    error = np.zeros(len(mine.patch_face))
    for p in range(len(mine.patch_face)):
        triangles = mine.triangles[mine.triangle_patch == p]
        corners = np.array([[where[(p, int(q))] for q in t] for t in triangles])  # (T, 3, 2)
        samples = np.flatnonzero(theirs.sample_patch == p)
        x = ref_uv[samples]
        a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        d = x[:, None, :] - a[None]
        beta = (d[..., 0] * (c[:, 1] - a[:, 1]) - d[..., 1] * (c[:, 0] - a[:, 0])) / det
        gamma = ((b[:, 0] - a[:, 0]) * d[..., 1] - (b[:, 1] - a[:, 1]) * d[..., 0]) / det
        alpha = 1 - beta - gamma
        weights = np.stack([alpha, beta, gamma], axis=-1)  # (S, T, 3)
        inside = (weights >= -1e-12).all(-1)
        if not inside.any(axis=1).all():
            raise RuntimeError(f"patch {p}: a reference sample lies in no triangle (the patch is not covered)")
        t = inside.argmax(axis=1)
        w = weights[np.arange(len(samples)), t]
        interpolant = np.einsum("sk,skd->sd", w, points[triangles[t]])
        error[p] = np.linalg.norm(interpolant - exact[samples], axis=-1).max()
    return error
