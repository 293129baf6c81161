"""Uniform tessellation throughput of Surface (points + normals, float32) against peers.

    python experiments/bench_surface.py [--n 4 8 16 32] [--schemes catmull-clark loop butterfly kobbelt]

Cages of about 10k faces built from the shared data: quad schemes use the
Spot cage split three times at edge midpoints (11712 quads), triangle
schemes the low-resolution Spot remesh refined once with Loop (6616
triangles). Times are medians of 7 runs after compilation and a second of warm-up calls. Peers in the
same run: trimesh's Loop subdivision (``trimesh.remesh.subdivide_loop``) at
the matching level for n = 2^L (its refined vertex positions, not limit
points), OpenSubdiv 3.5's CPU limit stencils at the same samples
(``experiments/opensubdiv/limit_bench.cpp``, built here with g++ against
Debian's ``libosd-dev``; positions and du/dv, double, one thread), and the
talk's reported 33.5 million triangles/s; and a floor: a jitted function
that only writes fresh points and normals arrays of the same size (no
arithmetic), which bounds any JAX evaluation on this machine. Layout (exact
tables, matching) time is reported separately: it is paid once per topology.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from functools import partial
from pathlib import Path

import subprocess
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from _opensubdiv import opensubdiv_binary
from subdiv_jax.evaluation.surface import Surface, _points_and_normals
from subdiv_jax.exact.refinement import refine
from subdiv_jax.topology.cage import Cage, load_cage

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _refined(cage: Cage, scheme: str, steps: int) -> Cage:
    mesh, points = cage.mesh, cage.vertices
    for _ in range(steps):
        step = refine(mesh, scheme)
        weights = [{v: float(w) if not hasattr(w, "to_float") else float(w.to_float()) for v, w in row.items()} for row in step.rows]
        points = np.array([sum(w * points[v] for v, w in row.items()) for row in weights])
        mesh = step.mesh
    return Cage.from_arrays(points, mesh.faces)


def _median(run, control, repeats=7, warm_up_seconds=1.0) -> float:
    """Median seconds of ``repeats`` calls, after compiling and a second of calls: right after a large
    surface is freed, calls ran 1.3-1.5x slower for a second or two on this VM (Butterfly n = 32
    after Catmull-Clark n = 32: 20-24 ms, then 14 ms)."""
    jax.block_until_ready(run(control))
    end = time.perf_counter() + warm_up_seconds
    while time.perf_counter() < end:
        jax.block_until_ready(run(control))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(control))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _write_only(points: int):
    """A jitted function that only writes fresh (points, 3) points and normals arrays: no product at all.

    Its throughput bounds any JAX evaluation that returns new arrays on this machine
    (allocation, page faults and memory bandwidth), whatever the arithmetic.
    """
    return jax.jit(lambda p: (jnp.broadcast_to(p[0], (points, 3)) * 1.5, jnp.broadcast_to(p[1], (points, 3)) * 0.5))


def _opensubdiv(binary: Path, cage: Cage, scheme: str, n: int, folder: Path) -> dict:
    path = folder / f"cage-{len(cage.faces)}.obj"
    if not path.exists():
        with open(path, "w") as handle:
            handle.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in cage.vertices)
            handle.writelines("f " + " ".join(str(v + 1) for v in face) + "\n" for face in cage.faces)
    kind = "loop" if scheme == "loop" else "catmark"
    result = subprocess.run([str(binary), str(path), kind, str(n), "7"], capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def _setup(description: str, default_n: list[int]):
    """Parsed ``--n`` and ``--schemes``, with the command and machine printed, and the benchmark's
    cage for each scheme (the same for every benchmark script)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--n", type=int, nargs="+", default=default_n)
    parser.add_argument("--schemes", nargs="+", default=["catmull-clark", "loop", "butterfly", "kobbelt"])
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, jax {jax.__version__} on {jax.devices()[0]}")
    quads = _refined(load_cage(SHARED / "cages" / "spot_control_mesh.obj"), "bilinear", 3)
    triangles = _refined(load_cage(SHARED / "targets" / "spot_remeshed_tri_lowres.obj"), "loop", 1)
    print(f"cages: {len(quads.faces)} quads, {len(triangles.faces)} triangles")
    cages = {scheme: triangles if scheme in ("loop", "loop-warren", "butterfly") else quads for scheme in args.schemes}
    return args, cages


def main() -> int:
    args, cages = _setup(__doc__.splitlines()[0], [4, 8, 16, 32])
    folder = Path(tempfile.mkdtemp(prefix="subdiv-jax-bench-"))
    osd = opensubdiv_binary("limit_bench", folder)
    rows = []
    for scheme, cage in cages.items():
        control = jnp.asarray(cage.vertices, dtype=jnp.float32)
        for n in args.n:
            start = time.perf_counter()
            surface = Surface(cage, scheme, n, progress=True)
            layout_seconds = time.perf_counter() - start
            seconds = _median(jax.jit(surface.points_and_normals), control)
            # The same layout's products run by XLA's own dots (what products="xla" gives); the same run when not fused.
            xla_seconds = _median(jax.jit(partial(_points_and_normals, surface.layout, False)), control) if surface.fused else seconds
            row = {"scheme": scheme, "faces": len(cage.faces), "n": n, "triangles": int(len(surface.triangles)),
                   "fused": surface.fused, "threads": os.cpu_count(),
                   "seconds": seconds, "triangles_per_second": len(surface.triangles) / seconds,
                   "xla_triangles_per_second": len(surface.triangles) / xla_seconds,
                   "ratio_vs_xla": xla_seconds / seconds,
                   "layout_seconds": layout_seconds,
                   "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
            level = int(np.log2(n)) if 2 ** int(np.log2(n)) == n else None
            if scheme == "loop" and level is not None:
                mesh = trimesh.Trimesh(cage.vertices, np.array(cage.faces), process=False)
                start = time.perf_counter()
                v, f = mesh.vertices, mesh.faces
                for _ in range(level):
                    v, f = trimesh.remesh.subdivide_loop(v, f)
                peer = time.perf_counter() - start
                row["trimesh_loop_triangles_per_second"] = len(f) / peer
                row["ratio_vs_trimesh"] = row["triangles_per_second"] / row["trimesh_loop_triangles_per_second"]
            if osd is not None and scheme in ("catmull-clark", "loop"):
                peer = _opensubdiv(osd, cage, scheme, n, folder)
                row["opensubdiv_triangles_per_second"] = peer["triangles_per_second"]
                row["ratio_vs_opensubdiv"] = row["triangles_per_second"] / peer["triangles_per_second"]
            row["ratio_vs_talk_33.5M"] = row["triangles_per_second"] / 33.5e6
            floor = _median(_write_only(surface.layout.num_points), control)
            row["write_floor_triangles_per_second"] = len(surface.triangles) / floor
            row["fraction_of_write_floor"] = floor / seconds
            rows.append(row)
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
