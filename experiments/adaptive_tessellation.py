"""Adaptive tessellation: triangles for a tolerance, any integer counts against powers of two.

    python experiments/adaptive_tessellation.py [--tolerances 0.5 0.2 0.1] [--picture docs/src/images/adaptive_spot.png]

For each cage and scheme, per-face counts come from the tolerance estimate
(``tolerance_levels``, tolerance in percent of the cage's bounding-box
diagonal). The same estimate rounded up to powers of two is what
subdivision-based sampling allows; both tessellations are built and their
triangles counted (the talk reports 40% more polygons for powers of two).
Both are measured: the largest interpolation error against the exact samples
of a finer uniform surface, as a fraction of the tolerance. Throughput of the
adaptive path (points + normals, float32, jitted, median of 7 after
compilation) is measured against the uniform path at a similar triangle
count, in the same run. Results go to stdout as one JSON line per row and as
a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from _render import fit_axes
from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.tessellation import interpolation_error, tolerance_levels
from subdiv_jax.topology.cage import load_cage

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CASES = [
    ("spot_control_mesh", DATA / "cages" / "spot_control_mesh.obj", "catmull-clark", 12),
    ("catmark_pyramid", DATA / "opensubdiv" / "shapes" / "catmark_pyramid.obj", "catmull-clark", 24),
    ("cube_tri", DATA / "cages" / "cube_tri_odedstein.obj", "loop", 24),
    ("cube_tri", DATA / "cages" / "cube_tri_odedstein.obj", "butterfly", 16),
    ("torus_quad", DATA / "cages" / "torus_quad_cgal.off", "kobbelt", 24),
]


def _throughput(surface: Surface, control) -> float:
    run = jax.jit(surface.points_and_normals)
    jax.block_until_ready(run(control))
    times = []
    for _ in range(7):
        start = time.perf_counter()
        jax.block_until_ready(run(control))
        times.append(time.perf_counter() - start)
    return len(surface.triangles) / float(np.median(times))


def _picture(path: Path, cage, scheme: str, surfaces: dict, levels: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    figure = plt.figure(figsize=(12, 6), dpi=120)
    highest = max(int(v.max()) for v in levels.values())
    colours = plt.get_cmap("viridis")
    for k, (name, surface) in enumerate(surfaces.items()):
        axes = figure.add_subplot(1, 2, k + 1, projection="3d")
        points = np.asarray(surface.points(jnp.asarray(cage.vertices, jnp.float32)))[:, [0, 2, 1]]  # y up
        count = levels[name][surface.layout.patch_face[surface.layout.triangle_patch]]
        polygons = Poly3DCollection(points[surface.triangles], facecolors=colours(count / highest),
                                    edgecolors=(0, 0, 0, 0.25), linewidths=0.1)
        axes.add_collection3d(polygons)
        fit_axes(axes, points)
        axes.view_init(elev=15, azim=-120)
        axes.set_title(f"{name}: {len(surface.triangles)} triangles")
    mappable = plt.cm.ScalarMappable(cmap=colours, norm=plt.Normalize(1, highest))
    figure.colorbar(mappable, ax=figure.axes, shrink=0.6, label="per-face count n")
    figure.suptitle(f"{scheme} limit surface, same tolerance: any integer n (left) vs powers of two (right)")
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, bbox_inches="tight")
    print(f"wrote {path}", file=sys.stderr)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tolerances", type=float, nargs="+", default=[0.5, 0.2, 0.1], help="percent of the diagonal")
    parser.add_argument("--picture", type=Path, default=None, help="PNG of the Spot tessellations, coloured by n")
    parser.add_argument("--max-level", type=int, default=48)
    parser.add_argument("--cages", nargs="+", default=None, help="only these cages (names in CASES)")
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} threads, jax {jax.__version__}",
          file=sys.stderr)
    rows = []
    for name, path, scheme, reference_n in CASES:
        if args.cages is not None and name not in args.cages:
            continue
        cage = load_cage(path)
        diagonal = float(np.linalg.norm(np.ptp(cage.vertices, axis=0)))
        control = jnp.asarray(cage.vertices)
        reference = Surface(cage, scheme, reference_n, progress=False)
        for percent in args.tolerances:
            tolerance = percent / 100 * diagonal
            start = time.perf_counter()
            levels = tolerance_levels(cage, scheme, cage.vertices, tolerance, max_level=args.max_level, progress=False)
            powers = (2 ** np.ceil(np.log2(levels))).astype(np.int64)
            built = {}
            for label, counts in (("any integer", levels), ("powers of two", powers)):
                surface = Surface(cage, scheme, counts, progress=False)
                error = float(interpolation_error(surface, reference, control).max())
                built[label] = (surface, counts, error)
            layout_seconds = time.perf_counter() - start
            adaptive, _, error_any = built["any integer"]
            powers_surface, _, error_powers = built["powers of two"]
            uniform_n = max(1, int(round(np.sqrt(len(adaptive.triangles) / len(reference.triangles)) * reference_n)))
            uniform = Surface(cage, scheme, uniform_n, progress=False)
            single = jnp.asarray(cage.vertices, jnp.float32)
            row = {
                "cage": name, "scheme": scheme, "faces": len(cage.faces), "tolerance_percent": percent,
                "levels_min": int(levels.min()), "levels_max": int(levels.max()),
                "triangles_any": int(len(adaptive.triangles)), "triangles_pow2": int(len(powers_surface.triangles)),
                "pow2_over_any": len(powers_surface.triangles) / len(adaptive.triangles),
                "max_error_over_tolerance_any": error_any / tolerance,
                "max_error_over_tolerance_pow2": error_powers / tolerance,
                "adaptive_triangles_per_second": _throughput(adaptive, single),
                "uniform_n": uniform_n, "uniform_triangles": int(len(uniform.triangles)),
                "uniform_triangles_per_second": _throughput(uniform, single),
                "layout_seconds": layout_seconds,
            }
            row["adaptive_over_uniform_throughput"] = row["adaptive_triangles_per_second"] / row["uniform_triangles_per_second"]
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.picture is not None and name == "spot_control_mesh" and percent == args.tolerances[-1]:
                _picture(args.picture, cage, scheme, {"any integer": adaptive, "powers of two": powers_surface},
                         {"any integer": levels, "powers of two": powers})
    print("\n| cage | scheme | tol % | n range | triangles (any n) | triangles (2^k) | 2^k / any | "
          "max err / tol (any, 2^k) | adaptive Mtri/s | uniform Mtri/s (n) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['cage']} | {r['scheme']} | {r['tolerance_percent']} | {r['levels_min']}..{r['levels_max']} | "
              f"{r['triangles_any']} | {r['triangles_pow2']} | {r['pow2_over_any']:.2f} | "
              f"{r['max_error_over_tolerance_any']:.2f}, {r['max_error_over_tolerance_pow2']:.2f} | "
              f"{r['adaptive_triangles_per_second'] / 1e6:.1f} | {r['uniform_triangles_per_second'] / 1e6:.1f} "
              f"({r['uniform_n']}) |")
    ratios = [r["pow2_over_any"] for r in rows]
    print(f"\npowers of two need {100 * (np.mean(ratios) - 1):.0f}% more triangles on average "
          f"(range {100 * (min(ratios) - 1):.0f}%..{100 * (max(ratios) - 1):.0f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
