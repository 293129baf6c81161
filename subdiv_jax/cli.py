"""The ``subdiv-jax`` command line."""

from __future__ import annotations

import argparse
import json
import sys

from subdiv_jax.exact import certified_smoothness, curve_basis
from subdiv_jax.rules import curve_scheme, scheme_names
from subdiv_jax.exact.extraordinary import SectorKind
from subdiv_jax.rules.surfaces import SURFACE_SCHEMES, SurfaceScheme, surface_scheme


def _mask_argument(text: str):
    """A scheme name, or comma-separated exact entries like ``-1/16,0,9/16,1,9/16,0,-1/16``."""
    if "," in text:
        return [entry.strip() for entry in text.split(",")]
    return text


def _curve(args: argparse.Namespace) -> int:
    scheme = curve_scheme(_mask_argument(args.mask), args.start, args.arity)
    values = curve_basis(scheme, n=args.n, derivative=args.derivative)
    low, high = scheme.support
    if args.json:
        print(
            json.dumps(
                {
                    "scheme": scheme.name,
                    "mask": [str(v) for v in scheme.mask],
                    "start": scheme.start,
                    "arity": scheme.arity,
                    "support": [str(low), str(high)],
                    "certified_smoothness": certified_smoothness(scheme),
                    "n": args.n,
                    "derivative": args.derivative,
                    "values": {str(t): str(v) for t, v in values.items()},
                },
                indent=2,
            )
        )
        return 0
    prime = "'" * args.derivative if args.derivative <= 3 else f"^({args.derivative})"
    print(
        f"# {scheme.name}: arity {scheme.arity}, support [{low}, {high}], "
        f"certified C^{certified_smoothness(scheme)}; N{prime}(k/{args.n})"
    )
    width = max(len(str(t)) for t in values)
    for t, value in values.items():
        print(f"{str(t):>{width}}  {value}  ({float(value):.17g})")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from subdiv_jax.demo import DemoOptions, run_demo

    given = {"output": args.output, "n": args.n, "fit_iterations": args.iterations}  # None: DemoOptions' default
    options = DemoOptions(**{name: value for name, value in given.items() if value is not None})
    import jax

    jax.config.update("jax_enable_x64", True)  # the demo fits in float64, as `fit` does; the library never flips this
    result = run_demo(options)
    for path in result.figures.values():
        print(f"wrote {path}")
    print(result.summary)
    return 0


def _integer_range(text: str) -> list[int]:
    """'3-12' -> [3, ..., 12]; '4' -> [4]; '2,5,7' -> [2, 5, 7]."""
    values: list[int] = []
    try:
        for part in text.split(","):
            low, _, high = part.partition("-")
            values += list(range(int(low), int(high or low) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a range like 3-12 or a list like 2,5,7, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"empty range {text!r}")
    return values


def _tables(args: argparse.Namespace) -> int:
    import time

    from tqdm import tqdm

    from subdiv_jax.tables.cache import TableCache
    from subdiv_jax.tables.surfaces import ev_face_table

    jobs = [(k, n) for k in args.valence for n in args.n]
    print(f"precomputing {len(jobs)} exact {args.scheme} {args.kind.value} tables into {TableCache().directory}")
    total = time.perf_counter()
    for k, n in tqdm(jobs, unit="table", file=sys.stderr):
        start = time.perf_counter()
        table = ev_face_table(args.scheme, k, n, kind=args.kind)
        tqdm.write(
            f"  {'valence' if args.kind.closed else 'faces'} {k:>3}  n {n:>3}: {len(table.samples)} samples x {len(table.support)} control points "
            f"in {time.perf_counter() - start:.2f} s"
        )
    print(f"done in {time.perf_counter() - total:.1f} s")
    return 0


def _surface(args: argparse.Namespace, float64: bool = True, resolution=None):
    """The cage and its Surface at ``args.n``, or at ``resolution(cage)`` (per-face counts) when given."""
    import jax

    if float64:
        jax.config.update("jax_enable_x64", True)  # the CLI writes float64; the library never flips this
    from subdiv_jax.evaluation.surface import Surface

    cage = _load(args)
    return cage, Surface(cage, args.scheme, args.n if resolution is None else resolution(cage), products=args.products,
                         memory_limit=args.memory_limit)


def _load(args: argparse.Namespace):
    """The cage of ``args.cage``, without its sharp features when ``--drop-features`` says so."""
    from subdiv_jax.topology.cage import load_cage

    try:
        cage = load_cage(args.cage)
    except UnicodeDecodeError as error:  # the text readers' message names neither the file nor the cause
        raise ValueError(f"{args.cage} is not a text cage file (byte {error.object[error.start]:#04x} at offset "
                         f"{error.start} is not UTF-8)") from None
    return cage.without_features() if args.drop_features else cage


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    cage, surface = _surface(args)
    layout = surface.layout
    control = np.asarray(cage.vertices, dtype=np.float64)
    points = np.asarray(surface.sample_values(control), dtype=np.float64)
    # Where du x dv has no direction (EVs, sector centres; everywhere for C^0 schemes) a sample takes
    # the normal of its point's side that holds its patch (Surface.side_normals).
    sides = np.asarray(surface.side_normals(control), dtype=np.float64)[_sample_sides(layout)]
    if layout.groups[0].du is not None:
        du, dv = (np.asarray(x, dtype=np.float64) for x in surface.sample_derivatives(control))
        cross = np.cross(du, dv)
        length = np.linalg.norm(cross, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            normals = np.where(np.isfinite(length) & (length > 0), cross / length, sides)
    else:
        du = dv = np.full_like(points, np.nan)
        normals = sides
    np.savez(
        args.output,
        face=layout.patch_face[layout.sample_patch].astype(np.int64),
        subface=layout.patch_subface[layout.sample_patch].astype(np.int64),
        ij=layout.sample_ij.astype(np.int64),
        n=layout.sample_n.astype(np.int64),
        points=points, du=du, dv=dv, normals=normals,
    )
    print(f"wrote {args.output}: {len(points)} samples of {len(cage.faces)} faces ({args.scheme}, n = {args.n})")
    return 0


def _sample_sides(layout):
    """Per output sample, the side row (``Surface.side_normals``) of its point on its patch's side."""
    import numpy as np

    count = layout.num_points
    sides = layout.triangles if layout.normal_triangles is None else layout.normal_triangles
    keys = (np.repeat(layout.triangle_patch, 3) * count + layout.triangles.ravel())
    order = np.argsort(keys, kind="stable")
    wanted = layout.sample_patch * count + layout.sample_point
    at = np.minimum(np.searchsorted(keys[order], wanted), len(keys) - 1)
    if not np.array_equal(keys[order][at], wanted):
        raise AssertionError("every sample is a corner of its own patch's triangles")
    return sides.ravel()[order][at]


def _tolerance_argument(text: str) -> tuple[float, bool]:
    """'0.002' (model units) or '0.1%' (of the cage's bounding-box diagonal)."""
    relative = text.endswith("%")
    try:
        value = float(text[:-1] if relative else text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or a percentage like 0.1%, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"tolerance must be positive, got {text!r}")
    return value, relative


def _memory_limit_argument(text: str) -> int | str | None:
    """``--memory-limit``: GiB (or with a B/KiB/MiB/GiB suffix) to bytes, ``none`` for no limit, or ``auto``."""
    if text.strip().lower() == "auto":  # the default: settled without importing the topology
        return "auto"
    from subdiv_jax.topology.memory import parse_limit

    try:
        return parse_limit(text, "gib", name="")  # argparse names the option
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"{error}, or 'auto'") from None


def _adaptive_counts(args: argparse.Namespace):
    """A function cage -> per-face counts from the tessellate command's criteria."""
    import time

    import numpy as np

    from subdiv_jax.tessellation.adaptive import Camera, adaptive_levels

    def counts(cage):
        tolerance = None
        if args.tolerance is not None:
            value, relative = args.tolerance
            tolerance = value / 100 * float(np.linalg.norm(np.ptp(cage.vertices, axis=0))) if relative else value
        levels = None
        if args.levels is not None:
            try:
                levels = np.load(args.levels, allow_pickle=False)
            except (OSError, ValueError) as error:
                raise ValueError(f"cannot read --levels {args.levels}: {error}") from None
        camera = None if args.camera is None else Camera.from_json(args.camera)
        start = time.perf_counter()
        chosen = adaptive_levels(cage, args.scheme, tolerance=tolerance, pixels=args.pixels, camera=camera,
                                 levels=levels, max_level=args.max_level)
        print(f"per-face counts {chosen.min()}..{chosen.max()} (mean {chosen.mean():.1f}) "
              f"in {time.perf_counter() - start:.1f} s")
        return chosen

    return counts


def _tessellate(args: argparse.Namespace) -> int:
    adaptive = args.tolerance is not None or args.pixels is not None or args.levels is not None
    if adaptive == (args.n is not None):
        raise ValueError("give either --n (uniform) or adaptive criteria (--tolerance, --pixels with --camera, --levels)")
    if (args.pixels is None) != (args.camera is None):
        raise ValueError("--pixels and --camera go together")
    cage, surface = _surface(args, resolution=_adaptive_counts(args) if adaptive else None)
    import trimesh

    if args.output.lower().endswith(".obj"):  # per-corner normals: sharp creases render sharp
        from subdiv_jax.tessellation.obj import write_obj

        points = surface.points(cage.vertices)
        write_obj(args.output, points, surface.triangles, surface.side_normals(cage.vertices), surface.normal_triangles)
        mesh = trimesh.Trimesh(points, surface.triangles, process=False)
    else:
        mesh = surface.to_trimesh(cage.vertices)
        mesh.export(args.output)
    if mesh.is_watertight:
        shape = "closed (watertight)"
    else:
        shape = f"open, {len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))} boundary edges"
    print(f"wrote {args.output}: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, {shape}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    import contextlib
    import os
    import resource
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from subdiv_jax.evaluation import native

    start = time.perf_counter()
    if args.products != "xla":  # a first build of the fused call counts as compilation, not layout
        with contextlib.suppress(native.NativeUnavailable):
            native.load()
    build_seconds = time.perf_counter() - start
    cage, surface = _surface(args, float64=False)
    layout_seconds = time.perf_counter() - start - build_seconds
    control = jnp.asarray(cage.vertices, dtype=jnp.float32)
    run = jax.jit(surface.points_and_normals)
    start = time.perf_counter()
    jax.block_until_ready(run(control))  # compile, then one run
    compile_seconds = build_seconds + time.perf_counter() - start
    times = []
    for _ in range(max(5, args.repeats)):
        start = time.perf_counter()
        jax.block_until_ready(run(control))
        times.append(time.perf_counter() - start)
    median = float(np.median(times))
    print(json.dumps({
        "scheme": args.scheme.name, "faces": len(cage.faces), "n": args.n,
        "triangles": int(len(surface.triangles)), "points": int(surface.layout.num_points),
        "median_seconds": median,
        "triangles_per_second": len(surface.triangles) / median,
        "points_per_second": surface.layout.num_points / median,
        "threads": os.cpu_count(), "device": str(jax.devices()[0]),
        "products": "fused" if surface.fused else "xla",
        "cpu_target": native.cpu_target() if surface.fused else None,
        "vector_bytes": native.vector_bytes() if surface.fused else None,
        "cpu": native.cpu_model(),
        "layout_seconds": layout_seconds, "compile_seconds": compile_seconds,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # KiB on Linux
    }))
    return 0


def _fit(args: argparse.Namespace) -> int:
    import warnings

    import jax

    jax.config.update("jax_enable_x64", True)  # the CLI fits and writes float64; the library never flips this
    from subdiv_jax.fitting import check_cage_path, fit, load_target, stiffness_schedule, write_cage

    cage = _load(args)
    check_cage_path(args.output, cage.features)  # before the fit: OFF/PLY cannot keep the cage's tags
    target = load_target(args.target, samples=args.samples)
    kind = "point cloud" if target.triangles is None else "mesh"
    print(f"fitting {len(cage.vertices)} control points ({len(cage.faces)} faces, {args.scheme}) to "
          f"{len(target.points)} target points ({kind}{', with normals' if target.normals is not None else ''})",
          file=sys.stderr)
    stiffness = args.stiffness
    if stiffness != "auto":
        stiffness = stiffness_schedule(stiffness) if stiffness > 0 else ()
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = lambda message, *rest: print(f"warning: {message}", file=sys.stderr)
        result = fit(
            cage, args.scheme, target.points, None if args.no_normals else target.normals,
            levels=args.n, iterations=args.iterations, solver=args.solver, huber=args.huber,
            point_weight=args.point_weight, plane_weight=args.plane_weight, smoothness=args.smoothness,
            directions=args.directions.split(","), progress=not args.quiet,
            stiffness=stiffness,
            target_mesh=None if target.triangles is None else (target.vertices, target.triangles),
            rim_weight=args.rim_weight,
        )
    write_cage(args.output, result.cage)  # the input's faces, sharp features and scheme hint
    message = f"wrote {args.output}: {len(cage.vertices)} vertices, {len(cage.faces)} faces (polygons kept)"
    if args.surface:
        result.surface.to_trimesh(result.control).export(args.surface)
        message += f"; limit surface at n = {result.surface.layout.n} in {args.surface}"
    if args.report:
        with open(args.report, "w") as handle:
            json.dump(result.report.to_dict(), handle, indent=1)
        message += f"; report in {args.report}"
    print(message)
    if args.quiet:
        print(result.report.summary())
    return 0


DEBUG_HELP = "show the Python traceback of an error instead of its one-line message"
DROP_HELP = ("drop the cage's sharp features (creases, corners, holes, options), which only catmull-clark, "
             "loop, loop-warren and bilinear evaluate, and use the smooth surface")


EXIT_CODES = (
    "Errors are one line on stderr, 'subdiv-jax: error: ...' (--debug, before or after the command, shows the "
    "traceback instead). Exit status: 0 done; 1 the work failed (a file could not be read or written, the native "
    "library is unavailable, out of memory, an internal error); 2 bad usage or bad input (an option the parser "
    "refuses, or a cage or option the library refuses); 130 interrupted (Ctrl-C)."
)


class _Parser(argparse.ArgumentParser):
    """argparse's parser with its usage errors on one line, like every other error of the command."""

    def error(self, message: str):
        command = self.prog.removeprefix("subdiv-jax").strip()
        where = f"{command}: " if command else ""
        self.exit(2, f"subdiv-jax: error: {where}{_one_line(message)} (see {self.prog} --help)\n")


def _one_line(text: str) -> str:
    """A message folded to one line: its non-blank lines joined by '; '."""
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="subdiv-jax", description="Exact, differentiable evaluation of subdivision curves and surfaces.",
        epilog=EXIT_CODES,
    )
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    commands = parser.add_subparsers(dest="command", required=True)

    curve = commands.add_parser("curve", help="print the exact basis table of a curve scheme at k/n")
    curve.add_argument(
        "--mask",
        required=True,
        help=f"a scheme name ({', '.join(scheme_names())}) or exact entries 'a,b,c,...' (then --start)",
    )
    curve.add_argument("--n", type=int, required=True, help="denominator: values at every t = k/n")
    curve.add_argument("--derivative", type=int, default=0, help="derivative order (refused unless certified)")
    curve.add_argument("--start", type=int, default=None, help="index of the first entry of an explicit mask")
    curve.add_argument("--arity", type=int, default=None, help="arity of an explicit mask (default 2)")
    curve.add_argument("--json", action="store_true", help="print JSON with exact values as strings")
    curve.set_defaults(handler=_curve)

    tables = commands.add_parser("tables", help="precompute exact surface tables into the disk cache")
    tables.add_argument("--scheme", required=True, type=_scheme_argument, help=", ".join(SURFACE_SCHEMES))
    tables.add_argument("--valence", type=_integer_range, default=_integer_range("3-12"),
                        help="EV valences, or a sector's face count for crease and corner sectors, e.g. 3-12")
    tables.add_argument("--kind", type=SectorKind, default=SectorKind.SMOOTH, metavar="|".join(k.value for k in SectorKind),
                        help="the configuration around the centre vertex (default smooth: an EV; see docs/src/sharp.md)")
    tables.add_argument("--n", type=_integer_range, default=_integer_range("1-16"), help="resolutions, e.g. 1-16")
    tables.set_defaults(handler=_tables)

    def cage_command(name: str, help: str, n_required: bool = True) -> argparse.ArgumentParser:
        command = commands.add_parser(name, help=help)
        command.add_argument("cage", help="OBJ, OFF, PLY or USD control cage (closed)")
        command.add_argument("--drop-features", action="store_true", help=DROP_HELP)
        command.add_argument("--scheme", required=True, type=_scheme_argument, help=", ".join(SURFACE_SCHEMES))
        command.add_argument("--n", type=int, required=n_required, help="samples per face edge (uniform)")
        command.add_argument("--products", choices=("auto", "fused", "xla"), default="auto",
                             help="what runs the products: the fused CPU call, XLA's dots, or auto (default)")
        command.add_argument("--memory-limit", type=_memory_limit_argument, default="auto", metavar="GIB",
                             help="refuse layouts estimated above this many GiB (or with a MiB, KiB, B suffix; "
                                  "'none': no limit; default: "
                                  "$SUBDIV_JAX_MEMORY_LIMIT, else half the available memory)")
        return command

    evaluate = cage_command("evaluate", "sample the exact limit surface of a cage into an .npz")
    evaluate.add_argument("-o", "--output", required=True, help="output .npz (arrays as in conventions.md)")
    evaluate.set_defaults(handler=_evaluate)

    tessellate = cage_command("tessellate", "write the watertight tessellation of a cage's limit surface",
                              n_required=False)
    tessellate.add_argument("-o", "--output", required=True,
                            help="any format trimesh writes (.ply, .stl, ...: a normal per point); .obj has a "
                                 "normal per side at infinitely sharp creases (f v//vn)")
    tessellate.add_argument("--tolerance", type=_tolerance_argument, default=None,
                            help="adaptive: max distance to the limit surface, in model units or as a percentage "
                                 "of the cage's bounding-box diagonal (e.g. 0.1%%)")
    tessellate.add_argument("--pixels", type=float, default=None, help="adaptive: segment length on screen, in pixels")
    tessellate.add_argument("--camera", default=None,
                            help="camera JSON for --pixels: {view: 4x4 world-to-camera, focal, width, height}")
    tessellate.add_argument("--levels", default=None, help="adaptive: .npy of per-face integer counts")
    tessellate.add_argument("--max-level", type=int, default=64, help="largest count a criterion may choose")
    tessellate.set_defaults(handler=_tessellate)

    bench = cage_command("bench", "time uniform evaluation (points and normals, float32)")
    bench.add_argument("--repeats", type=int, default=7, help="timed runs after compilation (at least 5)")
    bench.set_defaults(handler=_bench)

    fit = commands.add_parser("fit", help="fit a cage's control points so its exact limit surface fits a target")
    fit.add_argument("cage", help="OBJ, OFF, PLY or USD control cage (closed): the topology and the starting positions")
    fit.add_argument("target", help="any mesh or point cloud trimesh reads (mesh: welded vertices and their normals)")
    fit.add_argument("--scheme", required=True, type=_scheme_argument, help=", ".join(SURFACE_SCHEMES))
    fit.add_argument("-o", "--output", required=True,
                     help="fitted cage: .obj or .usda/.usdc/.usd (polygons and sharp-feature tags kept), "
                          ".off or .ply (polygons only: a cage with tags needs --drop-features)")
    fit.add_argument("--drop-features", action="store_true", help=DROP_HELP)
    fit.add_argument("--report", default=None, help="write the report (history, timings, distances) as JSON")
    fit.add_argument("--surface", default=None, help="also write the fitted limit surface (any format trimesh writes)")
    fit.add_argument("--n", type=_integer_range, default=[1, 2], help="resolutions coarse to fine, e.g. 1,2 (default)")
    fit.add_argument("--solver", default="gauss-newton", help="gauss-newton (default), levenberg-marquardt or bfgs")
    fit.add_argument("--iterations", type=int, default=30, help="most correspondence updates per resolution")
    fit.add_argument("--directions", default="target-to-surface,surface-to-target", help="data-term directions")
    fit.add_argument("--point-weight", type=float, default=0.02, help="point-to-point weight (default 0.02)")
    fit.add_argument("--plane-weight", type=float, default=1.0, help="point-to-plane weight (default 1)")
    fit.add_argument("--smoothness", type=float, default=1e-4, help="Laplacian-of-displacement weight (default 1e-4)")
    fit.add_argument("--rim-weight", type=float, default=1.0,
                     help="open surface or target: pull of the rim to the other's rim where they disagree (default 1)")
    fit.add_argument("--huber", type=float, default=None, help="Huber delta as a fraction of the diagonal (robust)")
    fit.add_argument("--stiffness", type=_stiffness_argument, default="auto",
                     help="anneal a membrane term from this weight, halved over the first 12 iterations of the "
                          "first resolution (untangles a badly perturbed cage); 0: never; default auto: from 1 "
                          "when the first correspondences show folds (needs target normals)")
    fit.add_argument("--samples", type=int, default=0, help="extra target points sampled on a mesh target's area")
    fit.add_argument("--no-normals", action="store_true", help="ignore the target's normals")
    fit.add_argument("--quiet", action="store_true", help="no per-iteration lines, only the summary")
    fit.set_defaults(handler=_fit)

    demo = commands.add_parser("demo", help="Spot's exact limit surfaces under four schemes, a fit and exact curves, "
                                            "as PNGs")
    demo.add_argument("-o", "--output", default=None,
                      help="folder for the PNGs (default: subdiv-jax-demo in the temp folder)")
    demo.add_argument("--n", type=int, default=None,
                      help="samples per quad edge (catmull-clark, kobbelt, the fit); loop, butterfly and the fit's "
                           "target take 2n (default 2)")
    demo.add_argument("--iterations", type=int, default=None, help="the fit's outer iterations (default 8)")
    demo.set_defaults(handler=_demo)
    for command in commands.choices.values():
        # SUPPRESS: a command without --debug leaves the global flag's value alone
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
    return parser


def _scheme_argument(name: str) -> SurfaceScheme:
    """``--scheme``: the name resolved once, here, into the scheme object every command passes on."""
    try:
        return surface_scheme(name)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _stiffness_argument(text: str) -> str | float:
    """``fit --stiffness``: ``auto`` or a weight >= 0 (0: never anneal)."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected auto or a weight >= 0, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    """Run one command; its errors end as one line on stderr and the exit status of :data:`EXIT_CODES`."""
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        return 130
    except Exception as error:
        if args.debug:
            raise
        print(f"subdiv-jax: error: {_error_message(error)}", file=sys.stderr)
        return 2 if isinstance(error, ValueError) else 1


def _error_message(error: Exception) -> str:
    """One line for ``error``: the library's own message for the errors it raises on purpose, else its type too."""
    from subdiv_jax.evaluation.native import NativeUnavailable

    text = _one_line(error)
    if isinstance(error, MemoryError):
        return f"out of memory{': ' + text if text else ''}"
    if isinstance(error, (ValueError, OSError, OverflowError, NativeUnavailable)) and text:
        return text
    return f"internal error ({type(error).__name__}{': ' + text if text else ''}); --debug shows the traceback"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
