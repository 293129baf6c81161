"""Building the small OpenSubdiv peers in ``experiments/opensubdiv/`` (shared by the experiments).

The programs are compiled with g++ against Debian's ``libosd-dev``
(``apt-get install libosd-dev``); no OpenSubdiv source is part of this tree.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

SOURCES = Path(__file__).resolve().parent / "opensubdiv"


def opensubdiv_version() -> str | None:
    """OpenSubdiv's version from the installed headers (e.g. '3.5.0'), or None."""
    header = Path("/usr/include/opensubdiv/version.h")
    if not header.exists():
        return None
    parts = {}
    for line in header.read_text().splitlines():
        words = line.split()
        if len(words) == 3 and words[0] == "#define" and words[1].startswith("OPENSUBDIV_VERSION_") and words[2].isdigit():
            parts[words[1].rsplit("_", 1)[1]] = words[2]
    return ".".join(parts.get(k, "?") for k in ("MAJOR", "MINOR", "PATCH")) if parts else None


def opensubdiv_binary(name: str, folder: Path) -> Path | None:
    """Build ``experiments/opensubdiv/NAME.cpp`` into ``folder/NAME``, or None (with a note) when
    libosd-dev or g++ is missing."""
    source = SOURCES / f"{name}.cpp"
    if shutil.which("g++") is None or not Path("/usr/include/opensubdiv").exists():
        print("note: OpenSubdiv peer skipped (needs g++ and Debian's libosd-dev: apt-get install libosd-dev)")
        return None
    binary = Path(folder) / name
    subprocess.run(["g++", "-O2", "-o", str(binary), str(source), "-losdCPU"], check=True)
    return binary
