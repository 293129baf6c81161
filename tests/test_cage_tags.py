"""Sharp-feature tags of cages: OBJ t lines, arrays, USD, writers, errors, and check() refusing them."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED

from subdiv_jax.fitting import write_cage
from subdiv_jax.rules.sharpness import (
    NO_FEATURES,
    BoundaryInterpolation,
    CreaseMethod,
    SharpFeatures,
    SubdivisionOptions,
    TriangleSubdivision,
)
from subdiv_jax.topology.cage import Cage, load_cage
from subdiv_jax.topology.features import sharp_features

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"
TAGGED = sorted(p.stem for p in SHAPES.glob("*.obj") if any(line.startswith("t ") for line in p.open()))
CUBE = SHAPES / "catmark_cube.obj"


def _independent_tags(path: Path) -> SharpFeatures:
    """A tiny reader of the shapes' tags, independent of the library's (every tag there is k/1/0 or 1/0/0 or 0/0/1)."""
    edges, corners, holes = {}, {}, set()
    boundary, method, triangles = 2, "normal", "catmark"
    for line in path.read_text().splitlines():
        words = line.split()
        if not words or words[0] != "t":
            continue
        name, values = words[1], words[3:]
        if name == "crease":
            a, b, s = int(values[0]), int(values[1]), Fraction(values[2])
            edges[(min(a, b), max(a, b))] = s
        elif name == "corner":
            corners[int(values[0])] = Fraction(values[1])
        elif name == "hole":
            holes.update(int(f) for f in values)
        elif name == "interpolateboundary":
            boundary = int(values[0])
        elif name == "creasemethod":
            method = values[0]
        elif name == "smoothtriangles":
            triangles = values[0]
    return SharpFeatures(edges={e: s for e, s in edges.items() if s > 0}, vertices=corners, holes=holes,
                         options=SubdivisionOptions(BoundaryInterpolation(boundary), CreaseMethod(method),
                                                    TriangleSubdivision(triangles)))


def test_there_are_66_tagged_shapes():
    assert len(TAGGED) == 66 and {"catmark_nonman_edges", "loop_nonman_edges"} <= set(TAGGED)  # faces repeat a vertex


@pytest.mark.parametrize("shape", TAGGED)
def test_every_tagged_shape_loads_with_the_features_of_its_tags(shape):
    path = SHAPES / f"{shape}.obj"
    cage = load_cage(path)
    expected = _independent_tags(path)
    assert cage.features == expected, shape
    assert all(isinstance(s, Fraction) for s in [*cage.features.edges.values(), *cage.features.vertices.values()])


def test_known_values_are_exact():
    rook = load_cage(SHAPES / "catmark_rook.obj")
    assert set(rook.features.edges.values()) == {Fraction(79, 10)}  # "7.900000" is 79/10, not the float
    chaikin = load_cage(SHAPES / "catmark_chaikin1.obj")
    assert chaikin.features.options.crease_method is CreaseMethod.CHAIKIN
    assert load_cage(SHAPES / "catmark_smoothtris1.obj").features.options.triangles is TriangleSubdivision.SMOOTH
    edgenone = load_cage(SHAPES / "catmark_edgenone.obj")
    assert edgenone.features.options.boundary is BoundaryInterpolation.NONE
    assert edgenone.features.vertex(48) == 10 and edgenone.features.edge(17, 16) == 10
    holes = load_cage(SHAPES / "catmark_hole_test2.obj")
    assert holes.features.holes == {5, 6, 9, 10}
    untagged = load_cage(CUBE)
    assert untagged.features == NO_FEATURES and untagged.scheme_hint is None


def _cube_with(tmp_path, *lines: str, name: str = "tagged.obj") -> Path:
    path = tmp_path / name
    path.write_text(CUBE.read_text() + "\n".join(lines) + "\n")
    return path


def test_tag_forms_exact_decimals_and_repeats(tmp_path):
    # catmark_cube: v1..v8, f 1 2 4 3 / 3 4 6 5 / ...: (0, 1) and (2, 3) are edges
    path = _cube_with(tmp_path, "t crease 4/1/0 0 1 2 3 2.6", "t crease 4/2/0 0 2 1 3 0.5 1e-1",
                      "t corner 2/1/0 4 5 3", "t corner 2/2/0 6 7 .25 12", "t hole 2/0/0 0 5",
                      "t crease 2/1/0 1 0 7", "t interpolateboundary 1/0/0 0", "t interpolateboundary 1/0/0 1",
                      "t creasemethod 0/0/1 chaikin", "t smoothtriangles 0/0/1 smooth",
                      "t facevaryinginterpolateboundary 1/0/0 3", "t crease 2/1/0 2 3 0")
    features = load_cage(path).features
    assert dict(features.edges) == {(0, 1): 7, (0, 2): Fraction(1, 2), (1, 3): Fraction(1, 10)}  # (2, 3): 0 last
    assert dict(features.vertices) == {4: 3, 5: 3, 6: Fraction(1, 4), 7: 10}  # 12 is infinitely sharp: 10
    assert features.holes == {0, 5}
    assert features.options == SubdivisionOptions(BoundaryInterpolation.EDGE_AND_CORNER, CreaseMethod.CHAIKIN,
                                                   TriangleSubdivision.SMOOTH)
    assert load_cage(_cube_with(tmp_path, "t crease 2/1/0 0 1 2.6")).features.edge(0, 1) == Fraction(13, 5)


BAD_TAGS = [
    ("t sharpen 2/1/0 0 1 2", "unknown tag 'sharpen'"),
    ("t facevaryingpropagatecorners 1/0/0 1", "unknown tag"),
    ("t crease 2/1/0 0 7 2", r"crease \(0, 7\) is not an edge"),
    ("t crease 2/1/0 0 8 2", "outside 0..7"),
    ("t crease 2/1/0 0 -1 2", "outside 0..7"),
    ("t crease 2/1/0 0 1 -2", "negative"),
    ("t crease 2/1/0 0 1 nan", "not finite"),
    ("t crease 2/1/0 0 1 inf", "not finite"),
    ("t crease 2/1/0 0 1 sharp", "not a number"),
    ("t crease 2/1/0 0 1", "announces 2/1/0 = 3 values but has 2"),
    ("t crease 2/1/0 0 1 2 3", "has 4"),
    ("t crease 3/1/0 0 1 2 2", "cannot have 3 integers"),
    ("t crease 4/3/0 0 1 2 3 1 1 1", "cannot have 3 floats"),
    ("t crease 2/1 0 1 2", "not ni/nf/ns"),
    ("t crease a/1/0 0 1 2", "not ni/nf/ns"),
    ("t crease 2/1/0 0 x 2", "not all integers"),
    ("t crease", "needs a name and counts"),
    ("t corner 1/1/0 8 2", "corner vertex 8 is outside 0..7"),
    ("t corner 2/3/0 1 2 1 1 1", "cannot have 3 floats"),
    ("t corner 1/1/0 1 -0.5", "negative"),
    ("t hole 1/0/0 6", "hole face 6 is outside 0..5"),
    ("t hole 1/1/0 0 1", "cannot have 1 floats"),
    ("t interpolateboundary 1/0/0 3", "unknown interpolateboundary value 3"),
    ("t interpolateboundary 0/0/1 none", "cannot have 0 integers"),
    ("t creasemethod 0/0/1 sharp", "unknown creasemethod 'sharp'"),
    ("t smoothtriangles 0/0/1 loop", "unknown smoothtriangles value 'loop'"),
]


@pytest.mark.parametrize("line, message", BAD_TAGS, ids=[line for line, _ in BAD_TAGS])
def test_bad_tags_are_errors_naming_the_line(tmp_path, line, message):
    path = _cube_with(tmp_path, "t corner 1/1/0 0 1", line)
    number = len(CUBE.read_text().splitlines()) + 2
    with pytest.raises(ValueError, match=f"tagged.obj:{number}: .*{message}"):
        load_cage(path)


def test_arrays_constructor():
    cube = load_cage(CUBE)
    features = sharp_features(np.array([[1, 0], [2, 3]]), np.array([2.6, 10.0]), corners=[4], corner_sharpness=0.5,
                              holes=np.array([1]), boundary=1, crease_method="chaikin", triangles="smooth")
    assert dict(features.edges) == {(0, 1): Fraction(13, 5), (2, 3): 10}  # shortest repr: 2.6 -> 13/5
    assert dict(features.vertices) == {4: Fraction(1, 2)} and features.holes == {1}
    assert features.options == SubdivisionOptions(BoundaryInterpolation.EDGE_AND_CORNER, CreaseMethod.CHAIKIN,
                                                   TriangleSubdivision.SMOOTH)
    cage = Cage.from_arrays(cube.vertices, cube.faces, features=features)
    assert cage.features is features
    one = sharp_features([[0, 1], [2, 3]], "2.6", boundary=BoundaryInterpolation.NONE)  # one value for all, text
    assert set(one.edges.values()) == {Fraction(13, 5)} and one.options.boundary is BoundaryInterpolation.NONE
    assert sharp_features() == NO_FEATURES
    assert sharp_features([[0, 1]], [Fraction(1, 3)]).edge(0, 1) == Fraction(1, 3)


@pytest.mark.parametrize("build, message", [
    (lambda: sharp_features([[0, 1]], [-1.0]), "negative"),
    (lambda: sharp_features([[0, 1]], [np.nan]), "not finite"),
    (lambda: sharp_features([[0, 1]], [np.inf]), "not finite"),
    (lambda: sharp_features([[0, 1], [1, 2]], [1.0, 2.0, 3.0]), "3 values for 2 entries"),
    (lambda: sharp_features([[0, 1]]), "need crease_sharpness"),
    (lambda: sharp_features([0, 1], [1.0]), r"shape \(N, 2\)"),
    (lambda: sharp_features([[0.0, 1.0]], [1.0]), "integer indices"),
    (lambda: sharp_features([[2, 2]], [1.0]), "no edge"),
    (lambda: sharp_features(corners=[-1], corner_sharpness=1), "negative index"),
    (lambda: sharp_features(corners=[1]), "need corner_sharpness"),
    (lambda: sharp_features(crease_sharpness=2.0), "crease_sharpness given without creases"),
    (lambda: sharp_features(corner_sharpness=[1.0]), "corner_sharpness given without corners"),
    (lambda: sharp_features(boundary=3), "unknown boundary interpolation 3"),
    (lambda: sharp_features(boundary="edgeAndCorner"), "unknown boundary interpolation"),
    (lambda: sharp_features(crease_method="sharp"), "unknown crease method"),
    (lambda: sharp_features(triangles="loop"), "unknown triangle subdivision"),
])
def test_array_errors(build, message):
    with pytest.raises(ValueError, match=message):
        build()


@pytest.mark.parametrize("features, message", [
    (sharp_features([[0, 7]], [1.0]), r"crease \(0, 7\) is not an edge"),
    (sharp_features([[0, 9]], [1.0]), "outside 0..7"),
    (sharp_features(corners=[8], corner_sharpness=1), "corner vertex 8 is outside"),
    (sharp_features(holes=[6]), "hole face 6 is outside 0..5"),
])
def test_arrays_are_checked_against_the_mesh(features, message):
    cube = load_cage(CUBE)
    with pytest.raises(ValueError, match=message):
        Cage.from_arrays(cube.vertices, cube.faces, features=features)


def test_obj_round_trip_is_exact_for_every_shape(tmp_path):
    for shape in TAGGED:
        cage = load_cage(SHAPES / f"{shape}.obj")
        write_cage(tmp_path / "again.obj", cage)
        again = load_cage(tmp_path / "again.obj")
        assert again.features == cage.features, shape
        assert again.faces == cage.faces and np.array_equal(again.vertices, cage.vertices)
    odd = Cage.from_arrays(cage.vertices, cage.faces).with_features(SharpFeatures(vertices={0: Fraction(1, 3)}))
    with pytest.raises(ValueError, match="1/3 has no finite decimal form"):
        write_cage(tmp_path / "odd.obj", odd)


def test_off_and_ply_refuse_features_unless_dropped(tmp_path):
    cage = load_cage(SHAPES / "catmark_cube_creases1.obj")
    options_only = load_cage(SHAPES / "catmark_edgecorner.obj")  # interpolateboundary 1, nothing else
    for suffix in (".off", ".ply"):
        for tagged in (cage, options_only):
            with pytest.raises(ValueError, match=f"{suffix[1:].upper()} cannot store the cage's sharp features"):
                write_cage(tmp_path / f"out{suffix}", tagged)
        write_cage(tmp_path / f"out{suffix}", cage, drop_features=True)
        assert load_cage(tmp_path / f"out{suffix}").faces == cage.faces
        write_cage(tmp_path / f"plain{suffix}", cage.vertices, cage.faces)  # arrays alone: no features
    write_cage(tmp_path / "dropped.obj", cage, drop_features=True)
    assert "t " not in (tmp_path / "dropped.obj").read_text()


def test_check_takes_sharp_features_where_evaluated_and_without_features_drops_them():
    cage = load_cage(SHAPES / "catmark_cube_creases1.obj")
    for scheme in ("catmull-clark", "bilinear"):
        cage.check(scheme)
    with pytest.raises(ValueError, match="carries 12 creases, 0 corners, 0 holes.*'kobbelt' has no rules for sharp"):
        cage.check("kobbelt")
    with pytest.raises(ValueError, match="1 hole"):
        load_cage(SHAPES / "catmark_hole_test1.obj").check("kobbelt")
    with pytest.raises(ValueError, match="0 creases, 1 corner"):
        load_cage(SHAPES / "catmark_cube_corner0.obj").check("kobbelt")
    load_cage(SHAPES / "catmark_cube_corner0.obj").check("catmull-clark")
    smooth = cage.without_features()
    assert smooth.features == NO_FEATURES and smooth.vertices is cage.vertices
    smooth.check("kobbelt")
    triangles = load_cage(SHAPES / "catmark_smoothtris1.obj")  # closed, triangles, smoothtriangles smooth
    triangles.check("catmull-clark")  # evaluated (TRI_SUB_SMOOTH's weights)
    triangles.check("loop")  # the option concerns Catmull-Clark only
    triangles.without_features().check("catmull-clark")
    load_cage(SHAPES / "loop_icosahedron.obj").check("loop")  # interpolateboundary 2 (the default) only
    load_cage(SHAPES / "loop_icosahedron.obj").check("butterfly")  # options alone are no features
    load_cage(SHAPES / "catmark_chaikin1.obj").without_features().check("kobbelt")


# --- USD -------------------------------------------------------------------------------------------

try:
    import pxr  # noqa: F401

    HAS_USD = True
except ImportError:
    HAS_USD = False
usd = pytest.mark.skipif(not HAS_USD, reason="the usd extra (usd-core) is not installed")


@usd
def test_usd_round_trip_of_a_tagged_cage(tmp_path):
    cube = load_cage(CUBE)
    features = sharp_features([[0, 1], [2, 3], [0, 2]], [2.6, 10, 0.1], corners=[5, 6], corner_sharpness=[7.9, 3],
                              holes=[4], boundary="none", crease_method="chaikin", triangles="smooth")
    cage = Cage.from_arrays(cube.vertices, cube.faces, features=features, scheme_hint="catmull-clark")
    for suffix in (".usda", ".usdc", ".usd"):
        write_cage(tmp_path / f"cage{suffix}", cage)
        again = load_cage(tmp_path / f"cage{suffix}")
        assert again.features == features, suffix
        assert again.features.edge(0, 1) == Fraction(13, 5)  # float32 2.6 read as its shortest repr
        assert again.faces == cage.faces and again.scheme_hint == "catmull-clark"
        assert np.array_equal(again.vertices, cage.vertices.astype(np.float32))


@usd
def test_obj_shapes_equal_their_usd_copies(tmp_path):
    for shape in TAGGED:
        cage = load_cage(SHAPES / f"{shape}.obj")
        write_cage(tmp_path / "shape.usda", cage)
        again = load_cage(tmp_path / "shape.usda")
        assert again.features == cage.features, shape
        assert again.faces == cage.faces
        assert np.array_equal(again.vertices, cage.vertices.astype(np.float32).astype(np.float64))


def _usd_mesh(tmp_path, name="mesh.usda", **attributes):
    """A unit quad (or the cube) as a UsdGeomMesh with the given attributes."""
    from pxr import Usd, UsdGeom

    cube = load_cage(CUBE)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(stage, "/World")
    mesh = UsdGeom.Mesh.Define(stage, "/World/Cube")
    mesh.CreatePointsAttr([tuple(p) for p in cube.vertices])
    mesh.CreateFaceVertexCountsAttr([len(f) for f in cube.faces])
    mesh.CreateFaceVertexIndicesAttr([v for f in cube.faces for v in f])
    for key, value in attributes.items():
        getattr(mesh, f"Create{key}Attr")(value)
    path = tmp_path / name
    stage.GetRootLayer().Export(str(path))
    return path, cube


@usd
def test_usd_reading_follows_the_schema(tmp_path):
    path, cube = _usd_mesh(tmp_path, CreaseIndices=[0, 1, 3, 2], CreaseLengths=[4], CreaseSharpnesses=[2.5],
                           CornerIndices=[7], CornerSharpnesses=[1.4], HoleIndices=[2])
    cage = load_cage(path)
    assert cage.features == SharpFeatures(  # one chain of 4 vertices: 3 edges; USD's default boundary
        edges={(0, 1): Fraction(5, 2), (1, 3): Fraction(5, 2), (2, 3): Fraction(5, 2)}, vertices={7: Fraction(7, 5)},
        holes={2}, options=SubdivisionOptions(boundary=BoundaryInterpolation.EDGE_AND_CORNER))
    assert cage.scheme_hint is None  # subdivisionScheme not authored
    path, _ = _usd_mesh(tmp_path, CreaseIndices=[0, 1, 3, 2, 0], CreaseLengths=[3, 2], CreaseSharpnesses=[1, 2, 3],
                        InterpolateBoundary="edgeOnly", SubdivisionScheme="loop", Orientation="leftHanded")
    cage = load_cage(path, prim="/World/Cube")
    assert dict(cage.features.edges) == {(0, 1): 1, (1, 3): 2, (0, 2): 3}  # one value per edge
    assert cage.features.options.boundary is BoundaryInterpolation.EDGE_ONLY and cage.scheme_hint == "loop"
    assert cage.faces == tuple((f[0], *f[:0:-1]) for f in cube.faces)  # left-handed: reversed


@usd
@pytest.mark.parametrize("attributes, message", [
    (dict(CreaseIndices=[0, 1, 3], CreaseLengths=[2], CreaseSharpnesses=[1]), "do not match the 3 creaseIndices"),
    (dict(CreaseIndices=[0, 1, 3], CreaseLengths=[3], CreaseSharpnesses=[1, 2, 3]), "one per crease"),
    (dict(CreaseIndices=[0, 7], CreaseLengths=[2], CreaseSharpnesses=[1]), r"crease \(0, 7\) is not an edge"),
    (dict(CreaseIndices=[0, 1], CreaseLengths=[2], CreaseSharpnesses=[-1]), "negative"),
    (dict(CreaseIndices=[0, 1], CreaseLengths=[2], CreaseSharpnesses=[float("nan")]), "not finite"),
    (dict(CornerIndices=[9], CornerSharpnesses=[1]), "corner vertex 9 is outside"),
    (dict(CornerIndices=[1, 2], CornerSharpnesses=[1]), "2 cornerIndices but 1 cornerSharpnesses"),
    (dict(HoleIndices=[6]), "hole face 6 is outside"),
])
def test_usd_errors_name_the_file_and_prim(tmp_path, attributes, message):
    path, _ = _usd_mesh(tmp_path, **attributes)
    with pytest.raises(ValueError, match=f"mesh.usda: </World/Cube>: .*{message}"):
        load_cage(path)


@usd
def test_usd_refusals(tmp_path):
    path, _ = _usd_mesh(tmp_path)
    with pytest.raises(ValueError, match="no UsdGeomMesh at '/World'"):
        load_cage(path, prim="/World")
    with pytest.raises(ValueError, match="prim= is for USD files"):
        load_cage(CUBE, prim="/World")
    cage = load_cage(CUBE).with_features(SharpFeatures(vertices={0: Fraction(1, 3)}))
    with pytest.raises(ValueError, match="does not survive USD's float32"):
        write_cage(tmp_path / "odd.usda", cage)
    with pytest.raises(ValueError, match="no token for 'butterfly'"):
        write_cage(tmp_path / "odd.usda", load_cage(CUBE), scheme_hint="butterfly")


def test_usd_without_usd_core_says_how_to_install(tmp_path, monkeypatch):
    import builtins

    path = tmp_path / "mesh.usda"
    path.write_text('#usda 1.0\ndef Mesh "Quad"\n{\n}\n')
    real_import = builtins.__import__

    def no_pxr(name, *args, **kwargs):
        if name == "pxr" or name.startswith("pxr."):
            raise ImportError("No module named 'pxr'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pxr)
    with pytest.raises(ValueError, match=r"pip install subdiv-jax\[usd\]"):
        load_cage(path)
    with pytest.raises(ValueError, match=r"pip install subdiv-jax\[usd\]"):
        write_cage(tmp_path / "x.usda", load_cage(CUBE))
