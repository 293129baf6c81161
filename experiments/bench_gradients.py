"""Gradients and JVPs of Surface's points and normals (float32) on the benchmark cages, against XLA's formulations.

    python experiments/bench_gradients.py [--n 8 16] [--schemes catmull-clark loop butterfly kobbelt]

The cages are those of ``bench_surface.py`` (about 10k faces). For each
scheme and n it times, jitted, after compilation, the median of 9 calls
(Surface's gradient and its peer's called in turn, so that both see the
same spells of this VM's noisy timing):

* ``primal``: ``points_and_normals`` (the fused call on the CPU), for scale, and
  ``primal_points``: ``points``; each timed in turn with the gradients (its median
  from the gradients' turns), so that the ratios to them come from the same spells;
* ``grad points``: the gradient of ``sum(w * points)`` for a random ``w``,
  the reverse pass of a least-squares fit;
* ``grad normals``: the gradient of ``sum(w * points) + sum(w * normals)``,
  as in a fit with ``FitEnergy(differentiate_normals=True)``;
* ``jvp points``: ``jax.jvp`` of ``points`` (forward mode, as ``jacfwd``,
  ``jax.linearize`` and Gauss-Newton's Jacobian products take it).

Peers in the same run: for the gradients, the same gradients taken by
differentiating the formulation that writes each block in place
(``_evaluate(..., in_place=True)``, the primal's form, and what Surface
differentiated before 2026-12-13); Surface transposes the form that
concatenates the blocks, and both give the same rows. For the JVP, the JVP
of that concatenating form (what Surface's JVP was before 2026-12-20; its
points are now a linear map whose tangent is the same map, the fused call
on the CPU).
"""

from __future__ import annotations

import json
import resource
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_surface import _setup  # noqa: E402

from subdiv_jax.evaluation.surface import Surface, _evaluate, _xla_points_and_normals  # noqa: E402


def _medians_in_turn(functions, repeats=9, warm_up_seconds=1.0) -> list[float]:
    """Median seconds of each function (no arguments), called in turn ``repeats`` times after
    compiling and a second of calls in turn (see ``bench_surface._median``)."""
    end = time.perf_counter() + warm_up_seconds
    for function in functions:
        jax.block_until_ready(function())
    while time.perf_counter() < end:
        for function in functions:
            jax.block_until_ready(function())
    times = [[] for _ in functions]
    for _ in range(repeats):
        for function, spent in zip(functions, times):
            start = time.perf_counter()
            jax.block_until_ready(function())
            spent.append(time.perf_counter() - start)
    return [float(np.median(spent)) for spent in times]


def main() -> int:
    args, cages = _setup(__doc__.splitlines()[0], [8, 16])
    for scheme, cage in cages.items():
        control = jnp.asarray(cage.vertices, dtype=jnp.float32)
        for n in args.n:
            surface = Surface(cage, scheme, n, progress=True)
            layout = surface.layout
            w = jax.random.normal(jax.random.key(0), (layout.num_points, 3), jnp.float32)

            def xla_points(p, in_place=True):
                return _evaluate(layout, p, layout.groups, ("values",), in_place=in_place)[0]

            losses = {
                "grad_points": (lambda p, w: jnp.sum(w * surface.points(p)),
                                lambda p, w: jnp.sum(w * xla_points(p))),
                "grad_normals": (lambda p, w: jnp.sum(w * sum(surface.points_and_normals(p))),
                                 lambda p, w: jnp.sum(w * sum(_xla_points_and_normals(layout, p, in_place=True)))),
            }
            row = {"scheme": scheme, "faces": len(cage.faces), "n": n, "points": layout.num_points}
            primals = [partial(jax.jit(surface.points_and_normals), control), partial(jax.jit(surface.points), control)]
            for name, pair in losses.items():
                gradients = [partial(jax.jit(jax.grad(loss)), control, w) for loss in pair]
                primal, primal_points, row[f"{name}_seconds"], row[f"{name}_in_place_seconds"] = _medians_in_turn(
                    primals + gradients)
                row[f"{name}_primal_seconds"], row[f"{name}_primal_points_seconds"] = primal, primal_points
                row[f"{name}_ratio_vs_in_place"] = row[f"{name}_seconds"] / row[f"{name}_in_place_seconds"]
                row[f"{name}_ratio_vs_primal"] = row[f"{name}_seconds"] / primal
                row[f"{name}_ratio_vs_primal_points"] = row[f"{name}_seconds"] / primal_points
            tangent = jax.random.normal(jax.random.key(1), control.shape, jnp.float32)
            jvps = [partial(jax.jit(lambda p, t, f=f: jax.jvp(f, (p,), (t,))), control, tangent)
                    for f in (surface.points, partial(xla_points, in_place=False))]
            row["jvp_points_seconds"], row["jvp_points_concatenated_seconds"] = _medians_in_turn(jvps)
            row["jvp_points_ratio_vs_concatenated"] = row["jvp_points_seconds"] / row["jvp_points_concatenated_seconds"]
            row["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
