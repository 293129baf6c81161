"""The README demo: Spot's exact limit surfaces under four schemes, a fit back to a target, exact curves.

``run_demo(DemoOptions())`` works on Keenan Crane's Spot cage (CC0, shipped:
:func:`subdiv_jax.example_path`), prints a step line per stage to stderr (the
library's progress bars too) and writes four PNGs:

1. ``surfaces.png``: the cage and its exact limit surface for catmull-clark
   and kobbelt (the cage as is: both take its triangles and pentagons), loop
   and butterfly (the cage with each polygon split into a fan of triangles);
2. ``fit.png``: a perturbed copy of the cage (scaled about its centre, plus
   seeded Gaussian noise) before and after :func:`subdiv_jax.fit` to samples
   of the original's catmull-clark limit surface, coloured by the distance
   of its limit points to that target;
3. ``convergence.png``: the fit report's RMS and max distance per outer iteration;
4. ``curves.png``: exact limit curves of five curve schemes through one polygon.
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from subdiv_jax.data import example_path
from subdiv_jax.exact import certified_smoothness, curve_basis
from subdiv_jax.rules import curve_scheme
from subdiv_jax.topology.cage import Cage, load_cage

if TYPE_CHECKING:
    from subdiv_jax.fitting import FitResult

ATTRIBUTION = ("Spot by Keenan Crane, CC0 1.0 (public domain), "
               "https://www.cs.cmu.edu/~kmcrane/Projects/ModelRepository/")
SURFACE_SCHEMES = ("catmull-clark", "kobbelt", "loop", "butterfly")
TRIANGLE_SCHEMES = ("loop", "butterfly")
CURVE_SCHEMES = ("bspline3", "chaikin", "four-point", "six-point", "ternary-four-point")
# A closed, non-convex control polygon (a stylised leaf).
CURVE_POLYGON = np.array(
    [[0.0, 0.0], [2.0, -0.6], [4.0, 0.4], [5.0, 2.0], [3.4, 2.4], [3.0, 4.0], [1.2, 3.0], [-0.6, 2.2]]
)
FIGURE_INCHES = {"surfaces": (16.0, 8.0), "fit": (12.0, 6.0), "convergence": (8.0, 5.0), "curves": (13.0, 8.5)}
"""Each figure's size in inches; its PNG is ``dpi`` times that in pixels."""


def default_output() -> Path:
    """Where the demo writes when no folder is given: ``subdiv-jax-demo`` in the system's temporary folder."""
    return Path(tempfile.gettempdir()) / "subdiv-jax-demo"


@dataclass(frozen=True)
class DemoOptions:
    """What the demo computes and where it writes.

    Attributes:
        output: the folder for the PNGs (created; default :func:`default_output`).
        n: samples per edge of each quad (of each corner sub-quad of other polygons) for
            catmull-clark and kobbelt, and the fit's resolution; loop and butterfly take
            :attr:`triangle_n` = 2n on the triangles (about as many samples), the fit's target
            (catmull-clark) :attr:`target_n` = 2n.
        fit_iterations: the fit's outer iterations (correspondence updates).
        scale: the perturbation's scaling about the cage's bounding-box centre, per axis.
        noise: the perturbation's Gaussian noise, standard deviation as a fraction of the diagonal.
        seed: the noise's random seed.
        curve_samples: the curve figure marks the exact samples at t = k / curve_samples.
        dpi: pixels per inch of the PNGs (sizes in :data:`FIGURE_INCHES`).
        progress: print step lines and the library's progress bars to stderr.
    """

    output: Path = field(default_factory=default_output)
    n: int = 2
    fit_iterations: int = 8
    scale: tuple[float, float, float] = (1.10, 0.92, 1.05)
    noise: float = 0.005
    seed: int = 0
    curve_samples: int = 3
    dpi: int = 100
    progress: bool = True

    def __post_init__(self):
        if not (self.n >= 1 and self.fit_iterations >= 1 and self.curve_samples >= 1 and self.dpi >= 10):
            raise ValueError(f"the demo needs n, fit_iterations, curve_samples >= 1 and dpi >= 10, got {self.n}, "
                             f"{self.fit_iterations}, {self.curve_samples}, {self.dpi}")
        if not (len(self.scale) == 3 and self.noise >= 0):
            raise ValueError(f"scale must have 3 entries and noise be >= 0, got {self.scale}, {self.noise}")

    @property
    def triangle_n(self) -> int:
        return 2 * self.n

    @property
    def target_n(self) -> int:
        return 2 * self.n


@dataclass(frozen=True)
class Tessellation:
    """A cage's exact limit surface under a scheme at resolution n: points, unit normals, triangles."""

    scheme: str
    cage: Cage
    n: int
    points: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    surface: object = field(default=None, repr=False, compare=False)  # the Surface, reused by the fit


@dataclass(frozen=True)
class DemoResult:
    """What the demo made: the figures' paths, the surfaces, the fit and its distances, times, the summary.

    Attributes:
        figures: PNG path per figure name (the keys of :data:`FIGURE_INCHES`).
        surfaces: the four limit surfaces, in :data:`SURFACE_SCHEMES` order.
        target: the fit's target, the original cage's catmull-clark limit surface at ``target_n``.
        fit: the fit's result (its ``report`` has the history the convergence figure plots).
        before, after: per limit point of the fit's surface (``fit.surface``), its distance to the
            target's triangles in % of the target's bounding-box diagonal, at the start and at the end.
        seconds: wall time per stage; cpu_seconds: this process's CPU time per stage.
        summary: the paragraph the command prints.
    """

    figures: dict[str, Path]
    surfaces: list[Tessellation]
    target: Tessellation
    fit: "FitResult"
    before: np.ndarray
    after: np.ndarray
    seconds: dict[str, float]
    cpu_seconds: dict[str, float]
    summary: str


class _Stages:
    """Step lines on stderr and the wall and CPU time of each stage."""

    def __init__(self, progress: bool):
        self.progress, self.seconds, self.cpu_seconds = progress, {}, {}

    def say(self, text: str) -> None:
        if self.progress:
            print(text, file=sys.stderr, flush=True)

    def run(self, name: str, text: str, work):
        self.say(f"[{len(self.seconds) + 1}] {text} ...")
        wall, cpu = time.perf_counter(), time.process_time()
        value = work()
        self.seconds[name], self.cpu_seconds[name] = time.perf_counter() - wall, time.process_time() - cpu
        self.say(f"    {name}: {self.seconds[name]:.1f} s (CPU {self.cpu_seconds[name]:.1f} s)")
        return value


def run_demo(options: DemoOptions | None = None) -> DemoResult:
    """Compute the demo's surfaces and fit, write its four PNGs into ``options.output``; see the module docstring."""
    options = options or DemoOptions()
    plt = _pyplot()
    from trimesh.geometry import triangulate_quads

    from subdiv_jax.fitting import fit, perturbed_cage, point_mesh_distance

    output = Path(options.output)
    output.mkdir(parents=True, exist_ok=True)
    stages = _Stages(options.progress)
    stages.say(ATTRIBUTION)
    cage = stages.run("load", "loading Spot's cage", lambda: load_cage(example_path("spot")))
    # Loop and Butterfly need triangles: each polygon becomes a fan (trimesh's helper keeps its orientation).
    triangulated = Cage.from_arrays(cage.vertices, triangulate_quads(cage.faces))
    surfaces = []
    for scheme in SURFACE_SCHEMES:
        on, n = (triangulated, options.triangle_n) if scheme in TRIANGLE_SCHEMES else (cage, options.n)
        surfaces.append(stages.run(scheme, f"{scheme} limit surface of Spot's {len(on.faces)}-face cage at n = {n}",
                                   lambda: _tessellation(scheme, on, n, options.progress)))
    target = stages.run("target", f"the fit's target: the catmull-clark limit surface at n = {options.target_n}",
                        lambda: _tessellation("catmull-clark", cage, options.target_n, options.progress))
    start = perturbed_cage(cage, options.scale, options.noise, options.seed)  # about the bounding-box centre
    result = stages.run("fit", f"fitting a copy of the cage, scaled by {options.scale} plus {100 * options.noise:g}% "
                               f"noise, back to the target's {len(target.points)} points",
                        lambda: fit(start, "catmull-clark", target.points, target.normals, levels=(options.n,),
                                    surfaces={options.n: surfaces[SURFACE_SCHEMES.index("catmull-clark")].surface},
                                    iterations=options.fit_iterations, target_mesh=(target.points, target.triangles),
                                    progress=options.progress))
    points = {"before": result.surface.points(start.vertices), "after": result.surface.points(result.control)}
    distances = {name: 100 * point_mesh_distance(np.asarray(p, dtype=np.float64), target.points, target.triangles)
                 / result.report.diagonal for name, p in points.items()}
    paths = {name: output / f"{name}.png" for name in FIGURE_INCHES}
    stages.run("figures", f"drawing the figures into {output}", lambda: (
        _surfaces_figure(plt, paths["surfaces"], surfaces, options.dpi),
        _fit_figure(plt, paths["fit"], result, points, distances, options.dpi),
        _convergence_figure(plt, paths["convergence"], result, options.dpi),
        _curves_figure(plt, paths["curves"], options.curve_samples, options.dpi),
    ))
    summary = _summary(paths, surfaces, target, result, options, stages)
    return DemoResult(paths, surfaces, target, result, distances["before"], distances["after"], stages.seconds,
                      stages.cpu_seconds, summary)


def _tessellation(scheme: str, cage: Cage, n: int, progress: bool) -> Tessellation:
    from subdiv_jax.evaluation import Surface

    surface = Surface(cage, scheme, n, progress=progress)
    points, normals = (np.asarray(x, dtype=np.float64) for x in surface.points_and_normals(cage.vertices))
    return Tessellation(scheme, cage, n, points, normals, surface.triangles, surface)


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise RuntimeError("the demo needs matplotlib: pip install 'subdiv-jax[demo]'") from error
    return plt


def _upright(points: np.ndarray) -> np.ndarray:
    """Spot's y-up coordinates as matplotlib's z-up (a cyclic permutation: orientation kept)."""
    return np.asarray(points)[..., [2, 0, 1]]


def _draw(axis, polygons, colours, edges: str | None = None) -> None:
    """Shaded polygons (a (T, k, 3) array or a list of (k, 3) arrays) on a 3-D axis, Spot upright."""
    from matplotlib.colors import LightSource
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    polygons = [_upright(p) for p in polygons]
    # without edges, faces edged in their own shaded colour: no seams between them
    collection = Poly3DCollection(polygons, facecolors=colours, edgecolors=edges or colours,
                                  linewidths=0.4 if edges else 0.2, shade=True,
                                  lightsource=LightSource(azdeg=240, altdeg=40))
    axis.add_collection3d(collection)
    corners = np.concatenate(polygons)
    low, high = corners.min(axis=0), corners.max(axis=0)
    centre, half = (low + high) / 2, (high - low).max() / 2
    axis.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half),
             zlim=(centre[2] - half, centre[2] + half))
    axis.set_box_aspect((1, 1, 1), zoom=1.35)
    axis.view_init(elev=12, azim=-60)
    axis.set_axis_off()


def _surfaces_figure(plt, path: Path, surfaces: list[Tessellation], dpi: int) -> None:
    figure, axes = plt.subplots(2, len(surfaces), figsize=FIGURE_INCHES["surfaces"], subplot_kw={"projection": "3d"})
    for (top, bottom), surface in zip(axes.T, surfaces):
        vertices, triangular = surface.cage.vertices, surface.scheme in TRIANGLE_SCHEMES
        _draw(top, [vertices[list(face)] for face in surface.cage.faces], "0.85", edges="0.25")
        kind = "the cage split into triangles" if triangular else "the cage"
        top.set_title(f"{surface.scheme}: {kind}, {len(surface.cage.faces)} faces", fontsize=11)
        _draw(bottom, surface.points[surface.triangles], "tab:orange" if triangular else "tab:blue")
        bottom.set_title(f"exact limit surface, n = {surface.n}: {len(surface.points)} points", fontsize=10)
    figure.suptitle("Spot's exact limit surfaces (subdiv_jax.Surface; cage by Keenan Crane, CC0)", fontsize=13)
    figure.subplots_adjust(left=0, right=1, bottom=0, top=0.9, wspace=0, hspace=0.06)
    figure.savefig(path, dpi=dpi)
    plt.close(figure)


def _fit_figure(plt, path: Path, result: "FitResult", points: dict, distances: dict, dpi: int) -> None:
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LogNorm

    report, triangles, before = result.report, result.surface.triangles, distances["before"]
    # three decades on a log scale: the fit shrinks the distances by one or two
    norm = LogNorm(vmin=float(before.max()) / 1000, vmax=float(before.max()))
    colour = colormaps["plasma"]
    figure, axes = plt.subplots(1, 2, figsize=FIGURE_INCHES["fit"], subplot_kw={"projection": "3d"})
    for axis, (name, distance), record in zip(axes, distances.items(), (report.history[0], report.final)):
        colours = colour(norm(np.clip(distance[triangles].mean(axis=1), norm.vmin, None)))
        _draw(axis, np.asarray(points[name], dtype=np.float64)[triangles], colours)
        axis.set_title(f"{name}: RMS {record.rms_percent:.3f}%, max {record.max_percent:.3f}% of the diagonal",
                       fontsize=11)
    figure.subplots_adjust(left=0, right=0.9, bottom=0.02, top=0.9, wspace=0)
    bar = figure.colorbar(ScalarMappable(norm, colour), cax=figure.add_axes((0.9, 0.15, 0.015, 0.65)))
    bar.set_label("distance of the limit surface to the target (% of the diagonal)")
    figure.suptitle(f"subdiv_jax.fit: a perturbed Spot cage fitted to its original's limit surface "
                    f"({report.solver}, n = {report.levels[-1]})", fontsize=12)
    figure.savefig(path, dpi=dpi)
    plt.close(figure)


def _convergence_figure(plt, path: Path, result: "FitResult", dpi: int) -> None:
    history = result.report.history
    figure, axis = plt.subplots(figsize=FIGURE_INCHES["convergence"])
    steps = np.arange(len(history))
    axis.semilogy(steps, [r.rms_percent for r in history], "o-", label="RMS distance")
    axis.semilogy(steps, [r.max_percent for r in history], "s-", label="max distance (Hausdorff)")
    axis.set(xlabel="outer iteration (correspondences, then a Gauss-Newton solve)",
             ylabel="% of the bounding-box diagonal", title="fit convergence (FitReport.history)")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=dpi)
    plt.close(figure)


def _curves_figure(plt, path: Path, samples_per_edge: int, dpi: int) -> None:
    """Each curve scheme's exact limit curve and its exact samples at k/n, and the basis functions."""
    from subdiv_jax.evaluation import ClosedCurve

    closed = np.vstack([CURVE_POLYGON, CURVE_POLYGON[:1]])
    figure, grid = plt.subplots(2, 3, figsize=FIGURE_INCHES["curves"])
    axes = grid.ravel()
    for axis, name in zip(axes, CURVE_SCHEMES):
        dense = np.asarray(ClosedCurve(name, 32).points(CURVE_POLYGON))
        exact = np.asarray(ClosedCurve(name, samples_per_edge).points(CURVE_POLYGON))
        axis.plot(closed[:, 0], closed[:, 1], "o--", color="0.6", lw=1, ms=4, label="control polygon")
        axis.plot(*np.vstack([dense, dense[:1]]).T, color="tab:blue", lw=2, label="limit curve")
        axis.plot(exact[:, 0], exact[:, 1], "o", color="tab:red", ms=4, label=f"exact samples t = k/{samples_per_edge}")
        scheme = curve_scheme(name)
        axis.set_title(f"{name}  (arity {scheme.arity}, C^{certified_smoothness(scheme)})", fontsize=10)
        axis.set_aspect("equal")
        axis.axis("off")
    axes[0].legend(loc="upper left", fontsize=7, framealpha=0.9)
    basis_axis = axes[len(CURVE_SCHEMES)]
    for name in CURVE_SCHEMES:
        values = curve_basis(name, n=8)
        basis_axis.plot([float(t) for t in values], [float(v) for v in values.values()], ".-", ms=3, lw=1, label=name)
    basis_axis.axhline(0, color="0.7", lw=0.8)
    basis_axis.set_title("basis functions N(k/8), exact values", fontsize=10)
    basis_axis.legend(fontsize=8)
    figure.suptitle("subdiv_jax: exact limit curves at rational parameters", fontsize=12)
    figure.tight_layout()
    figure.savefig(path, dpi=dpi)
    plt.close(figure)


def _summary(paths: dict[str, Path], surfaces: list[Tessellation], target: Tessellation, result: "FitResult",
             options: DemoOptions, stages: _Stages) -> str:
    """The paragraph that describes the figures: sizes and times of the surfaces, the fit's distances."""
    report, quads, triangles = result.report, surfaces[0].cage, surfaces[-1].cage
    first, last = report.history[0], report.final
    shown = ", ".join(f"{s.scheme} at n = {s.n} ({len(s.points)} points, {stages.seconds[s.scheme]:.1f} s)"
                      for s in surfaces)
    t = Fraction(1, options.curve_samples)
    value = curve_basis("four-point", n=options.curve_samples)[t]
    return (
        f"{paths['surfaces'].name}: Spot's cage ({len(quads.vertices)} vertices, {len(quads.faces)} faces; for loop "
        f"and butterfly split into {len(triangles.faces)} triangles) above its exact limit surfaces: {shown}; "
        f"butterfly interpolates the cage's vertices, kobbelt those of the cage's midpoint split (Kobbelt's rules "
        f"take quads only: edge midpoints and face centroids too), hence its faceted look. "
        f"{paths['fit'].name}: the cage scaled by "
        f"{tuple(options.scale)} about its centre plus {100 * options.noise:g}% noise (seed {options.seed}), fitted "
        f"({report.solver}, n = {report.levels[-1]}) to the {len(target.points)} points of the original's "
        f"catmull-clark limit surface at n = {target.n}, coloured by distance to it: RMS {first.rms_percent:.3f}% -> "
        f"{last.rms_percent:.3f}%, max {first.max_percent:.3f}% -> {last.max_percent:.3f}% of the bounding-box "
        f"diagonal in {report.iterations} outer iterations, {stages.seconds['fit']:.1f} s. "
        f"{paths['convergence'].name}: that fit's RMS and max distance per outer iteration. "
        f"{paths['curves'].name}: exact limit curves of {len(CURVE_SCHEMES)} curve schemes and their exact samples "
        f"at t = k/{options.curve_samples} (e.g. the four-point basis N({t}) = {value}). "
        f"Total {sum(stages.seconds.values()):.1f} s."
    )
