"""Trace and first-call seconds of jitted gradients on the Spot cage, and the fused calls' group-buffer work in them.

    python experiments/bench_trace.py [--n 16] [--schemes catmull-clark loop]

Per scheme (the shipped Spot cage, fan-triangulated for Loop and Butterfly),
for ``grad`` of ``sum(w * points)`` and of ``sum(w * (points + normals))``
(float32), each a new ``jax.jit``: the seconds of ``lower`` (the trace), of
the first call (compilation and a run) and of a second call, and how often
and how long the trace asked ``native._group_buffers`` for the fused calls'
buffers (built once per layout and key; the first trace of a layout also
rounds its groups' float rows). Run it with ``PYTHONPATH`` naming a tree to
time that tree.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp

import subdiv_jax
from subdiv_jax import Surface, load_cage
from subdiv_jax.data import example_path
from subdiv_jax.evaluation import native
from subdiv_jax.topology.cage import Cage


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=16)
    parser.add_argument("--schemes", nargs="+", default=["catmull-clark", "loop"])
    args = parser.parse_args()
    calls, spent, inner = [0], [0.0], native._group_buffers

    def counted(*arguments, **keywords):
        calls[0] += 1
        start = time.perf_counter()
        try:
            return inner(*arguments, **keywords)
        finally:
            spent[0] += time.perf_counter() - start

    native._group_buffers = counted
    base = load_cage(example_path("spot"))
    for scheme in args.schemes:
        cage = base
        if scheme in ("loop", "loop-warren", "butterfly"):
            cage = Cage.from_arrays(base.vertices, [(f[0], f[k], f[k + 1]) for f in base.faces for k in range(1, len(f) - 1)])
        surface = Surface(cage, scheme, args.n, progress=False)
        control = jnp.asarray(cage.vertices, jnp.float32)
        w = jax.random.normal(jax.random.key(0), (surface.layout.num_points, 3), jnp.float32)
        row = {"tree": subdiv_jax.__file__, "scheme": scheme, "n": args.n, "points": surface.layout.num_points}
        losses = {"grad_points": lambda p: jnp.sum(w * surface.points(p)),
                  "grad_normals": lambda p: jnp.sum(w * sum(surface.points_and_normals(p)))}
        for name, loss in losses.items():
            calls[0], spent[0] = 0, 0.0
            gradient = jax.jit(jax.grad(loss))
            start = time.perf_counter()
            gradient.lower(control)
            traced = time.perf_counter() - start
            start = time.perf_counter()
            jax.block_until_ready(gradient(control))
            first = time.perf_counter() - start
            start = time.perf_counter()
            jax.block_until_ready(gradient(control))
            row[name] = {"trace_s": traced, "first_call_s": first, "second_call_s": time.perf_counter() - start,
                         "group_buffer_calls": calls[0], "group_buffer_s": spent[0]}
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
