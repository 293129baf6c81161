"""Frames per second of Surface's points (and normals) for many control-point sets at once, against one call per frame.

    python experiments/bench_frames.py [--n 16] [--frames 100] [--repeats 5]

On the Spot cage (``subdiv_jax.example_path("spot")``, Catmull-Clark) it
times, jitted and after compilation, in turn so that both see the same spells
of this VM's noisy timing (median of ``--repeats``):

* ``batched``: one call on control points of shape (frames, V, 3), which runs
  every frame in one fused call (each task's table rows reused for all frames);
* ``separate``: ``frames`` calls on (V, 3) each (dispatched back to back, then
  waited for).

Each frame is the cage's vertices plus a small random offset (float32).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_surface import cpu_line  # noqa: E402

import subdiv_jax  # noqa: E402
from subdiv_jax.evaluation import native  # noqa: E402
from subdiv_jax.evaluation.surface import Surface  # noqa: E402
from subdiv_jax.topology.cage import load_cage  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=16)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, jax {jax.__version__} on {jax.devices()[0]}")
    print(f"{cpu_line()}; kernel target {native.cpu_target()}")
    cage = load_cage(subdiv_jax.example_path("spot"))
    surface = Surface(cage, "catmull-clark", args.n, progress=True)
    rng = np.random.default_rng(0)
    frames = jnp.asarray(cage.vertices + rng.normal(scale=0.01, size=(args.frames, *cage.vertices.shape)), jnp.float32)
    for name, method in (("points", surface.points), ("points_and_normals", surface.points_and_normals)):
        def batched():
            return jax.block_until_ready(method(frames))

        def separate():
            return jax.block_until_ready([method(frame) for frame in frames])

        runs = {"batched": batched, "separate": separate}
        for run in runs.values():  # compile, and a first call of each
            run()
        times = {key: [] for key in runs}
        for _ in range(args.repeats):
            for key, run in runs.items():
                start = time.perf_counter()
                run()
                times[key].append(time.perf_counter() - start)
        seconds = {key: float(np.median(spent)) for key, spent in times.items()}
        row = {"method": name, "n": args.n, "frames": args.frames, "points": surface.layout.num_points,
               "batched_frames_per_second": args.frames / seconds["batched"],
               "separate_frames_per_second": args.frames / seconds["separate"],
               "speedup": seconds["separate"] / seconds["batched"]}
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
