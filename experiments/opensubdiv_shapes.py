"""Our limit samples against OpenSubdiv's on its 82 regression shapes.

    python experiments/opensubdiv_shapes.py [--n 5] [--shapes catmark_cube loop_*] [--output result.json]

For every shape of ``shared/data/opensubdiv/shapes`` (scheme by the name's
prefix: catmark = Catmull-Clark, loop, bilinear), the script parses the OBJ
and its ``t`` tag lines itself, maps the tags to OpenSubdiv's options as
OpenSubdiv's regression code does (``regression/common/far_utils.h``,
``GetSdcOptions`` and ``TopologyRefinerFactory<Shape>::assignComponentTags``:
boundary interpolation edge-only unless ``interpolateboundary`` says
otherwise, uniform creasing, Catmark triangles), and runs
``experiments/opensubdiv/limit_shapes.cpp`` (built with g++ against Debian's
``libosd-dev``). That program evaluates every Ptex face's samples
(i/n, j/n) with two OpenSubdiv evaluators: a Far::PatchTable from adaptive
refinement at level 10 with ``useInfSharpPatch`` (Gregory end caps) and
``generateLegacySharpCornerPatches = false`` (with OpenSubdiv's default, true,
the PatchTable differs from Bfr by up to 3e-7 of the diagonal at edge-only
boundary corners; ``--legacy-corners`` shows it), and Bfr (approximation
levels 10). Where the two differ by more than 1e-12 of the cage's
bounding-box diagonal, OpenSubdiv has no single answer and the samples are
left out of our error. ``--oracle-level L`` checks, at the samples on Ptex
face corners, which of the two is right: against the exact limit points of
the vertices after L uniform steps (PrimvarRefiner::Limit).

Ours: ``Surface(load_cage(path), scheme, n)`` in float64, matched to
OpenSubdiv's samples by (face, sub-face, i, j); a cage that Surface refuses
is reported as ``refused: <first line of the error>``. ``load_cage`` reads
the shape's tags itself (:mod:`subdiv_jax.topology.features`), independently
of this script's parser. ``--float32-sharpness`` rounds every sharpness to
float32 first, as OpenSubdiv stores it, to tell its rounding from ours.

A markdown table goes to stdout, everything (per shape: counts, errors,
times) as JSON to ``--output`` (default: a new temporary folder).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from _opensubdiv import opensubdiv_binary, opensubdiv_version

jax.config.update("jax_enable_x64", True)

import subdiv_jax  # noqa: E402  (after x64 is on)
from subdiv_jax.rules.sharpness import SharpFeatures  # noqa: E402

SHAPES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "opensubdiv" / "shapes"
SCHEMES = {"catmark": "catmull-clark", "loop": "loop", "bilinear": "bilinear"}
AGREE = 1e-12  # OpenSubdiv's two evaluators agree: within this fraction of the bounding-box diagonal


@dataclass
class Shape:
    """A regression shape as OpenSubdiv's regression code reads it (0-based indices)."""

    name: str
    scheme: str  # OpenSubdiv's prefix: catmark, loop or bilinear
    vertices: np.ndarray
    faces: list[tuple[int, ...]]
    tags: list[tuple[str, list[int], list[float], list[str]]]
    boundary: str = "edge-only"
    creasing: str = "uniform"
    triangles: str = "catmark"
    creases: dict[tuple[int, int], float] = field(default_factory=dict)
    corners: dict[int, float] = field(default_factory=dict)
    holes: list[int] = field(default_factory=list)


def parse_tag(words: list[str]) -> tuple[str, list[int], list[float], list[str]]:
    """``t NAME ni/nf/ns ints floats strings`` (shape_utils.cpp, ``Shape::tag::parseTag``)."""
    name, counts, rest = words[1], words[2], words[3:]
    ni, nf, ns = (int(x) for x in counts.split("/"))
    ints = [int(x) for x in rest[:ni]]
    floats = [float(np.float32(x)) for x in rest[ni : ni + nf]]  # OpenSubdiv reads tag floats as float
    strings = rest[ni + nf : ni + nf + ns]
    return name, ints, floats, strings


def parse_shape(path: Path) -> Shape:
    vertices, faces, tags = [], [], []
    for line in path.read_text().splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "v":
            vertices.append([float(x) for x in words[1:4]])
        elif words[0] == "f":
            faces.append(tuple(int(token.split("/")[0]) - 1 for token in words[1:]))
        elif words[0] == "t":
            tags.append(parse_tag(words))
    shape = Shape(path.stem, path.stem.split("_")[0], np.array(vertices, dtype=np.float64), faces, tags)
    # GetSdcOptions (far_utils.h): the options, in tag order.
    for name, ints, floats, strings in tags:
        if name == "interpolateboundary":
            shape.boundary = {0: "none", 1: "edge-and-corner", 2: "edge-only"}[ints[0]]
        elif name == "creasemethod":
            shape.creasing = {"normal": "uniform", "chaikin": "chaikin"}[strings[0]]
        elif name == "smoothtriangles" and shape.scheme == "catmark":
            shape.triangles = {"catmark": "catmark", "smooth": "smooth"}[strings[0]]
    # assignComponentTags (far_utils.h): creases by vertex pair, corners, then holes; sharpness
    # max(0, s); with several floats, pair j/2 takes floats[j] (OpenSubdiv's indexing, kept).
    for name, ints, floats, strings in tags:
        if name == "crease":
            for j in range(0, len(ints) - 1, 2):
                a, b = ints[j], ints[j + 1]
                shape.creases[(a, b)] = max(0.0, floats[j] if len(floats) > 1 else floats[0])
        elif name == "corner":
            for j, v in enumerate(ints):
                shape.corners[v] = max(0.0, floats[j] if len(floats) > 1 else floats[0])
        elif name == "hole":
            shape.holes.extend(ints)
    return shape


def write_shape(shape: Shape, path: Path) -> None:
    """The text form that ``limit_shapes`` reads."""
    lines = [f"scheme {shape.scheme}", f"boundary {shape.boundary}", f"creasing {shape.creasing}",
             f"triangles {shape.triangles}", f"vertices {len(shape.vertices)}"]
    lines += [f"{x:.17g} {y:.17g} {z:.17g}" for x, y, z in shape.vertices]
    lines.append(f"faces {len(shape.faces)}")
    lines += [" ".join(str(x) for x in (len(face), *face)) for face in shape.faces]
    lines.append(f"creases {len(shape.creases)}")
    lines += [f"{a} {b} {s!r}" for (a, b), s in shape.creases.items()]
    lines.append(f"corners {len(shape.corners)}")
    lines += [f"{v} {s!r}" for v, s in shape.corners.items()]
    lines.append(f"holes {len(shape.holes)}")
    lines += [str(f) for f in shape.holes]
    path.write_text("\n".join(lines) + "\n")


def run_opensubdiv(binary: Path, shape: Shape, n: int, folder: Path, patch_options: str = "default", oracle_level: int = 0) -> dict:
    """Samples and times of OpenSubdiv's two evaluators for one shape (and, with ``oracle_level``,
    the exact limit points of the vertices of that uniform level)."""
    text, out = folder / f"{shape.name}.txt", folder / f"{shape.name}.bin"
    write_shape(shape, text)
    start = time.perf_counter()
    result = subprocess.run([str(binary), str(text), str(n), str(out), patch_options, str(oracle_level)],
                            capture_output=True, text=True)
    wall = time.perf_counter() - start
    if result.returncode != 0:
        raise RuntimeError(f"limit_shapes failed on {shape.name}: {result.stderr.strip()}")
    info = json.loads(result.stdout.strip().splitlines()[-1])
    info["wall_seconds"] = wall
    raw = out.read_bytes()
    count = info["samples"]
    keys = np.frombuffer(raw, dtype=np.int32, count=4 * count).reshape(count, 4).astype(np.int64)
    values = np.frombuffer(raw, dtype=np.float64, offset=16 * count).reshape(count, 18)
    oracle = np.fromfile(f"{out}.limit", dtype=np.float64).reshape(-1, 3) if oracle_level > 0 else None
    return {"info": info, "keys": keys, "patch": values[:, :9], "bfr": values[:, 9:], "oracle": oracle}


def oracle_distances(osd: dict, n: int, diagonal: float, agree: np.ndarray) -> dict:
    """At the samples on Ptex face corners, each evaluator's distance / diagonal to the nearest
    exact limit point of the uniform level (0 where it is right, the corner being one of them)."""
    from scipy.spatial import cKDTree

    keys = osd["keys"]
    corner = np.isin(keys[:, 2], (0, n)) & np.isin(keys[:, 3], (0, n))
    tree = cKDTree(osd["oracle"])
    result = {}
    for name in ("patch", "bfr"):
        points = osd[name][:, :3]
        ok = corner & np.isfinite(points).all(axis=1)
        distance = np.full(len(keys), np.nan)
        distance[ok] = tree.query(points[ok])[0] / diagonal
        result[name] = {"agreeing_corners_max": float(np.nanmax(distance[ok & agree])) if (ok & agree).any() else None,
                        "disagreeing_corners_max": float(np.nanmax(distance[ok & ~agree])) if (ok & ~agree).any() else None,
                        "disagreeing_corners": int((ok & ~agree).sum())}
    return result


def _key(face, subface, i, j, n, denominator: int) -> np.ndarray:
    """One int64 per sample (face, sub-face or -1, (i, j) / n), the parameter as numerators over
    ``denominator`` (a multiple of every n): on a cage with non-quads, Surface samples sub-faces
    at n and whole quads at 2n (docs/src/conventions.md), so (2i, 2j) / 2n is OpenSubdiv's (i, j) / n."""
    scale = denominator // np.asarray(n)
    face, subface = np.asarray(face), np.asarray(subface)
    return ((face * 64 + (subface + 1)) * (denominator + 1) + np.asarray(i) * scale) * (denominator + 1) + np.asarray(j) * scale


def _norms(a: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a.reshape(len(a), -1, 3), axis=2).max(axis=1)


def float32_sharpness(features: SharpFeatures) -> SharpFeatures:
    """The features with every sharpness replaced by the exact value of its nearest float32,
    which is what OpenSubdiv stores (``float`` in Sdc/Vtr): 2.6 becomes 5452595/2097152."""
    def nearest(s: Fraction) -> Fraction:
        return Fraction(float(np.float32(float(s))))

    return replace(features, edges={e: nearest(s) for e, s in features.edges.items()},
                   vertices={v: nearest(s) for v, s in features.vertices.items()})


def ours(path: Path, scheme: str, n: int, as_float32: bool = False) -> dict:
    """Our samples (keys, points, du, dv) and times, or the refusal; ``as_float32``: sharpness as OpenSubdiv stores it."""
    try:
        start = time.perf_counter()
        cage = subdiv_jax.load_cage(path)
        if as_float32:
            cage = cage.with_features(float32_sharpness(cage.features))
        surface = subdiv_jax.Surface(cage, SCHEMES[scheme], n, progress=False)
        build = time.perf_counter() - start
    except Exception as error:  # noqa: BLE001  (any refusal is a result)
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        return {"refused": f"refused: {type(error).__name__}: {first}"}
    control = np.asarray(cage.vertices, dtype=np.float64)
    derivatives = surface.layout.groups[0].du is not None  # bilinear: C^0, no derivative tables

    def evaluate():
        points = np.asarray(surface.sample_values(control))
        if derivatives:
            du, dv = (np.asarray(x) for x in surface.sample_derivatives(control))
        else:
            du = dv = np.full_like(points, np.nan)
        return points, du, dv

    try:
        start = time.perf_counter()
        evaluate()
        first_call = time.perf_counter() - start  # includes compilation
        start = time.perf_counter()
        points, du, dv = evaluate()
        evaluate_seconds = time.perf_counter() - start
    except Exception as error:  # noqa: BLE001
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        return {"refused": f"accepted, then evaluation failed: {type(error).__name__}: {first}"}
    layout = surface.layout
    face = layout.patch_face[layout.sample_patch]
    subface = layout.patch_subface[layout.sample_patch]
    denominator = int(np.lcm.reduce(np.append(layout.sample_n, n)))
    keys = _key(face, subface, layout.sample_ij[:, 0], layout.sample_ij[:, 1], layout.sample_n, denominator)
    return {"keys": keys, "denominator": denominator, "values": np.concatenate([points, du, dv], axis=1), "build_seconds": build,
            "first_call_seconds": first_call, "evaluate_seconds": evaluate_seconds}


def compare(shape: Shape, osd: dict, mine: dict, n: int) -> dict:
    diagonal = float(np.linalg.norm(shape.vertices.max(axis=0) - shape.vertices.min(axis=0)))
    patch, bfr = osd["patch"], osd["bfr"]
    has_patch, has_bfr = np.isfinite(patch).all(axis=1), np.isfinite(bfr).all(axis=1)
    both = has_patch & has_bfr
    difference = np.full(len(patch), np.inf)
    difference[both] = np.linalg.norm(patch[both, :3] - bfr[both, :3], axis=1) / diagonal
    agree = difference <= AGREE
    keys = osd["keys"]
    row = {
        "shape": shape.name, "scheme": shape.scheme, "V": len(shape.vertices), "F": len(shape.faces),
        "tags": sorted({t[0] for t in shape.tags}), "boundary": shape.boundary, "diagonal": diagonal,
        "samples": int(len(keys)), "no_patch": int((~has_patch).sum()), "no_bfr": int((~has_bfr).sum()),
        "limit_mismatch": int((has_patch != has_bfr).sum()),
        "osd_max_difference": float(difference[both].max()) if both.any() else None,
        "osd_max_derivative_difference": float(_norms(patch[both, 3:] - bfr[both, 3:]).max() / diagonal) if both.any() else None,
        "osd_agree": int(agree.sum()),
        "osd_disagree_samples": [[int(x) for x in k] for k in keys[both & ~agree][:50]],
        "osd": {k: v for k, v in osd["info"].items()},
    }
    if osd["oracle"] is not None:
        row["oracle"] = oracle_distances(osd, n, diagonal, agree)
    if "refused" in mine:
        row["ours"] = mine["refused"]
        return row
    osd_keys = _key(keys[:, 0], keys[:, 1], keys[:, 2], keys[:, 3], n, mine["denominator"])
    order = np.argsort(mine["keys"])
    sorted_keys = mine["keys"][order]
    at = np.clip(np.searchsorted(sorted_keys, osd_keys), 0, len(sorted_keys) - 1)
    found = sorted_keys[at] == osd_keys
    reference = found & both
    compared = reference & agree
    values = mine["values"][order[at]]
    error = np.full(len(keys), np.nan)
    error[reference] = np.linalg.norm(values[reference, :3] - patch[reference, :3], axis=1) / diagonal
    derivative = np.full(len(keys), np.nan)
    derivative[reference] = _norms(values[reference, 3:] - patch[reference, 3:]) / diagonal
    row.update({
        "ours": "ok",
        "our_samples": int(len(mine["keys"])),
        "osd_samples_we_lack": int((~found & both).sum()),
        "our_samples_osd_lacks": int(len(mine["keys"]) - found[both].sum()),  # e.g. quads at 2n next to non-quads
        "compared": int(compared.sum()),
        "max_error": float(error[compared].max()) if compared.any() else None,
        "max_derivative_error": float(np.nanmax(derivative[compared])) if np.isfinite(derivative[compared]).any() else None,
        "max_error_all": float(np.nanmax(error)) if reference.any() else None,
        "our_build_seconds": mine["build_seconds"], "our_first_call_seconds": mine["first_call_seconds"],
        "our_evaluate_seconds": mine["evaluate_seconds"],
    })
    return row


def _e(x) -> str:
    return "-" if x is None else f"{x:.1e}"


def markdown(rows: list[dict]) -> str:
    lines = ["| shape | V | F | scheme | tags | OSD patch vs Bfr / diag | agree | ours: max error / diag (du, dv) | ours: build, 1st call, eval s | OSD: patch setup + eval, Bfr s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        tags = " ".join(t for t in r["tags"]) or "-"
        if r["ours"] == "ok":
            ours = f"{_e(r['max_error'])} ({_e(r['max_derivative_error'])}) on {r['compared']}"
            if r["osd_samples_we_lack"]:
                ours += f"; {r['osd_samples_we_lack']} of OSD's samples missing"
            times = f"{r['our_build_seconds']:.2f}, {r['our_first_call_seconds']:.2f}, {r['our_evaluate_seconds']:.4f}"
        else:
            ours, times = r["ours"].replace("|", "\\|"), "-"
        o = r["osd"]
        osd_times = f"{o['patch_setup_seconds'] + o['patch_evaluate_seconds']:.4f}, {o['bfr_seconds']:.4f}"
        holes = f" ({r['no_patch']} without limit)" if r["no_patch"] or r["no_bfr"] else ""
        lines.append(f"| {r['shape']} | {r['V']} | {r['F']} | {r['scheme']} | {tags} | {_e(r['osd_max_difference'])} | "
                     f"{r['osd_agree']}/{r['samples']}{holes} | {ours} | {times} | {osd_times} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=5)
    parser.add_argument("--shapes", nargs="+", default=["*"], help="shape names or globs (without .obj)")
    parser.add_argument("--output", type=Path, default=None, help="JSON results (default: a new temporary folder)")
    parser.add_argument("--legacy-corners", action="store_true",
                        help="PatchTableFactory::Options::generateLegacySharpCornerPatches = true (OpenSubdiv's default; "
                             "then the PatchTable differs from Bfr at edge-only boundary corners)")
    parser.add_argument("--no-inf-sharp", action="store_true",
                        help="PatchTableFactory::Options::useInfSharpPatch = false (OpenSubdiv's default; Gregory end caps "
                             "along infinitely sharp creases)")
    parser.add_argument("--oracle-level", type=int, default=0,
                        help="also check Ptex-corner samples against exact limit points after this many uniform steps")
    parser.add_argument("--skip-ours", action="store_true", help="only OpenSubdiv's two evaluators")
    parser.add_argument("--float32-sharpness", action="store_true",
                        help="evaluate ours with each sharpness rounded to float32 first, as OpenSubdiv stores it")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="subdiv-jax-osd-shapes-"))
    output = args.output or folder / "opensubdiv_shapes.json"
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, jax {jax.__version__} on {jax.devices()[0]}, "
          f"OpenSubdiv {opensubdiv_version()}")
    binary = opensubdiv_binary("limit_shapes", folder)
    if binary is None:
        return 1
    paths = sorted(p for p in SHAPES.glob("*.obj") if any(fnmatch.fnmatch(p.stem, s) for s in args.shapes))
    patch_options = ",".join([f for f, on in (("legacy-corners", args.legacy_corners), ("no-inf-sharp", args.no_inf_sharp)) if on]) or "default"
    rows = []
    start = time.perf_counter()
    for path in tqdm(paths, desc="shapes", file=sys.stderr):
        shape = parse_shape(path)
        osd = run_opensubdiv(binary, shape, args.n, folder, patch_options, args.oracle_level)
        mine = {"refused": "skipped (--skip-ours)"} if args.skip_ours else ours(path, shape.scheme, args.n, args.float32_sharpness)
        rows.append(compare(shape, osd, mine, args.n))
    total = time.perf_counter() - start
    print(markdown(rows))
    print(f"{len(rows)} shapes in {total:.1f} s; accepted by Surface: {sum(r['ours'] == 'ok' for r in rows)}")
    for r in rows:
        if "oracle" in r and r["oracle"]["patch"]["disagreeing_corners"]:
            o = r["oracle"]
            print(f"oracle (level {args.oracle_level}) at the {o['patch']['disagreeing_corners']} Ptex-corner samples where "
                  f"OpenSubdiv's two disagree on {r['shape']}: distance / diag PatchTable {_e(o['patch']['disagreeing_corners_max'])}, "
                  f"Bfr {_e(o['bfr']['disagreeing_corners_max'])} (where they agree: {_e(o['patch']['agreeing_corners_max'])})")
    output.write_text(json.dumps({"n": args.n, "agree_tolerance": AGREE, "opensubdiv": opensubdiv_version(),
                                  "legacy_corners": args.legacy_corners, "inf_sharp_patch": not args.no_inf_sharp, "seconds": total, "shapes": rows}, indent=1))
    print(f"wrote {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
