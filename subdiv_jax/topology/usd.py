"""Cages in USD: one UsdGeomMesh with its subdivision tags, read and written through usd-core.

Needs the optional extra: ``pip install subdiv-jax[usd]`` (usd-core, Pixar's ``pxr``).

What is read (UsdGeomMesh schema), at the earliest time sample or the default value:

* ``points`` (float32 in USD, so positions are float32 values; no transform is applied),
  ``faceVertexCounts`` / ``faceVertexIndices``; ``orientation = "leftHanded"`` reverses every face
  (keeping its first vertex), so faces are counter-clockwise as the cage expects;
* ``creaseIndices`` / ``creaseLengths`` / ``creaseSharpnesses``: a crease of length L is a chain of
  L vertices, i.e. L - 1 edges; sharpness one per crease (``len(creaseLengths)`` values) or one per
  edge (the sum of L - 1 values), as the schema allows;
* ``cornerIndices`` / ``cornerSharpnesses``, ``holeIndices``;
* ``interpolateBoundary``: ``none``, ``edgeOnly``, ``edgeAndCorner``. USD's fallback (unauthored) is
  ``edgeAndCorner``, unlike OBJ's default edge-only: a USD mesh without the attribute has
  ``BoundaryInterpolation.EDGE_AND_CORNER``;
* ``triangleSubdivisionRule``: ``catmullClark`` (fallback) or ``smooth``;
* ``subdivisionScheme`` (where authored) becomes ``Cage.scheme_hint``: ``catmullClark`` ->
  ``"catmull-clark"``, ``loop``, ``bilinear``, ``none``; evaluation still takes the scheme as an argument;
* ``subdivJax:creaseMethod`` (``chaikin``): the crease method, which the USD schema has no attribute
  for, in a custom attribute that this module writes; other USD tools ignore it.

USD stores sharpness as float32: each value becomes the exact rational of the float32's shortest
decimal repr (``2.6f`` -> ``13/5``), so decimal sharpness survives a write and read exactly.
``faceVaryingLinearInterpolation`` and primvars concern face-varying data and are not read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from subdiv_jax.rules.sharpness import (
    INFINITELY_SHARP,
    BoundaryInterpolation,
    CreaseMethod,
    SharpFeatures,
    SubdivisionOptions,
    TriangleSubdivision,
)
from subdiv_jax.topology.features import float32_sharpness

__all__ = ["read_usd", "write_usd"]

_BOUNDARY = {"none": BoundaryInterpolation.NONE, "edgeOnly": BoundaryInterpolation.EDGE_ONLY,
             "edgeAndCorner": BoundaryInterpolation.EDGE_AND_CORNER}
_TRIANGLES = {"catmullClark": TriangleSubdivision.CATMARK, "smooth": TriangleSubdivision.SMOOTH}
_SCHEMES = {"catmullClark": "catmull-clark", "loop": "loop", "bilinear": "bilinear", "none": "none"}
_CREASE_METHOD = "subdivJax:creaseMethod"


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise ValueError("reading or writing USD needs usd-core: pip install subdiv-jax[usd]") from None
    return Sdf, Usd, UsdGeom, Vt


def _get(attribute, time):
    value = attribute.Get(time)
    return [] if value is None else value


def read_usd(path: str | Path, prim: str | None = None):
    """The cage of the first UsdGeomMesh on the stage at ``path`` (or the mesh at ``prim``).

    Raises ValueError naming ``path`` and the prim for a missing mesh, inconsistent counts, bad
    indices or sharpness, or unknown tokens.
    """
    from subdiv_jax.topology.cage import Cage

    Sdf, Usd, UsdGeom, Vt = _pxr()
    path = Path(path)
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise ValueError(f"{path}: USD cannot open it")
    if prim is not None:
        found = stage.GetPrimAtPath(prim)
        if not found or not found.IsA(UsdGeom.Mesh):
            raise ValueError(f"{path}: no UsdGeomMesh at {prim!r}")
    else:
        found = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)), None)
        if found is None:
            raise ValueError(f"{path}: the stage has no UsdGeomMesh")
    where = f"{path}: <{found.GetPath()}>"
    mesh = UsdGeom.Mesh(found)
    time = Usd.TimeCode.EarliestTime()
    try:
        points = np.asarray(_get(mesh.GetPointsAttr(), time), dtype=np.float64).reshape(-1, 3)
        counts = [int(c) for c in _get(mesh.GetFaceVertexCountsAttr(), time)]
        indices = [int(i) for i in _get(mesh.GetFaceVertexIndicesAttr(), time)]
        if sum(counts) != len(indices) or min(counts, default=3) < 3:
            raise ValueError(f"faceVertexCounts (sum {sum(counts)}, each >= 3) do not match the "
                             f"{len(indices)} faceVertexIndices")
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        faces = [indices[starts[k] : starts[k + 1]] for k in range(len(counts))]
        if mesh.GetOrientationAttr().Get() == "leftHanded":
            faces = [[face[0], *face[:0:-1]] for face in faces]
        features = _read_features(mesh, time)
        scheme = mesh.GetSubdivisionSchemeAttr()
        hint = None
        if scheme.HasAuthoredValue():
            token = scheme.Get()
            if token not in _SCHEMES:
                raise ValueError(f"unknown subdivisionScheme {token!r}; known: {', '.join(_SCHEMES)}")
            hint = _SCHEMES[token]
        return Cage.from_arrays(points, faces, features=features, scheme_hint=hint)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None


def _read_features(mesh, time) -> SharpFeatures:
    crease_indices = [int(i) for i in _get(mesh.GetCreaseIndicesAttr(), time)]
    lengths = [int(n) for n in _get(mesh.GetCreaseLengthsAttr(), time)]
    sharpness = list(_get(mesh.GetCreaseSharpnessesAttr(), time))
    if sum(lengths) != len(crease_indices) or min(lengths, default=2) < 2:
        raise ValueError(f"creaseLengths (sum {sum(lengths)}, each >= 2) do not match the "
                         f"{len(crease_indices)} creaseIndices")
    edge_count = sum(n - 1 for n in lengths)
    if len(sharpness) not in (len(lengths), edge_count):
        raise ValueError(f"creaseSharpnesses has {len(sharpness)} values; it needs one per crease "
                         f"({len(lengths)}) or one per edge ({edge_count})")
    values = float32_sharpness(sharpness, "creaseSharpnesses")
    edges, start, edge = {}, 0, 0
    for k, n in enumerate(lengths):
        chain = crease_indices[start : start + n]
        for a, b in zip(chain, chain[1:]):
            if a == b:
                raise ValueError(f"crease {k} repeats vertex {a} (no edge)")
            edges[(min(a, b), max(a, b))] = values[edge if len(values) == edge_count else k]
            edge += 1
        start += n
    corners = [int(i) for i in _get(mesh.GetCornerIndicesAttr(), time)]
    corner_sharpness = list(_get(mesh.GetCornerSharpnessesAttr(), time))
    if len(corners) != len(corner_sharpness):
        raise ValueError(f"{len(corners)} cornerIndices but {len(corner_sharpness)} cornerSharpnesses")
    vertices = dict(zip(corners, float32_sharpness(corner_sharpness, "cornerSharpnesses")))
    holes = frozenset(int(f) for f in _get(mesh.GetHoleIndicesAttr(), time))
    boundary = mesh.GetInterpolateBoundaryAttr().Get()
    if boundary not in _BOUNDARY:
        raise ValueError(f"unknown interpolateBoundary {boundary!r}; known: {', '.join(_BOUNDARY)}")
    triangles = mesh.GetTriangleSubdivisionRuleAttr().Get()
    if triangles not in _TRIANGLES:
        raise ValueError(f"unknown triangleSubdivisionRule {triangles!r}; known: {', '.join(_TRIANGLES)}")
    method = mesh.GetPrim().GetAttribute(_CREASE_METHOD)
    crease_method = CreaseMethod.UNIFORM
    if method and method.HasAuthoredValue():
        try:
            crease_method = CreaseMethod(method.Get())
        except ValueError:
            raise ValueError(f"unknown {_CREASE_METHOD} {method.Get()!r}; known: normal, chaikin") from None
    return SharpFeatures(edges=edges, vertices=vertices, holes=holes,
                         options=SubdivisionOptions(_BOUNDARY[boundary], crease_method, _TRIANGLES[triangles]))


def _float32(value) -> float:
    """A sharpness for USD's float32; ValueError if float32 cannot hold it to the decimal it reads back as."""
    result = float(np.float32(float(value)))
    back = float32_sharpness([result], "sharpness")[0]
    if back != min(value, INFINITELY_SHARP):
        raise ValueError(f"sharpness {value} does not survive USD's float32 (it would read back as {back})")
    return result


def write_usd(path: str | Path, vertices, faces, features: SharpFeatures, scheme_hint: str | None = None) -> None:
    """Write one UsdGeomMesh ``/Cage`` with points, faces (right-handed) and every feature.

    ``interpolateBoundary`` and ``triangleSubdivisionRule`` are always authored (USD's fallbacks
    differ from OBJ's defaults); a Chaikin crease method goes to ``subdivJax:creaseMethod``.
    ``scheme_hint`` (``"catmull-clark"``, ``"loop"``, ``"bilinear"``, ``"none"`` or None: unauthored)
    becomes ``subdivisionScheme``. Raises ValueError for a sharpness float32 cannot hold exactly
    (e.g. 1/3) or a scheme without a USD token.
    """
    Sdf, Usd, UsdGeom, Vt = _pxr()
    tokens = {name: token for token, name in _SCHEMES.items()}
    if scheme_hint is not None and scheme_hint not in tokens:
        raise ValueError(f"USD's subdivisionScheme has no token for {scheme_hint!r}; use one of {', '.join(tokens)}")
    edges = sorted(features.edges.items())
    sharpness = [_float32(s) for _, s in edges]
    corners = sorted(features.vertices.items())
    corner_sharpness = [_float32(s) for _, s in corners]
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    mesh = UsdGeom.Mesh.Define(stage, "/Cage")
    stage.SetDefaultPrim(mesh.GetPrim())
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(vertices, dtype=np.float32).reshape(-1, 3)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([len(face) for face in faces]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(v) for face in faces for v in face]))
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    if scheme_hint is not None:
        mesh.CreateSubdivisionSchemeAttr(tokens[scheme_hint])
    if edges:
        mesh.CreateCreaseIndicesAttr(Vt.IntArray([v for (a, b), _ in edges for v in (a, b)]))
        mesh.CreateCreaseLengthsAttr(Vt.IntArray([2] * len(edges)))
        mesh.CreateCreaseSharpnessesAttr(Vt.FloatArray(sharpness))
    if corners:
        mesh.CreateCornerIndicesAttr(Vt.IntArray([v for v, _ in corners]))
        mesh.CreateCornerSharpnessesAttr(Vt.FloatArray(corner_sharpness))
    if features.holes:
        mesh.CreateHoleIndicesAttr(Vt.IntArray(sorted(features.holes)))
    options = features.options
    mesh.CreateInterpolateBoundaryAttr({v: k for k, v in _BOUNDARY.items()}[options.boundary])
    mesh.CreateTriangleSubdivisionRuleAttr({v: k for k, v in _TRIANGLES.items()}[options.triangles])
    if options.crease_method is not CreaseMethod.UNIFORM:
        mesh.GetPrim().CreateAttribute(_CREASE_METHOD, Sdf.ValueTypeNames.Token, custom=True).Set(
            options.crease_method.value)
    stage.GetRootLayer().Export(str(path))  # the suffix picks the format: .usda text, .usdc/.usd crate
