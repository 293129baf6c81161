"""What the experiments' 3D pictures share: a cube of axes around the points, so shapes keep their proportions."""

from __future__ import annotations

import numpy as np


def fit_axes(axes, points: np.ndarray) -> None:
    """Equal x, y and z ranges around ``points`` (N, 3), centred, with the axes themselves hidden."""
    low, high = points.min(axis=0), points.max(axis=0)
    centre, half = (low + high) / 2, (high - low).max() / 2
    for setter, c in zip((axes.set_xlim, axes.set_ylim, axes.set_zlim), centre):
        setter(c - half, c + half)
    axes.set_axis_off()
