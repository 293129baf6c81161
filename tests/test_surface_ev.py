"""Extraordinary-vertex face tables: exact against refinement, closed forms and the regular case."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from references import dyadic_sample_vertex, limit_stencil

from subdiv_jax.exact.extraordinary import ev_disk
from subdiv_jax.exact.fields import FieldElement
from subdiv_jax.exact.refinement import refine
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.tables.surfaces import clear_memory_caches, ev_face_table, regular_face_table

TRIANGLE_DIRECTIONS = [(1, 0), (1, 1), (0, 1), (-1, 0), (-1, -1), (0, -1)]
QUAD_DIRECTIONS = [(1, 0), (0, 1), (-1, 0), (0, -1)]


def _lattice_point(lattice: str, coordinate: tuple[int, int, int]) -> tuple[int, int]:
    s, i, j = coordinate
    directions = TRIANGLE_DIRECTIONS if lattice == "triangle" else QUAD_DIRECTIONS
    a, b = directions[s % len(directions)], directions[(s + 1) % len(directions)]
    return (i * a[0] + j * b[0], i * a[1] + j * b[1])


@pytest.mark.parametrize("scheme, valence", [("loop", 6), ("loop-warren", 6), ("catmull-clark", 4), ("butterfly", 6),
                                             ("kobbelt", 4), ("bilinear", 4)])
@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_regular_valence_reproduces_the_regular_table(scheme, valence, n):
    lattice = surface_scheme(scheme).lattice.name
    ev, regular = ev_face_table(scheme, valence, n), regular_face_table(scheme, n)
    assert ev.samples == regular.samples
    columns = {_lattice_point(lattice, c): k for k, c in enumerate(ev.support)}
    assert set(columns) <= set(regular.support)
    for kind in ("values", "du", "dv"):
        for row_ev, row_regular in zip(getattr(ev, kind), getattr(regular, kind) or []):
            if row_ev is None:
                continue
            expected = {d: w for d, w in zip(regular.support, row_regular) if w}
            assert {d: row_ev[k] for d, k in columns.items() if row_ev[k]} == expected


CASES = [("loop", k) for k in (3, 4, 5, 7, 8)] + [("loop-warren", k) for k in (3, 5)] + \
        [("catmull-clark", k) for k in (3, 5, 6)] + [("butterfly", k) for k in (3, 4, 5, 7)] + \
        [("kobbelt", k) for k in (3, 5)] + [("bilinear", k) for k in (3, 5)]


@pytest.mark.parametrize("scheme, valence", CASES)
@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_partition_of_unity_and_derivative_sums(scheme, valence, n):
    table = ev_face_table(scheme, valence, n)
    assert len(table.values) == len(surface_scheme(scheme).lattice.samples(n))
    for r, row in enumerate(table.values):
        assert sum(row, Fraction(0)) == 1
        for derivative in (table.du[r], table.dv[r]):
            if derivative is not None:
                assert sum(derivative, Fraction(0)) == 0


def _loop_limit(beta, valence):
    chi = 1 / (Fraction(3, 8) / beta + valence)
    return 1 - valence * chi, chi


def test_ev_corner_is_the_closed_form_limit_mask():
    from subdiv_jax.exact.refinement import exact_weight
    from subdiv_jax.rules import loop, loop_warren

    for k in range(3, 11):
        for rules in (loop, loop_warren):
            table = ev_face_table(rules.NAME, k, 2)
            row = dict(zip(table.support, table.values[0]))
            centre, ring = _loop_limit(exact_weight(rules.beta(k)), k)
            assert row[(0, 0, 0)] == centre and all(row[(s, 1, 0)] == ring for s in range(k))
            assert sum(1 for w in row.values() if w) == k + 1
        table = ev_face_table("catmull-clark", k, 2)
        row = dict(zip(table.support, table.values[0]))
        assert row[(0, 0, 0)] == Fraction(k, k + 5)
        assert all(row[(s, 1, 0)] == Fraction(4, k * (k + 5)) and row[(s, 1, 1)] == Fraction(1, k * (k + 5)) for s in range(k))
        assert (table.du[0] is None and table.dv[0] is None) == (k != 4)
    for scheme in ("butterfly", "kobbelt"):
        table = ev_face_table(scheme, 5, 3)
        assert dict(zip(table.support, table.values[0])) == {**{c: 0 for c in table.support}, (0, 0, 0): 1}


# ------------------------------------------------------------ dyadic samples by direct refinement

@pytest.mark.parametrize("scheme, valence, levels", [("loop", 3, 3), ("loop", 5, 2), ("loop-warren", 7, 2),
                                                     ("catmull-clark", 3, 2), ("catmull-clark", 5, 2),
                                                     ("butterfly", 5, 2), ("butterfly", 4, 2), ("kobbelt", 5, 1),
                                                     ("kobbelt", 3, 2), ("bilinear", 5, 2)])
@pytest.mark.parametrize("where", ["corner", "near"])
def test_dyadic_samples_equal_direct_mesh_refinement(scheme, valence, levels, where):
    """At n = 2^L: interpolatory schemes give the refined vertex, approximating ones the limit mask of it.

    ``near``: a face next to the EV that sees it in its support but not at a corner.
    """
    lattice = surface_scheme(scheme).lattice.name
    disk = ev_disk(scheme, valence)
    n = 2**levels
    if where == "corner":
        corner_face = list(disk.mesh.faces).index(disk.corner_face)
        corners = None
    else:
        ring = set(disk.mesh.ring(0).neighbours)
        corner_face = next(f for f, face in enumerate(disk.mesh.faces) if 0 not in face and ring & set(face))
        corners = tuple(disk.coordinates[v] for v in disk.mesh.faces[corner_face])
    meshes, steps = [disk.mesh], []
    for _ in range(levels):
        steps.append(refine(meshes[-1], scheme, local=True))
        meshes.append(steps[-1].mesh)
    table = ev_face_table(scheme, valence, n, corners=corners)
    for sample, expected_row in zip(table.samples, table.values):
        vertex = dyadic_sample_vertex(steps, lattice, corner_face, n, *sample)
        # Limit mask at the fine vertex (approximating schemes), else the vertex itself.
        if scheme in ("loop", "loop-warren", "catmull-clark"):
            stencil = limit_stencil(scheme, meshes[-1], vertex)
        else:
            stencil = {vertex: Fraction(1)}
        row = stencil
        for step in reversed(steps):
            expanded = {}
            for v, w in row.items():
                assert step.rows[v] is not None, "local refinement ran out of disk"
                for u, x in step.rows[v].items():
                    expanded[u] = expanded.get(u, Fraction(0)) + w * x
            row = expanded
        got = {disk.coordinates[v]: w for v, w in row.items() if w != 0}
        want = {c: w for c, w in zip(table.support, expected_row) if w != 0}
        assert got == want, (sample, scheme, valence)


def test_derivatives_match_finite_differences_of_exact_samples():
    """d/du at (1/2, 1/4) from n = 4 against central differences at n = 4 m, error shrinking like h^2."""
    rng = np.random.default_rng(0)
    for scheme, valence in (("loop", 5), ("catmull-clark", 3), ("butterfly", 7)):
        coarse = ev_face_table(scheme, valence, 4)
        weights = {c: rng.normal() for c in coarse.support}

        def value(table, row):
            return sum(float(w.to_float()) if isinstance(w, FieldElement) else float(w) * 1.0 for w in [0]) + sum(
                (float(w.to_float()) if isinstance(w, FieldElement) else float(w)) * weights.get(c, 0.0)
                for c, w in zip(table.support, row))

        target = coarse.samples.index((2, 1))
        exact_du = value(coarse, coarse.du[target])
        errors = []
        for m in (2, 4):
            fine = ev_face_table(scheme, valence, 4 * m)
            index = {s: r for r, s in enumerate(fine.samples)}
            plus, minus = fine.values[index[(2 * m + 1, m)]], fine.values[index[(2 * m - 1, m)]]
            central = (value(fine, plus) - value(fine, minus)) * (4 * m) / 2
            errors.append(abs(central - exact_du))
        assert errors[1] < errors[0] / 2.5 or errors[1] < 1e-12, (scheme, errors)
        assert errors[1] < 0.05 * max(1.0, abs(exact_du)), (scheme, errors)


@pytest.mark.parametrize(
    "call, message",
    [
        # Two triangles share their three edges' ends (a pillow): Loop keeps the parallel edges apart, Butterfly cannot.
        (lambda: ev_face_table("butterfly", 2, 4), "valence must be an integer >= 3"),
        (lambda: ev_face_table("loop", 1, 4), "valence must be an integer >= 2"),
        (lambda: ev_face_table("catmull-clark", 1, 4), "valence must be an integer >= 2"),
        (lambda: ev_face_table("loop", 5, 0), "n must be an integer >= 1"),
        (lambda: ev_face_table("doo-sabin", 5, 2), "unknown surface scheme"),
    ],
)
def test_bad_requests(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_irrational_tables_are_certified_floats():
    table = ev_face_table("loop", 5, 3)
    assert any(isinstance(w, FieldElement) and not w.is_rational() for row in table.values for w in row)
    array = table.array("values", np.float64)
    for r, row in enumerate(table.values):
        for c, w in enumerate(row):
            expected = w.to_float(np.float64) if isinstance(w, FieldElement) else np.float64(float(w))
            assert array[r, c] == expected
    assert np.isnan(table.array("du")[0]).all() and not np.isnan(table.array("du")[1:]).any()


def test_disk_cache_round_trips_exact_tables(tmp_path, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path))
    computed = ev_face_table("loop", 7, 3, use_cache=False)
    clear_memory_caches()
    first = ev_face_table("loop", 7, 3)  # computes and writes
    files = list(tmp_path.glob("face-table-*.json"))
    assert len(files) == 1
    clear_memory_caches()
    second = ev_face_table("loop", 7, 3)  # reads the file
    for table in (first, second):
        assert table.values == computed.values and table.du == computed.du and table.support == computed.support
    assert any(isinstance(w, FieldElement) for row in second.values for w in row)
    files[0].write_text(files[0].read_text().replace('"n":3', '"n":4'))  # a foreign key: never trusted
    clear_memory_caches()
    third = ev_face_table("loop", 7, 3)  # support and samples from the small header entry
    assert third.support == computed.support
    with pytest.warns(RuntimeWarning):  # the exact rows are read when first used, and the file refused
        assert third.values == computed.values


def test_face_table_checks_the_face_type():
    from subdiv_jax.tables.surfaces import face_table

    with pytest.raises(ValueError, match="triangle scheme; it has no table for a face with 4 sides"):
        face_table("loop", 2, sides=4)
    with pytest.raises(ValueError, match="non-quads are split by one refinement step"):
        face_table("catmull-clark", 2, sides=5)
    assert face_table("catmull-clark", 2, sides=4).support == regular_face_table("catmull-clark", 2).support
    assert face_table("loop", 2, valence=5).valence == 5


def test_the_valence_2_disk_has_a_limit_but_three_subdominant_eigenvalues():
    """Catmull-Clark's smooth disk of 2 quads: on the centre's ring (closed under S) the characteristic
    polynomial is (x - 1)(x - 1/4)^2 (x + 1/4)(x - 1/8), with two eigenvectors for 1/4; the simple
    eigenvalue 1 gives the limit mask 2/7, 2/7, 1/14 (vertex, edge neighbours, opposite corners), which
    is the table's row at the centre, where the derivatives are undefined."""
    import flint

    disk = ev_disk("catmull-clark", 2)
    ring = {0}
    while not {u for v in ring for u in disk.step[v]} <= ring:
        ring |= {u for v in ring for u in disk.step[v]}
    ring = sorted(ring)
    assert len(ring) == 5
    matrix = flint.fmpq_mat(5, 5, [flint.fmpq(w.numerator, w.denominator) for v in ring
                                   for w in (Fraction(disk.step[v].get(u, 0)) for u in ring)])
    x = flint.fmpq_poly([0, 1])
    quarter, eighth = flint.fmpq(1, 4), flint.fmpq(1, 8)
    assert matrix.charpoly() == (x - 1) * (x - quarter) ** 2 * (x + quarter) * (x - eighth)
    assert (matrix - quarter * flint.fmpq_mat(5, 5, [int(r == c) for r in range(5) for c in range(5)])).rank() == 3
    mask = {(0, 0, 0): Fraction(2, 7), (0, 1, 0): Fraction(2, 7), (1, 1, 0): Fraction(2, 7),
             (0, 1, 1): Fraction(1, 14), (1, 1, 1): Fraction(1, 14)}
    assert {disk.coordinates[v]: w for v, w in disk.limit.items()} == mask
    table = ev_face_table("catmull-clark", 2, 3)
    centre = table.samples.index((0, 0))
    assert {c: w for c, w in zip(table.support, table.values[centre]) if w} == mask
    assert table.du[centre] is None and table.dv[centre] is None
