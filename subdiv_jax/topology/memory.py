"""Refusing, before any work, a layout whose arrays and outputs would not fit in memory.

The estimate is ``samples * BYTES_PER_SAMPLE``: a patch whose interior grid
has ``r`` segments per side holds ``(r+1)^2`` samples on a quad lattice and
``(r+1)(r+2)/2`` on a triangle lattice (adaptive layouts add an estimate from above of
the finer sides, see :func:`subdiv_jax.topology.layout.layout_samples`; counted with Python integers, so any
``n`` is estimated without overflow). The limit is, in order: the
``memory_limit`` argument (bytes; ``None`` for none), the environment variable
``SUBDIV_JAX_MEMORY_LIMIT`` (bytes, or with a ``KiB``/``MiB``/``GiB`` suffix,
or ``none``), else half the machine's available memory (``MemAvailable`` in
``/proc/meminfo``, else ``os.sysconf``'s available pages), else 8 GiB.

A refusal also gives the expected layout time, ``samples * NANOSECONDS_PER_SAMPLE[scheme]``:
the layout's cost once the exact tables are cached (computing the tables a cache lacks adds to it).
"""

from __future__ import annotations

import os

from subdiv_jax.rules.surfaces import SchemeLike, surface_scheme

# Calibrated on catmark_cube, catmark_pyramid (split faces) and loop_cube at n = 16 and 64: the
# tracemalloc peak while building the layout was 270-630 bytes per sample (the arrays kept,
# SurfaceLayout's nbytes, 160-420); 768 adds the float64 outputs (points, normals, du, dv: 96) and
# a margin, so that the refusal errs on the side of stopping early.
BYTES_PER_SAMPLE = 768
# Layout time per sample with the tables cached, measured as the rise from n = 16 to 32 (best of 3;
# spot, loop_icosahedron, catmark_cube): per-sample work dominates a large layout, and the interpolatory
# schemes match each tile's stencil in Python. Unlisted schemes take the slowest rate (never promise too little).
NANOSECONDS_PER_SAMPLE = {"catmull-clark": 8_000, "bilinear": 12_000, "loop": 7_000, "loop-warren": 12_000,
                          "kobbelt": 150_000, "butterfly": 190_000}
FALLBACK_LIMIT = 8 * 2**30
AVAILABLE_FRACTION = 0.5
ENVIRONMENT = "SUBDIV_JAX_MEMORY_LIMIT"
AUTO = "auto"
_UNITS = {"kib": 2**10, "mib": 2**20, "gib": 2**30, "b": 1}


def patch_samples(r: int, triangular: bool) -> int:
    """Samples of a patch whose interior grid has ``r`` segments per side."""
    r = int(r)
    return (r + 1) * (r + 2) // 2 if triangular else (r + 1) ** 2


def available_memory() -> int | None:
    """The memory the operating system can still give (bytes), or None where unknown."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def parse_limit(text: str, unit: str = "b", name: str = ENVIRONMENT) -> int | None:
    """A memory limit written as text, in bytes: a positive number of ``unit`` (``"b"``, ``"kib"``, ``"mib"``
    or ``"gib"``), or with its own ``B``/``KiB``/``MiB``/``GiB`` suffix; ``none`` (or ``off``,
    ``unlimited``) is None, no limit. ValueError, naming ``name`` (if any), for anything else."""
    word = text.strip().lower()
    if word in ("none", "off", "unlimited"):
        return None
    for suffix, scale in _UNITS.items():
        if word.endswith(suffix):
            word, factor = word[: -len(suffix)].strip(), scale
            break
    else:
        factor = _UNITS[unit]
    try:
        value = float(word) * factor
    except ValueError:
        value = -1.0
    if not value > 0 or value == float("inf"):
        plain = {"b": "bytes", "kib": "KiB", "mib": "MiB", "gib": "GiB"}[unit]
        where = f"{name}={text!r}" if name else repr(text)
        raise ValueError(f"{where}: give a positive number of {plain} (or B, KiB, MiB, GiB), or 'none'")
    return int(value)


def memory_limit(limit=AUTO) -> int | None:
    """The limit in bytes (None: no limit) from ``limit``, the environment variable, or the machine."""
    if limit is None:
        return None
    if not (isinstance(limit, str) and limit == AUTO):
        if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not limit > 0:
            raise ValueError(f"memory_limit must be a positive number of bytes, None or 'auto', got {limit!r}")
        return None if limit == float("inf") else int(limit)
    if os.environ.get(ENVIRONMENT, "").strip():
        return parse_limit(os.environ[ENVIRONMENT])
    available = available_memory()
    return FALLBACK_LIMIT if available is None else int(available * AVAILABLE_FRACTION)


def _figure(value: int) -> str:
    """An integer of any size, to three figures (a float would overflow past 1e308)."""
    digits = str(int(value))
    return digits if len(digits) <= 7 else f"{digits[0]}.{digits[1:3]}e{len(digits) - 1}"


def _gib(count: int) -> str:
    return f"{count / 2**30:.3g} GiB" if count < 2**100 else f"{_figure(count // 2**30)} GiB"


def _duration(nanoseconds: int) -> str:
    """A duration of any size in the largest unit that keeps it at least 1 (years past a day's 365)."""
    for unit, size in (("years", 31_557_600 * 10**9), ("days", 86_400 * 10**9), ("h", 3_600 * 10**9),
                       ("min", 60 * 10**9)):
        if nanoseconds >= size:
            whole = nanoseconds // size
            return f"{nanoseconds / size:.3g} {unit}" if whole < 1000 else f"{_figure(whole)} {unit}"
    return f"{nanoseconds / 10**9:.3g} s"


def layout_nanoseconds(samples: int, scheme: SchemeLike | None = None) -> int:
    """The expected layout time (ns) of ``samples`` samples of ``scheme`` (None: the slowest) with cached tables."""
    name = None if scheme is None else surface_scheme(scheme).name
    return int(samples) * NANOSECONDS_PER_SAMPLE.get(name, max(NANOSECONDS_PER_SAMPLE.values()))


def check_memory(samples: int, limit=AUTO, scheme: SchemeLike | None = None) -> None:
    """Raise a ValueError when ``samples`` samples are estimated to need more than the limit.

    The message names the estimate (samples, memory, and the expected layout time of ``scheme``,
    see :func:`layout_nanoseconds`) and the limit.
    """
    bound = memory_limit(limit)
    needed = samples * BYTES_PER_SAMPLE
    if bound is not None and needed > bound:
        raise ValueError(
            f"refused: {_figure(samples)} samples would need about {_gib(needed)} "
            f"({BYTES_PER_SAMPLE} bytes per sample) and take about {_duration(layout_nanoseconds(samples, scheme))} "
            f"to lay out (with the exact tables cached), over the memory limit of {_gib(bound)}; lower n, "
            f"or raise the limit knowingly (memory_limit=, {ENVIRONMENT}, or the CLI's --memory-limit GIB)"
        )
