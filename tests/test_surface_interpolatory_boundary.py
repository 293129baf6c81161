"""Exact evaluation of open cages with the interpolatory schemes: the modified Butterfly and Kobbelt.

References, none of them the evaluation's own machinery: exact refinement (``refine``, which follows
OpenMesh's ModifiedButterfly and is compared with it in test_refinement_boundary_interpolatory.py)
followed to dyadic samples, which these schemes interpolate; OpenMesh's ModifiedButterflyT itself
where Debian's libopenmesh-dev is installed; the four-point curve (``curve_basis``, the lattice
cycle method) along the boundary at non-dyadic parameters; and two faces' tables agreeing on their
shared edge, reached through different states.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from conftest import SHARED
from references import coarse_row, dyadic_sample_vertex, openmesh_butterfly, read_obj
from scipy.spatial import cKDTree
from test_surface_sharp import _surface_topology

from subdiv_jax import Cage, Surface
from subdiv_jax.exact.curves import curve_basis
from subdiv_jax.exact.extraordinary import ev_disk
from subdiv_jax.exact.meshes import PolygonMesh
from subdiv_jax.exact.refinement import refine
from subdiv_jax.rules.sharpness import BoundaryInterpolation, SubdivisionOptions, SharpFeatures
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.tables.surfaces import ev_face_table
from subdiv_jax.topology.cage import load_cage
from subdiv_jax.topology.layout import surface_layout
from subdiv_jax.topology.patches import mesh_face_rows

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"


def _table_row(table, r, kind="values"):
    row = getattr(table, kind)[r]
    return None if row is None else {c: w for c, w in zip(table.support, row) if w != 0}


# ------------------------------------------------------------ boundary sector tables


@pytest.mark.parametrize("scheme, k, levels", [
    ("butterfly", 1, 2), ("butterfly", 2, 2), ("butterfly", 3, 3), ("butterfly", 4, 2), ("butterfly", 6, 2),
    ("butterfly", 2, 3), ("kobbelt", 1, 2), ("kobbelt", 2, 3), ("kobbelt", 3, 2), ("kobbelt", 5, 2)])
def test_sector_dyadic_samples_equal_refinement(scheme, k, levels):
    """At n = 2^L every sample of the corner face is a vertex of L exact refinement steps of the sector disk
    (these schemes interpolate), so its row is that vertex's row over the disk: equal as Fractions."""
    disk = ev_disk(scheme, k, kind="crease")
    n = 2**levels
    meshes, steps = [disk.mesh], []
    for _ in range(levels):
        steps.append(refine(meshes[-1], scheme))
        meshes.append(steps[-1].mesh)
    face = list(disk.mesh.faces).index(disk.corner_face)
    table = ev_face_table(scheme, k, n, kind="crease", use_cache=False)
    lattice = surface_scheme(scheme).lattice.name
    for r, sample in enumerate(table.samples):
        vertex = dyadic_sample_vertex(steps, lattice, face, n, *sample)
        want = {disk.coordinates[v]: w for v, w in coarse_row(steps, {vertex: Fraction(1)}).items() if w != 0}
        assert _table_row(table, r) == want, (scheme, k, sample)


@pytest.mark.parametrize("scheme, k, n", [("butterfly", 1, 3), ("butterfly", 2, 5), ("butterfly", 3, 6), ("butterfly", 5, 7),
                                          ("kobbelt", 2, 5), ("kobbelt", 2, 3), ("kobbelt", 3, 7), ("kobbelt", 4, 6)])
def test_boundary_limit_curve_is_the_four_point_curve(scheme, k, n):
    """Samples (a/n, 0) lie on the boundary (ray 0, from the centre): their rows are the four-point
    curve's basis N(a/n - d) on the boundary polygon (ray k reversed, the centre, ray 0), and their
    d/du rows N'(a/n - d), at parameters that are no dyadic rationals (the half-plane's cycles).
    (Kobbelt's corner of one face ends the polygon there: below.)"""
    table = ev_face_table(scheme, k, n, kind="crease", use_cache=False)
    values, slopes = curve_basis("four-point", n=n), curve_basis("four-point", n=n, derivative=1)

    def polygon(d):
        return (0, 0, 0) if d == 0 else ((0, d, 0) if d > 0 else (k, -d, 0))

    for a in range(n + 1):
        r = table.samples.index((a, 0))
        t = Fraction(a, n)
        want = {polygon(d): values[t - d] for d in range(-3, 5) if values.get(t - d, 0) != 0}
        assert _table_row(table, r) == want, (a, n)
        if a == 0 and k != surface_scheme(scheme).lattice.regular_valence // 2:
            assert table.du[r] is None  # the centre of an irregular sector: no derivative in (u, v)
            continue
        want = {polygon(d): slopes[t - d] for d in range(-3, 5) if slopes.get(t - d, 0) != 0}
        assert _table_row(table, r, "du") == want, (a, n)


@pytest.mark.parametrize("n", [3, 5])
def test_kobbelt_boundary_curve_ends_at_a_corner_of_one_face(n):
    """There the four-point rule takes the virtual point 2 p0 - p1 behind the corner: the boundary curve
    reads ray 0 alone, and it reproduces linear functions along it (not the centre's other ray)."""
    table = ev_face_table("kobbelt", 1, n, kind="crease", use_cache=False)
    for a in range(n + 1):
        row = _table_row(table, table.samples.index((a, 0)))
        assert {c[0] for c in row} == {0} and all(c[2] == 0 for c in row)
        assert sum(row.values()) == 1 and sum(w * c[1] for c, w in row.items()) == Fraction(a, n)
    assert _table_row(table, table.samples.index((1, 0))) != _table_row(
        ev_face_table("kobbelt", 2, n, kind="crease", use_cache=False), table.samples.index((1, 0)))


@pytest.mark.parametrize("scheme, k, n", [("butterfly", 2, 3), ("butterfly", 4, 5), ("kobbelt", 3, 5), ("kobbelt", 2, 6)])
def test_faces_of_a_sector_agree_on_their_shared_edge(scheme, k, n):
    """The corner face's edge to ray 1 is the next face's edge from the centre: two tables, built through
    different faces and states, give the same rows there (the edge from the centre into the sector), and
    the same derivative along it (d/dv of the first face, d/du of the second)."""
    triangles = surface_scheme(scheme).lattice.triangular
    first = ev_face_table(scheme, k, n, kind="crease", use_cache=False)
    corners = ((0, 0, 0), (1, 1, 0), (2, 1, 0)) if triangles else ((0, 0, 0), (1, 1, 0), (1, 1, 1), (2, 1, 0))
    second = ev_face_table(scheme, k, n, corners=corners, kind="crease", use_cache=False)
    for b in range(1, n + 1):
        r, s = first.samples.index((0, b)), second.samples.index((b, 0))
        assert _table_row(first, r) == _table_row(second, s), b
        assert sum(_table_row(first, r).values()) == 1
        assert _table_row(first, r, "dv") == _table_row(second, s, "du"), b


def test_crease_sectors_only_for_schemes_with_boundary_rules():
    for kind in ("corner", "dart"):
        with pytest.raises(ValueError, match="no rules for sharp features"):
            ev_face_table("butterfly", 3, 2, kind=kind, use_cache=False)


# ------------------------------------------------------------ open cages

OPEN = [("loop_saddle_edgeonly", "butterfly", 2), ("loop_xord_boundary", "butterfly", 2),
        ("catmark_xord_boundary", "kobbelt", 2), ("catmark_quadstrips", "kobbelt", 1)]


@pytest.mark.parametrize("shape, scheme, levels", OPEN)
def test_open_cage_dyadic_samples_equal_refinement(shape, scheme, levels):
    """Every face's samples at n = 2^L over the cage's vertices equal L exact refinement steps of the cage."""
    vertices, faces = read_obj(SHAPES / f"{shape}.obj")
    mesh = PolygonMesh.from_faces(faces, len(vertices))
    assert mesh.boundary_vertices
    n, steps = 2**levels, []
    for _ in range(levels):
        steps.append(refine(steps[-1].mesh if steps else mesh, scheme))
    lattice = surface_scheme(scheme).lattice.name
    for f in range(len(faces)):
        rows = mesh_face_rows(mesh, scheme, f, n)
        for sample, row in zip(rows.samples, rows.values):
            vertex = dyadic_sample_vertex(steps, lattice, f, n, *sample)
            assert row == {u: w for u, w in coarse_row(steps, {vertex: Fraction(1)}).items() if w != 0}, (f, sample)


@pytest.fixture(scope="module")
def openmesh_build(tmp_path_factory):
    return tmp_path_factory.mktemp("openmesh")


@pytest.mark.parametrize("shape", ["loop_triangle_edgeonly", "loop_xord_boundary"])
def test_butterfly_surface_matches_openmesh(x64, shape, openmesh_build):
    """At n = 4 a face's samples are OpenMesh's level-2 vertices: the surface's points and OpenMesh's are one
    set (a bijection, to float64 rounding)."""
    vertices, faces = read_obj(SHAPES / f"{shape}.obj")
    expected = openmesh_butterfly(vertices, faces, 2, openmesh_build)
    if expected is None:
        pytest.skip("OpenMesh (libopenmesh-dev) or g++ is not installed")
    cage = load_cage(SHAPES / f"{shape}.obj").without_features()
    points = np.asarray(Surface(cage, "butterfly", 4, progress=False).points(cage.vertices))
    assert len(points) == len(expected[1])
    distance, match = cKDTree(expected[1]).query(points)
    assert distance.max() < 1e-12 * np.ptp(np.asarray(vertices), axis=0).max()
    assert len(set(match.tolist())) == len(points)


@pytest.mark.parametrize("shape, scheme", [("loop_saddle_edgeonly", "butterfly"), ("catmark_xord_boundary", "kobbelt"),
                                           ("catmark_edgeonly", "kobbelt"), ("loop_triangle_edgeonly", "butterfly")])
def test_open_cages_tessellate_as_manifolds_through_their_vertices(x64, shape, scheme):
    """The tessellation has the cage's Euler characteristic and boundary loops, every cage vertex is a point
    (exactly: interpolation), and the normals are finite (fallbacks at the irregular boundary vertices)."""
    cage = load_cage(SHAPES / f"{shape}.obj").without_features()
    cage.check(scheme)
    layout = surface_layout(cage, scheme, 3, progress=False)
    want = _surface_topology([tuple(face) for face in cage.faces], len(cage.vertices))[:2]
    got = _surface_topology([tuple(int(v) for v in t) for t in layout.triangles], layout.num_points)[:2]
    assert got == want
    surface = Surface(cage, scheme, 3, progress=False)
    points = np.asarray(surface.points(cage.vertices))
    found = {tuple(p) for p in points}
    assert all(tuple(v) in found for v in np.asarray(cage.vertices, dtype=np.float64))
    assert np.isfinite(np.asarray(surface.normals(cage.vertices))).all()


@pytest.mark.parametrize("scheme", ["butterfly", "kobbelt"])
def test_open_cages_with_features_are_refused(scheme):
    """Creases, corners and holes have no rules in these schemes; nor does boundary interpolation none."""
    shape = "catmark_xord_boundary" if scheme == "kobbelt" else "loop_saddle_edgeonly"
    cage = load_cage(SHAPES / f"{shape}.obj").without_features()
    a, b = cage.mesh.edges[0]
    creased = Cage.from_arrays(cage.vertices, cage.faces, features=SharpFeatures({(a, b): 10}))
    with pytest.raises(ValueError, match="no rules for sharp features"):
        creased.check(scheme)
    with pytest.raises(ValueError, match="no rules for sharp features"):
        Surface(creased, scheme, 2, progress=False)
    holes = Cage.from_arrays(cage.vertices, cage.faces,
                             features=SharpFeatures(options=SubdivisionOptions(boundary=BoundaryInterpolation.NONE)))
    with pytest.raises(ValueError, match="boundary interpolation none"):
        holes.check(scheme)


@pytest.mark.parametrize("scheme, shape", [("butterfly", "loop_saddle_edgeonly"), ("kobbelt", "catmark_flap")])
def test_fit_recovers_an_open_cage_from_its_own_surface(x64, scheme, shape):
    """Fitting a displaced copy of an open cage to the cage's own limit points brings it back."""
    from subdiv_jax.fitting import fit

    cage = load_cage(SHAPES / f"{shape}.obj").without_features()
    target = np.asarray(Surface(cage, scheme, 2, progress=False).points(cage.vertices))
    start = Cage.from_arrays(cage.vertices + 0.05 * np.ptp(cage.vertices, axis=0).max(), cage.faces)
    result = fit(start, scheme, target, levels=(2,), iterations=20, progress=False)
    assert np.abs(result.control - cage.vertices).max() < 1e-3 * np.ptp(cage.vertices, axis=0).max()


def test_interior_vertices_of_two_faces_are_refused_by_the_interpolatory_schemes():
    cage = load_cage(SHAPES / "catmark_val2_interior.obj").without_features()
    with pytest.raises(ValueError, match="'kobbelt'.*at least 3"):
        Surface(cage, "kobbelt", 2, progress=False)
