"""The disk cache of exact tables: round trips, keys, corruption, atomicity, location."""

from __future__ import annotations

import hashlib
import json
import os
import random
import sys
import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from subdiv_jax.tables import cache as cache_module
from subdiv_jax.tables.cache import FORMAT, FORMAT_VERSION, TableCache, cache_directory

REPOSITORY = Path(__file__).resolve().parents[1]
KIND = "loop-ev"
KEY = {"scheme": "loop", "configuration": "ev-corner", "valence": 5, "n": 8, "derivative": "du"}
PAYLOAD = {
    "rows": [[Fraction(1, 3), Fraction(-2, 7)], [Fraction(0), Fraction(5)]],
    "huge": Fraction(-(3**200) + 2, 2**150),
    "offset": -3,
    "big": 10**60,
    "name": "1/2",
    "flags": [True, False, None],
    "nested": {"a": {"b": [[], {}, [Fraction(7, 1)]]}},
}


def counted(payload):
    calls = []

    def compute():
        calls.append(1)
        return payload

    return compute, calls


@pytest.fixture(autouse=True)
def no_user_cache(monkeypatch, tmp_path):
    """Whatever a test does, it never touches the user's real cache."""
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path / "default-cache"))


@pytest.fixture
def cache(tmp_path):
    return TableCache(tmp_path / "cache")


def load_quietly(cache, kind=KIND, key=KEY):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return cache.load(kind, key)


# Round trips and payload validation.


def test_round_trip_preserves_exact_values_and_types(cache):
    cache.store(KIND, KEY, PAYLOAD)
    loaded = load_quietly(cache)
    assert loaded == PAYLOAD
    assert type(loaded["rows"][1][0]) is Fraction and type(loaded["nested"]["a"]["b"][2][0]) is Fraction
    assert loaded["huge"].numerator == -(3**200) + 2 and loaded["huge"].denominator == 2**150
    assert type(loaded["offset"]) is int and type(loaded["name"]) is str
    assert [type(flag) for flag in loaded["flags"]] == [bool, bool, type(None)]


def test_tuples_come_back_as_lists_and_numpy_integers_as_ints(cache):
    cache.store(KIND, KEY, {"pair": (Fraction(1, 2), (1, 2)), "count": np.int64(4), "flag": np.bool_(True)})
    loaded = load_quietly(cache)
    assert loaded == {"pair": [Fraction(1, 2), [1, 2]], "count": 4, "flag": True}
    assert type(loaded["count"]) is int and type(loaded["flag"]) is bool


@pytest.mark.parametrize(
    "bad",
    [0.5, [1, 2.0], {"x": {"y": [float("nan")]}}, np.float64(0.25), np.float32(1.5), (Fraction(1, 2), 1e-3)],
    ids=["float", "in-list", "nested-nan", "np-float64", "np-float32", "in-tuple"],
)
def test_floats_are_rejected_naming_the_value(cache, bad):
    with pytest.raises(TypeError, match="float") as error:
        cache.store(KIND, KEY, bad)
    assert any(text in str(error.value) for text in ("0.5", "2.0", "nan", "0.25", "1.5", "0.001"))
    assert not cache.directory.exists() or not any(cache.directory.iterdir())
    compute, calls = counted({"value": 1.25})
    with pytest.raises(TypeError, match="1.25"):
        cache.get_or_compute(KIND, KEY, compute)


@pytest.mark.parametrize("bad", [{1: "int key"}, {"$fraction": "1/2"}, object(), {1, 2}, b"bytes"])
def test_other_unsupported_payloads_are_rejected(cache, bad):
    with pytest.raises(TypeError):
        cache.store(KIND, KEY, bad)


def test_large_payload_is_reasonably_fast(cache):
    import time

    rows = [[Fraction(i * 7919 - 10**30, 3 * j + 1) for i in range(1000)] for j in range(100)]
    start = time.perf_counter()
    cache.store(KIND, KEY, rows)
    loaded = load_quietly(cache)
    elapsed = time.perf_counter() - start
    assert loaded == rows
    assert elapsed < 5.0, f"10^5 Fractions took {elapsed:.2f}s"


# get_or_compute.


def test_get_or_compute_computes_once_then_reads_from_disk(cache):
    compute, calls = counted(PAYLOAD)
    assert cache.get_or_compute(KIND, KEY, compute) is PAYLOAD
    assert len(calls) == 1 and cache.path_for(KIND, KEY).is_file()
    again = cache.get_or_compute(KIND, KEY, compute)
    assert again == PAYLOAD and again is not PAYLOAD and len(calls) == 1
    fresh = TableCache(cache.directory)
    assert fresh.get_or_compute(KIND, KEY, compute) == PAYLOAD and len(calls) == 1


def test_falsy_payloads_are_cached_too(cache):
    for index, payload in enumerate([[], {}, 0, "", False]):
        compute, calls = counted(payload)
        key = {"index": index}
        assert cache.get_or_compute(KIND, key, compute) == payload
        assert cache.get_or_compute(KIND, key, compute) == payload
        assert len(calls) == 1, payload


def test_clear_removes_entries_only(cache):
    cache.store(KIND, KEY, PAYLOAD)
    cache.store("other", KEY, [1])
    (cache.directory / "notes.txt").write_text("keep me")
    assert cache.clear() == 2
    assert sorted(p.name for p in cache.directory.iterdir()) == ["notes.txt"]
    compute, calls = counted(PAYLOAD)
    cache.get_or_compute(KIND, KEY, compute)
    assert len(calls) == 1
    assert TableCache(cache.directory / "missing").clear() == 0


# Keys and file names.


def test_file_name_format(cache):
    path = cache.path_for(KIND, KEY)
    assert path.parent == cache.directory
    prefix, digest = path.stem.rsplit("-", 1)
    assert prefix == KIND and len(digest) == 32 and int(digest, 16) >= 0 and path.suffix == ".json"
    assert cache.store(KIND, KEY, PAYLOAD) == path


def test_different_keys_and_kinds_give_different_files(cache):
    paths = {
        cache.path_for(KIND, KEY),
        cache.path_for(KIND, {**KEY, "valence": 6}),
        cache.path_for(KIND, {**KEY, "derivative": "dv"}),
        cache.path_for(KIND, {**KEY, "extra": True}),
        cache.path_for(KIND, {**KEY, "valence": "5"}),
        cache.path_for("catmull-clark-ev", KEY),
    }
    assert len(paths) == 6
    for index, path in enumerate(sorted(paths)):
        kind = path.stem.rsplit("-", 1)[0]
        key = {**KEY, "tag": index}
        cache.store(kind, key, [index])
    assert len(list(cache.directory.iterdir())) == 6


def test_key_insertion_order_does_not_matter(cache):
    reordered = dict(reversed(list(KEY.items())))
    assert list(reordered) != list(KEY)
    assert cache.path_for(KIND, reordered) == cache.path_for(KIND, KEY)
    cache.store(KIND, KEY, PAYLOAD)
    assert load_quietly(cache, key=reordered) == PAYLOAD


def test_list_valued_keys(cache):
    key = {"mask": [1, 4, 6, 4, 1], "n": 4}
    cache.store(KIND, key, [1])
    assert load_quietly(cache, key=key) == [1]
    assert load_quietly(cache, key={"mask": [1, 4, 6, 4], "n": 4}) is None


@pytest.mark.parametrize("kind", ["", "a/b", "../x", ".hidden", "a b", 3])
def test_unsafe_kinds_are_rejected(cache, kind):
    with pytest.raises(ValueError):
        cache.path_for(kind, KEY)


@pytest.mark.parametrize("key", [{"n": 0.5}, {"n": Fraction(1, 2)}, {1: "x"}, {"n": None}, ["n", 8]])
def test_bad_keys_are_rejected(cache, key):
    with pytest.raises(TypeError):
        cache.path_for(KIND, key)


def test_missing_file_loads_as_none_without_warning(cache):
    assert load_quietly(cache) is None


# Corruption: nothing untrusted is ever returned.


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _random_bytes(path):
    path.write_bytes(random.Random(1).randbytes(512))


def _empty(path):
    path.write_bytes(b"")


def _other_format(path):
    document = json.loads(path.read_text())
    document["format"] = "someone-else"
    path.write_text(json.dumps(document))


def _not_an_object(path):
    path.write_text(json.dumps([1, 2, 3]))


def _edit_key(path):
    document = json.loads(path.read_text())
    document["key"]["valence"] = 6
    path.write_text(json.dumps(document))


def _edit_kind(path):
    document = json.loads(path.read_text())
    document["kind"] = "catmull-clark-ev"
    path.write_text(json.dumps(document))


def _edit_payload(path):
    document = json.loads(path.read_text())
    assert document["payload"]["rows"][0][0] == {"$fraction": "1/3"}
    document["payload"]["rows"][0][0] = {"$fraction": "1/4"}
    path.write_text(json.dumps(document))


def _edit_digest(path):
    document = json.loads(path.read_text())
    document["sha256"] = "0" * 64
    path.write_text(json.dumps(document))


def _drop_payload(path):
    document = json.loads(path.read_text())
    del document["payload"]
    path.write_text(json.dumps(document))


def _wrong_version(path):
    document = json.loads(path.read_text())
    document["version"] = FORMAT_VERSION + 1
    path.write_text(json.dumps(document))


def _boolean_version(path):
    document = json.loads(path.read_text())
    document["version"] = True
    path.write_text(json.dumps(document))


def _forged_float(path):
    """A well-formed file whose digest matches but whose payload holds a float."""
    document = json.loads(path.read_text())
    document["payload"]["offset"] = 0.5
    document["sha256"] = cache_module._digest(cache_module._canonical(document["payload"]))
    path.write_text(json.dumps(document))


def _forged_fraction(path):
    document = json.loads(path.read_text())
    document["payload"]["rows"][0][0] = {"$fraction": "1/0"}
    document["sha256"] = cache_module._digest(cache_module._canonical(document["payload"]))
    path.write_text(json.dumps(document))


CORRUPTIONS = [
    _truncate,
    _random_bytes,
    _empty,
    _other_format,
    _not_an_object,
    _edit_key,
    _edit_kind,
    _edit_payload,
    _edit_digest,
    _drop_payload,
    _wrong_version,
    _boolean_version,
    _forged_float,
    _forged_fraction,
]


@pytest.mark.parametrize("corrupt", CORRUPTIONS, ids=lambda f: f.__name__.strip("_"))
def test_corruption_is_detected_and_repaired(cache, corrupt):
    path = cache.store(KIND, KEY, PAYLOAD)
    assert load_quietly(cache) == PAYLOAD
    corrupt(path)
    with pytest.warns(RuntimeWarning, match="corrupt or foreign"):
        assert cache.load(KIND, KEY) is None
    compute, calls = counted(PAYLOAD)
    with pytest.warns(RuntimeWarning, match="recomputed"):
        assert cache.get_or_compute(KIND, KEY, compute) == PAYLOAD
    assert len(calls) == 1
    assert load_quietly(cache) == PAYLOAD
    document = json.loads(path.read_text())
    assert document["format"] == FORMAT and document["version"] == FORMAT_VERSION
    assert document["kind"] == KIND and document["key"] == KEY


def test_a_directory_at_the_entry_path_is_not_trusted(cache):
    path = cache.path_for(KIND, KEY)
    path.mkdir(parents=True)
    with pytest.warns(RuntimeWarning, match="corrupt or foreign"):
        assert cache.load(KIND, KEY) is None


def test_file_contents_are_the_documented_format(cache):
    path = cache.store(KIND, KEY, PAYLOAD)
    document = json.loads(path.read_text())
    assert set(document) == {"format", "version", "kind", "key", "sha256", "payload"}
    assert document["format"] == "subdiv-jax-table" and document["version"] == 1
    canonical = json.dumps(document["payload"], sort_keys=True, separators=(",", ":"))
    import hashlib

    assert document["sha256"] == hashlib.sha256(canonical.encode()).hexdigest()
    assert document["payload"]["huge"] == {"$fraction": f"{-(3**200) + 2}/{2**150}"}
    identity = json.dumps([KIND, KEY, FORMAT_VERSION], sort_keys=True, separators=(",", ":"))
    assert path.name == f"{KIND}-{hashlib.sha256(identity.encode()).hexdigest()[:32]}.json"


# Atomic writes.


def _assert_only(directory, names):
    assert sorted(p.name for p in directory.iterdir()) == sorted(names)


@pytest.mark.parametrize("failing", ["replace", "fsync"])
def test_failed_write_leaves_old_file_and_no_temporary(cache, monkeypatch, failing):
    path = cache.store(KIND, KEY, PAYLOAD)
    good = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError(f"simulated {failing} failure")

    monkeypatch.setattr(os, failing, fail)
    with pytest.raises(OSError, match="simulated"):
        cache.store(KIND, KEY, {"new": Fraction(9, 10)})
    _assert_only(cache.directory, [path.name])
    assert path.read_bytes() == good
    monkeypatch.undo()
    assert load_quietly(cache) == PAYLOAD


def test_interrupted_write_leaves_no_temporary(cache, monkeypatch):
    monkeypatch.setattr(os, "replace", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        cache.store(KIND, KEY, PAYLOAD)
    _assert_only(cache.directory, [])


def test_get_or_compute_survives_a_failing_write(cache, monkeypatch):
    def fail(*args, **kwargs):
        raise OSError("simulated replace failure")

    monkeypatch.setattr(os, "replace", fail)
    compute, calls = counted(PAYLOAD)
    with pytest.warns(RuntimeWarning, match="not writable"):
        assert cache.get_or_compute(KIND, KEY, compute) is PAYLOAD
    _assert_only(cache.directory, [])


def test_store_creates_the_directory_with_parents(tmp_path):
    cache = TableCache(tmp_path / "a" / "b" / "c")
    assert not cache.directory.exists()
    cache.store(KIND, KEY, [1])
    assert cache.directory.is_dir() and load_quietly(cache) == [1]


# Unwritable directories.


def test_unwritable_location_still_returns_the_payload_and_warns_once(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    cache = TableCache(blocker / "cache")
    with pytest.warns(RuntimeWarning, match="not writable") as record:
        for index in range(3):
            compute, calls = counted([index])
            assert cache.get_or_compute(KIND, {"i": index}, compute) == [index]
            assert len(calls) == 1
    assert len([w for w in record if "not writable" in str(w.message)]) == 1
    assert blocker.read_text() == "not a directory"


def test_read_only_directory_still_returns_the_payload(tmp_path):
    directory = tmp_path / "read-only"
    directory.mkdir()
    directory.chmod(0o555)
    try:
        try:
            (directory / "probe").write_text("x")
        except PermissionError:
            pass
        else:
            pytest.skip("permissions are not enforced (running as root?)")
        cache = TableCache(directory)
        compute, calls = counted(PAYLOAD)
        with pytest.warns(RuntimeWarning, match="not writable"):
            assert cache.get_or_compute(KIND, KEY, compute) is PAYLOAD
        assert len(calls) == 1 and not any(directory.iterdir())
        with pytest.raises(PermissionError):
            cache.store(KIND, KEY, PAYLOAD)
    finally:
        directory.chmod(0o755)


# Location.


def test_subdiv_jax_cache_overrides_everything(monkeypatch, tmp_path):
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path / "explicit"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_directory() == tmp_path / "explicit"
    assert TableCache().directory == tmp_path / "explicit"
    assert not (tmp_path / "explicit").exists()


def test_xdg_cache_home_is_used_when_set(monkeypatch, tmp_path):
    monkeypatch.delenv("SUBDIV_JAX_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_directory() == tmp_path / "xdg" / "subdiv-jax"
    cache = TableCache()
    cache.store(KIND, KEY, [1])
    assert cache.path_for(KIND, KEY).parent == tmp_path / "xdg" / "subdiv-jax"


def test_default_is_under_home_and_not_the_repository(monkeypatch, tmp_path):
    monkeypatch.delenv("SUBDIV_JAX_CACHE")
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    home = tmp_path / "home"
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("USERPROFILE", str(home))
    directory = cache_directory()
    assert directory.is_relative_to(home) and directory.name == "subdiv-jax"
    assert not directory.resolve().is_relative_to(REPOSITORY)
    assert not directory.exists()
    if sys.platform.startswith("linux"):
        assert directory == home / ".cache" / "subdiv-jax"
    with monkeypatch.context() as patch:
        patch.setattr(sys, "platform", "darwin")
        darwin = cache_directory()
    assert darwin == home / "Library" / "Caches" / "subdiv-jax"
    with monkeypatch.context() as patch:
        patch.setattr(sys, "platform", "win32")
        patch.setenv("LOCALAPPDATA", str(tmp_path / "local"))
        windows = cache_directory()
    assert windows == tmp_path / "local" / "subdiv-jax"


def test_real_default_is_not_in_the_repository(monkeypatch):
    monkeypatch.delenv("SUBDIV_JAX_CACHE")
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    directory = cache_directory()
    assert directory.is_relative_to(Path.home())
    assert not directory.resolve().is_relative_to(REPOSITORY)


def test_refuses_the_package_source_tree():
    with pytest.raises(ValueError, match="source tree"):
        TableCache(Path(cache_module.__file__).parent / "tables-cache")


# The library's own entries: exact face tables, their headers and their float arrays.

from subdiv_jax.tables import surfaces  # noqa: E402

SMALL = [("loop", 3), ("loop", 4)]  # at n = 2: a fraction of a second each
AT_ONCE = [("loop", 3), ("loop", 4), ("loop", 5), ("catmull-clark", 3)]  # loop 5 needs a number field
LIBRARY_KINDS = ["face-table", "face-header", "face-array"]
_ARRAYS = ("values", "du", "dv")


def _exact_text(value) -> str:
    """An exact value (Fraction or field element) as text that two equal values, and only they, share."""
    return json.dumps(surfaces._encode(value), default=str, sort_keys=True)


def _summary(scheme: str, valence: int, n: int = 2, use_cache: bool = True) -> dict:
    """A table's samples, support, exact rows and float arrays' bits: what two computations of it must agree on."""
    table = surfaces.ev_face_table(scheme, valence, n, use_cache=use_cache)
    return {
        "samples": [list(s) for s in table.samples],
        "support": [list(c) for c in table.support],
        "rows": {kind: [None if row is None else [_exact_text(x) for x in row] for row in getattr(table, kind)]
                 for kind in _ARRAYS},
        "arrays": {kind: table.array(kind).tobytes().hex() for kind in _ARRAYS},
    }


_REFERENCES: dict = {}


def _reference(scheme: str, valence: int) -> dict:
    """The table computed from the rules, never through the disk cache."""
    if (scheme, valence) not in _REFERENCES:
        _REFERENCES[scheme, valence] = _summary(scheme, valence, use_cache=False)
    return _REFERENCES[scheme, valence]


def _recorded(action):
    """``action()`` and the messages of every warning it issued."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = action()
    return result, [str(w.message) for w in caught]


@pytest.fixture
def library_cache(tmp_path, monkeypatch):
    """An empty default cache, and no table left in memory to hide what is on disk."""
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path / "tables"))
    surfaces.clear_memory_caches()
    yield TableCache()
    surfaces.clear_memory_caches()


def _documents(cache):
    return [(path, json.loads(path.read_text())) for path in sorted(cache.directory.iterdir())]


def _entry(cache, kind: str, valence: int, array: str = "values") -> Path:
    """The file of ``kind`` for the loop table of this valence (for arrays, of this array kind)."""
    found = [path for path, document in _documents(cache) if document["kind"] == kind
             and document["key"]["valence"] == valence and document["key"].get("kind", array) == array]
    assert len(found) == 1, found
    return found[0]


def _assert_consistent(cache):
    """Only entries, each under its own name and trusted as it is; no temporary file left."""
    documents = _documents(cache)
    assert {document["kind"] for _, document in documents} == set(LIBRARY_KINDS)
    for path, document in documents:
        assert cache_module._ENTRY.fullmatch(path.name), path
        assert cache.path_for(document["kind"], document["key"]) == path
        loaded, messages = _recorded(lambda: cache.load(document["kind"], document["key"]))
        assert loaded is not None and messages == [], (path, messages)


def _flip_middle(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def _directory_in_the_way(path):
    path.unlink()
    path.mkdir()


_OTHER_KIND = {"face-table": "face-header", "face-header": "face-table", "face-array": "face-header"}
DAMAGES = ["truncated", "flipped", "empty", "other-key", "other-kind", "directory"]


def _damage(cache, kind: str, damage: str) -> Path:
    """Damage the valence-3 entry of ``kind``; foreign files are valid entries of another key or kind."""
    path = _entry(cache, kind, 3)
    if damage == "other-key":
        path.write_bytes(_entry(cache, kind, 4).read_bytes())
    elif damage == "other-kind":
        path.write_bytes(_entry(cache, _OTHER_KIND[kind], 3).read_bytes())
    else:
        {"truncated": _truncate, "flipped": _flip_middle, "empty": _empty, "directory": _directory_in_the_way}[damage](path)
    return path


@pytest.mark.parametrize("damage", DAMAGES)
@pytest.mark.parametrize("kind", LIBRARY_KINDS)
def test_a_damaged_library_entry_is_recomputed_to_the_same_table(library_cache, kind, damage):
    for scheme, valence in SMALL:
        assert _summary(scheme, valence) == _reference(scheme, valence)
    path = _damage(library_cache, kind, damage)
    surfaces.clear_memory_caches()
    again, messages = _recorded(lambda: _summary("loop", 3))
    assert again == _reference("loop", 3)
    assert len(messages) == 1 and "corrupt or foreign" in messages[0] and str(path) in messages[0], messages
    _assert_consistent(library_cache)  # repaired in place
    surfaces.clear_memory_caches()
    assert _recorded(lambda: _summary("loop", 3)) == (_reference("loop", 3), [])


def test_a_full_directory_in_an_entry_s_place_is_left_alone_and_the_table_still_computed(library_cache):
    _summary("loop", 3)
    path = _entry(library_cache, "face-table", 3)
    _directory_in_the_way(path)
    (path / "someone-else-s").write_text("kept")
    surfaces.clear_memory_caches()
    again, messages = _recorded(lambda: _summary("loop", 3))
    assert again == _reference("loop", 3)
    assert len(messages) == 2 and "corrupt or foreign" in messages[0] and "not writable" in messages[1], messages
    assert (path / "someone-else-s").read_text() == "kept"


@pytest.mark.parametrize("kind", LIBRARY_KINDS)
def test_every_flipped_byte_of_a_library_entry_is_detected(library_cache, kind):
    _summary("loop", 3)
    path = _entry(library_cache, kind, 3)
    good = path.read_bytes()
    document = json.loads(good)
    # Every byte of the header fields (they come first), and 256 of the payload's; bits 0 and 6 in turn.
    positions = sorted(set(range(min(len(good), 256))) | set(random.Random(7).sample(range(len(good)), 256)))
    for index in positions:
        bit = 0x01 if index % 2 else 0x40
        damaged = bytearray(good)
        damaged[index] ^= bit
        path.write_bytes(bytes(damaged))
        loaded, messages = _recorded(lambda: library_cache.load(document["kind"], document["key"]))
        assert loaded is None and len(messages) == 1 and "corrupt or foreign" in messages[0], (index, bit)
    path.write_bytes(good)
    assert load_quietly(library_cache, document["kind"], document["key"]) is not None


_CHILD = r"""
import json, sys, time, warnings
from pathlib import Path

sys.path.insert(0, sys.argv[3])
from test_cache import _recorded, _summary

Path(sys.argv[1]).touch()
while not Path(sys.argv[2]).exists():
    time.sleep(0.001)
tables, messages = _recorded(lambda: [_summary(scheme, valence) for scheme, valence in json.loads(sys.argv[4])])
print(json.dumps({"tables": tables, "warnings": messages}))
"""


def _child_environment(cache: Path) -> dict:
    paths = [str(REPOSITORY), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return {**os.environ, "SUBDIV_JAX_CACHE": str(cache), "PYTHONPATH": os.pathsep.join(paths)}


def _run_at_once(folder: Path, script: str, arguments: list[str], environment: dict, count: int = 2,
                 prefix: tuple[str, ...] = ()) -> list[dict]:
    """Start ``count`` processes of ``script``, let them all go at one moment (once each has imported
    what it needs), and return their JSON outputs."""
    import subprocess
    import time

    go = folder / "go"
    ready = [folder / f"ready-{index}" for index in range(count)]
    children = [subprocess.Popen([*prefix, sys.executable, "-c", script, str(flag), str(go), *arguments],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment)
                for flag in ready]
    try:
        deadline = time.monotonic() + 300
        while not all(flag.exists() for flag in ready):
            assert time.monotonic() < deadline and all(child.poll() is None for child in children), \
                [child.communicate()[1][-2000:] for child in children if child.poll() is not None]
            time.sleep(0.01)
        go.touch()
        outputs = [child.communicate(timeout=300) for child in children]
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
    for child, (_, error) in zip(children, outputs):
        assert child.returncode == 0, error[-4000:]
    return [json.loads(out) for out, _ in outputs]


def test_two_processes_filling_one_cache_at_once_agree(tmp_path, monkeypatch):
    directory = tmp_path / "shared-cache"
    results = _run_at_once(tmp_path, _CHILD, [str(REPOSITORY / "tests"), json.dumps(AT_ONCE)],
                           _child_environment(directory))
    expected = [_reference(scheme, valence) for scheme, valence in AT_ONCE]
    assert [result["warnings"] for result in results] == [[], []]
    assert results[0]["tables"] == expected and results[1]["tables"] == expected
    cache = TableCache(directory)
    _assert_consistent(cache)
    assert len(_documents(cache)) == 4 * (2 + len(_ARRAYS))  # per table: itself, its header, three arrays
    # A third process finds every table there: it reads, and neither recomputes nor rewrites anything.
    before = {path.name: (path.stat().st_mtime_ns, path.read_bytes()) for path in directory.iterdir()}
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(directory))
    surfaces.clear_memory_caches()
    monkeypatch.setattr(surfaces, "_compute_ev_face_table", lambda *args: pytest.fail("recomputed a cached table"))
    again, messages = _recorded(lambda: [_summary(scheme, valence) for scheme, valence in AT_ONCE])
    surfaces.clear_memory_caches()
    assert again == expected and messages == []
    assert {path.name: (path.stat().st_mtime_ns, path.read_bytes()) for path in directory.iterdir()} == before


def test_a_cache_below_a_file_computes_the_same_tables_with_one_warning(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(blocker / "cache"))
    surfaces.clear_memory_caches()
    tables, messages = _recorded(lambda: [_summary(scheme, valence) for scheme, valence in SMALL])
    surfaces.clear_memory_caches()
    assert tables == [_reference(scheme, valence) for scheme, valence in SMALL]
    assert len(messages) == 1 and "not writable" in messages[0] and str(blocker / "cache") in messages[0], messages
    assert blocker.read_text() == ""


def _obeying_permissions(probe_directory: Path) -> tuple[str, ...]:
    """The command prefix under which a process obeys file permissions: root's processes drop the
    capabilities that override them (``setpriv``); skips where that cannot be had."""
    import shutil
    import subprocess

    prefix: tuple[str, ...] = ()
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root ignores permissions and there is no setpriv to drop that")
        prefix = ("setpriv", "--bounding-set=-dac_override,-dac_read_search")
    probe = subprocess.run([*prefix, sys.executable, "-c", "import sys; open(sys.argv[1], 'w')",
                            str(probe_directory / "probe")], capture_output=True)
    if probe.returncode == 0:
        pytest.skip("permissions are not enforced here")
    return prefix


@pytest.mark.parametrize("mode", [0o500, 0o000], ids=["read-only", "no-access"])
def test_a_directory_without_write_permission_computes_the_same_tables_with_one_warning(tmp_path, mode):
    """Two processes that obey permissions (root's drop their override) on one cache they may not write."""
    directory = tmp_path / "cache"
    directory.mkdir()
    directory.chmod(mode)
    try:
        prefix = _obeying_permissions(directory)
        results = _run_at_once(tmp_path, _CHILD, [str(REPOSITORY / "tests"), json.dumps(SMALL)],
                               _child_environment(directory), prefix=prefix)
    finally:
        directory.chmod(0o755)
    assert not any(directory.iterdir())
    expected = [_reference(scheme, valence) for scheme, valence in SMALL]
    word = "writable" if mode else "readable"
    for result in results:
        assert result["tables"] == expected
        assert len(result["warnings"]) == 1 and f"is not {word}" in result["warnings"][0], result["warnings"]


# The compiled kernel of the fused CPU products, cached under cache_directory() / "native".

_STAND_IN = 'extern "C" {{ int subdiv_jax_vector_bytes = {width}; void SubdivPoints() {{}} void SubdivPointsAndNormals() {{}} }}\n'


@pytest.fixture
def stand_in_kernel(tmp_path, monkeypatch):
    """The kernel's build machinery on a stand-in source that compiles in a moment (products.cc takes ~15 s),
    in an empty cache: (native module, compiler, target, library path)."""
    from subdiv_jax.evaluation import native

    try:
        compiler, target = native._compiler(), native.cpu_target()
    except native.NativeUnavailable as error:
        pytest.skip(str(error))
    source = tmp_path / "source" / "products.cc"
    source.parent.mkdir()
    source.write_text(_STAND_IN.format(width=8))
    monkeypatch.setattr(native, "_SOURCE", source)
    monkeypatch.setenv("SUBDIV_JAX_CACHE", str(tmp_path / "cache"))
    return native, compiler, target, native._library_path(compiler, target)


def _vector_bytes(library) -> int:
    import ctypes

    return ctypes.c_int.in_dll(library, "subdiv_jax_vector_bytes").value


def _foreign_build(native, compiler, target, folder: Path, monkeypatch) -> Path:
    """A valid build of another source (vector width 16) in the same cache."""
    source = folder / "products.cc"
    source.parent.mkdir()
    source.write_text(_STAND_IN.format(width=16))
    with monkeypatch.context() as patch:
        patch.setattr(native, "_SOURCE", source)
        other = native._library_path(compiler, target)
        native._build(compiler, target, other, False)
    return other


KERNEL_DAMAGES = ["truncated", "flipped", "empty", "other-build", "other-build-and-record", "directory",
                  "record-flipped"]


@pytest.mark.parametrize("damage", KERNEL_DAMAGES)
def test_a_damaged_kernel_is_rebuilt_before_it_is_loaded(stand_in_kernel, tmp_path, monkeypatch, damage):
    native, compiler, target, path = stand_in_kernel
    other = _foreign_build(native, compiler, target, tmp_path / "other", monkeypatch)
    foreign = other.read_bytes(), native._record_path(other).read_bytes()
    native._build(compiler, target, path, False)  # built (the other one goes as stale), never mapped here
    record = native._record_path(path)
    assert _recorded(lambda: native._intact(path)) == (True, []) and not other.exists()
    if damage.startswith("other-build"):
        path.write_bytes(foreign[0])
        if damage == "other-build-and-record":
            record.write_bytes(foreign[1])
    elif damage == "record-flipped":
        _flip_middle(record)
    else:
        {"truncated": _truncate, "flipped": _flip_middle, "empty": _empty, "directory": _directory_in_the_way}[damage](path)
    (opened, library), messages = _recorded(lambda: native._open(compiler, target, False))
    assert opened == path
    assert len(messages) == 1 and "corrupt or foreign" in messages[0] and str(path) in messages[0], messages
    assert _vector_bytes(library) == 8  # this source's build, not the foreign one
    assert _recorded(lambda: native._intact(path)) == (True, [])
    assert record.read_text() == f"{hashlib.sha256(path.read_bytes()).hexdigest()}  {path.name}\n"


def test_a_kernel_without_a_record_is_rebuilt_quietly_and_an_intact_one_is_not_rebuilt(stand_in_kernel, monkeypatch):
    native, compiler, target, path = stand_in_kernel
    native._build(compiler, target, path, False)
    native._record_path(path).unlink()  # as built before records existed
    builds = []
    build = native._build
    monkeypatch.setattr(native, "_build", lambda *args: builds.append(1) or build(*args))
    (opened, library), messages = _recorded(lambda: native._open(compiler, target, False))
    assert messages == [] and builds == [1] and _vector_bytes(library) == 8 and native._intact(path)
    assert _recorded(lambda: native._open(compiler, target, False))[1] == [] and builds == [1]


def test_stale_builds_go_with_their_records(stand_in_kernel, tmp_path, monkeypatch):
    native, compiler, target, path = stand_in_kernel
    other = _foreign_build(native, compiler, target, tmp_path / "other", monkeypatch)
    native._build(compiler, target, path, False)
    assert not other.exists() and not native._record_path(other).exists()
    assert sorted(p.name for p in path.parent.iterdir()) == sorted([path.name, native._record_path(path).name])


_KERNEL_CHILD = r"""
import ctypes, hashlib, json, sys, time, warnings
from pathlib import Path

from subdiv_jax.evaluation import native

native._SOURCE = Path(sys.argv[3])
builds, build = [], native._build
native._build = lambda *args: builds.append(1) or build(*args)
compiler, target = native._compiler(), native.cpu_target()
Path(sys.argv[1]).touch()
while not Path(sys.argv[2]).exists():
    time.sleep(0.001)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    path, library = native._open(compiler, target, False)
print(json.dumps({"path": str(path), "width": ctypes.c_int.in_dll(library, "subdiv_jax_vector_bytes").value,
                  "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                  "builds": len(builds), "warnings": [str(w.message) for w in caught]}))
"""


def test_two_processes_building_the_kernel_at_once_agree(stand_in_kernel, tmp_path):
    native, compiler, target, path = stand_in_kernel
    results = _run_at_once(tmp_path, _KERNEL_CHILD, [str(native._SOURCE)], _child_environment(tmp_path / "cache"))
    assert [result["warnings"] for result in results] == [[], []]
    assert sorted(result["builds"] for result in results) == [0, 1]  # the lock: the second finds the first's build
    assert {result["path"] for result in results} == {str(path)} and [r["width"] for r in results] == [8, 8]
    assert results[0]["sha256"] == results[1]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert _recorded(lambda: native._intact(path)) == (True, [])
    assert sorted(p.name for p in path.parent.iterdir()) == sorted([".lock", path.name, native._record_path(path).name])


def test_a_kernel_in_a_cache_that_cannot_take_the_lock_is_still_loaded(stand_in_kernel, monkeypatch):
    native, compiler, target, path = stand_in_kernel
    native._build(compiler, target, path, False)
    opened = os.open

    def no_lock(name, *args, **kwargs):
        if str(name).endswith(".lock"):
            raise PermissionError(13, "read-only cache", str(name))
        return opened(name, *args, **kwargs)

    monkeypatch.setattr(os, "open", no_lock)
    monkeypatch.setattr(native, "_build", lambda *args: pytest.fail("rebuilt an intact kernel"))
    (found, library), messages = _recorded(lambda: native._open(compiler, target, False))
    assert found == path and messages == [] and _vector_bytes(library) == 8
    assert not (path.parent / ".lock").exists()
