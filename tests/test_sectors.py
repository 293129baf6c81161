"""Sector configurations (darts, crease and corner sectors): exact against closed forms and refinement."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from references import coarse_row, dyadic_sample_vertex, sharp_limit_stencil

from subdiv_jax.exact.extraordinary import SectorKind, ev_disk
from subdiv_jax.exact.refinement import refine
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.tables.surfaces import ev_face_table, regular_face_table

TRIANGLE_DIRECTIONS = [(1, 0), (1, 1), (0, 1), (-1, 0), (-1, -1), (0, -1)]
QUAD_DIRECTIONS = [(1, 0), (0, 1), (-1, 0), (0, -1)]
SCHEMES = ["catmull-clark", "loop", "loop-warren"]


def _lattice_point(lattice: str, coordinate: tuple[int, int, int]) -> tuple[int, int]:
    """A sector coordinate (s, i, j) = i a_s + j a_(s+1) on the plane's lattice (sectors not glued)."""
    s, i, j = coordinate
    directions = TRIANGLE_DIRECTIONS if lattice == "triangle" else QUAD_DIRECTIONS
    a, b = directions[s % len(directions)], directions[(s + 1) % len(directions)]
    return (i * a[0] + j * b[0], i * a[1] + j * b[1])


@pytest.mark.parametrize("scheme", SCHEMES + ["bilinear"])
@pytest.mark.parametrize("k", [1, 2, 3, 5, 12])
def test_crease_and_corner_limit_masks(scheme, k):
    crease = ev_face_table(scheme, k, 2, kind="crease")
    row = {c: w for c, w in zip(crease.support, crease.values[0]) if w}
    if scheme == "bilinear":
        assert row == {(0, 0, 0): 1}
    else:
        assert row == {(0, 0, 0): Fraction(2, 3), (0, 1, 0): Fraction(1, 6), (k, 1, 0): Fraction(1, 6)}
    corner = ev_face_table(scheme, k, 2, kind="corner")
    assert {c: w for c, w in zip(corner.support, corner.values[0]) if w} == {(0, 0, 0): 1}


def _phantom_closed_form(scheme: str, n: int, phantoms) -> list[tuple[dict, dict, dict]]:
    """The regular table's rows with ``phantoms(point) -> {real point: weight}`` substituted, per sample."""
    regular = regular_face_table(scheme, n)
    out = []
    for r in range(len(regular.samples)):
        rows = []
        for kind in ("values", "du", "dv"):
            row: dict = {}
            for d, w in zip(regular.support, getattr(regular, kind)[r]):
                for p, x in phantoms(d).items():
                    row[p] = row.get(p, Fraction(0)) + w * x
            rows.append({p: w for p, w in row.items() if w})
        out.append(tuple(rows))
    return out


def _cc_phantom(d):
    """Catmull-Clark's phantom rows below y = 0 and left of x = 0 (the latter only for a corner)."""
    x, y = d
    if y < 0:
        return _combine(({(x, 0): Fraction(1)}, 2), ({(x, 1): Fraction(1)}, -1))
    return {d: Fraction(1)}


def _combine(*parts):
    row: dict = {}
    for part, scale in parts:
        for p, w in part.items():
            row[p] = row.get(p, Fraction(0)) + scale * w
    return {p: w for p, w in row.items() if w}


def _cc_corner_phantom(d):
    x, y = d
    if x < 0:
        return _combine((_cc_corner_phantom((0, y)), 2), (_cc_corner_phantom((1, y)), -1))
    if y < 0:
        return _combine((_cc_corner_phantom((x, 0)), 2), (_cc_corner_phantom((x, 1)), -1))
    return {d: Fraction(1)}


def _loop_phantom(d):
    """Loop's phantoms P(x, -1) = P(x, 0) + P(x + 1, 0) - P(x + 1, 1) below the boundary y = 0."""
    x, y = d
    if y < 0:
        return {(x, 0): Fraction(1), (x + 1, 0): Fraction(1), (x + 1, 1): Fraction(-1)}
    return {d: Fraction(1)}


@pytest.mark.parametrize("scheme, kind, k, phantoms", [
    ("catmull-clark", "crease", 2, _cc_phantom), ("loop", "crease", 3, _loop_phantom),
    ("loop-warren", "crease", 3, _loop_phantom), ("catmull-clark", "corner", 1, _cc_corner_phantom)])
@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_regular_sectors_equal_their_phantom_closed_forms(scheme, kind, k, phantoms, n):
    """The sector's eigen / residue tables of a regular boundary equal the B-spline / box spline with phantoms."""
    lattice = surface_scheme(scheme).lattice.name
    table = ev_face_table(scheme, k, n, kind=kind)
    columns = [_lattice_point(lattice, c) for c in table.support]
    assert len(set(columns)) == len(columns)
    expected = _phantom_closed_form(scheme, n, phantoms)
    assert list(table.samples) == list(regular_face_table(scheme, n).samples)
    for r, want in enumerate(expected):
        for kind_rows, w in zip((table.values, table.du, table.dv), want):
            row = kind_rows[r]
            if row is None:
                assert r == 0  # the centre: no derivative in the sector's parameterisation
                continue
            assert {p: x for p, x in zip(columns, row) if x} == w, (r, table.samples[r])


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("kind, k", [("crease", 1), ("crease", 4), ("corner", 2), ("corner", 3), ("dart", 3),
                                     ("dart", 5), ("crease", 2), ("corner", 1)])
def test_partition_of_unity_and_derivative_sums(scheme, kind, k):
    for n in (1, 3, 4):
        table = ev_face_table(scheme, k, n, kind=kind)
        for r, row in enumerate(table.values):
            assert sum(row, Fraction(0)) == 1
            for derivative in (table.du[r], table.dv[r]):
                if derivative is not None:
                    assert sum(derivative, Fraction(0)) == 0


def _cubic_bspline_curve(u: Fraction, points: dict[int, object]) -> dict:
    """Uniform cubic B-spline at u in [0, 1] over points indexed by integers (-1 .. 2 used)."""
    t = u
    weights = {-1: (1 - t) ** 3 / 6, 0: (3 * t**3 - 6 * t**2 + 4) / 6, 1: (-3 * t**3 + 3 * t**2 + 3 * t + 1) / 6,
               2: t**3 / 6}
    row: dict = {}
    for i, w in weights.items():
        for p, x in points[i].items():
            row[p] = row.get(p, Fraction(0)) + w * x
    return {p: w for p, w in row.items() if w}


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("kind", ["crease", "corner"])
@pytest.mark.parametrize("k", [1, 3, 4, 7])
def test_the_limit_along_a_sharp_ray_is_the_crease_curve(scheme, kind, k):
    """Along ray 0 the limit is the cubic B-spline of the crease polygon: through the centre (crease rule,
    continuing along ray k) or ending there (corner rule: phantom 2 P_0 - P_1)."""
    n = 6
    table = ev_face_table(scheme, k, n, kind=kind)
    polygon = {i: {(0, i, 0): Fraction(1)} for i in range(1, 4)}
    polygon[0] = {(0, 0, 0): Fraction(1)}
    polygon[-1] = {(k, 1, 0): Fraction(1)} if kind == "crease" else {(0, 0, 0): Fraction(2), (0, 1, 0): Fraction(-1)}
    for r, (i, j) in enumerate(table.samples):
        if j == 0:
            got = {c: w for c, w in zip(table.support, table.values[r]) if w}
            assert got == _cubic_bspline_curve(Fraction(i, n), polygon), (i, kind, k)


# ------------------------------------------------------------ dyadic samples by direct refinement

@pytest.mark.parametrize("scheme, kind, k, levels", [
    ("catmull-clark", "crease", 1, 3), ("catmull-clark", "crease", 3, 2), ("catmull-clark", "corner", 2, 2),
    ("catmull-clark", "dart", 3, 2), ("catmull-clark", "corner", 1, 2), ("loop", "crease", 2, 2),
    ("loop", "corner", 4, 2), ("loop", "dart", 5, 2), ("loop-warren", "crease", 1, 3), ("loop-warren", "corner", 2, 2),
    ("loop", "crease", 3, 3), ("catmull-clark", "crease", 2, 3)])
def test_dyadic_samples_equal_refinement_then_limit_masks(scheme, kind, k, levels):
    """At n = 2^L, samples are L exact refinement steps (with the features) and a limit mask at the fine vertex."""
    lattice = surface_scheme(scheme).lattice.name
    disk = ev_disk(scheme, k, kind=kind)
    n = 2**levels
    face_index = list(disk.mesh.faces).index(disk.corner_face)
    from subdiv_jax.exact.extraordinary import _sector_features

    _, features = _sector_features(SectorKind(kind), k, disk.index, disk.rings, SectorKind(kind).closed)
    meshes, steps = [disk.mesh], []
    for _ in range(levels):
        steps.append(refine(meshes[-1], scheme, features=features))
        features = steps[-1].features
        meshes.append(steps[-1].mesh)
    table = ev_face_table(scheme, k, n, kind=kind)
    for sample, expected_row in zip(table.samples, table.values):
        vertex = dyadic_sample_vertex(steps, lattice, face_index, n, *sample)
        row = sharp_limit_stencil(scheme, meshes[-1], features, vertex)
        if row is None:
            assert vertex == 0 and kind == "dart"
            continue
        row = coarse_row(steps, row)
        got = {disk.coordinates[v]: w for v, w in row.items() if w != 0}
        want = {c: w for c, w in zip(table.support, expected_row) if w != 0}
        assert got == want, (sample, scheme, kind, k)


def test_dart_centre_is_the_eigenvector_of_its_own_refinement():
    """The dart's limit mask l satisfies l S = l on the disk (S with the sharp ray), and differs from the smooth mask."""
    for scheme in SCHEMES:
        disk = ev_disk(scheme, 5, kind="dart")
        image: dict = {}
        for v, w in disk.limit.items():
            for u, x in disk.step[v].items():
                image[u] = image.get(u, Fraction(0)) + w * x
        assert {u: x for u, x in image.items() if x} == disk.limit
        assert disk.limit != ev_disk(scheme, 5).limit


def test_sector_requests_are_checked():
    with pytest.raises(ValueError, match="butterfly"):  # its boundary sectors are crease sectors; it has no corners
        ev_face_table("butterfly", 3, 2, kind="corner")
    with pytest.raises(ValueError, match=">= 1"):
        ev_face_table("catmull-clark", 0, 2, kind="corner")
    with pytest.raises(ValueError):
        ev_face_table("catmull-clark", 3, 2, kind="wedge")


def test_sector_tables_have_their_own_cache_keys(tmp_path, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path))
    from subdiv_jax.tables.surfaces import clear_memory_caches

    clear_memory_caches()
    crease = ev_face_table("catmull-clark", 3, 2, kind="crease")
    corner = ev_face_table("catmull-clark", 3, 2, kind="corner")
    assert '"sector": "crease"' in crease.cache_key and '"sector": "corner"' in corner.cache_key
    smooth = ev_face_table("catmull-clark", 3, 2)
    # The float arrays have keys of their own: a sector's must not be a smooth table's.
    assert not np.array_equal(crease.array(), smooth.array()[:, : crease.array().shape[1]])
    clear_memory_caches()
    again = ev_face_table("catmull-clark", 3, 2, kind="crease")
    assert again.values == crease.values and again.kind is SectorKind.CREASE
    assert np.array_equal(again.array(), crease.array())

