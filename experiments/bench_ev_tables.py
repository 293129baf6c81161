"""Time and memory of exact EV-corner face tables (values, d/du, d/dv) per scheme.

    python experiments/bench_ev_tables.py [--valences 3-12] [--max-n 16] [--single-n 32] [--schemes ...]

For each scheme: the total time to compute every table for the valences and
n = 1..max-n from scratch (no disk cache, in-process caches cleared per
scheme), the process's peak RSS so far, and the time of single tables at n = single-n
for valences 5 and 12. Peer, same run: exact direct mesh refinement of the
EV disk to n = 8 (three exact refinement steps, the sample rows composed),
the only other way to get exact values, and only at dyadic n.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import resource
from fractions import Fraction

from tqdm import tqdm

from subdiv_jax.exact.extraordinary import ev_disk
from subdiv_jax.exact.refinement import refine
from subdiv_jax.tables.surfaces import clear_memory_caches, ev_face_table


def _direct_refinement_seconds(scheme: str, valence: int, levels: int) -> float:
    """Refine the disk `levels` times exactly and compose every fine row back to level 0."""
    start = time.perf_counter()
    mesh = ev_disk(scheme, valence).mesh
    steps = []
    for _ in range(levels):
        steps.append(refine(mesh, scheme, local=True))
        mesh = steps[-1].mesh
    rows = [{v: Fraction(1)} for v in range(steps[0].coarse.num_vertices)]
    for step in steps:
        rows = [None if row is None else _expand(row, rows) for row in step.rows]
    return time.perf_counter() - start


def _expand(row, coarse_rows):
    out = {}
    for v, w in row.items():
        if coarse_rows[v] is None:
            return None
        for u, x in coarse_rows[v].items():
            out[u] = out.get(u, Fraction(0)) + w * x
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--valences", default="3-12")
    parser.add_argument("--max-n", type=int, default=16)
    parser.add_argument("--single-n", type=int, default=32)
    parser.add_argument("--schemes", nargs="+", default=["loop", "loop-warren", "catmull-clark", "butterfly", "kobbelt", "bilinear"])
    args = parser.parse_args()
    low, _, high = args.valences.partition("-")
    valences = list(range(int(low), int(high or low) + 1))
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, Python {platform.python_version()}")
    print(f"{'scheme':>14} {'all tables (s)':>15} {'peak RSS MiB':>12} {'K=5 n=' + str(args.single_n):>10} "
          f"{'K=12 n=' + str(args.single_n):>11} {'direct n=8 K=5 (s)':>19} {'table n=8 K=5 (s)':>18}")
    for scheme in args.schemes:
        clear_memory_caches()
        start = time.perf_counter()
        for k in tqdm(valences, desc=scheme, file=sys.stderr):
            for n in range(1, args.max_n + 1):
                ev_face_table(scheme, k, n, use_cache=False)
        total = time.perf_counter() - start
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # process peak RSS so far
        singles = []
        for k in (5, 12):
            clear_memory_caches()
            start = time.perf_counter()
            ev_face_table(scheme, k, args.single_n, use_cache=False)
            singles.append(time.perf_counter() - start)
        clear_memory_caches()
        direct = _direct_refinement_seconds(scheme, 5, 3)
        clear_memory_caches()
        start = time.perf_counter()
        ev_face_table(scheme, 5, 8, use_cache=False)
        ours = time.perf_counter() - start
        print(f"{scheme:>14} {total:>15.1f} {peak:>12.0f} {singles[0]:>10.2f} {singles[1]:>11.2f} {direct:>19.2f} {ours:>18.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
