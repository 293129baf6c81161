"""Uniform tessellation throughput of Surface (points + normals, float32) against peers.

    python experiments/bench_surface.py [--n 4 8 16 32] [--schemes catmull-clark loop butterfly kobbelt]
        [--cpu-target native x86-64-v2 x86-64-v3 x86-64-v4]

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
With several ``--cpu-target``s (``SUBDIV_JAX_CPU_TARGET``) the fused call is
timed for each on the same surface, one row each, beside peers measured once;
``cpu_seconds`` is its process CPU time per call (all threads), which a
shared machine disturbs less than the wall time.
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
from subdiv_jax.evaluation import native
from subdiv_jax.fitting import write_cage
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


def _cpu_seconds(run, control, calls=10) -> float:
    """Process CPU seconds (user + system, every thread) per call, over ``calls`` calls after one: on a
    machine shared with other work this moves far less than the wall time (the A/B of builds)."""
    jax.block_until_ready(run(control))
    before = resource.getrusage(resource.RUSAGE_SELF)
    for _ in range(calls):
        jax.block_until_ready(run(control))
    after = resource.getrusage(resource.RUSAGE_SELF)
    return (after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime) / calls


def _write_only(points: int):
    """A jitted function that only writes fresh (points, 3) points and normals arrays: no product at all.

    Its throughput bounds any JAX evaluation that returns new arrays on this machine
    (allocation, page faults and memory bandwidth), whatever the arithmetic.
    """
    return jax.jit(lambda p: (jnp.broadcast_to(p[0], (points, 3)) * 1.5, jnp.broadcast_to(p[1], (points, 3)) * 0.5))


def _opensubdiv(binary: Path, cage: Cage, scheme: str, n: int, folder: Path) -> dict:
    path = folder / f"cage-{len(cage.faces)}.obj"
    if not path.exists():
        write_cage(path, cage)
    kind = "loop" if scheme == "loop" else "catmark"
    result = subprocess.run([str(binary), str(path), kind, str(n), "7"], capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


_SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512dq", "avx512vl", "asimd", "sve")


def cpu_line() -> str:
    """The CPU model and its SIMD flags, as every experiment prints them beside its figures."""
    flags = native._cpu_flags() or frozenset()
    fields = {key.strip(): value.strip() for key, _, value in (line.partition(":") for line in native._cpuinfo())}
    family = f" (family {fields['cpu family']} model {fields['model']})" if "cpu family" in fields else ""
    return f"cpu: {native.cpu_model()}{family}; SIMD flags: {' '.join(f for f in _SIMD_FLAGS if f in flags) or 'unknown'}"


def _setup(description: str, default_n: list[int], configure=None):
    """Parsed ``--n`` and ``--schemes`` (and what ``configure(parser)`` adds), with the command, machine,
    CPU model and SIMD flags printed, and the benchmark's cage for each scheme (the same for every
    benchmark script)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--n", type=int, nargs="+", default=default_n)
    parser.add_argument("--schemes", nargs="+", default=["catmull-clark", "loop", "butterfly", "kobbelt"])
    if configure is not None:
        configure(parser)
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, jax {jax.__version__} on {jax.devices()[0]}")
    print(cpu_line())
    quads = _refined(load_cage(SHARED / "cages" / "spot_control_mesh.obj"), "bilinear", 3)
    triangles = _refined(load_cage(SHARED / "targets" / "spot_remeshed_tri_lowres.obj"), "loop", 1)
    print(f"cages: {len(quads.faces)} quads, {len(triangles.faces)} triangles")
    cages = {scheme: triangles if scheme in ("loop", "loop-warren", "butterfly") else quads for scheme in args.schemes}
    return args, cages


def main() -> int:
    def targets(parser):
        parser.add_argument("--cpu-target", nargs="+", choices=native.TARGETS, default=[native.cpu_target()],
                            help="fused kernel builds to time (SUBDIV_JAX_CPU_TARGET), each beside the same peers")

    args, cages = _setup(__doc__.splitlines()[0], [4, 8, 16, 32], targets)
    folder = Path(tempfile.mkdtemp(prefix="subdiv-jax-bench-"))
    osd = opensubdiv_binary("limit_bench", folder)
    for scheme, cage in cages.items():
        control = jnp.asarray(cage.vertices, dtype=jnp.float32)
        for n in args.n:
            os.environ["SUBDIV_JAX_CPU_TARGET"] = args.cpu_target[0]
            start = time.perf_counter()
            surface = Surface(cage, scheme, n, progress=True)
            layout_seconds = time.perf_counter() - start
            triangles = len(surface.triangles)
            # The same layout's products run by XLA's own dots (what products="xla" gives).
            xla_seconds = _median(jax.jit(partial(_points_and_normals, surface.layout, False)), control)
            peers = {"xla_triangles_per_second": triangles / xla_seconds}
            level = int(np.log2(n)) if 2 ** int(np.log2(n)) == n else None
            if scheme == "loop" and level is not None:
                mesh = trimesh.Trimesh(cage.vertices, np.array(cage.faces), process=False)
                start = time.perf_counter()
                v, f = mesh.vertices, mesh.faces
                for _ in range(level):
                    v, f = trimesh.remesh.subdivide_loop(v, f)
                peers["trimesh_loop_triangles_per_second"] = len(f) / (time.perf_counter() - start)
            if osd is not None and scheme in ("catmull-clark", "loop"):
                peer = _opensubdiv(osd, cage, scheme, n, folder)
                peers["opensubdiv_triangles_per_second"] = peer["triangles_per_second"]
            floor = _median(_write_only(surface.layout.num_points), control)
            peers["write_floor_triangles_per_second"] = triangles / floor
            for target in args.cpu_target if surface.fused else [None]:  # None: XLA's products
                if target is not None:
                    os.environ["SUBDIV_JAX_CPU_TARGET"] = target
                # A new function per target: a traced call names its target's kernel.
                run = jax.jit(lambda p: surface.points_and_normals(p))
                seconds = _median(run, control) if target else xla_seconds
                rate = triangles / seconds
                row = {"scheme": scheme, "faces": len(cage.faces), "n": n, "triangles": triangles,
                       "fused": surface.fused, "cpu_target": target,
                       "vector_bytes": native.vector_bytes() if target else None, "threads": os.cpu_count(),
                       "seconds": seconds, "triangles_per_second": rate,
                       "cpu_seconds": _cpu_seconds(run, control) if target else None, **peers,
                       "ratio_vs_xla": rate / peers["xla_triangles_per_second"],
                       "layout_seconds": layout_seconds,
                       "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
                for peer in ("trimesh_loop", "opensubdiv"):
                    if f"{peer}_triangles_per_second" in peers:
                        row[f"ratio_vs_{peer.split('_')[0]}"] = rate / peers[f"{peer}_triangles_per_second"]
                row["ratio_vs_talk_33.5M"] = rate / 33.5e6
                row["fraction_of_write_floor"] = rate / peers["write_floor_triangles_per_second"]
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
