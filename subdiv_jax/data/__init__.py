"""Small example data shipped inside the package (licences in ``README.md`` beside this file)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["EXAMPLES", "example_path"]

_HERE = Path(__file__).resolve().parent

EXAMPLES = {"spot": "spot_control_mesh.obj"}
"""Example names and their files: ``spot`` is Keenan Crane's Spot cage (CC0)."""


def example_path(name: str) -> Path:
    """The path of a shipped example, e.g. ``example_path("spot")`` for Spot's Catmull-Clark cage.

    Raises:
        ValueError: for a name that is not in ``EXAMPLES``.
    """
    if name not in EXAMPLES:
        raise ValueError(f"unknown example {name!r}; the shipped examples are {sorted(EXAMPLES)}")
    return _HERE / EXAMPLES[name]
