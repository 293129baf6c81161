"""Missing exact tables computed by worker processes (subdiv_jax.tables.parallel): the same tables, exactly,
as computed in this process, the same layouts, one bar over them, serial where asked, workers' errors raised."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import SHARED

from subdiv_jax.exact.extraordinary import SectorKind
from subdiv_jax.rules.surfaces import surface_scheme
from subdiv_jax.tables import parallel
from subdiv_jax.tables.cache import TableCache
from subdiv_jax.tables.parallel import TablePool, worker_count
from subdiv_jax.tables.surfaces import (MissingTable, TableRequest, _compute_ev_face_table, clear_memory_caches,
                                        ev_face_table, tables_on_disk)
from subdiv_jax.topology import layout as layout_module
from subdiv_jax.topology.cage import load_cage
from subdiv_jax.topology.layout import surface_layout

LOOP, CATMULL_CLARK = surface_scheme("loop"), surface_scheme("catmull-clark")
REQUESTS = [TableRequest(LOOP, 3, 2), TableRequest(LOOP, 5, 2), TableRequest(LOOP, 6, 2),
            TableRequest(LOOP, 5, 2, ((0, 1, 0), (0, 1, 1), (1, 1, 0))),  # a face beside the corner face
            TableRequest(CATMULL_CLARK, 3, 2), TableRequest(CATMULL_CLARK, 5, 2)]


class _Bar:
    """tqdm's part that the pool uses, recording its total and updates."""

    made: list = []

    def __init__(self, total, desc, unit, disable):
        self.total, self.desc, self.updates = total, desc, 0
        _Bar.made.append(self)

    def update(self, k=1):
        self.updates += k

    def refresh(self):
        pass

    def close(self):
        pass


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty disk cache, nothing in memory, the pool's bar recorded."""
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path))
    monkeypatch.setattr(parallel, "tqdm", _Bar)
    _Bar.made = []
    clear_memory_caches()
    yield TableCache(tmp_path)
    clear_memory_caches()


def _started(monkeypatch) -> list:
    """Record the workers the pool starts."""
    started = []
    original = parallel._Worker.__init__

    def record(self, directory):
        started.append(directory)
        original(self, directory)

    monkeypatch.setattr(parallel._Worker, "__init__", record)
    return started


def _exact(request: TableRequest) -> tuple:
    table = ev_face_table(request.scheme, request.valence, request.n, corners=request.corners, kind=request.kind)
    return table.samples, table.support, table.values, table.du, table.dv


def test_the_pool_computes_each_table_as_this_process_does(cache, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "2")
    started = _started(monkeypatch)
    with TablePool(progress=False) as pool:
        pool.compute(REQUESTS)
    assert len(started) == 2
    assert len(list(cache.directory.glob("face-table-*.json"))) == len(REQUESTS)
    clear_memory_caches()
    with tables_on_disk():  # every table now comes from the workers' files
        pooled = [_exact(r) for r in REQUESTS]
        arrays = [[ev_face_table(r.scheme, r.valence, r.n, corners=r.corners).array(kind, dtype)
                   for kind in ("values", "du", "dv") for dtype in (np.float64, np.float32)] for r in REQUESTS]
    for request, table, matrices in zip(REQUESTS, pooled, arrays):
        serial = _compute_ev_face_table(request.scheme, request.valence, request.n, request.corners, request.kind)
        assert table == (serial.samples, serial.support, serial.values, serial.du, serial.dv), request
        assert any(isinstance(x, type(serial.values[0][0])) for x in table[2][0])
        for matrix, (kind, dtype) in zip(matrices, [(k, d) for k in ("values", "du", "dv")
                                                    for d in (np.float64, np.float32)]):
            expected = serial.array(kind, dtype)  # rounded here, from this process's exact rows
            assert matrix.dtype == expected.dtype and np.array_equal(matrix, expected, equal_nan=True), (request, kind)


def test_field_tables_come_back_exactly(cache, monkeypatch):
    # Loop's and Butterfly's derivatives at valence 5 have entries in Q(cos 2 pi/5): field elements.
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "2")
    requests = [TableRequest(LOOP, 5, 2), TableRequest(surface_scheme("butterfly"), 5, 1)]
    with TablePool(progress=False) as pool:
        pool.compute(requests)
    clear_memory_caches()
    for request in requests:
        rows = _exact(request)[2:]
        serial = _compute_ev_face_table(request.scheme, request.valence, request.n)
        kinds = {type(x).__name__ for table in rows for row in table if row for x in row}
        assert "FieldElement" in kinds, kinds
        assert rows == (serial.values, serial.du, serial.dv)


def test_the_bar_counts_the_tables_and_one_worker_is_serial(cache, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "1")
    started = _started(monkeypatch)
    with TablePool(progress=True) as pool:
        pool.compute(REQUESTS[:3])
        pool.compute(REQUESTS[3:] + REQUESTS[:1])  # a second round, one request again
    assert started == []
    assert [(bar.desc, bar.total, bar.updates) for bar in _Bar.made] == [("exact tables", 7, 7)]
    assert len(list(cache.directory.glob("face-table-*.json"))) == len(REQUESTS)


def test_a_worker_error_is_raised_in_the_parent(cache, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "2")
    bad = TableRequest(LOOP, 5, 2, ((0, 7, 7), (0, 8, 7), (0, 8, 8)))
    with pytest.raises(ValueError, match="not vertices of the valence-5 configuration") as raised:
        with TablePool(progress=False) as pool:
            pool.compute([REQUESTS[0], bad])
    assert any("table worker" in note for note in raised.value.__notes__)
    with pytest.raises(ValueError, match="not vertices of the valence-5 configuration"):  # the same error here
        TablePool(progress=False).compute([bad])


def test_workers_setting(monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "3")
    assert worker_count(10) == 3 and worker_count(2) == 2
    for text in ("0", "-1", "many"):
        monkeypatch.setenv("SUBDIV_JAX_WORKERS", text)
        with pytest.raises(ValueError, match="SUBDIV_JAX_WORKERS must be a positive integer"):
            worker_count(4)


def test_tables_on_disk_raises_for_a_missing_table_only(cache):
    request = TableRequest(LOOP, 7, 1)
    with tables_on_disk():
        with pytest.raises(MissingTable) as raised:
            ev_face_table(LOOP, 7, 1)
        assert raised.value.request == request
    with tables_on_disk({request}):
        table = ev_face_table(LOOP, 7, 1)  # exempt: computed here
    clear_memory_caches()
    with tables_on_disk():
        assert ev_face_table(LOOP, 7, 1).values == table.values  # now on disk


def _content(obj):
    """A layout's fields as plain values, each table by its identity and float matrices."""
    if isinstance(obj, np.ndarray):
        return ("array", obj.dtype.str, obj.shape, obj.tobytes())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if hasattr(obj, "valence") and hasattr(obj, "support"):  # a table
            return ("table", obj.valence, obj.n, obj.kind, obj.samples, obj.support, obj.array().tobytes())
        return tuple((f.name, _content(getattr(obj, f.name))) for f in dataclasses.fields(obj) if f.name != "_stacked")
    if isinstance(obj, (tuple, list)):
        return tuple(_content(x) for x in obj)
    if isinstance(obj, dict):
        return tuple((k, _content(v)) for k, v in obj.items())
    return getattr(obj, "name", obj) if obj.__class__.__name__ == "SurfaceScheme" else obj


def test_a_layout_with_the_pool_is_the_serial_one(cache, tmp_path, monkeypatch):
    path = SHARED / "data" / "cages" / "cube_tri_odedstein.obj"
    layouts, tables = {}, {}
    for workers in ("2", "1"):
        folder = tmp_path / f"workers-{workers}"
        monkeypatch.setenv("SUBDIV_JAX_CACHE", str(folder))
        monkeypatch.setenv("SUBDIV_JAX_WORKERS", workers)
        clear_memory_caches()
        _Bar.made = []
        started = _started(monkeypatch)
        layouts[workers] = _content(surface_layout(load_cage(path), "loop", 2, progress=True))
        files = sorted(folder.glob("face-table-*.json"))
        tables[workers] = {p.name: json.loads(p.read_text())["payload"] for p in files}
        assert [(bar.desc, bar.total, bar.updates) for bar in _Bar.made] == [("exact tables", len(files), len(files))]
        assert len(started) == (2 if workers == "2" else 0) and len(files) > 2
        monkeypatch.undo()
        monkeypatch.setattr(parallel, "tqdm", _Bar)
    assert tables["2"] == tables["1"]  # the exact tables, entry by entry
    assert layouts["2"] == layouts["1"]
    # With every table on disk no look-ahead runs: the faces' tiles come one by one, as before the pool.
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path / "workers-1"))
    clear_memory_caches()
    monkeypatch.setattr(layout_module._FaceTiles, "_look_ahead", None)
    assert _content(surface_layout(load_cage(path), "loop", 2, progress=False)) == layouts["1"]


def test_crease_and_boundary_sectors_in_the_pool(cache, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "2")
    butterfly = surface_scheme("butterfly")
    requests = [TableRequest(CATMULL_CLARK, 3, 1, kind=SectorKind.CREASE), TableRequest(butterfly, 2, 1, kind=SectorKind.CREASE)]
    with TablePool(progress=False) as pool:
        pool.compute(requests)
    clear_memory_caches()
    for request in requests:
        serial = _compute_ev_face_table(request.scheme, request.valence, request.n, None, request.kind)
        assert _exact(request) == (serial.samples, serial.support, serial.values, serial.du, serial.dv)


def test_workers_that_die_leave_their_tables_to_this_process(cache, monkeypatch):
    monkeypatch.setenv("SUBDIV_JAX_WORKERS", "2")
    monkeypatch.setattr(parallel, "_WORKER", "import sys; sys.exit(3)")
    with pytest.warns(RuntimeWarning, match="exited with code 3"):
        with TablePool(progress=True) as pool:
            pool.compute(REQUESTS[:3])
            pool.compute(REQUESTS[3:])  # no workers again: computed here
    assert [(bar.total, bar.updates) for bar in _Bar.made] == [(len(REQUESTS), len(REQUESTS))]
    clear_memory_caches()
    with tables_on_disk():
        for request in REQUESTS:
            serial = _compute_ev_face_table(request.scheme, request.valence, request.n, request.corners, request.kind)
            assert _exact(request) == (serial.samples, serial.support, serial.values, serial.du, serial.dv)
