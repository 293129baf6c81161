"""Per-face sample counts for adaptive tessellation: tolerance, screen space, explicit.

Each criterion returns one integer count per cage face; combine criteria with
the elementwise maximum (:func:`adaptive_levels`) and build the surface with
``Surface(cage, scheme, levels)``. Counts are any integers >= 1; the layout
gives every cage edge the larger count of its two faces, so the tessellation
is watertight whatever the counts (see :mod:`subdiv_jax.topology.layout`).

Both estimates read exact samples of a *probe* surface, the uniform
tessellation at resolution ``probe``; both estimates are per patch, in the
patch's own parameters, and do not depend on the probe's resolution to
leading order:

* Tolerance. On a triangle with edge vectors d_k, the linear interpolant of a
  quadratic P deviates from it by at most about ``max_k |D^2 P[d_k, d_k]| / 6``
  (the value at the centroid when the three edge terms are equal; at an edge
  midpoint it is 1/8). The probe's second differences
  ``P(x + dH) - 2 P(x) + P(x - dH) = H^2 D^2 P[d, d] + O(H^4)`` (H = 1/probe)
  estimate D^2 P along the grid's three edge directions, and a grid of spacing
  1/r needs ``r = ceil(probe sqrt(max |second difference| / (6 tol)))``.
* Screen space. With the camera of :class:`Camera`, a grid segment of
  parameter length 1/r spans about ``|dx/ds| / r`` pixels, where ``|dx/ds|``
  comes from the probe's projected segments: ``r = ceil(probe max_segment_pixels
  / pixels)``. Faces entirely behind the camera or outside the image get 1.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from subdiv_jax.evaluation.surface import Surface
from subdiv_jax.rules.surfaces import SchemeLike, SurfaceScheme, surface_scheme
from subdiv_jax.topology.cage import Cage

__all__ = ["Camera", "adaptive_levels", "screen_levels", "tolerance_levels"]

# Grid edge directions (di, dj) whose interpolation error the tolerance estimate bounds.
@dataclass(frozen=True)
class Camera:
    """A pinhole camera, OpenCV convention: the camera looks along +z, image y points down.

    A world point X maps to camera coordinates ``(x, y, z, 1) = view @ (X, 1)``
    and, when ``z > near``, to the pixel ``(focal x / z + width / 2, focal y / z + height / 2)``.

    Attributes:
        view: (4, 4) world-to-camera rigid transform.
        focal: focal length in pixels.
        width, height: image size in pixels.
        near: points with ``z <= near`` are behind the camera.
    """

    view: np.ndarray
    focal: float
    width: int
    height: int
    near: float = 1e-6

    def __post_init__(self):
        view = np.asarray(self.view, dtype=np.float64)
        if view.shape != (4, 4) or not np.isfinite(view).all():
            raise ValueError(f"camera view must be a finite 4x4 matrix, got shape {view.shape}")
        if not (self.focal > 0 and self.width >= 1 and self.height >= 1):
            raise ValueError(f"camera needs focal > 0 and a positive image size, got {self.focal}, {self.width}x{self.height}")
        object.__setattr__(self, "view", view)

    @classmethod
    def from_json(cls, path: str | Path) -> "Camera":
        """Read ``{"view": [[...4 rows...]], "focal": f, "width": W, "height": H}`` (``near`` optional)."""
        try:
            data = json.loads(Path(path).read_text())
            return cls(np.asarray(data["view"], dtype=np.float64), float(data["focal"]), int(data["width"]),
                       int(data["height"]), float(data.get("near", 1e-6)))
        except (KeyError, TypeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: not a camera file ({error}); expected keys view, focal, width, height") from None

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) of world points (N, 3), and which of them are in front of the camera."""
        camera = points @ self.view[:3, :3].T + self.view[:3, 3]
        front = camera[:, 2] > self.near
        depth = np.where(front, camera[:, 2], 1.0)
        pixels = self.focal * camera[:, :2] / depth[:, None] + np.array([self.width, self.height]) / 2
        return pixels, front


def _probe(cage: Cage, scheme: SurfaceScheme, control, probe: int, progress: bool):
    """Per patch, its probe samples as a (patches, samples, 3) array per resolution."""
    surface = Surface(cage, scheme, probe, progress=progress)
    layout = surface.layout
    values = np.asarray(surface.sample_values(jnp.asarray(control)), dtype=np.float64)
    start = np.searchsorted(layout.sample_patch, np.arange(len(layout.patch_n)))
    by_resolution = {}
    for r in np.unique(layout.patch_n):
        members = np.flatnonzero(layout.patch_n == r)
        count = len(scheme.lattice.samples(int(r)))
        rows = start[members][:, None] + np.arange(count)
        by_resolution[int(r)] = (members, values[rows])
    return layout, by_resolution


def _clamped_counts(layout, patch_counts: np.ndarray, faces: int, max_level: int) -> np.ndarray:
    """Per face, the largest count its patches ask for (rounded up), clamped to 1..max_level."""
    out = np.zeros(faces)
    np.maximum.at(out, layout.patch_face, patch_counts)
    return np.clip(np.ceil(out), 1, max_level).astype(np.int64)


def _check_control(cage: Cage, control) -> np.ndarray:
    control = np.asarray(control, dtype=np.float64)
    if control.shape != (len(cage.vertices), 3) or not np.isfinite(control).all():
        raise ValueError(f"control points must be finite with shape ({len(cage.vertices)}, 3), got {control.shape}")
    return control


def _check_budget(name: str, value: float):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


def tolerance_levels(
    cage: Cage, scheme: SchemeLike, control: Float[ArrayLike, "V 3"], tolerance: float, *,
    probe: int = 8, max_level: int = 64, progress: bool = True,
) -> np.ndarray:
    """Per-face counts whose triangulation stays within ``tolerance`` of the limit surface (estimated).

    See the module docstring for the estimate. Counts are clamped to ``1..max_level``.
    """
    _check_budget("tolerance", tolerance)
    scheme = surface_scheme(scheme)
    probed = _probe(cage, scheme, _check_control(cage, control), probe, progress)
    return _tolerance_counts(probed, scheme, tolerance, len(cage.faces), max_level)


def _tolerance_counts(probed, scheme: SurfaceScheme, tolerance: float, faces: int, max_level: int) -> np.ndarray:
    layout, by_resolution = probed
    lattice = scheme.lattice
    needed = np.zeros(len(layout.patch_n))
    for r, (members, values) in by_resolution.items():
        index = {ij: k for k, ij in enumerate(lattice.samples(r))}
        worst = np.zeros(len(members))
        for di, dj in lattice.grid_directions:
            triples = [(index[(i - di, j - dj)], k, index[(i + di, j + dj)]) for (i, j), k in index.items()
                       if (i - di, j - dj) in index and (i + di, j + dj) in index]
            if not triples:
                continue
            a, b, c = (np.array(t) for t in zip(*triples))
            second = np.linalg.norm(values[:, a] - 2 * values[:, b] + values[:, c], axis=-1)
            worst = np.maximum(worst, second.max(axis=1))
        # Probed at spacing 1/r: second differences scale as 1/r^2, so this does not depend on r.
        needed[members] = r * np.sqrt(worst / (6 * tolerance))
    return _clamped_counts(layout, needed, faces, max_level)


def screen_levels(
    cage: Cage, scheme: SchemeLike, control: Float[ArrayLike, "V 3"], camera: Camera, pixels: float, *,
    probe: int = 8, max_level: int = 64, progress: bool = True,
) -> np.ndarray:
    """Per-face counts whose grid segments span at most about ``pixels`` pixels on screen."""
    _check_screen(camera, pixels)
    scheme = surface_scheme(scheme)
    probed = _probe(cage, scheme, _check_control(cage, control), probe, progress)
    return _screen_counts(probed, scheme, camera, pixels, len(cage.faces), max_level)


def _check_screen(camera, pixels) -> None:
    _check_budget("pixels", pixels)
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")


def _screen_counts(probed, scheme: SurfaceScheme, camera: Camera, pixels: float, faces: int, max_level: int) -> np.ndarray:
    layout, by_resolution = probed
    lattice = scheme.lattice
    needed = np.ones(len(layout.patch_n))
    size = np.array([camera.width, camera.height])
    for r, (members, values) in by_resolution.items():
        index = {ij: k for k, ij in enumerate(lattice.samples(r))}
        pairs = [(k, index[(i + di, j + dj)]) for (i, j), k in index.items()
                 for di, dj in ((1, 0), (0, 1)) if (i + di, j + dj) in index]
        a, b = (np.array(t) for t in zip(*pairs))
        flat, front = camera.project(values.reshape(-1, 3))
        flat, front = flat.reshape(len(members), -1, 2), front.reshape(len(members), -1)
        inside = front & (flat >= 0).all(-1) & (flat <= size).all(-1)
        length = np.linalg.norm(flat[:, a] - flat[:, b], axis=-1)
        length = np.where(front[:, a] & front[:, b], length, 0.0)
        visible = inside.any(axis=1)
        needed[members] = np.where(visible, r * length.max(axis=1) / pixels, 1.0)
    return _clamped_counts(layout, needed, faces, max_level)


def adaptive_levels(
    cage: Cage, scheme: SchemeLike, control: Float[ArrayLike, "V 3"] | None = None, *,
    tolerance: float | None = None, pixels: float | None = None, camera: Camera | None = None,
    levels: ArrayLike | None = None, probe: int = 8, max_level: int = 64, progress: bool = True,
) -> np.ndarray:
    """Per-face counts from any combination of criteria: their elementwise maximum.

    Args:
        cage: the control cage.
        scheme: the subdivision scheme.
        control: (V, 3) control points (default: the cage's vertices).
        tolerance: maximum distance between triangulation and limit surface (estimated).
        pixels: screen-space segment length in pixels (with ``camera``).
        camera: the :class:`Camera` for ``pixels``.
        levels: explicit per-face counts (integers >= 1).
        probe: resolution of the probe surface the estimates read.
        max_level: the largest count a criterion may ask for.
        progress: show progress bars while the probe is built.
    """
    scheme = surface_scheme(scheme)
    if tolerance is None and pixels is None and levels is None:
        raise ValueError("give at least one criterion: tolerance, pixels (with camera) or levels")
    if (pixels is None) != (camera is None):
        raise ValueError("pixels and camera go together")
    control = cage.vertices if control is None else control
    out = np.ones(len(cage.faces), dtype=np.int64)
    if levels is not None:
        explicit = np.asarray(levels)
        if explicit.shape != (len(cage.faces),) or not np.issubdtype(explicit.dtype, np.integer) or (explicit < 1).any():
            raise ValueError(f"levels must be {len(cage.faces)} integers >= 1, one per face; got {explicit.dtype} {explicit.shape}")
        out = np.maximum(out, explicit)
    if tolerance is None and pixels is None:
        return out
    if tolerance is not None:
        _check_budget("tolerance", tolerance)
    if pixels is not None:
        _check_screen(camera, pixels)
    probed = _probe(cage, scheme, _check_control(cage, control), probe, progress)  # one probe for both criteria
    if tolerance is not None:
        out = np.maximum(out, _tolerance_counts(probed, scheme, tolerance, len(cage.faces), max_level))
    if pixels is not None:
        out = np.maximum(out, _screen_counts(probed, scheme, camera, pixels, len(cage.faces), max_level))
    return out
