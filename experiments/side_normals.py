"""A picture of per-side normals on an infinitely sharp crease, for docs/src/sharp.md.

Run from the repository root:

    python experiments/side_normals.py            # docs/src/images/sharp_side_normals.png

Catmull-Clark at n = 8 on OpenSubdiv's cube with the four edges of its top
face infinitely sharp, Gouraud-shaded (normals interpolated across each
triangle, as a renderer does) twice: left with one normal per point
(``Surface.normals``: a crease point takes one side's normal, so the rim
looks rounded on the other side), right with a normal per side
(``Surface.side_normals`` indexed by ``Surface.normal_triangles``, OBJ's
``f v//vn``): the rim is sharp. Same points, same triangles.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # an experiment script, not library code

import numpy as np  # noqa: E402

from subdiv_jax import Surface, load_cage, sharp_features  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHAPES = ROOT.parent / "shared" / "data" / "opensubdiv" / "shapes"
IMAGES = ROOT / "docs" / "src" / "images"


def _view(points: np.ndarray) -> np.ndarray:
    """Points in a camera frame looking down at the cube from the front right (z towards the viewer)."""
    yaw, pitch = np.radians(35), np.radians(30)
    turn = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    tilt = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    return points @ (tilt @ turn).T


def _shade(axes, points, triangles, normals, normal_triangles, title):
    """Lambert shading per corner, Gouraud-interpolated; back faces culled, painted back to front."""
    light = np.array([-0.3, 0.45, 0.85])  # in the camera frame: from the viewer, up left
    light /= np.linalg.norm(light)
    view, turned = _view(points), _view(normals)
    a, b, c = (view[triangles[:, k]] for k in range(3))
    front = np.cross(b - a, c - a)[:, 2] > 0
    order = np.flatnonzero(front)[np.argsort((a + b + c)[front, 2] / 3)]
    corners = view[triangles[order]].reshape(-1, 3)
    intensity = np.clip(turned[normal_triangles[order]].reshape(-1, 3) @ light, 0, 1)
    axes.tripcolor(corners[:, 0], corners[:, 1], np.arange(len(corners)).reshape(-1, 3), 0.15 + 0.85 * intensity,
                   shading="gouraud", cmap="gray", vmin=0, vmax=1.15)
    axes.set_aspect("equal")
    axes.set_axis_off()
    axes.set_title(title, fontsize=9)


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=IMAGES / "sharp_side_normals.png")
    args = parser.parse_args()
    base = load_cage(SHAPES / "catmark_cube.obj")
    top = max(base.faces, key=lambda face: base.vertices[list(face), 1].mean())
    edges = [(top[k], top[(k + 1) % len(top)]) for k in range(len(top))]
    cage = base.with_features(sharp_features(edges, 10))
    surface = Surface(cage, "catmull-clark", 8, progress=False)
    points = np.asarray(surface.points(cage.vertices))
    figure, (left, right) = plt.subplots(1, 2, figsize=(8, 4), dpi=120)
    _shade(left, points, surface.triangles, np.asarray(surface.normals(cage.vertices)), surface.triangles,
           "a normal per point (Surface.normals)")
    _shade(right, points, surface.triangles, np.asarray(surface.side_normals(cage.vertices)),
           surface.normal_triangles, "a normal per side (side_normals, f v//vn)")
    figure.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
