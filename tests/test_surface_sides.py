"""Normals per side of infinitely sharp creases: shared positions, each side's own normal, sector tangents, OBJ."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED
from jax.test_util import check_grads

from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.exact.refinement import sharpened_features
from subdiv_jax.rules.sharpness import INFINITELY_SHARP
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.exact.extraordinary import SectorKind, ev_disk
from subdiv_jax.tables.tangents import sector_normal_masks, sector_tangent_masks
from subdiv_jax.topology.cage import Cage, load_cage
from subdiv_jax.topology.features import sharp_features
from subdiv_jax.topology.layout import _fallback_triangles

SHAPES = SHARED / "data" / "opensubdiv" / "shapes"


def _grid(scheme: str = "catmull-clark") -> Cage:
    """An open 4 x 4 grid of quads (or its triangles for Loop), folded along a crease across it and along a
    crease up a column that meets it at vertex 12 (three sharp edges there: a corner of three sectors), bumpy."""
    bumps = np.random.default_rng(0).normal(scale=0.05, size=25)
    vertices = [(i, j, 0.4 * abs(j - 2) + 0.3 * abs(i - 2) * (j < 2) + bumps[5 * j + i])
                for j in range(5) for i in range(5)]
    quads = [(5 * j + i, 5 * j + i + 1, 5 * (j + 1) + i + 1, 5 * (j + 1) + i) for j in range(4) for i in range(4)]
    faces = quads if scheme != "loop" else [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    creases = [(10, 11), (11, 12), (12, 13), (13, 14), (2, 7), (7, 12)]
    return Cage.from_arrays(vertices, faces, features=sharp_features(creases=creases, crease_sharpness=10))


def _infinite(name: str) -> Cage:
    """A regression shape with its (semi-sharp) creases made infinitely sharp."""
    cage = load_cage(SHAPES / f"{name}.obj")
    assert cage.features.edges
    return cage.with_features(sharp_features(list(cage.features.edges), 10))


CREASED = {
    "grid": (lambda: _grid(), "catmull-clark"),
    "loop_grid": (lambda: _grid("loop"), "loop"),
    "catmark_cube_creases0": (lambda: _infinite("catmark_cube_creases0"), "catmull-clark"),
    "loop_cube_creases0": (lambda: _infinite("loop_cube_creases0"), "loop"),
    "catmark_pyramid_creases0": (lambda: _infinite("catmark_pyramid_creases0"), "catmull-clark"),
}
# Per-face counts for the adaptive case: the sides of edges between faces of different counts too.
ADAPTIVE = {"grid": np.arange(16) % 3 + 1}


def _corner_patch_normals(surface: Surface, control):
    """Per triangle corner, the unit ``du x dv`` of the triangle's patch at that corner (NaN where undefined)."""
    layout = surface.layout
    du, dv = (np.asarray(x) for x in surface.sample_derivatives(control))
    cross = np.cross(du, dv)
    unit = cross / np.linalg.norm(cross, axis=1, keepdims=True)
    sample_of = {(int(p), int(q)): s for s, (p, q) in enumerate(zip(layout.sample_patch, layout.sample_point))}
    samples = np.array([[sample_of[(int(p), int(q))] for q in triangle]
                        for p, triangle in zip(layout.triangle_patch, layout.triangles)])
    return unit[samples], samples


@pytest.mark.parametrize("name, adaptive", [(name, False) for name in sorted(CREASED)] + [("grid", True)])
def test_crease_sides_share_positions_and_take_their_own_patch_normals(x64, name, adaptive):
    make, scheme = CREASED[name]
    cage = make()
    surface = Surface(cage, scheme, ADAPTIVE[name] if adaptive else 3, progress=False)
    layout = surface.layout
    control = jnp.asarray(cage.vertices)
    sides = np.asarray(surface.side_normals(control))
    normals = np.asarray(surface.normals(control))
    assert sides.shape == (layout.num_sides, 3) and layout.num_sides > layout.num_points
    assert np.array_equal(sides[: layout.num_points], normals)
    # Every corner's side is a side of the corner's own point: one watertight mesh, normals per corner.
    assert np.array_equal(surface.side_points[surface.normal_triangles], surface.triangles)
    # Points on a sharp edge have two sides; the samples of all sides of a point are one value, bit for bit.
    values = np.asarray(surface.sample_values(control))
    several = np.flatnonzero(np.bincount(surface.side_points) > 1)
    assert len(several)
    for point in several:
        assert (values[layout.sample_point == point] == values[layout.point_source[point]]).all()
    # Each corner's normal is its own patch's, where the patch has a derivative there (crease samples included).
    want, samples = _corner_patch_normals(surface, control)
    defined = ~layout.sample_undefined[samples]
    got = sides[surface.normal_triangles]
    np.testing.assert_allclose(got[defined], want[defined], rtol=0, atol=1e-12)
    on_sides = np.isin(surface.triangles, several) & defined
    assert on_sides.sum() > 0
    # ... and the two sides differ: the crease is sharp (the smallest angle between two sides of a point).
    angles = []
    for point in several:
        rows = np.flatnonzero(surface.side_points == point)
        angles.append(min(np.degrees(np.arccos(np.clip(sides[a] @ sides[b], -1, 1)))
                          for a in rows for b in rows if a < b))
    assert min(angles) > 5, min(angles)
    assert np.allclose(np.linalg.norm(sides, axis=1), 1)


@pytest.mark.parametrize("name, scheme", [
    ("catmark_torus", "catmull-clark"), ("catmark_cube_creases0", "catmull-clark"), ("loop_cube_creases0", "loop"),
    ("catmark_tent", "catmull-clark"), ("loop_xord_boundary", "loop")])
def test_cages_without_infinitely_sharp_creases_have_one_side_per_point(x64, name, scheme):
    """Semi-sharp creases are smooth in the limit and boundaries have one side: nothing changes."""
    cage = load_cage(SHAPES / f"{name}.obj")
    surface = Surface(cage, scheme, 3, progress=False)
    layout = surface.layout
    assert layout.num_sides == layout.num_points and np.array_equal(surface.normal_triangles, surface.triangles)
    assert np.array_equal(surface.side_points, np.arange(layout.num_points))
    fallback, owners = _fallback_triangles(layout.triangles, layout.undefined)
    assert np.array_equal(fallback, layout.fallback_triangles) and np.array_equal(owners, layout.fallback_owner)
    control = jnp.asarray(cage.vertices)
    assert np.array_equal(np.asarray(surface.side_normals(control)), np.asarray(surface.normals(control)))


def test_side_normals_transform_and_differentiate(x64):
    cage = _grid()
    surface = Surface(cage, "catmull-clark", 2, progress=False)
    control = jnp.asarray(cage.vertices)
    check_grads(surface.side_normals, (control,), order=1, modes=("fwd", "rev"))
    check_grads(lambda p: jnp.sum(surface.side_normals(p)[surface.layout.num_points:] ** 3), (control,), order=1,
                modes=("rev",))
    batch = jnp.stack([control, 2 * control])
    out = jax.jit(jax.vmap(surface.side_normals))(batch)
    np.testing.assert_allclose(np.asarray(out[1]), np.asarray(out[0]), rtol=0, atol=1e-12)  # scale-invariant
    np.testing.assert_allclose(np.asarray(out[0]), np.asarray(surface.side_normals(control)), rtol=0, atol=1e-15)


def test_bilinear_sides_are_their_own_triangles_normals(x64):
    """C^0: every side's normal is the area-weighted normal of that side's triangles only."""
    cage = _grid()
    surface = Surface(cage, "bilinear", 2, progress=False)
    control = jnp.asarray(cage.vertices)
    sides = np.asarray(surface.side_normals(control))
    points = np.asarray(surface.points(control))
    t, corners = surface.triangles, surface.normal_triangles
    cross = np.cross(points[t[:, 1]] - points[t[:, 0]], points[t[:, 2]] - points[t[:, 0]])
    summed = np.zeros_like(sides)
    for c in range(3):
        np.add.at(summed, corners[:, c], cross)
    np.testing.assert_allclose(sides, summed / np.linalg.norm(summed, axis=1, keepdims=True), rtol=0, atol=1e-12)
    assert surface.layout.num_sides > surface.layout.num_points


def _masked_rows(layout):
    """(side row, point) of every row whose normal comes from tangent masks."""
    rows = [] if layout.tangent_rows is None else list(layout.undefined[layout.tangent_rows])
    estimates = layout.side_estimates
    if estimates is not None and estimates.tangent_rows is not None:
        rows += list(estimates.rows[estimates.tangent_rows])
    return [(int(r), int(layout.side_point[r])) for r in rows]


def _vertex_of_points(surface: Surface, cage: Cage) -> dict[int, int]:
    """Global point -> cage vertex, for the points at whole patches' corners."""
    layout = surface.layout
    lattice = surface_scheme(layout.scheme).lattice
    found = {}
    for s, (p, (i, j), n) in enumerate(zip(layout.sample_patch, layout.sample_ij, layout.sample_n)):
        corners = lattice.corners(int(n))
        if layout.patch_subface[p] < 0 and (int(i), int(j)) in corners:
            found[int(layout.sample_point[s])] = cage.faces[layout.patch_face[p]][corners.index((int(i), int(j)))]
    return found


@pytest.mark.parametrize("name", ["grid", "loop_grid", "catmark_cube_creases0", "loop_cube_creases0"])
def test_sector_centres_take_the_tangent_plane_of_their_side(x64, name):
    """At a sector centre the side's normal is perpendicular to the crease curve there (at a crease vertex,
    the cubic B-spline's tangent ``P_b - P_a``), and it is the limit of the side's patch normals: their
    largest angle to it over the centre's triangles shrinks with n (per step about by the ratio of the next
    eigenvalue to the plane's: from n = 4 to 16, 0.58 for Loop's two-face corner, about 0.25 for the others; a
    normal off the limit plane would keep its angle)."""
    make, scheme = CREASED[name]
    cage = make()
    features = sharpened_features(cage.mesh, scheme, cage.features)
    control = jnp.asarray(cage.vertices)
    spread, creases = {}, 0
    for n in (4, 16):
        surface = Surface(cage, scheme, n, progress=False)
        layout = surface.layout
        sides = np.asarray(surface.side_normals(control))
        want, samples = _corner_patch_normals(surface, control)
        vertex_of = _vertex_of_points(surface, cage)
        masked = _masked_rows(layout)
        assert masked
        for row, point in masked:
            here = surface.normal_triangles == row
            others = here.any(axis=1, keepdims=True) & ~here & ~layout.sample_undefined[samples]
            v = vertex_of[point]
            side_face = frozenset(layout.patch_face[layout.triangle_patch[here.any(axis=1)]].tolist())
            sharp = [w for e in cage.mesh.vertex_edges[v] for w in cage.mesh.edges[e]
                     if w != v and features.edge(v, w) >= INFINITELY_SHARP]
            kind = "crease" if len(sharp) == 2 and features.vertex(v) == 0 else "corner"
            if sector_normal_masks(scheme, kind, len(side_face))[2] != "opensubdiv":  # else no limit plane
                spread[(n, v, side_face)] = np.degrees(np.arccos(np.clip(want[others] @ sides[row], -1, 1))).max()
            if len(sharp) == 2 and features.vertex(v) == 0:  # the crease rule: a cubic B-spline through v
                tangent = cage.vertices[sharp[1]] - cage.vertices[sharp[0]]
                assert abs(tangent @ sides[row]) < 1e-12 * np.linalg.norm(tangent)
                creases += 1
    assert creases > 0 or name.endswith("grid")  # the grids' masked centres are corners
    checked = 0
    for (n, v, faces), coarse in spread.items():
        if n == 4:
            fine = spread[(16, v, faces)]
            assert fine < 0.7 * coarse, (v, sorted(faces), coarse, fine)
            checked += 1
    assert checked == len(spread) // 2


def _projected(rows: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """The rows' least-squares projections onto the span of the masks' rows."""
    return np.linalg.lstsq(masks.T, rows.T, rcond=None)[0].T @ masks


@pytest.mark.parametrize("scheme", ["catmull-clark", "loop", "loop-warren"])
def test_sector_tangent_masks_span_left_eigenvectors_and_the_rays(scheme):
    """Where they exist, the two masks span an S-invariant plane (``M S = A M`` for a 2 x 2 A) that holds
    the rays' tangents, a corner's masks being exactly its ray tangents and a crease's first exactly the
    crease tangent; which sectors have them (the others have no plane singled out)."""
    have = {}
    for kind in (SectorKind.DART, SectorKind.CREASE, SectorKind.CORNER):
        for k in range(kind.smallest(surface_scheme(scheme).lattice.triangular), 6):
            found = sector_tangent_masks(scheme, kind, k)
            have[(kind.value, k)] = found is not None
            if found is None:
                continue
            coordinates, masks = found
            disk = ev_disk(scheme, k, kind=kind)
            position = {c: i for i, c in enumerate(coordinates)}
            step = np.zeros((len(coordinates), len(coordinates)))
            for c in coordinates:
                for u, w in disk.step[disk.index[c]].items():
                    value = float(w.to_float()) if hasattr(w, "to_float") else float(w)
                    step[position[c], position[disk.coordinates[u]]] = value
            image = masks @ step  # in the plane: M S = A M
            np.testing.assert_allclose(_projected(image, masks), image, rtol=0, atol=1e-10)
            gram = masks @ masks.T
            assert np.linalg.det(gram) > 1e-6 * np.trace(gram) ** 2  # two independent rows
            rays = {SectorKind.CREASE: [{(k, 1, 0): 1, (0, 1, 0): -1}],  # the crease curve's tangent
                    SectorKind.CORNER: [{(0, 1, 0): 1, (0, 0, 0): -1}, {(k, 1, 0): 1, (0, 0, 0): -1}]}.get(kind, [])

            def tangent_of(ray, position=position, size=len(coordinates)):
                tangent = np.zeros(size)
                for c, w in ray.items():
                    tangent[position[c]] = w
                return tangent

            for ray in rays:
                tangent = tangent_of(ray)
                np.testing.assert_allclose(_projected(tangent[None], masks)[0], tangent, rtol=0, atol=1e-9)
            if kind is SectorKind.CORNER:
                assert np.array_equal(masks, np.stack([tangent_of(ray) for ray in rays]))
            if kind is SectorKind.CREASE:
                assert np.array_equal(masks[0], tangent_of(rays[0]))
    expected = {
        "catmull-clark": {("crease", 1): False, ("crease", 2): True, ("crease", 3): True, ("crease", 4): False,
                          ("corner", 1): True, ("corner", 2): False},
        "loop": {("crease", 1): False, ("crease", 2): True, ("crease", 3): True, ("crease", 4): True,
                 ("crease", 5): True, ("corner", 1): False, ("corner", 2): True, ("corner", 3): False},
    }.get(scheme, {})
    assert {key: have[key] for key in expected} == expected
    assert all(have[("dart", k)] for k in range(3, 6))


def _read_obj(path):
    """(points, normals, triangles, normal triangles) of an OBJ with ``f v//vn`` triangles, 0-based."""
    v, vn, f, fn = [], [], [], []
    for line in path.read_text().splitlines():
        head, *rest = line.split()
        if head == "v":
            v.append([float(x) for x in rest])
        elif head == "vn":
            vn.append([float(x) for x in rest])
        elif head == "f":
            corners = [corner.split("//") for corner in rest]
            f.append([int(a) - 1 for a, _ in corners])
            fn.append([int(b) - 1 for _, b in corners])
    return np.array(v), np.array(vn), np.array(f), np.array(fn)


def test_obj_writer_and_trimesh_sides(x64, tmp_path):
    """The OBJ holds every point once, every side's normal, and each corner's normal index, exactly."""
    import trimesh

    from subdiv_jax.tessellation import write_surface_obj

    cage = _grid()
    surface = Surface(cage, "catmull-clark", 3, progress=False)
    control = jnp.asarray(cage.vertices)
    path = tmp_path / "grid.obj"
    write_surface_obj(path, surface, control)
    points, normals, triangles, normal_triangles = _read_obj(path)
    assert np.array_equal(points, np.asarray(surface.points(control)))
    assert np.array_equal(normals, np.asarray(surface.side_normals(control)))
    assert np.array_equal(triangles, surface.triangles)
    assert np.array_equal(normal_triangles, surface.normal_triangles)
    assert (normal_triangles != triangles).any()
    loaded = trimesh.load(path, process=False)
    assert len(loaded.faces) == len(triangles)
    # One vertex per side: the crease's sides are separate vertices with their own normals, at equal positions.
    split = surface.to_trimesh(control, sides=True)
    assert np.array_equal(split.vertices, points[surface.side_points])
    assert np.array_equal(split.faces, surface.normal_triangles)
    np.testing.assert_allclose(split.vertex_normals, normals, rtol=0, atol=1e-12)
    whole = surface.to_trimesh(control)
    assert np.array_equal(whole.faces, surface.triangles)
    np.testing.assert_allclose(whole.vertex_normals, normals[: len(points)], rtol=0, atol=1e-12)


def test_tessellate_writes_obj_with_a_normal_per_side(tmp_path):
    import subprocess
    import sys

    from subdiv_jax.fitting import write_cage

    cage = _grid()
    path = tmp_path / "grid_cage.obj"
    write_cage(path, cage)
    out = tmp_path / "grid.obj"
    subprocess.run([sys.executable, "-m", "subdiv_jax.cli", "tessellate", str(path), "--scheme", "catmull-clark",
                    "--n", "2", "-o", str(out)], check=True, capture_output=True, text=True)
    points, normals, triangles, normal_triangles = _read_obj(out)
    surface = Surface(load_cage(path), "catmull-clark", 2, progress=False)
    assert np.array_equal(triangles, surface.triangles) and np.array_equal(normal_triangles, surface.normal_triangles)
    assert len(points) == surface.layout.num_points and len(normals) == surface.layout.num_sides > len(points)
