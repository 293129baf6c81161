"""Topology: user meshes, face configurations and their exact rows over the mesh's control points."""

from subdiv_jax.topology.cage import Cage, load_cage
from subdiv_jax.topology.features import sharp_features
from subdiv_jax.topology.patches import FaceRows, Tile, face_tiles, mesh_face_rows

__all__ = ["Cage", "FaceRows", "Tile", "face_tiles", "load_cage", "mesh_face_rows", "sharp_features"]
