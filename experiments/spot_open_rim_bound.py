"""How close any fit can come to the open Spot target at its jagged rims: plane cuts of its own source.

Run from the repository root:

    python experiments/spot_open_rim_bound.py

The open target ``spot_open_triangulated.obj`` is the closed target
``spot_triangulated.obj`` with its triangles below y = -0.30 removed, which
leaves a zigzag rim on each leg. A surface that is the closed target itself
down to the plane y = c (the best a rim that runs round each leg at one
height can do) is measured against the open target both ways, in % of the
open target's bounding-box diagonal, for a range of heights c: the
Hausdorff distance has a floor, set by the zigzag alone, that no fit with a
smooth, nearly planar rim gets under.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from subdiv_jax.fitting import point_mesh_distance

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "targets"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=400_000, help="points sampled on the closed target")
    args = parser.parse_args()
    open_ = trimesh.load(DATA / "spot_open_triangulated.obj", process=False)
    closed = trimesh.load(DATA / "spot_triangulated.obj", process=False)
    gap = cKDTree(closed.vertices).query(open_.vertices)[0].max()
    print(f"every open-target vertex is a closed-target vertex (largest gap {gap:.1e})")
    diagonal = float(np.linalg.norm(np.ptp(open_.vertices, axis=0)))
    samples = trimesh.sample.sample_surface(closed, args.samples, seed=0)[0]
    print("| cut y = c | open -> cut max | cut -> open max | Hausdorff |\n| --- | --- | --- | --- |")
    best = (np.inf, None)
    for c in np.linspace(-0.29, -0.35, 13):
        cut = samples[samples[:, 1] > c]
        to_cut = cKDTree(cut).query(open_.vertices)[0].max()
        to_open = point_mesh_distance(cut[::4], np.asarray(open_.vertices), np.asarray(open_.faces)).max()
        hausdorff = 100 * max(to_cut, to_open) / diagonal
        best = min(best, (hausdorff, c))
        print(f"| {c:.3f} | {100 * to_cut / diagonal:.2f}% | {100 * to_open / diagonal:.2f}% | {hausdorff:.2f}% |")
    print(f"lowest Hausdorff {best[0]:.2f}% at c = {best[1]:.3f}")


if __name__ == "__main__":
    main()
