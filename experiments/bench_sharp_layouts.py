"""Layout build time of semi-sharp OpenSubdiv shapes, against another source tree of subdiv_jax (same run).

    python experiments/bench_sharp_layouts.py --peer /tmp/peer [--n 5] [--shapes catmark_helmet catmark_bishop] [--repeat 1]

Semi-sharp creases are refined exactly, level by level (docs/src/sharp.md), so
a shape with sharpness 6 to 8 on most edges spends its build in exact
refinement and matching. Each shape's ``surface_layout(load_cage(path),
"catmull-clark", n)`` is built in a fresh process, alternately with this
tree's ``subdiv_jax`` and with the peer's (a checkout of another commit,
e.g. ``git archive <commit> subdiv_jax | tar -x -C /tmp/peer``: its folder
holds ``subdiv_jax/``), so that both meet the same machine load; the exact
tables come from the disk cache in both (run once before timing to fill it).
Printed per shape and tree: wall and CPU seconds (the CPU time of the build,
steadier than the wall time on a shared machine) and a digest of every array
of the float layout (integer arrays by value, whatever their width): the two
trees must give the same digest (bitwise identical layouts) where neither
changed a result.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

SHAPES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "opensubdiv" / "shapes"
HERE = Path(__file__).resolve().parents[1]

# Run in the child process, with the tree to time first on sys.path.
_CHILD = r"""
import dataclasses, hashlib, json, resource, sys, time
import numpy as np
import subdiv_jax
from subdiv_jax.topology.layout import surface_layout

def digest(obj, h):
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "iu":  # integers by value: an index array in int32 is the same layout
            obj = obj.astype(np.int64)
        h.update(str((obj.dtype, obj.shape)).encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            h.update(f.name.encode())
            # The scheme and a group's table are named by what they hold, not by their repr (which has addresses).
            digest(value.name if f.name == "scheme" else type(value).__name__ if f.name == "table" else value, h)
    elif isinstance(obj, (tuple, list)):
        h.update(b"(")
        for x in obj:
            digest(x, h)
        h.update(b")")
    else:
        h.update(repr(obj).encode())

def array_bytes(obj, seen):
    # Bytes of the arrays reachable from obj, each array once.
    if isinstance(obj, np.ndarray):
        base = obj if obj.base is None else obj.base
        if id(base) in seen:
            return 0
        seen.add(id(base))
        return base.nbytes if isinstance(base, np.ndarray) else obj.nbytes
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return sum(array_bytes(getattr(obj, f.name), seen) for f in dataclasses.fields(obj) if f.name != "table")
    if isinstance(obj, dict):
        return sum(array_bytes(x, seen) for x in obj.values())
    return sum(array_bytes(x, seen) for x in obj) if isinstance(obj, (tuple, list)) else 0

# argv: cage, n (an integer, or a .npy file of per-face counts), scheme, builds (the later ones in this process)
path, n, scheme, builds = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
n = int(n) if n.isdigit() else np.load(n)
times = []
for _ in range(builds):
    cage = subdiv_jax.load_cage(path)
    if not times:
        with open("/proc/self/statm") as statm:
            resident = int(statm.read().split()[1]) * resource.getpagesize()
    wall, cpu = time.perf_counter(), time.process_time()
    layout = surface_layout(cage, scheme, n, progress=False)
    times.append((time.perf_counter() - wall, time.process_time() - cpu))
h = hashlib.sha256()
digest(layout, h)
print(json.dumps({"file": subdiv_jax.__file__, "wall": times[0][0], "cpu": times[0][1], "digest": h.hexdigest()[:16],
                  "faces": len(cage.faces), "again": times[1:], "layout_mib": array_bytes(layout, set()) / 2**20,
                  "peak_mib": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - resident) / 2**20}))
"""


def build(tree: Path, path: Path, n, scheme: str = "catmull-clark", builds: int = 1) -> dict:
    """A fresh process's build with ``tree``'s subdiv_jax (``builds`` > 1: more in the same process, timed in
    ``again``); ``n`` an integer or the path of a .npy file of per-face counts. Also the layout's array
    MiB and the build's peak resident MiB above the process's before it (``layout_mib``, ``peak_mib``)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    # In the tree's folder: ``python -c`` puts the working folder first on sys.path.
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path), str(n), scheme, str(builds)], env=env, cwd=tree,
                         capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{tree} on {path.name}: {out.stderr.strip().splitlines()[-1]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not result["file"].startswith(str(tree)):
        raise RuntimeError(f"{tree}: imported {result['file']} instead")
    return result


def main() -> int:
    from bench_surface import cpu_line

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer", type=Path, required=True, help="a folder holding another tree's subdiv_jax/")
    parser.add_argument("--n", type=int, default=5)
    parser.add_argument("--shapes", nargs="+", default=["catmark_helmet", "catmark_pawn", "catmark_rook", "catmark_bishop",
                                                         "catmark_car"])
    parser.add_argument("--repeat", type=int, default=1, help="builds per shape and tree (alternating)")
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores; {cpu_line()}")
    trees = {"this tree": HERE, "peer": args.peer.resolve()}
    print("| shape | faces | n | this tree: wall, CPU s | peer: wall, CPU s | CPU peer / this | same layout |")
    print("|---|---|---|---|---|---|---|")
    for name in args.shapes:
        runs: dict[str, list[dict]] = {label: [] for label in trees}
        for _ in range(args.repeat):
            for label, tree in trees.items():
                runs[label].append(build(tree, SHAPES / f"{name}.obj", args.n))
        best = {label: min(r, key=lambda x: x["cpu"]) for label, r in runs.items()}
        same = len({r["digest"] for rs in runs.values() for r in rs}) == 1
        mine, peer = best["this tree"], best["peer"]
        print(f"| {name} | {mine['faces']} | {args.n} | {mine['wall']:.1f}, {mine['cpu']:.1f} | {peer['wall']:.1f}, "
              f"{peer['cpu']:.1f} | {peer['cpu'] / mine['cpu']:.2f} | {'yes' if same else 'NO'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
