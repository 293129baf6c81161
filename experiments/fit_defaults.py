"""Do ``subdiv-jax fit``'s defaults work on rough cages? Defaults against ``--stiffness 1`` (issue 21).

Run from the repository root (long: about a minute per fit on 2 cores):

    python experiments/fit_defaults.py                                  # the matrix of the report
    python experiments/fit_defaults.py --noise gaussian --seeds 0 --targets dense --settings default

* Cage: Spot's Catmull-Clark cage (``spot_control_mesh.obj``, 188 vertices).
* Rough start: scaled by (1.10, 0.92, 1.05) about the centre of its bounding box
  (``--about origin``: about the origin, as ``fit_spot.py``), plus noise of
  ``--amplitude`` (default 2%) of the target's bounding-box diagonal ``d``:

  - ``gaussian``: every coordinate of every vertex N(0, (0.02 d)^2) (``fit_spot.py``'s model:
    a vertex moves 0.02 d sqrt(3) = 3.5% of d RMS);
  - ``uniform``: every coordinate uniform in [-0.02 d, 0.02 d];
  - ``direction``: every vertex moved by exactly 0.02 d along a uniformly random direction.

  Close start (``--cages close``): no scaling, Gaussian noise of 0.2% of d.
* Targets: ``dense``: ``spot_triangulated.obj`` (2930 welded vertices with normals, a dense
  triangulation of the cage's limit surface), as the CLI reads it; ``own``: the unperturbed
  cage's exact n = 8 limit samples with their exact normals, its tessellation as the mesh.
* Settings: the CLI's defaults (``levels = (1, 2)``, 30 iterations, Gauss-Newton, ...) with
  ``stiffness`` left to fit's default (``default``: ``"auto"``, annealing when the first
  correspondences show folds), ``()`` (``off``: the default before issue 21) or
  ``stiffness_schedule(1)`` (``stiffness1``, the CLI's ``--stiffness 1``). The surfaces are built
  once (not timed); seconds are the fit's correspondences and solves (compilation of the first fit
  in the process included), as the CLI's ``solve``.
* Figures: the fit report's, in % of d: RMS and max (Hausdorff) of exact point-to-triangle
  distances both ways at the finest n (2), as the CLI's summary prints them. Also, at the start
  (first correspondences at n = 1), the fraction of pairs with opposing normals
  (:func:`subdiv_jax.fitting.folded_fraction`: what ``stiffness="auto"`` tests).

Writes one JSON line per fit to ``--output`` (default: ``fit_defaults.jsonl`` in the temp folder).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # as the CLI

import numpy as np  # noqa: E402

from subdiv_jax.data import example_path  # noqa: E402
from subdiv_jax.evaluation.surface import Surface  # noqa: E402
from subdiv_jax.fitting import NOISE_MODELS, fit, folded_fraction, load_target, nearest_correspondences, perturbed_cage, stiffness_schedule  # noqa: E402
from subdiv_jax.topology.cage import Cage, load_cage  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
RESULTS = Path(tempfile.gettempdir()) / "subdiv-jax-experiments"
SCALE = np.array([1.10, 0.92, 1.05])


def start_cage(cage: Cage, kind: str, model: str, seed: int, diagonal: float, amplitude: float, about: str) -> Cage:
    if kind == "close":
        return perturbed_cage(cage, 1.0, 0.002, seed, diagonal=diagonal)
    return perturbed_cage(cage, SCALE, amplitude, seed, diagonal=diagonal, centre=None if about == "centre" else 0,
                          model=model)


def targets(cage: Cage, names):
    out = {}
    for name in names:
        if name == "dense":
            t = load_target(DATA / "targets" / "spot_triangulated.obj")
            out[name] = (t.points, t.normals, (t.vertices, t.triangles))
        elif name == "own":
            fine = Surface(cage, "catmull-clark", 8, progress=False)
            points, normals = (np.asarray(x, np.float64) for x in fine.points_and_normals(cage.vertices))
            out[name] = (points, normals, (points, fine.triangles))
        else:
            raise ValueError(f"unknown target {name!r}; choose dense or own")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cages", default="rough,close", help="rough and/or close")
    parser.add_argument("--noise", default="gaussian,direction", help=f"rough cages' noise models: {', '.join(NOISE_MODELS)}")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--targets", default="dense,own")
    parser.add_argument("--settings", default="default,stiffness1", help="default (auto), off (stiffness=()), stiffness1")
    parser.add_argument("--amplitude", type=float, default=0.02, help="rough noise, fraction of the diagonal")
    parser.add_argument("--about", default="centre", choices=("centre", "origin"))
    parser.add_argument("--output", default=str(RESULTS / "fit_defaults.jsonl"))
    parser.add_argument("--warmup", action="store_true", help="one untimed fit first (compilation), for timings")
    parser.add_argument("--repeat", type=int, default=1, help="run each setting this many times, interleaved")
    args = parser.parse_args()

    cage = load_cage(example_path("spot"))
    surfaces = {n: Surface(cage, "catmull-clark", n, progress=False) for n in (1, 2)}
    all_targets = targets(cage, args.targets.split(","))
    settings = {"default": {}, "stiffness1": {"stiffness": stiffness_schedule(1.0)}, "off": {"stiffness": ()}}
    if args.warmup:
        points, normals, mesh = next(iter(all_targets.values()))
        fit(cage, "catmull-clark", points, normals, levels=(1, 2), iterations=2, target_mesh=mesh, surfaces=surfaces,
            progress=False)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    cases = []
    for kind in args.cages.split(","):
        models = args.noise.split(",") if kind == "rough" else ["gaussian"]
        seeds = [int(s) for s in args.seeds.split(",")] if kind == "rough" else [0]
        cases += [(kind, model, seed) for model in models for seed in seeds]
    print("| cage | noise | seed | target | setting | folded % | annealed | RMS % | max % | outer it. | solve s |")
    print("|" + " --- |" * 11, flush=True)
    with open(args.output, "a") as log:
        for kind, model, seed in cases:
            for target_name, (points, normals, mesh) in all_targets.items():
                diagonal = float(np.linalg.norm(np.ptp(points, axis=0)))
                start = start_cage(cage, kind, model, seed, diagonal, args.amplitude, args.about)
                first, first_normals = (np.asarray(x, np.float64) for x in surfaces[1].points_and_normals(start.vertices))
                folded = folded_fraction(first_normals, normals, nearest_correspondences(first, points))
                for setting in args.settings.split(",") * args.repeat:
                    tick = time.perf_counter()
                    result = fit(start, "catmull-clark", points, normals, levels=(1, 2), iterations=30,
                                 target_mesh=mesh, surfaces=surfaces, progress=False, **settings[setting])
                    r = result.report
                    row = {"cage": kind, "noise": model if kind == "rough" else "gaussian 0.2%", "seed": seed,
                           "target": target_name, "setting": setting, "about": args.about,
                           "amplitude": args.amplitude if kind == "rough" else 0.002,
                           "folded_percent": 100 * folded, "annealed": r.annealed,
                           "rms_percent": r.rms_percent, "max_percent": r.max_percent,
                           "outer_iterations": r.iterations, "solve_seconds": r.solve_seconds,
                           "wall_seconds": time.perf_counter() - tick}
                    log.write(json.dumps(row) + "\n")
                    log.flush()
                    print(f"| {kind} | {row['noise']} | {seed} | {target_name} | {setting} | {row['folded_percent']:.2f} | "
                          f"{'yes' if row['annealed'] else 'no'} | {r.rms_percent:.4f} | {r.max_percent:.3f} | "
                          f"{r.iterations} | {r.solve_seconds:.1f} |", flush=True)


if __name__ == "__main__":
    main()
