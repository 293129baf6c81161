"""Pictures of sharp features on exact limit surfaces, for docs/src/sharp.md.

Run from the repository root:

    python experiments/sharp_features.py            # figures into docs/src/images/
    python experiments/sharp_features.py --figures triangles-valence2   # one of them

* ``sharp_semisharp.png``: Catmull-Clark on OpenSubdiv's cube with the four
  edges of its top face tagged at sharpness 0, 1/2, 1, 2 and 3 (exact
  rationals), side by side; sharpness s keeps the crease for about s levels.
* ``sharp_shapes.png``: OpenSubdiv regression shapes with creases, corners,
  holes and boundaries, each with its cage drawn over it: the two boundary
  interpolation options on one cage, a creased cube, corners, a hole, and a
  Loop cube with creases.
* ``sharp_triangles_valence2.png``: ``catmark_smoothtris1`` with its smooth
  triangles (TRI_SUB_SMOOTH) and with Catmull-Clark's own weights on
  triangles, and ``catmark_val2_interior`` (interior vertices of two faces).
* ``sharp_interpolatory.png``: open cages with the interpolatory schemes'
  own boundary rules beside the approximating schemes' (Butterfly beside
  Loop, Kobbelt beside Catmull-Clark; features dropped): the surfaces pass
  through every cage vertex, and their boundaries are four-point curves.

    python experiments/sharp_features.py --figures interpolatory   # that one only

Every surface is ``subdiv_jax.Surface(cage, scheme, n)`` at n = 8 (exact
tables), float64.
"""

from __future__ import annotations

import argparse
from fractions import Fraction
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # an experiment script, not library code

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _render import fit_axes  # noqa: E402
from subdiv_jax import Surface, load_cage  # noqa: E402
from subdiv_jax.rules.sharpness import BoundaryInterpolation, SharpFeatures, SubdivisionOptions  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHAPES = ROOT.parent / "shared" / "data" / "opensubdiv" / "shapes"
IMAGES = ROOT / "docs" / "src" / "images"
SEMI_SHARP = (Fraction(0), Fraction(1, 2), Fraction(1), Fraction(2), Fraction(3))


def _view_of_holes(cage) -> tuple[float, float]:
    """(elevation, azimuth) looking at the cage's holes from outside (the default view without holes)."""
    if not cage.features.holes:
        return 25.0, -55.0
    centre = cage.vertices.mean(axis=0)
    towards = np.mean([cage.vertices[list(cage.faces[f])].mean(axis=0) for f in cage.features.holes], axis=0) - centre
    towards = towards / np.linalg.norm(towards)
    return float(np.degrees(np.arcsin(towards[2]))) + 10.0, float(np.degrees(np.arctan2(towards[1], towards[0]))) + 20.0


def _draw(ax, cage, surface: Surface, title: str) -> None:
    """The limit surface, shaded by its normals, and the cage's edges over it."""
    from matplotlib import colors
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    points, normals = (np.asarray(x) for x in surface.points_and_normals(jnp.asarray(cage.vertices)))
    triangles = surface.triangles
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    facing = np.nan_to_num(normals[triangles].mean(axis=1)) @ light
    shade = 0.35 + 0.65 * np.clip(np.abs(facing), 0, 1)
    colours = colors.to_rgba_array(["#8fb3d9"] * len(triangles))
    colours[:, :3] *= shade[:, None]
    ax.add_collection3d(Poly3DCollection(points[triangles], facecolors=colours, edgecolors=colours, linewidths=0.2))
    edges = [(cage.vertices[a], cage.vertices[b]) for a, b in cage.mesh.edges]
    ax.add_collection3d(Line3DCollection(edges, colors="#c0392b", linewidths=0.6))
    sharp = [(cage.vertices[a], cage.vertices[b]) for a, b in cage.features.edges]
    if sharp:
        ax.add_collection3d(Line3DCollection(sharp, colors="#111111", linewidths=1.6))
    fit_axes(ax, cage.vertices)
    ax.view_init(*_view_of_holes(cage))
    ax.set_box_aspect((1, 1, 1), zoom=1.25)
    ax.set_title(title, fontsize=8)


def semisharp_figure(n: int, path: Path) -> None:
    import matplotlib.pyplot as plt

    cube = load_cage(SHAPES / "catmark_cube.obj")
    top = max(range(len(cube.faces)), key=lambda f: cube.vertices[list(cube.faces[f]), 2].mean())
    face = cube.faces[top]
    fig = plt.figure(figsize=(12, 2.9))
    for k, s in enumerate(SEMI_SHARP):
        edges = {(face[c], face[(c + 1) % 4]): s for c in range(4)}
        cage = cube.with_features(SharpFeatures(edges=edges))
        surface = Surface(cage, "catmull-clark", n, progress=False)
        _draw(fig.add_subplot(1, len(SEMI_SHARP), k + 1, projection="3d"), cage, surface, f"top edges s = {s}")
    fig.suptitle("Catmull-Clark, semi-sharp creases on the top face (black: tagged edges)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def shapes_figure(n: int, path: Path) -> None:
    import matplotlib.pyplot as plt

    edge_only = load_cage(SHAPES / "catmark_edgeonly.obj")
    edge_and_corner = edge_only.with_features(SharpFeatures(
        edges=edge_only.features.edges, vertices=edge_only.features.vertices, holes=edge_only.features.holes,
        options=SubdivisionOptions(boundary=BoundaryInterpolation.EDGE_AND_CORNER)))
    panels = [
        (edge_only, "catmull-clark", "open, boundary: edge only"),
        (edge_and_corner, "catmull-clark", "open, boundary: edge and corner"),
        (load_cage(SHAPES / "catmark_cube_creases1.obj"), "catmull-clark", "catmark_cube_creases1"),
        (load_cage(SHAPES / "catmark_cube_corner4.obj"), "catmull-clark", "catmark_cube_corner4: corners"),
        (load_cage(SHAPES / "catmark_hole_test1.obj"), "catmull-clark", "catmark_hole_test1: a hole"),
        (load_cage(SHAPES / "loop_cube_creases1.obj"), "loop", "loop_cube_creases1"),
    ]
    fig = plt.figure(figsize=(12, 6))
    for k, (cage, scheme, title) in enumerate(panels):
        surface = Surface(cage, scheme, n, progress=False)
        _draw(fig.add_subplot(2, 3, k + 1, projection="3d"), cage, surface, f"{title} ({scheme})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def triangles_valence2_figure(n: int, path: Path) -> None:
    import matplotlib.pyplot as plt

    tris = load_cage(SHAPES / "catmark_smoothtris1.obj")
    panels = [(tris, "catmark_smoothtris1: smooth triangles", (25.0, -55.0)),
              (tris.without_features(), "catmark_smoothtris1: Catmark triangles", (25.0, -55.0)),
              (load_cage(SHAPES / "catmark_val2_interior.obj"), "catmark_val2_interior", (-40.0, -70.0))]
    fig = plt.figure(figsize=(12, 4))
    for k, (cage, title, view) in enumerate(panels):
        surface = Surface(cage, "catmull-clark", n, progress=False)
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        _draw(ax, cage, surface, f"{title} (catmull-clark)")
        ax.view_init(*view)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def interpolatory_figure(n: int, path: Path) -> None:
    import matplotlib.pyplot as plt

    triangles = load_cage(SHAPES / "loop_xord_boundary.obj").without_features()
    quads = load_cage(SHAPES / "catmark_xord_boundary.obj").without_features()
    saddle = load_cage(SHAPES / "loop_saddle_edgeonly.obj").without_features()
    panels = [(triangles, "loop", "loop_xord_boundary"), (triangles, "butterfly", "loop_xord_boundary"),
              (saddle, "butterfly", "loop_saddle_edgeonly"), (quads, "catmull-clark", "catmark_xord_boundary"),
              (quads, "kobbelt", "catmark_xord_boundary"), (load_cage(SHAPES / "catmark_edgeonly.obj").without_features(),
                                                            "kobbelt", "catmark_edgeonly")]
    fig = plt.figure(figsize=(12, 6))
    for k, (cage, scheme, title) in enumerate(panels):
        surface = Surface(cage, scheme, n, progress=False)
        _draw(fig.add_subplot(2, 3, k + 1, projection="3d"), cage, surface, f"{title} ({scheme})")
    fig.suptitle("Open cages: Loop / Butterfly, Catmull-Clark / Kobbelt (features dropped)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


FIGURES = {"semisharp": (semisharp_figure, "sharp_semisharp.png"), "shapes": (shapes_figure, "sharp_shapes.png"),
           "triangles-valence2": (triangles_valence2_figure, "sharp_triangles_valence2.png"),
           "interpolatory": (interpolatory_figure, "sharp_interpolatory.png")}


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=8)
    parser.add_argument("--images", default=str(IMAGES))
    parser.add_argument("--figures", nargs="+", choices=sorted(FIGURES), default=list(FIGURES))
    args = parser.parse_args()
    images = Path(args.images)
    images.mkdir(parents=True, exist_ok=True)
    for name in args.figures:
        draw, file = FIGURES[name]
        draw(args.n, images / file)
        print(f"wrote {images / file}")


if __name__ == "__main__":
    main()
