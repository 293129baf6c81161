"""Tessellation: per-face sample counts (tolerance, screen space, explicit) for adaptive surfaces; OBJ output."""

from subdiv_jax.tessellation.adaptive import Camera, adaptive_levels, screen_levels, tolerance_levels
from subdiv_jax.tessellation.error import interpolation_error
from subdiv_jax.tessellation.obj import write_obj, write_surface_obj

__all__ = ["Camera", "adaptive_levels", "interpolation_error", "screen_levels", "tolerance_levels", "write_obj",
           "write_surface_obj"]
