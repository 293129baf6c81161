"""Sharp features of a cage in and out: OBJ tag lines, arrays, and their checks against the mesh.

The data types are those of :mod:`subdiv_jax.rules.sharpness` (``SharpFeatures``,
``SubdivisionOptions``); this module reads and writes them, and
:meth:`~subdiv_jax.exact.meshes.PolygonMesh.check_features` checks them against
a mesh, so a bad value is a ValueError that names it, never dropped.

OBJ tags (OpenSubdiv's regression shapes, ``regression/common/shape_utils.cpp``
and ``far_utils.h``) are lines ``t NAME ni/nf/ns ints... floats... strings...``
with 0-based indices:

* ``t crease 2k/1/0 a0 b0 ... s`` or ``t crease 2k/k/0 a0 b0 ... s0 ...``:
  edge sharpness, one weight for all k pairs or one per pair (weight k for
  pair k; OpenSubdiv's ``far_utils.h`` indexes the weights by the pair's
  first integer, ``floatargs[2k]``, which differs only for several pairs
  with several weights, a form none of its shapes uses);
* ``t corner n/1/0 v... s`` or ``t corner n/n/0 v... s...``: vertex sharpness;
* ``t hole n/0/0 f...``: faces without surface;
* ``t interpolateboundary 1/0/0 m``: 0 none, 1 edge and corner, 2 edge only (default);
* ``t creasemethod 0/0/1 normal|chaikin``; ``t smoothtriangles 0/0/1 catmark|smooth``;
* ``t facevaryinginterpolateboundary 1/0/0 m``: face-varying data (texture
  coordinates), which cages do not carry: accepted and ignored.

Any other tag name, a count that does not match the values, an index out of
range, a crease on a vertex pair that is no edge of the mesh, or a negative or
non-finite sharpness is a ValueError naming ``path:line``. A sharpness is the
exact rational of its decimal text (``2.6`` is ``13/5``); values >= 10 are
infinitely sharp (stored as 10), 0 is smooth (not stored). A repeated crease
on one edge, corner on one vertex or option tag: the last one wins, as in
OpenSubdiv (``setBaseEdgeSharpness`` overwrites).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.rules.sharpness import (
    NO_FEATURES,
    BoundaryInterpolation,
    CreaseMethod,
    SharpFeatures,
    SubdivisionOptions,
    TriangleSubdivision,
)

__all__ = [
    "sharp_features",
    "exact_sharpness",
    "has_features",
    "describe_features",
    "parse_obj_tags",
    "obj_tag_lines",
]


def exact_sharpness(value, what: str = "sharpness") -> Fraction:
    """A sharpness as an exact rational: decimal text exactly, a float through its shortest repr.

    ``"2.6"`` and ``2.6`` both give ``13/5`` (``Fraction(repr(float(2.6)))``); ints and Fractions
    are kept. Raises ValueError for a negative, NaN or infinite value, or text that is no number.
    """
    if isinstance(value, Fraction):
        result = value
    elif isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"{what} {value!r} is not a number") from None
        if not math.isfinite(number):
            raise ValueError(f"{what} {value!r} is not finite")
        result = Fraction(value)
    elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        result = Fraction(int(value))
    elif isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            raise ValueError(f"{what} {float(value)!r} is not finite")
        result = Fraction(repr(float(value)))
    else:
        raise ValueError(f"{what} must be a number, got {value!r}")
    if result < 0:
        raise ValueError(f"{what} {value} is negative; sharpness is >= 0 (0 smooth, >= 10 infinitely sharp)")
    return result


_BOUNDARY = {"none": BoundaryInterpolation.NONE, "edge-and-corner": BoundaryInterpolation.EDGE_AND_CORNER,
             "edge-only": BoundaryInterpolation.EDGE_ONLY}
_CREASE = {"normal": CreaseMethod.UNIFORM, "uniform": CreaseMethod.UNIFORM, "chaikin": CreaseMethod.CHAIKIN}
_TRIANGLES = {"catmark": TriangleSubdivision.CATMARK, "smooth": TriangleSubdivision.SMOOTH}


def _option(value, kind, names: dict, what: str):
    if isinstance(value, kind):
        return value
    if kind is BoundaryInterpolation and isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        try:
            return BoundaryInterpolation(int(value))
        except ValueError:
            pass
    elif isinstance(value, str) and value.lower().replace("_", "-") in names:
        return names[value.lower().replace("_", "-")]
    allowed = ", ".join(repr(name) for name in names)
    if kind is BoundaryInterpolation:
        allowed += " or the tag values 0, 1, 2"
    raise ValueError(f"unknown {what} {value!r}; use {allowed}")


def _indices(values, what: str, width: int | None = None) -> np.ndarray:
    array = np.asarray(values if values is not None else [])
    shape = "(N,)" if width is None else f"(N, {width})"
    if array.size == 0:
        return np.zeros((0,) if width is None else (0, width), dtype=np.int64)
    if not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{what} must be integer indices, got dtype {array.dtype}")
    if array.ndim != (1 if width is None else 2) or (width is not None and array.shape[1] != width):
        raise ValueError(f"{what} must have shape {shape}, got {array.shape}")
    return array.astype(np.int64)


def _weights(values, count: int, what: str) -> list[Fraction]:
    """``count`` exact sharpness values from one value (for all) or one each."""
    if isinstance(values, (str, Fraction, int, float, np.generic)):
        items = [values]
    else:
        items = list(np.asarray(values, dtype=object).reshape(-1))
    if len(items) == 1 and count != 1:
        items = items * count
    if len(items) != count:
        raise ValueError(f"{what}: {len(items)} values for {count} entries (give one for all or one each)")
    return [exact_sharpness(s, f"{what} {i}" if count > 1 else what) for i, s in enumerate(items)]


def sharp_features(creases: ArrayLike | None = None, crease_sharpness: ArrayLike | str | Fraction | None = None,
                   corners: ArrayLike | None = None, corner_sharpness: ArrayLike | str | Fraction | None = None,
                   holes: ArrayLike | None = None, *, boundary: BoundaryInterpolation | int | str = "edge-only",
                   crease_method: CreaseMethod | str = "normal",
                   triangles: TriangleSubdivision | str = "catmark") -> SharpFeatures:
    """Sharp features from arrays.

    Args:
        creases: (E, 2) vertex pairs (0-based), each an edge of the mesh (checked by ``Cage.from_arrays``).
        crease_sharpness: (E,) sharpness per pair, or one value for all.
        corners: (C,) vertex indices.
        corner_sharpness: (C,) sharpness per vertex, or one value for all.
        holes: (H,) face indices without surface.
        boundary: ``"none"``, ``"edge-and-corner"``, ``"edge-only"`` (default, as OBJ), the tag values
            0, 1, 2, or a ``BoundaryInterpolation``.
        crease_method: ``"normal"`` (default, also ``"uniform"``) or ``"chaikin"``, or a ``CreaseMethod``.
        triangles: ``"catmark"`` (default) or ``"smooth"``, or a ``TriangleSubdivision``.

    Sharpness values are exact rationals: floats through their shortest decimal repr
    (``Fraction(repr(float(s)))``, so 2.6 is 13/5), decimal strings and Fractions exactly. Negative or
    non-finite values, non-integer indices and unknown options are a ValueError; a pair given twice:
    the last one wins (as in OpenSubdiv).
    """
    pairs = _indices(creases, "creases", 2)
    vertices = _indices(corners, "corners")
    faces = _indices(holes, "holes")
    edges = {}
    if len(pairs):
        if crease_sharpness is None:
            raise ValueError("creases need crease_sharpness (one value for all or one per pair)")
        for (a, b), s in zip(pairs.tolist(), _weights(crease_sharpness, len(pairs), "crease sharpness")):
            if a == b:
                raise ValueError(f"crease ({a}, {b}) is no edge: both ends are vertex {a}")
            edges[(min(a, b), max(a, b))] = s
    elif crease_sharpness is not None and np.size(crease_sharpness) > 0:
        raise ValueError("crease_sharpness given without creases")
    sharp = {}
    if len(vertices):
        if corner_sharpness is None:
            raise ValueError("corners need corner_sharpness (one value for all or one per vertex)")
        sharp = dict(zip(vertices.tolist(), _weights(corner_sharpness, len(vertices), "corner sharpness")))
    elif corner_sharpness is not None and np.size(corner_sharpness) > 0:
        raise ValueError("corner_sharpness given without corners")
    options = SubdivisionOptions(
        boundary=_option(boundary, BoundaryInterpolation, _BOUNDARY, "boundary interpolation"),
        crease_method=_option(crease_method, CreaseMethod, _CREASE, "crease method"),
        triangles=_option(triangles, TriangleSubdivision, _TRIANGLES, "triangle subdivision"),
    )
    for what, array in (("creases", pairs), ("corners", vertices), ("holes", faces)):
        if array.size and array.min() < 0:
            raise ValueError(f"{what} has a negative index {array.min()}")
    return SharpFeatures(edges=edges, vertices=sharp, holes=frozenset(faces.tolist()), options=options)


def has_features(features: SharpFeatures) -> bool:
    """Whether anything differs from no features with default options (what OFF and PLY cannot store)."""
    return features.tagged or features.options != NO_FEATURES.options


def describe_features(features: SharpFeatures) -> str:
    """``'3 creases, 1 corner, 0 holes'`` and the options that are not the defaults."""
    def count(n: int, word: str) -> str:
        return f"{n} {word}{'' if n == 1 else 's'}"

    text = (f"{count(len(features.edges), 'crease')}, {count(len(features.vertices), 'corner')}, "
            f"{count(len(features.holes), 'hole')}")
    changed = [f"{name} {getattr(features.options, name).name.lower()}" for name in ("boundary", "crease_method",
               "triangles") if getattr(features.options, name) != getattr(NO_FEATURES.options, name)]
    return text + (f" ({', '.join(changed)})" if changed else "")


def _tag_values(words: list[str]) -> tuple[str, list[int], list[str], list[str]]:
    """The name, ints, float texts and strings of the words after ``t``; ValueError if malformed."""
    if len(words) < 2:
        raise ValueError("a tag needs a name and counts ni/nf/ns")
    name, counts = words[0], words[1].split("/")
    try:
        if len(counts) != 3:
            raise ValueError
        ni, nf, ns = (int(c) for c in counts)
        if min(ni, nf, ns) < 0:
            raise ValueError
    except ValueError:
        raise ValueError(f"tag {name!r}: counts {words[1]!r} are not ni/nf/ns (three integers >= 0)") from None
    values = words[2:]
    if len(values) != ni + nf + ns:
        raise ValueError(f"tag {name!r} announces {ni}/{nf}/{ns} = {ni + nf + ns} values but has {len(values)}")
    try:
        ints = [int(x) for x in values[:ni]]
    except ValueError:
        raise ValueError(f"tag {name!r}: the {ni} integer values {values[:ni]} are not all integers") from None
    return name, ints, values[ni : ni + nf], values[ni + nf :]


def _expect(name: str, ints: list, floats: list, strings: list, ni, nf, ns) -> None:
    """Check the value counts of a tag; each of ni, nf, ns is an int or a predicate."""
    for count, rule, what in ((len(ints), ni, "integers"), (len(floats), nf, "floats"), (len(strings), ns, "strings")):
        ok = rule(count) if callable(rule) else count == rule
        if not ok:
            raise ValueError(f"tag {name!r} cannot have {count} {what}")


def parse_obj_tags(tags: Iterable[tuple[str, int, list[str]]], mesh: PolygonMesh) -> SharpFeatures:
    """Sharp features from OBJ tag lines, each ``(where, line number, words after 't')``.

    Errors are ValueErrors prefixed ``where:line:`` (the path, then the line). See the module docstring
    for the tags and their meaning.
    """
    edges: dict = {}
    vertices: dict = {}
    holes: set = set()
    boundary, crease_method, triangles = (NO_FEATURES.options.boundary, NO_FEATURES.options.crease_method,
                                          NO_FEATURES.options.triangles)
    edge_index = mesh.edge_index
    for where, number, words in tags:
        try:
            name, ints, floats, strings = _tag_values(words)
            if name == "crease":
                _expect(name, ints, floats, strings, lambda n: n >= 2 and n % 2 == 0,
                        lambda n: n == 1 or n == len(ints) // 2, 0)
                weights = _weights(floats, len(ints) // 2, "crease sharpness")
                for k, s in enumerate(weights):
                    a, b = ints[2 * k], ints[2 * k + 1]
                    if not (0 <= a < mesh.num_vertices and 0 <= b < mesh.num_vertices):
                        raise ValueError(f"crease ({a}, {b}) refers to a vertex outside 0..{mesh.num_vertices - 1}")
                    if (min(a, b), max(a, b)) not in edge_index:
                        raise ValueError(f"crease ({a}, {b}) is not an edge of the mesh")
                    edges[(min(a, b), max(a, b))] = s
            elif name == "corner":
                _expect(name, ints, floats, strings, lambda n: n >= 1, lambda n: n == 1 or n == len(ints), 0)
                for v, s in zip(ints, _weights(floats, len(ints), "corner sharpness")):
                    if not 0 <= v < mesh.num_vertices:
                        raise ValueError(f"corner vertex {v} is outside 0..{mesh.num_vertices - 1}")
                    vertices[v] = s
            elif name == "hole":
                _expect(name, ints, floats, strings, lambda n: n >= 1, 0, 0)
                for f in ints:
                    if not 0 <= f < len(mesh.faces):
                        raise ValueError(f"hole face {f} is outside 0..{len(mesh.faces) - 1}")
                holes.update(ints)
            elif name == "interpolateboundary":
                _expect(name, ints, floats, strings, 1, 0, 0)
                boundary = _option(ints[0], BoundaryInterpolation, _BOUNDARY, "interpolateboundary value")
            elif name == "creasemethod":
                _expect(name, ints, floats, strings, 0, 0, 1)
                crease_method = _option(strings[0], CreaseMethod, {"normal": CreaseMethod.UNIFORM,
                                        "chaikin": CreaseMethod.CHAIKIN}, "creasemethod")
            elif name == "smoothtriangles":
                _expect(name, ints, floats, strings, 0, 0, 1)
                triangles = _option(strings[0], TriangleSubdivision, _TRIANGLES, "smoothtriangles value")
            elif name == "facevaryinginterpolateboundary":
                _expect(name, ints, floats, strings, 1, 0, 0)  # face-varying data only: nothing of the cage
            else:
                raise ValueError(f"unknown tag {name!r}; known: crease, corner, hole, interpolateboundary, "
                                 "creasemethod, smoothtriangles, facevaryinginterpolateboundary")
        except ValueError as error:
            raise ValueError(f"{where}:{number}: {error}") from None
    return SharpFeatures(edges=edges, vertices=vertices, holes=frozenset(holes),
                         options=SubdivisionOptions(boundary, crease_method, triangles))


def _decimal(value: Fraction) -> str:
    """The exact decimal text of a sharpness; ValueError if it has none (e.g. 1/3)."""
    value = Fraction(value)
    twos = fives = 0
    rest = value.denominator
    while rest % 2 == 0:
        rest, twos = rest // 2, twos + 1
    while rest % 5 == 0:
        rest, fives = rest // 5, fives + 1
    if rest != 1:
        raise ValueError(f"sharpness {value} has no finite decimal form, so an OBJ tag cannot store it exactly")
    digits = max(twos, fives)
    scaled = value.numerator * 10**digits // value.denominator
    sign, scaled = ("-" if scaled < 0 else ""), abs(scaled)
    whole, part = divmod(scaled, 10**digits)
    return f"{sign}{whole}" + (f".{part:0{digits}d}" if digits else "")


def obj_tag_lines(features: SharpFeatures) -> list[str]:
    """OBJ ``t`` lines that ``parse_obj_tags`` reads back to equal features (options only where not default)."""
    lines = [f"t crease 2/1/0 {a} {b} {_decimal(s)}" for (a, b), s in sorted(features.edges.items())]
    lines += [f"t corner 1/1/0 {v} {_decimal(s)}" for v, s in sorted(features.vertices.items())]
    if features.holes:
        holes = sorted(features.holes)
        lines.append(f"t hole {len(holes)}/0/0 " + " ".join(map(str, holes)))
    options, default = features.options, NO_FEATURES.options
    if options.boundary != default.boundary:
        lines.append(f"t interpolateboundary 1/0/0 {options.boundary.value}")
    if options.crease_method != default.crease_method:
        lines.append(f"t creasemethod 0/0/1 {options.crease_method.value}")
    if options.triangles != default.triangles:
        lines.append(f"t smoothtriangles 0/0/1 {options.triangles.value}")
    return lines


def float32_sharpness(values: Sequence[float], what: str) -> list[Fraction]:
    """Float32 sharpness values (USD) as exact rationals through the float32's shortest repr (2.6f -> 13/5)."""
    texts = [np.format_float_positional(np.float32(s), unique=True, trim="-") for s in values]
    return [exact_sharpness(t, f"{what} {i}") for i, t in enumerate(texts)]
