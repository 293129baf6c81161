"""CPU seconds of the fused kernel's first build: this tree's per-dtype libraries against a peer's products.cc.

    python experiments/bench_native_build.py [--peer /tmp/peer] [--repeats 2] [--flags -O3]

Each build is the command ``subdiv_jax.evaluation.native`` runs (its compiler,
flags, ``-march=native`` and jaxlib's FFI headers), into a temporary folder:
this tree's ``products.cc`` with ``-DSUBDIV_JAX_FLOAT_BITS=32`` and ``=64``
(the libraries a first float32 or float64 ``Surface`` builds), and with
``--peer`` (a folder holding another tree's ``subdiv_jax/``) that tree's
``products.cc`` as it is, all in turn ``--repeats`` times so that each meets
the same machine load. ``--flags`` replaces the optimisation level (e.g.
``-O2``). Printed per build: wall seconds and the compiler's user + system
CPU seconds.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))
from subdiv_jax.evaluation import native  # noqa: E402

SOURCE = Path("subdiv_jax") / "evaluation" / "native" / "products.cc"


def _build(source: Path, defines: list[str], level: str, folder: Path) -> tuple[float, float]:
    """Wall and children's CPU seconds of one build of ``source``."""
    flags = [level if flag.startswith("-O") else flag for flag in native._FLAGS]
    command = [native._compiler(), *flags, "-march=native", *defines, "-isystem", jax.ffi.include_dir(), str(source),
               "-o", str(folder / "products.so")]
    before, start = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    subprocess.run(command, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter() - start, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer", type=Path, help="a folder holding another tree's subdiv_jax/")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--flags", default="-O3", help="the optimisation level")
    args = parser.parse_args()
    sys.path.insert(0, str(HERE / "experiments"))
    from bench_surface import cpu_line

    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {os.cpu_count()} logical cores; {cpu_line()}; load {os.getloadavg()[0]:.1f}")
    builds = [(f"this tree, float{bits}", HERE / SOURCE, [f"-DSUBDIV_JAX_FLOAT_BITS={bits}"]) for bits in (32, 64)]
    if args.peer:
        builds.insert(0, ("peer, as it builds", args.peer.resolve() / SOURCE, []))
    print("| build | flags | wall s | CPU s |\n|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="subdiv-jax-build-") as folder:
        for _ in range(args.repeats):
            for label, source, defines in builds:
                wall, cpu = _build(source, defines, args.flags, Path(folder))
                print(f"| {label} | {args.flags} | {wall:.1f} | {cpu:.1f} |", flush=True)
    print(f"load after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
