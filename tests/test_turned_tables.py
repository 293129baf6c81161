"""Faces of an EV disk that are turns of one another (whole sectors, and their corners) share one exact table:
the turned ones re-index it (subdiv_jax.tables.surfaces._canonical_face). Each is compared, exactly and in its
correctly rounded floats, with the table computed directly for that face."""

from __future__ import annotations

import numpy as np
import pytest

from subdiv_jax.exact.extraordinary import SectorKind
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.tables import parallel
from subdiv_jax.tables.cache import TableCache
from subdiv_jax.tables.parallel import TablePool
from subdiv_jax.tables.surfaces import (MissingTable, TableRequest, _canonical_face, _compute_ev_face_table,
                                        _encode_table, _table_disk, clear_memory_caches, ev_face_table,
                                        tables_on_disk)


def _faces(scheme, valence, kind, ring):
    """Every face of the configuration's disk within ``ring`` rings, named by its corners, in every corner turn."""
    disk = _table_disk(scheme, valence, kind)
    out = []
    for face in disk.mesh.faces:
        if max(scheme.lattice.ring(i, j) for _, i, j in (disk.coordinates[v] for v in face)) <= ring:
            out += [tuple(disk.coordinates[v] for v in face[r:] + face[:r]) for r in range(len(face))]
    return out


def _same(table, direct, scheme):
    """Exactly the same table (entries of the same type: Fraction or field element), and the same floats, bit for bit."""
    assert table.samples == direct.samples and table.support == direct.support
    assert _encode_table(table) == _encode_table(direct)
    kinds = ("values", "du", "dv") if scheme.regular_smoothness >= 1 else ("values",)
    for kind in kinds:
        for dtype in (np.float64, np.float32):
            ours, theirs = table.array(kind, dtype), direct.array(kind, dtype)
            assert ours.dtype == theirs.dtype and ours.tobytes() == theirs.tobytes(), kind


@pytest.mark.parametrize("name, valence, n, kind, ring", [
    ("butterfly", 3, 4, "smooth", 1), ("butterfly", 5, 3, "smooth", 2), ("butterfly", 7, 2, "smooth", 1),
    ("butterfly", 2, 3, "crease", 1),  # its own boundary rules: corner turns only
    ("loop", 5, 4, "smooth", 2), ("loop", 4, 2, "corner-disk", 1),
    ("catmull-clark", 3, 4, "smooth", 2), ("catmull-clark", 5, 2, "smooth", 1), ("catmull-clark", 4, 3, "dart", 1),
    ("catmull-clark", 2, 3, "crease", 1),
    ("kobbelt", 3, 4, "smooth", 1), ("kobbelt", 5, 2, "smooth", 2),
])
def test_turned_faces_equal_their_own_tables(name, valence, n, kind, ring):
    scheme, kind = surface_scheme(name), SectorKind(kind)
    sources = set()
    for corners in _faces(scheme, valence, kind, ring):
        source, sectors, turns = _canonical_face(scheme, valence, corners, kind)
        assert sectors == 0 or (kind.closed and not kind.rays)  # only full disks without sharp rays turn
        sources.add(source)
        table = ev_face_table(scheme, valence, n, use_cache=False, corners=corners, kind=kind)
        assert (table.turn is None) == (sectors == turns == 0)
        _same(table, _compute_ev_face_table(scheme, valence, n, corners, kind), scheme)
    faces = len(_faces(scheme, valence, kind, ring))
    turns = len(_table_disk(scheme, valence, kind).corner_face)
    assert len(sources) <= faces // turns  # at least one table for all turns of a face's corners
    if kind.closed and not kind.rays:
        assert len(sources) <= faces // (turns * valence)  # and for all turns of the disk


def test_the_corner_face_named_by_its_corners_is_the_corner_table():
    scheme = surface_scheme("loop")
    corner = ((0, 0, 0), (0, 1, 0), (1, 1, 0))
    assert ev_face_table(scheme, 5, 2, corners=corner, use_cache=False) is ev_face_table(scheme, 5, 2, use_cache=False)


def test_only_the_source_is_stored_and_a_turned_face_misses_it(tmp_path, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path))
    clear_memory_caches()
    scheme, valence, n = surface_scheme("butterfly"), 5, 3
    ring_one = [c for c in _faces(scheme, valence, SectorKind.SMOOTH, 1)]
    try:
        with tables_on_disk():
            with pytest.raises(MissingTable) as raised:
                ev_face_table(scheme, valence, n, corners=ring_one[4])
        assert raised.value.request == TableRequest(scheme, valence, n)  # the EV-corner face: the one to compute
        for corners in ring_one:
            ev_face_table(scheme, valence, n, corners=corners).array("du")
        assert len(list(TableCache(tmp_path).directory.glob("face-table-*.json"))) == 1
        clear_memory_caches()
        with tables_on_disk():  # every turned face from the one file, its floats from the source's
            for corners in ring_one:
                _same(ev_face_table(scheme, valence, n, corners=corners),
                      _compute_ev_face_table(scheme, valence, n, corners, SectorKind.SMOOTH), scheme)
    finally:
        clear_memory_caches()


@pytest.mark.parametrize("valence", [True, 0, 2.0])
def test_the_valence_is_checked_once_before_any_cache(valence):
    with pytest.raises(ValueError, match="valence must be an integer >= 1 for a crease configuration"):
        ev_face_table("catmull-clark", valence, 2, kind="crease")


def test_an_unwritable_cache_warns_once_and_the_pool_computes_here(tmp_path, monkeypatch):
    # The pool asks the cache whether its workers could store tables: the same one warning per directory.
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(blocker / "cache"))
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "2")
    started = []
    monkeypatch.setattr(parallel._Worker, "__init__", lambda self, directory: started.append(directory))
    clear_memory_caches()
    loop = surface_scheme("loop")
    try:
        with pytest.warns(RuntimeWarning, match="not writable") as record:
            with TablePool(progress=False) as pool:
                pool.compute([TableRequest(loop, 3, 1), TableRequest(loop, 5, 1)])
            assert not TableCache().writable()
        assert started == [] and len([w for w in record if "not writable" in str(w.message)]) == 1
        assert TableCache(tmp_path / "fresh").writable()
    finally:
        clear_memory_caches()
