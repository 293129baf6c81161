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

    python experiments/side_normals.py --opensubdiv   # needs g++ and libosd-dev

compares the normals at the masked sector centres and EVs with one side (boundary vertices, smooth
EVs) with OpenSubdiv's ``PrimvarRefiner::Limit`` tangents (Sdc's closed-form limit masks; the peer
``experiments/opensubdiv/limit_tangents.cpp``), and where they differ, which one the surface's own
patch normals converge to: the largest angle of the patch normals at the centre's neighbouring
samples (at 1/n) to each, for n = 4, 16, 64.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # an experiment script, not library code

import numpy as np  # noqa: E402

from subdiv_jax import Surface, load_cage, sharp_features  # noqa: E402
from subdiv_jax.exact.refinement import sharpened_features  # noqa: E402
from subdiv_jax.rules.surfaces import surface_scheme  # noqa: E402
from subdiv_jax.topology.patches import _corner  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHAPES = ROOT.parent / "shared" / "data" / "opensubdiv" / "shapes"
IMAGES = ROOT / "docs" / "src" / "images"
# Open regression shapes whose boundary vertices are crease and corner sectors of several sizes, and EVs.
COMPARED = ("catmark_tent", "catmark_xord_boundary", "catmark_pole8", "loop_xord_boundary", "loop_xord_interior")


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


def _one_sided_masked(surface: Surface, cage) -> dict[int, int]:
    """Cage vertex -> its point, for the points whose normal comes from tangent masks and that have one side."""
    layout = surface.layout
    lattice = surface_scheme(layout.scheme).lattice
    rows = [] if layout.tangent_rows is None else layout.undefined[layout.tangent_rows]
    one_sided = np.bincount(surface.side_points) == 1
    found = {}
    for s, (p, (i, j), n) in enumerate(zip(layout.sample_patch, layout.sample_ij, layout.sample_n)):
        corners = lattice.corners(int(n))
        point = int(layout.sample_point[s])
        if layout.patch_subface[p] < 0 and (int(i), int(j)) in corners and point in rows and one_sided[point]:
            found[cage.faces[layout.patch_face[p]][corners.index((int(i), int(j)))]] = point
    return found


def _spread(surface: Surface, control, point: int, normal: np.ndarray) -> float:
    """Largest angle (degrees) of the patch normals at the point's neighbouring samples to ``normal``."""
    layout = surface.layout
    du, dv = (np.asarray(x) for x in surface.sample_derivatives(control))
    angles = []
    for t in np.flatnonzero((surface.triangles == point).any(axis=1)):
        for q in surface.triangles[t]:
            s = np.flatnonzero((layout.sample_patch == layout.triangle_patch[t]) & (layout.sample_point == q))[0]
            if q != point and not layout.sample_undefined[s]:
                cross = np.cross(du[s], dv[s])
                angles.append(np.degrees(np.arccos(min(1.0, abs(cross @ normal) / np.linalg.norm(cross)))))
    return max(angles)


def compare_opensubdiv(folder: Path) -> None:
    """Print, per shape, how many one-sided masked normals agree with OpenSubdiv's, and the others' convergence."""
    import subprocess

    from _opensubdiv import opensubdiv_binary
    from opensubdiv_shapes import parse_shape, write_shape

    binary = opensubdiv_binary("limit_tangents", folder)
    if binary is None:
        return
    print("| shape | vertex | sector | angle ours / OSD, deg | patch normals' spread to ours (n = 4, 16, 64) "
          "| to OSD's |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in COMPARED:
        write_shape(parse_shape(SHAPES / f"{name}.obj"), folder / "shape.txt")
        subprocess.run([str(binary), str(folder / "shape.txt"), str(folder / "tangents.bin")], check=True)
        osd = np.fromfile(folder / "tangents.bin").reshape(-1, 3, 3)
        cage = load_cage(SHAPES / f"{name}.obj")
        scheme = "loop" if name.startswith("loop") else "catmull-clark"
        features = sharpened_features(cage.mesh, scheme, cage.features)
        surfaces = {n: Surface(cage, scheme, n, progress=False) for n in (4, 16, 64)}
        points = np.asarray(surfaces[4].points(cage.vertices))
        normals = np.asarray(surfaces[4].normals(cage.vertices))
        agree = 0
        for vertex, point in sorted(_one_sided_masked(surfaces[4], cage).items()):
            match = np.argmin(np.linalg.norm(osd[:, 0] - points[point], axis=1))
            theirs = np.cross(osd[match, 1], osd[match, 2])
            theirs /= np.linalg.norm(theirs)
            angle = np.degrees(np.arccos(min(1.0, abs(theirs @ normals[point]))))
            if angle < 1e-4:
                agree += 1
                continue
            face = next(cage.faces[f] for f in cage.mesh.vertex_faces[vertex])
            corner = _corner(cage.mesh, features, surface_scheme(scheme), tuple(face), vertex)
            sector = "smooth EV" if corner is None else f"{corner.kind.value}, {corner.faces} faces"
            ours, osds = [], []
            for n, surface in surfaces.items():
                at = _one_sided_masked(surface, cage)[vertex]
                ours.append(_spread(surface, cage.vertices, at, np.asarray(surface.normals(cage.vertices))[at]))
                osds.append(_spread(surface, cage.vertices, at, theirs))
            print(f"| {name} | {vertex} | {sector} | {angle:.3g} | {', '.join(f'{x:.3g}' for x in ours)} | "
                  f"{', '.join(f'{x:.3g}' for x in osds)} |")
        print(f"| {name} | {agree} others | | < 1e-4 | | |")


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=IMAGES / "sharp_side_normals.png")
    parser.add_argument("--opensubdiv", action="store_true", help="compare with OpenSubdiv's limit tangents instead")
    args = parser.parse_args()
    if args.opensubdiv:
        import tempfile

        with tempfile.TemporaryDirectory() as folder:
            compare_opensubdiv(Path(folder))
        return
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
