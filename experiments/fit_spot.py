"""Fit perturbed Spot cages to the dense Spot mesh, four schemes, against an Adam-on-Chamfer baseline.

Run from the repository root:

    python experiments/fit_spot.py                      # all schemes, figures into docs/src/images/
    python experiments/fit_spot.py --schemes catmull-clark
    python experiments/fit_spot.py --open               # the open cage and target: catmull-clark, loop

* Target: ``../shared/data/targets/spot_triangulated.obj`` (2930 welded
  vertices with vertex normals; a dense triangulation of Spot's
  Catmull-Clark limit surface).
* Cages: ``spot_control_mesh.obj`` (188 vertices, 180 quads, triangles and
  pentagons) for catmull-clark and kobbelt. Kobbelt's rules need a quad net,
  so its surface of this cage is that of the midpoint split (734 vertices,
  all quads) with the new vertices pinned to averages; kobbelt is also fitted
  on that quad net with every vertex free. For loop and butterfly a
  triangle cage made from it (quads split along the shorter diagonal,
  n-gons fanned, then every triangle split 1-to-4 at edge midpoints: 746
  vertices, 1488 triangles; the split keeps extraordinary vertices apart).
* Perturbation (heavy): anisotropic scaling (1.10, 0.92, 1.05) about the
  origin and Gaussian noise of 2% of the bounding-box diagonal on every
  coordinate of every cage vertex.
* Ours: ``subdiv_jax.fit`` (Gauss-Newton, plus Levenberg-Marquardt and BFGS
  for catmull-clark), coarse to fine n = 1, 2 for the Spot cage, n = 2 for
  Kobbelt's quad net and the triangle cage, with the annealed membrane term
  ``stiffness_schedule()`` (weight 1, halved over the first 12 outer iterations).
* Baseline: Adam (plain JAX, learning rate 1e-3 of the diagonal) on the
  symmetric Chamfer loss between the exact samples at the finest n and the
  target points (nearest pairs by KD-tree at every step), for the wall time
  of our Gauss-Newton fit and at least 1500 steps; reported at equal time
  and at the end.
* Distances: exact point-to-triangle distances, target vertices to the
  fitted limit tessellation and tessellation points to the target mesh,
  in % of the target's bounding-box diagonal; max = Hausdorff (both ways).
  Measured at the finest fitting resolution and at n = 8, which sees the
  limit surface between the fitted samples.

``--open``: the same on ``spot_open_control_mesh.obj`` (Spot with its legs cut
off: 155 vertices, 140 faces, four boundary loops) and the open target
``spot_open_triangulated.obj`` (2236 vertices; an approximate pair): the
fit leaves out pairs that end on the target's boundary and matches rim to
rim where the two rims disagree (:mod:`subdiv_jax.fitting.correspondences`);
the Adam baseline does neither. The target's rim is jagged (its triangles
below y = -0.30 were removed: a zigzag 3.6% of the diagonal tall), which a
smooth rim of four control points per leg cannot follow, so the table also
gives the largest distance without the rims (target points on the target's
boundary, samples on the surface's). ``experiments/spot_open_rim_bound.py``
measures the floor that zigzag sets for a rim running round each leg at one
height (1.36% Hausdorff). ``catmull-clark-net`` (on by default with
``--open``) fits the cage after one exact Catmull-Clark step instead: the
same limit surface with eight control points per leg rim, as Loop's
1-to-4 split triangle cage has.

Writes ``fit_spot.json`` (``fit_spot_open.json``; in the temp folder: ``subdiv-jax-experiments/``) and,
unless ``--no-figures``, ``docs/src/images/fit_spot[_open]_convergence.png`` and ``fit_spot[_open]_renders.png``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import jax

jax.config.update("jax_enable_x64", True)  # an experiment script, not library code

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _render import fit_axes  # noqa: E402
from subdiv_jax.evaluation.surface import Surface  # noqa: E402
from subdiv_jax.exact.refinement import refine  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from subdiv_jax.fitting import boundary_edges, boundary_points, fit, load_target, perturbed_cage, point_mesh_distance, stiffness_schedule  # noqa: E402
from subdiv_jax.topology.cage import Cage, load_cage  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
RESULTS = Path(tempfile.gettempdir()) / "subdiv-jax-experiments"  # outputs stay out of the source tree
IMAGES = ROOT / "docs" / "src" / "images"


def triangle_cage(cage: Cage) -> Cage:
    """Quads split along the shorter diagonal, n-gons fanned, then a 1-to-4 midpoint split."""
    V = cage.vertices
    triangles = []
    for face in cage.faces:
        if len(face) == 4:
            a, b, c, d = face
            if np.linalg.norm(V[a] - V[c]) <= np.linalg.norm(V[b] - V[d]):
                triangles += [(a, b, c), (a, c, d)]
            else:
                triangles += [(a, b, d), (b, c, d)]
        else:
            triangles += [(face[0], face[k], face[k + 1]) for k in range(1, len(face) - 1)]
    vertices, midpoint = list(V), {}

    def mid(a, b):
        key = (min(a, b), max(a, b))
        if key not in midpoint:
            midpoint[key] = len(vertices)
            vertices.append((V[a] + V[b]) / 2)
        return midpoint[key]

    faces = []
    for a, b, c in triangles:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        faces += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    return Cage.from_arrays(np.array(vertices), faces)


def refined_net(cage: Cage, scheme: str) -> Cage:
    """The cage after one exact step of the scheme, its vertices then free: for ``bilinear`` the midpoint
    split that Kobbelt's scheme applies to a net with non-quads; for ``catmull-clark`` the same limit
    surface with twice the control points along each rim."""
    step = refine(cage.mesh, scheme)
    weights = np.zeros((len(step.rows), len(cage.vertices)))
    for fine, row in enumerate(step.rows):
        for coarse, weight in row.items():
            weights[fine, coarse] = float(weight)
    return Cage(weights @ cage.vertices, step.mesh)


def distances(surface: Surface, control, target) -> dict:
    """Exact distances both ways in % of the diagonal; on open meshes also without the rims
    (target points on the target's boundary, surface points on the surface's)."""
    points = np.asarray(surface.points(jnp.asarray(control)), np.float64)
    to_surface = point_mesh_distance(target.points, points, surface.triangles)
    to_target = point_mesh_distance(points, target.vertices, target.triangles)
    d = target.diagonal
    target_rim = boundary_points(boundary_edges(target.triangles), len(target.vertices))[cKDTree(target.vertices).query(target.points)[1]]
    surface_rim = boundary_points(boundary_edges(surface.triangles), len(points))
    inner = np.concatenate([to_surface[~target_rim], to_target[~surface_rim]])
    return {
        "max_without_rims_percent": 100 * float(inner.max()) / d,
        "rms_without_rims_percent": 100 * float(np.sqrt(np.mean(inner**2))) / d,
        "rms_target_to_surface_percent": 100 * float(np.sqrt(np.mean(to_surface**2))) / d,
        "rms_surface_to_target_percent": 100 * float(np.sqrt(np.mean(to_target**2))) / d,
        "max_target_to_surface_percent": 100 * float(to_surface.max()) / d,
        "max_surface_to_target_percent": 100 * float(to_target.max()) / d,
        "rms_percent": 100 * float(np.sqrt(np.mean(np.concatenate([to_surface, to_target]) ** 2))) / d,
        "hausdorff_percent": 100 * float(max(to_surface.max(), to_target.max())) / d,
        "n": surface.layout.n,
    }


def adam_chamfer(surface: Surface, start, target_, seconds: float, min_steps: int = 1500, lr: float = 1e-3):
    """Adam (plain JAX) on the symmetric Chamfer loss mean_i min_j |x_i - t_j|^2 + mean_j min_i |x_i - t_j|^2.

    The minima are found with KD-trees at every step and the loss is then
    differentiated with those nearest pairs fixed: the same value and (almost
    everywhere) the same gradient as differentiating through the minima, far
    faster than a dense distance matrix.
    """
    from scipy.spatial import cKDTree

    target = jnp.asarray(target_.points)
    tree = cKDTree(target_.points)
    scale = target_.diagonal
    points = jax.jit(surface.points)

    def chamfer(P, nearest_target, nearest_point):
        x = surface.points(P)
        return (jnp.mean(jnp.sum((x - target[nearest_target]) ** 2, axis=-1))
                + jnp.mean(jnp.sum((target - x[nearest_point]) ** 2, axis=-1))) / scale**2

    @jax.jit
    def step(P, m, v, k, nearest_target, nearest_point):
        loss, g = jax.value_and_grad(chamfer)(P, nearest_target, nearest_point)
        m = 0.9 * m + 0.1 * g
        v = 0.999 * v + 0.001 * g**2
        mhat, vhat = m / (1 - 0.9**k), v / (1 - 0.999**k)
        return P - lr * scale * mhat / (jnp.sqrt(vhat) + 1e-12), m, v, loss

    P = jnp.asarray(start)
    m = v = jnp.zeros_like(P)
    snapshots, begin, k = [], time.perf_counter(), 0
    while k < min_steps or time.perf_counter() - begin < seconds:
        k += 1
        x = np.asarray(points(P))
        nearest_target = tree.query(x)[1]
        nearest_point = cKDTree(x).query(target_.points)[1]
        P, m, v, loss = step(P, m, v, jnp.asarray(k, P.dtype), jnp.asarray(nearest_target), jnp.asarray(nearest_point))
        if k % 20 == 1:
            snapshots.append((k, time.perf_counter() - begin, np.asarray(P), float(loss)))
    jax.block_until_ready(P)
    elapsed = time.perf_counter() - begin
    snapshots.append((k, elapsed, np.asarray(P), float("nan")))
    history = []  # measured after the timed run, as for our fit: exact distances at the same n
    for k_, t, control, loss in snapshots:
        d = distances(surface, control, target_)
        history.append({"step": k_, "seconds": t, "chamfer": loss, "rms_percent": d["rms_percent"],
                        "max_percent": d["hausdorff_percent"]})
    at_budget = [h for h in history if h["seconds"] <= seconds] or history[:1]
    return np.asarray(P), {"steps": k, "seconds": elapsed, "history": history, "at_equal_time": at_budget[-1]}


def run_case(name, scheme, cage, start, target, levels, solvers, metric_levels, rim_weight=1.0):
    build = {}
    surfaces = {}
    for n in sorted(set(levels) | set(metric_levels)):
        t = time.perf_counter()
        surfaces[n] = Surface(cage, scheme, n, progress=False)
        build[n] = time.perf_counter() - t
        print(f"[{name}] built {scheme} n = {n} in {build[n]:.1f} s", flush=True)
    case = {"scheme": scheme, "cage": name, "vertices": len(cage.vertices), "faces": len(cage.faces),
            "levels": list(levels), "construction_seconds": build, "fits": {}}
    case["start"] = [distances(surfaces[n], start.vertices, target) for n in metric_levels]
    for solver in solvers:
        result = fit(start, scheme, target.points, target.normals, levels=levels, solver=solver, surfaces=surfaces,
                     iterations=40 if solver != "bfgs" else 10, inner_steps=20 if solver != "bfgs" else 50,
                     target_mesh=(target.vertices, target.triangles), progress=False, rim_weight=rim_weight,
                     stiffness=stiffness_schedule() if solver != "bfgs" else ())
        report = result.report
        entry = {"seconds": report.solve_seconds, "outer_iterations": report.iterations,
                 "inner_steps": report.inner_steps,
                 "history": [vars(r) for r in report.history],
                 "distances": [distances(surfaces[n], result.control, target) for n in metric_levels]}
        case["fits"][solver] = entry
        print(f"[{name}] {report.summary()}", flush=True)
        print(f"[{name}]   exact distances: {entry['distances']}", flush=True)
        if solver == solvers[0]:
            case["control"] = result.control
    budget = case["fits"][solvers[0]]["seconds"]
    P, adam = adam_chamfer(surfaces[max(levels)], start.vertices, target, budget)
    adam["distances"] = [distances(surfaces[n], P, target) for n in metric_levels]
    case["adam"] = adam
    case["adam_control"] = P
    print(f"[{name}] Adam on Chamfer: {adam['steps']} steps in {adam['seconds']:.1f} s: {adam['distances']}", flush=True)
    case["surfaces"] = surfaces
    return case


def figures(cases, target, renders, stem="fit_spot"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    IMAGES.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, case in cases.items():
        for solver, entry in case["fits"].items():
            history = [r for r in entry["history"]]
            t = np.cumsum([r["seconds"] for r in history])
            axes[0].semilogy(t, [r["rms_percent"] for r in history], "-o", ms=2,
                             label=f"{name} {solver}")
        adam = case["adam"]["history"]
        axes[0].semilogy([h["seconds"] for h in adam], [h["rms_percent"] for h in adam], ":",
                         label=f"{name} Adam/Chamfer")
        hist = case["fits"][next(iter(case["fits"]))]["history"]
        axes[1].semilogy(range(len(hist)), [r["energy"] for r in hist], "-o", ms=2, label=name)
    axes[0].set_xlabel("solve time (s)")
    axes[0].set_ylabel("RMS distance, both ways (% of diagonal)")
    axes[0].set_title("Spot: fit vs Adam on Chamfer")
    axes[0].legend(fontsize=6)
    axes[1].set_xlabel("outer iteration (correspondence update)")
    axes[1].set_ylabel("energy (fresh correspondences)")
    axes[1].set_title("Gauss-Newton ICP energy")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(IMAGES / f"{stem}_convergence.png", dpi=110)
    plt.close(fig)

    rows = list(cases)
    fig = plt.figure(figsize=(11, 3.3 * len(rows)))
    for r, name in enumerate(rows):
        case = cases[name]
        tri = renders[f"{name}/triangles"]
        adam = f"Adam on Chamfer, {case['adam']['steps']} steps, {case['adam']['seconds']:.0f} s"
        ours = f"fitted (ours, Gauss-Newton), {case['fits']['gauss-newton']['seconds']:.0f} s"
        panels = [("perturbed start", "start"), (ours, "fit"), (adam, "adam")]
        for c, (title, key) in enumerate(panels):
            ax = fig.add_subplot(len(rows), 3, 3 * r + c + 1, projection="3d")
            points = renders[f"{name}/{key}"]
            dist = point_mesh_distance(points, target.vertices, target.triangles) / target.diagonal * 100
            colours = plt.cm.viridis(np.clip(dist[tri].mean(axis=1) / 1.0, 0, 1))
            shade = np.abs(np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]]))
            shade = 0.55 + 0.45 * shade[:, 0] / (np.linalg.norm(shade, axis=1) + 1e-12)
            colours[:, :3] *= shade[:, None]
            view = points[:, [2, 0, 1]]
            ax.add_collection3d(Poly3DCollection(view[tri], facecolors=colours, linewidths=0))
            fit_axes(ax, view)
            ax.view_init(elev=15, azim=-60)
            ax.set_box_aspect((1, 1, 1), zoom=1.5)
            ax.set_title(f"{name}: {title}\nmax {dist.max():.2f}% of diagonal", fontsize=8)
    fig.suptitle("distance to the target, colour 0 (dark) .. 1% (yellow) of the bounding-box diagonal", fontsize=9)
    fig.tight_layout()
    fig.savefig(IMAGES / f"{stem}_renders.png", dpi=90)
    plt.close(fig)


def table(cases) -> str:
    """A markdown table of the saved results (% of the diagonal; at the finest fitting n, then at n = 8)."""
    lines = ["| scheme | cage | method | build s | solve s | outer it. | inner steps | n | RMS % | Hausdorff % | "
             "t->s RMS / max % | s->t RMS / max % | max % without rims | RMS / Hausdorff % at n = 8 |", "|" + " --- |" * 14]

    def row(case, method, seconds, outer, inner, measured):
        # The fitting levels' surfaces only (the n = 8 one measures distances).
        build = sum(float(v) for n, v in case["construction_seconds"].items() if int(n) in case["levels"])
        d, fine = measured[0], measured[-1]
        return (f"| {case['cage']} | {case['vertices']} v / {case['faces']} f | {method} | {build:.0f} | {seconds:.1f} | "
                f"{outer} | {inner} | {d['n']} | {d['rms_percent']:.4f} | {d['hausdorff_percent']:.3f} | "
                f"{d['rms_target_to_surface_percent']:.4f} / {d['max_target_to_surface_percent']:.3f} | "
                f"{d['rms_surface_to_target_percent']:.4f} / {d['max_surface_to_target_percent']:.3f} | "
                f"{d.get('max_without_rims_percent', float('nan')):.3f} | "
                f"{fine['rms_percent']:.4f} / {fine['hausdorff_percent']:.3f} |")

    for case in cases.values():
        lines.append(row(case, "perturbed start", 0, "", "", case["start"]))
        for solver, entry in case["fits"].items():
            lines.append(row(case, f"ours, {solver}", entry["seconds"], entry["outer_iterations"],
                             entry["inner_steps"], entry["distances"]))
        adam = case["adam"]
        equal = adam["at_equal_time"]
        lines.append(f"| {case['cage']} | | Adam/Chamfer at equal time (step {equal['step']}) | | {equal['seconds']:.1f} | "
                     f"| | {max(case['levels'])} | {equal['rms_percent']:.4f} | {equal['max_percent']:.3f} | | | | |")
        lines.append(row(case, f"Adam/Chamfer, {adam['steps']} steps", adam["seconds"], "", "", adam["distances"]))
        if "true_cage" in case:
            lines.append(row(case, "the published cage (reference)", 0, "", "", case["true_cage"]))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--schemes", default="catmull-clark,kobbelt,kobbelt-net,loop,butterfly",
                        help="kobbelt-net: kobbelt on the Spot cage's quad net, every vertex free; "
                             "catmull-clark-net: catmull-clark on the cage after one Catmull-Clark step")
    parser.add_argument("--open", action="store_true",
                        help="the open Spot cage and target (catmull-clark, catmull-clark-net, loop)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--rim-weight", type=float, default=1.0, help="fit's rim_weight (open cages and targets)")
    parser.add_argument("--output", default=None, help="results JSON (default: fit_spot[_open].json in the temp folder)")
    parser.add_argument("--figures-only", action="store_true", help="redraw the figures from the saved results")
    args = parser.parse_args()
    stem = "fit_spot_open" if args.open else "fit_spot"
    args.output = args.output or str(RESULTS / f"{stem}.json")
    if args.open and args.schemes == parser.get_default("schemes"):
        args.schemes = "catmull-clark,catmull-clark-net,loop"

    target = load_target(DATA / "targets" / ("spot_open_triangulated.obj" if args.open else "spot_triangulated.obj"))
    diagonal = float(np.linalg.norm(np.ptp(target.points, axis=0)))
    target = SimpleNamespace(points=target.points, normals=target.normals, vertices=target.vertices,
                             triangles=target.triangles, diagonal=diagonal)
    if args.figures_only:
        saved = json.loads(Path(args.output).read_text())["cases"]
        figures(saved, target, dict(np.load(Path(args.output).with_suffix(".npz"))), stem)
        print(table(saved))
        return
    quad = load_cage(DATA / "cages" / ("spot_open_control_mesh.obj" if args.open else "spot_control_mesh.obj"))
    tri = triangle_cage(quad)
    cases, starts = {}, {}
    for case in args.schemes.split(","):
        scheme = case.removesuffix("-net")
        if case == "kobbelt-net":
            cage, levels, name = refined_net(quad, "bilinear"), (2,), "spot-quad-net-kobbelt"
        elif case == "catmull-clark-net":
            cage, levels, name = refined_net(quad, "catmull-clark"), (2,), "spot-refined-catmull-clark"
        elif scheme in ("catmull-clark", "kobbelt"):
            cage, levels, name = quad, (1, 2), f"spot-quad-{scheme}"
        else:
            cage, levels, name = tri, (2,), f"spot-tri-{scheme}"
        metric = (max(levels), 8)
        solvers = ["gauss-newton", "levenberg-marquardt", "bfgs"] if scheme == "catmull-clark" else ["gauss-newton"]
        start = perturbed_cage(cage, (1.10, 0.92, 1.05), 0.02, diagonal=diagonal, centre=0)
        starts[name] = start.vertices
        cases[name] = run_case(name, scheme, cage, start, target, levels, solvers, metric, args.rim_weight)
        if scheme == "catmull-clark" and not args.open:
            cases[name]["true_cage"] = [distances(cases[name]["surfaces"][n], quad.vertices, target) for n in metric]
            print(f"[{name}] the published cage itself: {cases[name]['true_cage']}", flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    renders = {}
    for name, case in cases.items():
        surface = case["surfaces"][max(case["levels"])]
        renders[f"{name}/triangles"] = surface.triangles
        for key, control in (("start", starts[name]), ("fit", case["control"]), ("adam", case["adam_control"])):
            renders[f"{name}/{key}"] = np.asarray(surface.points(jnp.asarray(control)))
    np.savez(Path(args.output).with_suffix(".npz"), **renders)
    clean = {name: {k: v for k, v in case.items() if k not in ("surfaces", "control", "adam_control")}
             for name, case in cases.items()}
    Path(args.output).write_text(json.dumps({"diagonal": diagonal, "device": str(jax.devices()[0]), "cases": clean},
                                            indent=1, default=float))
    print(f"wrote {args.output}")
    print(table(clean))
    if not args.no_figures:
        figures(clean, target, renders, stem)
        print(f"wrote figures into {IMAGES}")


if __name__ == "__main__":
    main()
