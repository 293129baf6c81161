"""Exact face tables computed in parallel, by worker processes that fill the disk cache.

A layout asks for its tables one face at a time, and a face's later tables are
known only once its first table's support is (a match that fails refines the
face). Within :func:`~subdiv_jax.tables.surfaces.tables_on_disk` an exact face
table that is neither in memory nor in the disk cache raises
:class:`~subdiv_jax.tables.surfaces.MissingTable` instead of being computed,
naming its :class:`~subdiv_jax.tables.surfaces.TableRequest`; the caller
collects what its remaining work misses and :class:`TablePool` computes those
tables: each worker computes a table exactly
(:func:`~subdiv_jax.tables.surfaces.ev_face_table`) and its correctly rounded
float64 and float32 matrices, and stores both in the disk cache, from which the parent
reads them as from any warm cache, so that the layout is the one a serial
build gives, bit for bit.

Workers: ``min(W, missing tables)`` processes, W the environment variable
``SUBDIV_JAX_WORKERS`` where set (a positive integer), else the number of CPUs
this process may run on. ``SUBDIV_JAX_WORKERS=1`` computes every table in the
calling process, as does a single missing table, a scheme not
registered by name (the workers rebuild schemes from their names) and a cache
that cannot be written. A worker is a fresh interpreter (``python -c``
importing this package from the same folder), not a ``multiprocessing``
child: fork is unsafe once JAX's threads exist, and spawn and forkserver
import the user's main script again in every child (a script without an
``if __name__ == "__main__"`` guard would build its surface there). An
exception in a worker is raised again in the parent, the same type with the
worker's traceback as a note (a :class:`RuntimeError` naming it where the
exception cannot be pickled); a worker that cannot start or dies without an
answer leaves its tables to the calling process, with a ``RuntimeWarning``. A tqdm bar ``exact tables`` counts the computed
tables of all rounds, with an estimate of the time left.
"""

from __future__ import annotations

import os
import pickle
import queue
import subprocess
import sys
import threading
import warnings
from pathlib import Path

from tqdm import tqdm

from subdiv_jax.rules.surfaces import SURFACE_SCHEMES
from subdiv_jax.tables.cache import TableCache, cache_directory
from subdiv_jax.tables.surfaces import TableRequest, compute_table

__all__ = ["TablePool", "worker_count"]

_VARIABLE = "SUBDIV_JAX_WORKERS"
_PACKAGE_PARENT = str(Path(__file__).resolve().parents[2])

# The worker: read pickled requests from stdin until it closes, answer each with ("ok",) or
# ("error", exception, traceback text) on the original stdout (prints go to stderr).
_WORKER = r"""
import os, pickle, sys, traceback
sys.path.insert(0, sys.argv[1])
answers = os.fdopen(os.dup(1), "wb")
os.dup2(2, 1)
from subdiv_jax.tables.surfaces import compute_table
requests = sys.stdin.buffer
while True:
    try:
        request = pickle.load(requests)
    except EOFError:
        break
    try:
        compute_table(request)
        answer = ("ok",)
    except BaseException as error:
        text = traceback.format_exc()
        try:
            answer = pickle.dumps(("error", error, text))
        except Exception:
            answer = pickle.dumps(("error", None, text))
        answers.write(answer)
    else:
        pickle.dump(answer, answers)
    answers.flush()
"""


def worker_count(missing: int) -> int:
    """Worker processes for ``missing`` tables: ``min(SUBDIV_JAX_WORKERS or the CPU count, missing)``."""
    text = os.environ.get(_VARIABLE, "").strip()
    if text:
        try:
            wanted = int(text)
        except ValueError:
            wanted = 0
        if wanted < 1:
            raise ValueError(f"{_VARIABLE} must be a positive integer, got {text!r}")
    else:
        wanted = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(wanted, missing))


class _Worker:
    """One worker interpreter and the thread that feeds it requests from a shared queue."""

    def __init__(self, directory: Path):
        environment = dict(os.environ, SUBDIV_JAX_CACHE=str(directory), **{_VARIABLE: "1"})
        self.process = subprocess.Popen([sys.executable, "-c", _WORKER, _PACKAGE_PARENT], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, env=environment)

    def serve(self, requests: queue.Queue, answers: queue.Queue) -> None:
        while True:
            request = requests.get()
            if request is None:
                return
            try:
                pickle.dump(request, self.process.stdin)
                self.process.stdin.flush()
                answer = pickle.load(self.process.stdout)
            except (OSError, EOFError, ValueError, pickle.UnpicklingError):
                try:
                    code = self.process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    code = None
                answer = ("lost", None, f"the table worker (pid {self.process.pid}) exited with code {code}")
            answers.put((request, answer))
            if answer[0] != "ok":
                return

    def close(self, kill: bool = False) -> None:
        if kill:
            self.process.kill()
        try:
            self.process.stdin.close()  # the worker's end of input: it exits
        except OSError:
            pass  # it has gone already
        self.process.wait()
        self.process.stdout.close()


def _raise(request: TableRequest, error: BaseException | None, text: str):
    note = f"in the table worker computing {request}:\n{text}"
    if error is None:
        raise RuntimeError(note)
    error.add_note(note)
    raise error


class TablePool:
    """Computes missing exact tables into the disk cache, in worker processes kept for the pool's life.

    ``compute(requests)`` may be called once per round of missing tables; the workers
    start with the first round that has more than one table for them and stay until
    :meth:`close` (a context manager closes them too). One bar counts all rounds' tables.
    """

    def __init__(self, progress: bool = True):
        self.progress = progress
        self._workers: list[_Worker] = []
        self._bar = None
        self._directory = cache_directory()
        self._unavailable = False

    def __enter__(self) -> "TablePool":
        return self

    def __exit__(self, *exc) -> None:
        self.close(kill=exc[0] is not None)

    def _count(self, tables: int) -> None:
        if self._bar is None:
            self._bar = tqdm(total=tables, desc="exact tables", unit="table", disable=not self.progress)
        else:
            self._bar.total += tables
            self._bar.refresh()

    def compute(self, requests) -> None:
        """Compute (and store) each request's table, in parallel where :func:`worker_count` allows."""
        requests = list(dict.fromkeys(requests))
        if not requests:
            return
        self._count(len(requests))
        parallel = [r for r in requests if SURFACE_SCHEMES.get(r.scheme.name) is r.scheme]
        workers = worker_count(len(parallel)) if len(parallel) > 1 else 1
        if self._unavailable or (workers > 1 and not self._workers and not TableCache(self._directory).writable()):
            workers = 1
        if workers == 1:
            parallel = []
        pooled = set(parallel)
        for request in requests:
            if request not in pooled:
                compute_table(request, arrays=False)  # this process rounds what it uses, when it does
                self._bar.update()
        if parallel:
            self._parallel(parallel, workers)

    def _parallel(self, requests: list[TableRequest], workers: int) -> None:
        try:
            while len(self._workers) < workers:
                self._workers.append(_Worker(self._directory))
        except OSError as error:  # no interpreter to start (an embedded Python): compute here
            self._lost(requests, f"cannot start a table worker ({error})")
            return
        work: queue.Queue = queue.Queue()
        answers: queue.Queue = queue.Queue()
        for request in requests:
            work.put(request)
        feeders = [threading.Thread(target=worker.serve, args=(work, answers), daemon=True)
                   for worker in self._workers]
        for worker in self._workers:
            work.put(None)  # one end marker per feeder
        for feeder in feeders:
            feeder.start()
        failed, done = None, set()
        for _ in range(len(requests)):
            request, answer = answers.get()
            if answer[0] != "ok":
                failed = (request, *answer)
                break
            done.add(request)
            self._bar.update()
        if failed is not None:
            for worker in self._workers:  # the feeders' reads end, then the pipes close
                worker.process.kill()
            for feeder in feeders:
                feeder.join()
            request, status, error, text = failed
            self.close(kill=True, bar=status == "error")
            if status == "error":
                _raise(request, error, text)
            self._lost([r for r in requests if r not in done], text)
            return
        for feeder in feeders:
            feeder.join()

    def _lost(self, requests: list[TableRequest], reason: str) -> None:
        """Compute the requests here, the workers being unavailable (also in later rounds)."""
        self._unavailable = True
        warnings.warn(f"subdiv-jax: {reason}; computing the remaining {len(requests)} exact tables in this process",
                      RuntimeWarning, stacklevel=4)
        for request in requests:
            compute_table(request, arrays=False)
            self._bar.update()

    def close(self, kill: bool = False, bar: bool = True) -> None:
        """Stop the workers (``kill``: at once, e.g. after an error) and close the bar (unless ``bar`` is False)."""
        workers, self._workers = self._workers, []
        for worker in workers:
            worker.close(kill)
        if bar and self._bar is not None:
            self._bar.close()
            self._bar = None
