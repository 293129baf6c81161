"""A new user's first ``Surface`` on the Spot cage, each scheme in a fresh process with an empty cache.

    python experiments/bench_cold_start.py [--n 8] [--schemes catmull-clark loop butterfly kobbelt]
        [--workers N ...] [--peer /tmp/peer] [--profile SCHEME] [--top 30]

Each scheme's ``Surface(cage, scheme, n)`` runs in a new process whose
``SUBDIV_JAX_CACHE`` is a new empty folder, so that every exact table and the
native kernel are built from scratch, as on a first install. The cage is
``load_cage(example_path("spot"))`` (quads, 16 pentagons and 4 triangles):
as it is for Catmull-Clark and Kobbelt (whose net of a mixed cage is its
midpoint split), fan-triangulated for Loop and Butterfly. Printed per scheme:
the import time, and the ``Surface`` call's wall seconds and CPU seconds of
the process and its children (table workers, the compiler of the native
kernel), the children's share, and the wall and process CPU seconds of its
layout (the kernel's compiler runs meanwhile, from a thread); the CPU model
from ``bench_surface.cpu_line`` (model and SIMD flags). ``--workers`` sets
``SUBDIV_JAX_WORKERS`` in the children (1: the serial tables; several values:
one run each, e.g. ``--workers 1 2``); ``--peer`` (a folder holding another
tree's ``subdiv_jax/``, e.g. ``git archive <commit> subdiv_jax | tar -x -C
/tmp/peer``) runs that tree too, with each ``--workers`` value, alternately
with this one, so both meet the same machine load; ``--profile SCHEME`` runs that scheme once more under cProfile (again with an
empty cache) and prints the ``--top`` functions by cumulative time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
TRIANGLE_SCHEMES = ("loop", "loop-warren", "butterfly")

# Run in the child: argv is scheme, n, triangulate (0/1), profile (0/1), top.
_CHILD = r"""
import json, resource, sys, time
wall = time.perf_counter()
import subdiv_jax
from subdiv_jax import Surface, load_cage
from subdiv_jax.data import example_path
from subdiv_jax.topology.cage import Cage
imported = time.perf_counter() - wall
scheme, n, triangulate, profile, top = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1", sys.argv[4] == "1", int(sys.argv[5])
cage = load_cage(example_path("spot"))
if triangulate:
    cage = Cage.from_arrays(cage.vertices, [(f[0], f[k], f[k + 1]) for f in cage.faces for k in range(1, len(f) - 1)])

def cpu():
    return sum(resource.getrusage(who).ru_utime + resource.getrusage(who).ru_stime
               for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))

import subdiv_jax.evaluation.surface as surface_module
layout_times = []

def timed_layout(*args, _layout=surface_module.surface_layout, **kwargs):
    wall, own = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
    out = _layout(*args, **kwargs)
    after = resource.getrusage(resource.RUSAGE_SELF)
    layout_times.append((time.perf_counter() - wall, after.ru_utime + after.ru_stime - own.ru_utime - own.ru_stime))
    return out

surface_module.surface_layout = timed_layout  # the layout's share of the Surface call
if profile:
    import cProfile, io, pstats
    profiler = cProfile.Profile()
    profiler.enable()
start, start_cpu = time.perf_counter(), cpu()
children = resource.getrusage(resource.RUSAGE_CHILDREN)
surface = Surface(cage, scheme, n, progress=False)
seconds, cpu_seconds = time.perf_counter() - start, cpu() - start_cpu
after = resource.getrusage(resource.RUSAGE_CHILDREN)
children_seconds = after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime
if profile:
    profiler.disable()
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("cumulative").print_stats(top)
    print(text.getvalue(), file=sys.stderr)
print(json.dumps({"file": subdiv_jax.__file__, "faces": len(cage.faces), "import": imported, "wall": seconds,
                  "cpu": cpu_seconds, "children": children_seconds, "layout": layout_times[0],
                  "points": int(surface.layout.num_points)}))
"""


def cold_start(scheme: str, n: int, workers: int | None = None, profile: bool = False, top: int = 30,
               tree: Path = HERE) -> dict:
    """One fresh process's first ``Surface`` with ``tree``'s subdiv_jax and an empty cache (removed afterwards)."""
    with tempfile.TemporaryDirectory(prefix="subdiv-jax-cold-") as cache:
        env = dict(os.environ, PYTHONPATH=str(tree), SUBDIV_JAX_CACHE=cache)
        if workers is not None:
            env["SUBDIV_JAX_WORKERS"] = str(workers)
        arguments = [scheme, str(n), "1" if scheme in TRIANGLE_SCHEMES else "0", "1" if profile else "0", str(top)]
        out = subprocess.run([sys.executable, "-c", _CHILD, *arguments], env=env, cwd=tree, capture_output=True,
                             text=True)
    if out.returncode:
        raise RuntimeError(f"{scheme}: {out.stderr.strip()}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not result["file"].startswith(str(tree)):
        raise RuntimeError(f"imported {result['file']} instead of {tree}'s subdiv_jax")
    if profile:
        print(out.stderr)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=8)
    parser.add_argument("--schemes", nargs="*", default=["catmull-clark", "loop", "butterfly", "kobbelt"])
    parser.add_argument("--workers", type=int, nargs="*", default=[None],
                        help="SUBDIV_JAX_WORKERS in the children, one run per value (default: unset)")
    parser.add_argument("--peer", type=Path, help="a folder holding another tree's subdiv_jax/")
    parser.add_argument("--profile", help="a scheme to run once more under cProfile")
    parser.add_argument("--top", type=int, default=30)
    args = parser.parse_args()
    sys.path.insert(0, str(HERE))
    from bench_surface import cpu_line

    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {os.cpu_count()} logical cores; {cpu_line()}")
    print("| scheme | tree | SUBDIV_JAX_WORKERS | cage faces | n | points | import s | Surface wall s | "
          "Surface CPU s (process + children) | of which children | layout wall, CPU s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    trees = ([("peer", args.peer.resolve())] if args.peer else []) + [("this tree", HERE)]
    runs = [(label, tree, workers) for workers in args.workers for label, tree in trees]
    for scheme in args.schemes:
        for label, tree, workers in runs:
            r = cold_start(scheme, args.n, workers, tree=tree)
            shown = "unset" if workers is None else workers
            print(f"| {scheme} | {label} | {shown} | {r['faces']} | {args.n} | {r['points']} | {r['import']:.1f} | "
                  f"{r['wall']:.1f} | {r['cpu']:.1f} | {r['children']:.1f} | {r['layout'][0]:.1f}, {r['layout'][1]:.1f} |",
                  flush=True)
    if args.profile:
        cold_start(args.profile, args.n, args.workers[0], profile=True, top=args.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
