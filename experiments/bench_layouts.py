"""Layout build time and memory at n = 16 and adaptive, against another tree and OpenSubdiv (same run).

    python experiments/bench_layouts.py [--peer /tmp/peer] [--n 16] [--schemes catmull-clark loop butterfly kobbelt]
        [--adaptive-schemes catmull-clark loop butterfly kobbelt] [--largest 32] [--builds 2]

Uniform: ``surface_layout(cage, scheme, n)`` on the cages of experiments/bench_surface.py
(the Spot cage split three times at edge midpoints, 11712 quads; the
low-resolution Spot remesh refined once with Loop, 6616 triangles). Adaptive:
per-face counts drawn uniformly from 1..``--largest`` (seed 0) on the Spot
cage split once (732 quads) and the low-resolution remesh (1654 triangles).
Each build runs in a fresh process (experiments/bench_sharp_layouts.py's
child), with this tree and, given ``--peer`` (a folder holding another
tree's ``subdiv_jax/``, e.g. ``git archive <commit> subdiv_jax | tar -x -C
/tmp/peer``), with the peer's, alternately, the exact tables from the disk
cache (a first build per scheme fills it, untimed); each process then builds
the layout once more, the tables in memory (``again``). Printed: wall and CPU
seconds (the machine may be shared: CPU seconds are the steadier figure),
the layout's arrays and the build's peak resident memory above the process's
before it (MiB), whether both trees give bitwise the same layout, and for
Catmull-Clark and Loop OpenSubdiv 3.5's limit stencils at the same samples
(experiments/opensubdiv/limit_bench.cpp: adaptive refinement, isolation 4,
then the limit stencil table of every ptex face's (i/n, j/n); its build's
wall and CPU seconds, the stencil table's MiB and its peak resident MiB).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from _opensubdiv import opensubdiv_binary
from bench_sharp_layouts import HERE, build
from bench_surface import SHARED, _refined, cpu_line
from subdiv_jax.data import example_path
from subdiv_jax.fitting import write_cage
from subdiv_jax.topology.cage import Cage, load_cage

TRIANGLE_SCHEMES = ("loop", "loop-warren", "butterfly")


def _write(cage: Cage, path: Path) -> Path:
    write_cage(path, cage)
    return path


def _opensubdiv(binary: Path, path: Path, scheme: str, n: int) -> dict:
    kind = "loop" if scheme == "loop" else "catmark"
    out = subprocess.run([str(binary), str(path), kind, str(n), "1"], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _row(label: str, scheme: str, faces: int, n: str, runs: dict, osd: dict | None) -> str:
    mine = runs["this tree"]
    again = lambda run: f"{run['again'][0][1]:.2f}" if run["again"] else "-"  # noqa: E731
    cells = [label, scheme, str(faces), n, f"{mine['wall']:.2f}, {mine['cpu']:.2f}", again(mine)]
    if "peer" in runs:
        peer = runs["peer"]
        cells += [f"{peer['wall']:.2f}, {peer['cpu']:.2f}", again(peer), f"{peer['cpu'] / mine['cpu']:.1f}",
                  "yes" if peer["digest"] == mine["digest"] else "NO"]
    cells += [f"{mine['layout_mib']:.0f}", f"{mine['peak_mib']:.0f}"]
    if osd is not None:
        cells += [f"{osd['build_seconds']:.2f}, {osd['build_cpu_seconds']:.2f}",
                  f"{mine['cpu'] / osd['build_cpu_seconds']:.2f}",
                  f"{osd['stencil_mib']:.0f}", f"{osd['peak_rss_mib']:.0f}"]
    else:
        cells += ["-"] * 4
    return "| " + " | ".join(cells) + " |"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer", type=Path, help="a folder holding another tree's subdiv_jax/")
    parser.add_argument("--n", type=int, default=16)
    parser.add_argument("--schemes", nargs="*", default=["catmull-clark", "loop", "butterfly", "kobbelt"])
    parser.add_argument("--adaptive-schemes", nargs="*", default=["catmull-clark", "loop", "butterfly", "kobbelt"])
    parser.add_argument("--largest", type=int, default=32, help="adaptive counts are drawn from 1..largest")
    parser.add_argument("--builds", type=int, default=2, help="builds per process (the later ones: 'again')")
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores; {cpu_line()}")
    folder = Path(tempfile.mkdtemp(prefix="subdiv-jax-layouts-"))
    spot = load_cage(example_path("spot"))
    remesh = load_cage(SHARED / "targets" / "spot_remeshed_tri_lowres.obj")
    cages = {"uniform": {"quads": _write(_refined(spot, "bilinear", 3), folder / "quads.obj"),
                         "triangles": _write(_refined(remesh, "loop", 1), folder / "triangles.obj")},
             "adaptive": {"quads": _write(_refined(spot, "bilinear", 1), folder / "quads-1000.obj"),
                          "triangles": _write(remesh, folder / "triangles-1000.obj")}}
    osd = opensubdiv_binary("limit_bench", folder)
    trees = {"this tree": HERE} | ({"peer": args.peer.resolve()} if args.peer else {})
    header = ["layout", "scheme", "faces", "n", "this tree: wall, CPU s", "again: CPU s"]
    if args.peer:
        header += ["peer: wall, CPU s", "peer again: CPU s", "CPU peer / this", "same layout"]
    header += ["layout MiB", "peak MiB", "OSD stencils: wall, CPU s", "CPU ours / OSD", "OSD stencil MiB", "OSD peak MiB"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    work = [("uniform", scheme, args.n) for scheme in args.schemes]
    work += [("adaptive", scheme, None) for scheme in args.adaptive_schemes]
    for label, scheme, n in work:
        path = cages[label]["triangles" if scheme in TRIANGLE_SCHEMES else "quads"]
        if n is None:
            faces = len(load_cage(path).faces)
            counts = np.random.default_rng(0).integers(1, args.largest + 1, faces)
            n = folder / f"counts-{faces}.npy"
            np.save(n, counts)
            shown = f"1..{args.largest}"
        else:
            shown = str(n)
        build(HERE, path, n, scheme)  # fills the disk cache with every table this layout needs
        runs = {name: build(tree, path, n, scheme, builds=args.builds) for name, tree in trees.items()}
        peered = osd is not None and label == "uniform" and scheme in ("catmull-clark", "loop")
        peer = _opensubdiv(osd, path, scheme, int(n)) if peered else None
        print(_row(label, scheme, runs["this tree"]["faces"], shown, runs, peer), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
