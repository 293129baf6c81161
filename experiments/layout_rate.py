"""The layout's time per sample with the exact tables cached: topology.memory.NANOSECONDS_PER_SAMPLE.

    python experiments/layout_rate.py CAGE SCHEME N1,N2

CAGE is ``spot`` (the packaged cage) or an OpenSubdiv shape's file name. For
each n, a first ``surface_layout`` fills the disk cache (untimed); then the
best of 3 builds, each after ``clear_memory_caches`` (as a fresh process
would start, its tables on disk). Printed: samples, seconds, seconds per
sample, and the rise from the first n to the last per added sample, the
figure the refusal's expected time uses (large layouts are dominated by it).
"""

from __future__ import annotations

import sys
import time

from bench_sharp_layouts import SHAPES
from subdiv_jax import load_cage
from subdiv_jax.data import example_path
from subdiv_jax.tables.surfaces import clear_memory_caches
from subdiv_jax.topology.layout import surface_layout


def main(cage_name: str, scheme: str, resolutions: list[int]) -> None:
    cage = load_cage(example_path(cage_name) if cage_name == "spot" else SHAPES / cage_name)
    timings = []
    for n in resolutions:
        surface_layout(cage, scheme, n, progress=False)
        best = float("inf")
        for _ in range(3):
            clear_memory_caches()
            start = time.perf_counter()
            layout = surface_layout(cage, scheme, n, progress=False)
            best = min(best, time.perf_counter() - start)
        samples = layout.sample_patch.size
        timings.append((samples, best))
        print(f"{cage_name} {scheme} n={n}: {samples} samples, {best:.3f} s, {best / samples * 1e6:.1f} us/sample")
    (first_samples, first), (last_samples, last) = timings[0], timings[-1]
    print(f"{cage_name} {scheme} rise: {(last - first) / (last_samples - first_samples) * 1e6:.1f} us/sample")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [int(n) for n in sys.argv[3].split(",")])
