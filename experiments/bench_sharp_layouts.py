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
of the float layout: the two trees must give the same digest (bitwise
identical layouts) where neither changed a result.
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
import dataclasses, hashlib, json, sys, time
import numpy as np
import subdiv_jax
from subdiv_jax.topology.layout import surface_layout

def digest(obj, h):
    if isinstance(obj, np.ndarray):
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

path, n = sys.argv[1], int(sys.argv[2])
cage = subdiv_jax.load_cage(path)
wall, cpu = time.perf_counter(), time.process_time()
layout = surface_layout(cage, "catmull-clark", n, progress=False)
wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
h = hashlib.sha256()
digest(layout, h)
print(json.dumps({"file": subdiv_jax.__file__, "wall": wall, "cpu": cpu, "digest": h.hexdigest()[:16],
                  "faces": len(cage.faces)}))
"""


def build(tree: Path, path: Path, n: int) -> dict:
    """One build in a fresh process with ``tree``'s subdiv_jax."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    # In the tree's folder: ``python -c`` puts the working folder first on sys.path.
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path), str(n)], env=env, cwd=tree, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{tree} on {path.name}: {out.stderr.strip().splitlines()[-1]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not result["file"].startswith(str(tree)):
        raise RuntimeError(f"{tree}: imported {result['file']} instead")
    return result


def _cpu_model() -> str:
    try:
        lines = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
    except OSError:
        return platform.processor() or "?"
    fields = dict(line.split(":", 1) for line in lines if ":" in line)
    flags = fields.get("Flags", "").split()
    return f"{fields.get('Model name', '?').strip()}, avx512f {'yes' if 'avx512f' in flags else 'no'}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer", type=Path, required=True, help="a folder holding another tree's subdiv_jax/")
    parser.add_argument("--n", type=int, default=5)
    parser.add_argument("--shapes", nargs="+", default=["catmark_helmet", "catmark_pawn", "catmark_rook", "catmark_bishop",
                                                         "catmark_car"])
    parser.add_argument("--repeat", type=int, default=1, help="builds per shape and tree (alternating)")
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, {_cpu_model()}")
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
