"""Tessellations as Wavefront OBJ with a normal per triangle corner (``f v//vn``).

One ``v`` line per global point (so the triangles stay a watertight mesh for a
closed cage), one ``vn`` line per side (:meth:`subdiv_jax.Surface.side_normals`)
and each corner names both: on an infinitely sharp crease the two sides'
triangles share the vertex but not the normal, and renderers show the crease sharp.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from jaxtyping import ArrayLike, Float, Int

__all__ = ["write_obj", "write_surface_obj"]


def write_obj(path: str | Path, points: Float[ArrayLike, "points 3"], triangles: Int[ArrayLike, "T 3"],
              normals: Float[ArrayLike, "sides 3"], normal_triangles: Int[ArrayLike, "T 3"]) -> None:
    """Write ``v`` (points), ``vn`` (normals) and ``f a//na b//nb c//nc`` lines, 1-based, floats
    round-tripping (``%.17g``). A normal that does not exist (NaN: on a face without area) gets no
    ``vn`` line, and a triangle that names one names no normals (``f a b c``)."""
    points, normals = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    triangles, normal_triangles = np.asarray(triangles, np.int64), np.asarray(normal_triangles, np.int64)
    if triangles.shape != normal_triangles.shape or triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles and normal_triangles must both be (T, 3), got {triangles.shape} and "
                         f"{normal_triangles.shape}")
    lines = ["# written by subdiv-jax tessellate: one v per limit point, one vn per side"]
    lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in points]
    finite = np.isfinite(normals).all(axis=1)
    lines += [f"vn {x:.17g} {y:.17g} {z:.17g}" for x, y, z in normals[finite]]
    number = np.cumsum(finite)  # 1-based vn numbers of the finite normals
    corners = np.stack([triangles + 1, number[normal_triangles]], axis=-1).reshape(len(triangles), 6)
    named = finite[normal_triangles].all(axis=1)
    lines += ["f {}//{} {}//{} {}//{}".format(*row) if ok else "f {} {} {}".format(*row[::2])
              for row, ok in zip(corners.tolist(), named.tolist())]
    Path(path).write_text("\n".join(lines) + "\n")


def write_surface_obj(path: str | Path, surface, control: Float[ArrayLike, "V 3"]) -> None:
    """:func:`write_obj` of a :class:`~subdiv_jax.Surface` at control points: its points, triangles,
    side normals and normal triangles."""
    write_obj(path, surface.points(control), surface.triangles, surface.side_normals(control),
              surface.normal_triangles)
