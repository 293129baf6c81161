"""subdiv_jax: exact, differentiable evaluation of subdivision surfaces in JAX.

The exact layers (``subdiv_jax.rules``, ``subdiv_jax.exact``,
``subdiv_jax.tables``) import no JAX; the JAX layer is loaded on first use
of a name that needs it. Importing this package changes no global JAX state.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

from subdiv_jax.data import example_path
from subdiv_jax.exact import PolygonMesh, certified_smoothness, curve_basis, dense_curve_basis, refine
from subdiv_jax.rules import CurveScheme, SurfaceScheme, curve_scheme, surface_scheme
from subdiv_jax.tables import CurveTable, curve_table, ev_face_table, face_table, regular_face_table
from subdiv_jax.topology import Cage, FaceRows, load_cage, mesh_face_rows, sharp_features

if TYPE_CHECKING:  # the lazy names (_LAZY) for static readers, mkdocstrings and type checkers; never run
    from subdiv_jax.evaluation import ClosedCurve, Surface
    from subdiv_jax.fitting import FitReport, FitResult, fit, load_target, stiffness_schedule, write_cage
    from subdiv_jax.tessellation import Camera, adaptive_levels

try:
    __version__ = version("subdiv-jax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

_LAZY = {
    "ClosedCurve": "subdiv_jax.evaluation",
    "Surface": "subdiv_jax.evaluation",
    "Camera": "subdiv_jax.tessellation",
    "adaptive_levels": "subdiv_jax.tessellation",
    "fit": "subdiv_jax.fitting",
    "FitReport": "subdiv_jax.fitting",
    "FitResult": "subdiv_jax.fitting",
    "load_target": "subdiv_jax.fitting",
    "write_cage": "subdiv_jax.fitting",
    "stiffness_schedule": "subdiv_jax.fitting",
}

__all__ = [
    "Camera",
    "adaptive_levels",
    "Cage",
    "ClosedCurve",
    "Surface",
    "FitReport",
    "FitResult",
    "fit",
    "load_cage",
    "load_target",
    "stiffness_schedule",
    "write_cage",
    "CurveScheme",
    "CurveTable",
    "FaceRows",
    "PolygonMesh",
    "certified_smoothness",
    "curve_basis",
    "curve_scheme",
    "curve_table",
    "dense_curve_basis",
    "ev_face_table",
    "face_table",
    "mesh_face_rows",
    "refine",
    "regular_face_table",
    "SurfaceScheme",
    "surface_scheme",
    "sharp_features",
    "example_path",
]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'subdiv_jax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
