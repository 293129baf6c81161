"""The home page's picture: Spot's control cage, its exact Catmull-Clark limit surface, and a fit.

    python experiments/docs_pictures.py            # writes docs/src/images/spot_main_job.png

Panels: the shipped cage (`subdiv_jax.example_path("spot")`), its exact limit
surface at n = 4, a rough copy of the cage (scaled by 1.10, 0.92, 1.05 about
its centre, plus noise of 1% of the diagonal), and that copy fitted back to
samples of the original limit surface (`subdiv_jax.fit`, n = 1 then 2),
coloured by the distance to the original surface.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _render import fit_axes  # noqa: E402

IMAGES = Path(__file__).resolve().parents[1] / "docs" / "src" / "images"
LIGHT = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])


def _shaded(rgba: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Lambert shading of (T, 4) colours by the (T, 3, 3) triangles' normals (two-sided)."""
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-30
    out = rgba.copy()
    out[:, :3] *= (0.35 + 0.65 * np.abs(normal @ LIGHT))[:, None]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, default=IMAGES / "spot_main_job.png")
    args = parser.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    import subdiv_jax as sj
    from subdiv_jax.fitting import point_mesh_distance

    cage = sj.load_cage(sj.example_path("spot"))
    surface = sj.Surface(cage, "catmull-clark", 4, progress=False)
    exact = np.asarray(surface.points(cage.vertices))
    triangles = np.asarray(surface.triangles)
    diagonal = float(np.linalg.norm(np.ptp(exact, axis=0)))

    rng = np.random.default_rng(0)
    centre = cage.vertices.mean(axis=0)
    rough = (cage.vertices - centre) * np.array([1.10, 0.92, 1.05]) + centre
    rough = rough + rng.normal(scale=0.01 * diagonal, size=rough.shape)
    start = time.perf_counter()
    result = sj.fit(sj.Cage.from_arrays(rough, cage.faces), "catmull-clark", exact, levels=(1, 2), progress=False)
    print(result.report.summary(), f"({time.perf_counter() - start:.0f} s)")

    def distance(control) -> tuple[np.ndarray, np.ndarray]:
        points = np.asarray(surface.points(np.asarray(control)))
        return points, point_mesh_distance(points, exact, triangles) / diagonal * 100

    before, before_distance = distance(rough)
    after, after_distance = distance(result.control)
    grey = np.tile([0.78, 0.80, 0.86, 1.0], (len(triangles), 1))
    panels = [
        ("control cage: 188 vertices, 180 faces\n(quads, triangles, pentagons)", None, None),
        ("its exact Catmull-Clark limit surface\n(n = 4: every point exact, watertight)", exact, grey),
        (f"a rough copy of the cage\nmax distance {before_distance.max():.1f}% of the diagonal", before,
         before_distance),
        (f"fitted back with sj.fit (n = 1, 2)\nmax distance {after_distance.max():.2f}%", after,
         after_distance),
    ]
    view = [2, 0, 1]  # Spot's y is up
    fig = plt.figure(figsize=(12, 3.6))
    for k, (title, points, colour) in enumerate(panels):
        ax = fig.add_subplot(1, 4, k + 1, projection="3d")
        if points is None:
            polygons = [cage.vertices[list(face)][:, view] for face in cage.faces]
            ax.add_collection3d(Poly3DCollection(polygons, facecolors=(0.93, 0.93, 0.96, 1.0), edgecolors=(0.55, 0.1, 0.1),
                                                 linewidths=0.6))
        else:
            corners = points[:, view][triangles]
            if colour.ndim == 1:  # a distance per point: 0 (dark) .. 1% (yellow)
                colour = plt.cm.viridis(np.clip(colour[triangles].mean(axis=1), 0, 1))
            ax.add_collection3d(Poly3DCollection(corners, facecolors=_shaded(colour, corners), linewidths=0))
        fit_axes(ax, cage.vertices[:, view])  # one scale for all panels: the cage encloses its surfaces
        ax.view_init(elev=15, azim=-60)
        ax.set_box_aspect((1, 1, 1), zoom=1.5)
        ax.set_title(title, fontsize=8.5)
    fig.text(0.5, 0.03, "colour: distance to the exact surface, 0 (dark) .. 1% (yellow) of the diagonal",
             ha="center", fontsize=7.5)
    fig.subplots_adjust(left=0, right=1, bottom=0.02, top=0.86, wspace=0)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=85)
    plt.close(fig)
    print(f"wrote {args.output} ({args.output.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
