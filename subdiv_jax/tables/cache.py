"""A small, safe disk cache for exact basis tables.

Design:

* One JSON file per table, ``<kind>-<h>.json``, where ``h`` is the first 32 hex
  digits of the SHA-256 of the canonical JSON of ``[kind, key, FORMAT_VERSION]``.
  The directory is a user cache directory (see ``cache_directory``), never the
  source tree.
* Payloads are exact: dict (str keys), list, tuple (comes back as a list), str,
  int, bool, None and ``fractions.Fraction``, stored as ``{"$fraction": "p/q"}``.
  Floats are rejected with ``TypeError``.
* A file is trusted only if its format, version, kind, key and payload digest
  all match; anything else is reported with a ``RuntimeWarning`` and treated as
  missing, so ``get_or_compute`` recomputes and overwrites it.
* Writes are atomic (temporary file in the same directory, fsync, ``os.replace``;
  see ``write_atomically``), so processes filling one cache at once never see
  half a file, and since a payload's file is a function of (kind, key, payload)
  they write the same bytes. An empty directory in an entry's place is removed.
* The cache is an optimisation: if it cannot be written (or read), ``try_store``
  and ``get_or_compute`` warn once per directory and process and the computed
  payload is still returned; ``writable`` asks first, with the same one warning.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import tempfile
import warnings
from fractions import Fraction
from pathlib import Path
from typing import Any, Callable, Mapping, Union

from subdiv_jax.exact import coprime_fraction

__all__ = ["FORMAT", "FORMAT_VERSION", "Payload", "TableCache", "cache_directory", "write_atomically"]

FORMAT = "subdiv-jax-table"
"""Value of the ``"format"`` field of every cache file."""

FORMAT_VERSION = 1
"""Version of the file format; bumping it invalidates (renames) every entry."""

Payload = Union[None, bool, int, str, Fraction, list, tuple, dict]
"""Exact JSON-like data: dict (str keys), list/tuple, str, int, bool, None, Fraction."""

_APP = "subdiv-jax"
_FRACTION_TAG = "$fraction"
_FRACTION_TEXT = re.compile(r"(-?[0-9]+)/([0-9]+)")
_KIND = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_ENTRY = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*-[0-9a-f]{32}\.json")
_TEMPORARY_SUFFIX = ".tmp"
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]
_UNUSABLE: set[Path] = set()  # directories already warned about in this process: one warning each


def write_atomically(path: Path, data: bytes) -> None:
    """Replace ``path`` by a file holding ``data``; readers see the old file or the new one, never a part.

    The bytes go to a temporary file in the same directory (created with its
    parents), are fsynced and renamed onto ``path``; an empty directory in
    ``path``'s place is removed first.

    Raises:
        OSError: if the directory or file cannot be written; no temporary file
            is left behind and a previous file is kept intact.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = tempfile.NamedTemporaryFile(delete=False, dir=path.parent, prefix=f".{path.name}.",
                                            suffix=_TEMPORARY_SUFFIX)
    try:
        with temporary:
            temporary.write(data)
            temporary.flush()
            os.fsync(temporary.fileno())
        if path.is_dir() and not path.is_symlink():
            try:
                os.rmdir(path)  # a full directory raises: it is not ours to delete
            except FileNotFoundError:  # another process removed it first
                pass
        os.replace(temporary.name, path)
    except BaseException:
        try:
            os.unlink(temporary.name)
        except OSError:
            pass
        raise
    _sync_directory(path.parent)


def _sync_directory(directory: Path) -> None:
    """Best effort: make a rename in ``directory`` durable (POSIX only)."""
    if os.name != "posix":
        return
    try:
        descriptor = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


def cache_directory() -> Path:
    """The user cache directory for exact tables (it is not created).

    Returns:
        ``$SUBDIV_JAX_CACHE`` if set (used as is), else
        ``$XDG_CACHE_HOME/subdiv-jax`` if set, else the platform default:
        ``~/Library/Caches/subdiv-jax`` on macOS, ``%LOCALAPPDATA%/subdiv-jax``
        on Windows and ``~/.cache/subdiv-jax`` elsewhere.
    """
    explicit = os.environ.get("SUBDIV_JAX_CACHE")
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg).expanduser() / _APP
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / _APP
    if sys.platform == "win32":
        local = os.environ.get("LOCALAPPDATA")
        return (Path(local) if local else Path.home() / "AppData" / "Local") / _APP
    return Path.home() / ".cache" / _APP


def _canonical(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def _encode(value: Any) -> Any:
    """Encoded (plain JSON) form of a payload; raises TypeError on anything inexact."""
    kind = type(value)
    if kind is Fraction:
        return {_FRACTION_TAG: f"{value.numerator}/{value.denominator}"}
    if value is None or kind is str or kind is int or kind is bool:
        return value
    if kind is list or kind is tuple:
        return [_encode(item) for item in value]
    if kind is dict:
        encoded = {}
        for name, item in value.items():
            if type(name) is not str:
                raise TypeError(f"payload dict keys must be str, got {name!r}")
            if name == _FRACTION_TAG:
                raise TypeError(f"payload dict key {_FRACTION_TAG!r} is reserved for Fractions")
            encoded[name] = _encode(item)
        return encoded
    return _encode_other(value)


def _encode_other(value: Any) -> Any:
    """Slow path of ``_encode``: subclasses, numpy scalars, other mappings."""
    dtype_kind = getattr(getattr(value, "dtype", None), "kind", None)
    if isinstance(value, (float, complex)) or dtype_kind in ("f", "c"):
        raise TypeError(f"floats are not allowed in exact table payloads (tables are exact), got {value!r}")
    if isinstance(value, Fraction):
        return {_FRACTION_TAG: f"{value.numerator}/{value.denominator}"}
    if isinstance(value, str):
        return str(value)
    if isinstance(value, int) or (dtype_kind in ("i", "u") and getattr(value, "ndim", None) == 0):
        return int(value)
    if dtype_kind == "b" and getattr(value, "ndim", None) == 0:
        return bool(value)
    if isinstance(value, (list, tuple)):
        return [_encode(item) for item in value]
    if isinstance(value, Mapping):
        return _encode(dict(value))
    raise TypeError(f"unsupported value in exact table payload: {value!r} ({type(value).__name__})")


def _decode(value: Any) -> Any:
    """Payload from its encoded form; raises ValueError on anything we never write."""
    kind = type(value)
    if kind is dict:
        if _FRACTION_TAG in value:
            text = value[_FRACTION_TAG]
            match = _FRACTION_TEXT.fullmatch(text) if len(value) == 1 and type(text) is str else None
            if match is None:
                raise ValueError(f"malformed fraction {value!r}")
            numerator, denominator = int(match[1]), int(match[2])
            # We only ever write lowest terms; checking that is cheaper than Fraction normalising.
            if denominator == 0 or math.gcd(numerator, denominator) != 1:
                raise ValueError(f"fraction {text!r} is not in lowest terms")
            return coprime_fraction(numerator, denominator)
        return {name: _decode(item) for name, item in value.items()}
    if kind is list:
        return [_decode(item) for item in value]
    if kind is str or kind is int or kind is bool or value is None:
        return value
    raise ValueError(f"unexpected value {value!r} in payload")


def _encode_key(key: Mapping[str, Any]) -> dict:
    if not isinstance(key, Mapping):
        raise TypeError(f"key must be a dict of str -> str/int/bool/list, got {key!r}")

    def check(value: Any) -> Any:
        if type(value) in (str, int, bool):
            return value
        if isinstance(value, (list, tuple)):
            return [check(item) for item in value]
        raise TypeError(f"key values must be str, int, bool or lists of them, got {value!r}")

    encoded = {}
    for name, value in key.items():
        if type(name) is not str:
            raise TypeError(f"key names must be str, got {name!r}")
        encoded[name] = check(value)
    return encoded


def _check_kind(kind: str) -> str:
    if type(kind) is not str or not _KIND.fullmatch(kind):
        raise ValueError(f"kind must match {_KIND.pattern!r} (a safe file name prefix), got {kind!r}")
    return kind


class TableCache:
    """Disk cache of exact tables, one verified JSON file per (kind, key).

    Args:
        directory: where the files live; defaults to ``cache_directory()``.
            It is created (with parents) on the first store. It may not lie
            inside the ``subdiv_jax`` package.
    """

    def __init__(self, directory: Path | str | None = None) -> None:
        self.directory = Path(directory).expanduser() if directory is not None else cache_directory()
        resolved = self.directory.resolve()
        if resolved == _PACKAGE_ROOT or _PACKAGE_ROOT in resolved.parents:
            raise ValueError(f"refusing to cache tables inside the source tree: {self.directory}")

    def __repr__(self) -> str:
        return f"TableCache({str(self.directory)!r})"

    def path_for(self, kind: str, key: Mapping[str, Any]) -> Path:
        """The file that holds (kind, key).

        Args:
            kind: table kind, a safe file name prefix such as ``"loop-ev"``.
            key: dict of str -> str/int/bool/list; insertion order is irrelevant.

        Returns:
            ``directory / f"{kind}-{sha256(canonical [kind, key, FORMAT_VERSION])[:32]}.json"``.
        """
        _check_kind(kind)
        identity = _canonical([kind, _encode_key(key), FORMAT_VERSION])
        return self.directory / f"{kind}-{_digest(identity)[:32]}.json"

    def load(self, kind: str, key: Mapping[str, Any]) -> Payload | None:
        """The cached payload of (kind, key), or None.

        A missing file gives None silently. A file that is unreadable, not JSON,
        of another format/version/kind/key, or whose payload digest does not
        match gives None with a ``RuntimeWarning``: it is never trusted.
        Tuples stored in a payload come back as lists.
        """
        path = self.path_for(kind, key)
        try:
            data = path.read_bytes()
        except (FileNotFoundError, NotADirectoryError):  # missing: not worth a warning
            return None
        except PermissionError as error:  # the directory's (or file's) permissions: a warning per directory
            self._unusable("readable", error)
            return None
        except OSError as error:
            return self._reject(path, f"unreadable: {error}")
        try:
            document = json.loads(data.decode("utf-8"))
        except (ValueError, RecursionError) as error:
            return self._reject(path, f"not valid JSON: {error}")
        if not isinstance(document, dict) or document.get("format") != FORMAT:
            return self._reject(path, "not a subdiv-jax table file")
        version = document.get("version")
        if type(version) is not int or version != FORMAT_VERSION:
            return self._reject(path, f"format version {version!r}, expected {FORMAT_VERSION}")
        if document.get("kind") != kind:
            return self._reject(path, f"kind {document.get('kind')!r}, expected {kind!r}")
        stored_key = document.get("key")
        try:
            same_key = isinstance(stored_key, dict) and _canonical(stored_key) == _canonical(_encode_key(key))
        except (TypeError, ValueError):
            same_key = False
        if not same_key:
            return self._reject(path, "key does not match (foreign file or hash collision)")
        if "payload" not in document:
            return self._reject(path, "no payload")
        try:
            intact = document.get("sha256") == _digest(_canonical(document["payload"]))
        except (TypeError, ValueError, RecursionError):
            intact = False
        if not intact:
            return self._reject(path, "payload digest does not match")
        try:
            return _decode(document["payload"])
        except (ValueError, ZeroDivisionError, RecursionError) as error:
            return self._reject(path, f"malformed payload: {error}")

    def store(self, kind: str, key: Mapping[str, Any], payload: Payload) -> Path:
        """Write the payload of (kind, key) atomically and return its path.

        Raises:
            TypeError: if the payload holds a float or another inexact value
                (nothing is written).
            OSError: if the directory or file cannot be written; no temporary
                file is left behind and a previous file is kept intact.
        """
        path = self.path_for(kind, key)
        payload_text = _canonical(_encode(payload))
        header = _canonical(
            {
                "format": FORMAT,
                "version": FORMAT_VERSION,
                "kind": kind,
                "key": _encode_key(key),
                "sha256": _digest(payload_text),
            }
        )
        text = f'{header[:-1]},"payload":{payload_text}}}'
        write_atomically(path, text.encode("ascii"))
        return path

    def try_store(self, kind: str, key: Mapping[str, Any], payload: Payload) -> bool:
        """:meth:`store`, except that a cache that cannot be written gives False and a ``RuntimeWarning``
        (once per directory and process) instead of an ``OSError``.

        Raises:
            TypeError: if the payload holds a float or another inexact value.
        """
        try:
            self.store(kind, key, payload)
        except OSError as error:
            self._unusable("writable", error)
            return False
        return True

    def writable(self) -> bool:
        """Whether files can be created in the directory (created with its parents if needed); if not, a
        ``RuntimeWarning``, once per directory and process as for :meth:`try_store`."""
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=self.directory):
                return True
        except OSError as error:
            self._unusable("writable", error)
            return False

    def get_or_compute(self, kind: str, key: Mapping[str, Any], compute: Callable[[], Payload]) -> Payload:
        """The cached payload of (kind, key), computing and storing it if needed.

        Args:
            kind: table kind (a safe file name prefix).
            key: dict of str -> str/int/bool/list identifying the table.
            compute: called with no arguments when no trusted file exists.

        Returns:
            The payload: ``compute()``'s own object when it was just computed,
            otherwise the decoded file (tuples come back as lists). If the cache
            cannot be written, a ``RuntimeWarning`` is issued (once per directory
            and process, see :meth:`try_store`) and the computed payload is still returned.
        """
        cached = self.load(kind, key)
        if cached is not None:
            return cached
        payload = compute()
        self.try_store(kind, key, payload)
        return payload

    def clear(self) -> int:
        """Remove every cache entry (and stale temporary file) of this cache.

        Only files named like cache entries are removed; other files and the
        directory itself are left alone.

        Returns:
            The number of files removed.
        """
        removed = 0
        try:
            entries = list(self.directory.iterdir())
        except (FileNotFoundError, NotADirectoryError):
            return 0
        for entry in entries:
            name = entry.name
            ours = _ENTRY.fullmatch(name) or (
                name.startswith(".") and name.endswith(_TEMPORARY_SUFFIX) and ".json." in name
            )
            if ours and entry.is_file():
                try:
                    entry.unlink()
                    removed += 1
                except FileNotFoundError:
                    pass
        return removed

    def _reject(self, path: Path, reason: str) -> None:
        warnings.warn(
            f"subdiv-jax table cache file {path} is corrupt or foreign ({reason}); ignoring it, it is recomputed",
            RuntimeWarning,
            stacklevel=3,
        )
        return None

    def _unusable(self, what: str, error: OSError) -> None:
        if self.directory in _UNUSABLE:
            return
        _UNUSABLE.add(self.directory)
        warnings.warn(
            f"subdiv-jax table cache {self.directory} is not {what} ({error}); continuing without caching",
            RuntimeWarning,
            stacklevel=4,
        )
