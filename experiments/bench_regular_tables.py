"""Time exact regular-face tables (values, d/du, d/dv) per surface scheme.

    python experiments/bench_regular_tables.py [--max-n 16] [--single-n 32] [--peer-max-n 4]

For each scheme: total time for all n = 1..max-n, the time of one table at
single-n, and, as the peer in the same run, the dense 2-D system
(Schaefer & Warren's formulation) against the cycle method for n <= peer-max-n.
Caches are cleared before every table. Peak RSS of the process is printed.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time

from tqdm import tqdm

from subdiv_jax.exact.lattice import dense_lattice_values, lattice_values
from subdiv_jax.rules.surfaces import SURFACE_SCHEMES
from subdiv_jax.tables.surfaces import clear_memory_caches, regular_face_table, regular_lattice_mask


def _table_seconds(scheme: str, n: int) -> float:
    clear_memory_caches()
    start = time.perf_counter()
    regular_face_table(scheme, n)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-n", type=int, default=16)
    parser.add_argument("--single-n", type=int, default=32)
    parser.add_argument("--peer-max-n", type=int, default=4)
    parser.add_argument("--schemes", nargs="+", default=list(SURFACE_SCHEMES))
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, Python {platform.python_version()}")
    print(f"{'scheme':>14} {'n=1..' + str(args.max_n) + ' (s)':>14} {'n=' + str(args.single_n) + ' (s)':>10} "
          f"{'cycle n<=' + str(args.peer_max_n):>12} {'dense n<=' + str(args.peer_max_n):>12} {'dense/cycle':>11}")
    for scheme in args.schemes:
        total = sum(_table_seconds(scheme, n) for n in tqdm(range(1, args.max_n + 1), desc=scheme, file=sys.stderr))
        single = _table_seconds(scheme, args.single_n)
        mask = regular_lattice_mask(scheme)
        cycle = dense = 0.0
        for n in range(1, args.peer_max_n + 1):
            lattice_values.cache_clear()
            start = time.perf_counter()
            a = lattice_values(mask, n, 0)
            cycle += time.perf_counter() - start
            start = time.perf_counter()
            b = dense_lattice_values(mask, n, 0)
            dense += time.perf_counter() - start
            assert a.values == b.values
        print(f"{scheme:>14} {total:>14.2f} {single:>10.2f} {cycle:>12.3f} {dense:>12.3f} {dense / cycle:>11.1f}")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
