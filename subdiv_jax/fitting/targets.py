"""Reading fitting targets (any mesh or point cloud trimesh reads), writing polygon cages, perturbing them.

``load_target(path)`` gives target points and, for meshes, vertex normals
and the triangles. OBJ files with texture coordinates are read by trimesh
with vertices split along seams; the split copies are welded again (same
position), so every surface point is one target point. A file with
vertices and no faces (e.g. an OFF point set) is a point cloud, without
normals unless the file carries them.

``write_cage(path, vertices, faces, features=...)`` (or ``write_cage(path, cage)``)
writes OBJ, OFF, PLY or USD with the faces as given (quads and n-gons kept;
trimesh would triangulate them). OBJ keeps sharp features as ``t`` lines and
USD as the UsdGeomMesh attributes; OFF and PLY cannot store them, so writing
a cage with features there is a ValueError unless ``drop_features=True``.

``perturbed_cage(cage, scale, noise, seed)`` is the rough start of the demo,
the tests and the experiments: the cage scaled about a centre, plus seeded noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from jaxtyping import Float, Int

from subdiv_jax.rules.sharpness import NO_FEATURES, SharpFeatures
from subdiv_jax.topology.cage import USD_SUFFIXES, Cage
from subdiv_jax.topology.features import describe_features, has_features, obj_tag_lines

__all__ = ["NOISE_MODELS", "Target", "check_cage_path", "load_target", "perturbed_cage", "write_cage"]

CAGE_SUFFIXES = (".obj", ".off", ".ply", *USD_SUFFIXES)
NOISE_MODELS = ("gaussian", "uniform", "direction")


@dataclass(frozen=True)
class Target:
    """Target points, optional unit normals, and the mesh they came from (if any).

    Attributes:
        points: (N, 3) float64.
        normals: (N, 3) unit normals, or None for a point cloud without normals.
        vertices, triangles: the target mesh (None for a point cloud), for distance measures.
    """

    points: Float[np.ndarray, "N 3"]
    normals: Float[np.ndarray, "N 3"] | None
    vertices: Float[np.ndarray, "V 3"] | None = None
    triangles: Int[np.ndarray, "T 3"] | None = None


def load_target(path: str | Path, samples: int = 0, seed: int = 0) -> Target:
    """Read a target: the vertices of a mesh (welded) with their normals, or the points of a point cloud.

    Args:
        path: any file trimesh reads (OBJ, OFF, PLY, STL, ...); a scene is merged into one mesh.
        samples: for a mesh, this many extra points drawn uniformly on its area (with face normals).
        seed: the random seed of those samples.
    """
    import trimesh

    path = Path(path)
    if not path.exists():
        raise ValueError(f"no such file: {path}")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as error:  # trimesh raises many types for unreadable files
        raise ValueError(f"{path}: trimesh cannot read it ({error})") from error
    if isinstance(loaded, trimesh.Scene):
        geometry = list(loaded.geometry.values())
        if not geometry:
            raise ValueError(f"{path}: the file holds no geometry")
        meshes = [g for g in geometry if isinstance(g, trimesh.Trimesh)]
        loaded = trimesh.util.concatenate(meshes) if meshes else geometry[0]
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        normals = None
        if isinstance(loaded, trimesh.PointCloud) and "vertex_normals" in getattr(loaded, "metadata", {}):
            normals = np.asarray(loaded.metadata["vertex_normals"], dtype=np.float64)
        return Target(vertices, normals)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)  # weld the copies an OBJ's vt split off
    mesh.remove_unreferenced_vertices()
    points, normals = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.vertex_normals, np.float64)
    if samples > 0:
        extra, face = trimesh.sample.sample_surface(mesh, samples, seed=seed)
        points = np.concatenate([points, np.asarray(extra, np.float64)])
        normals = np.concatenate([normals, np.asarray(mesh.face_normals[face], np.float64)])
    good = np.linalg.norm(normals, axis=1) > 0
    return Target(points, normals if good.all() else None, np.asarray(mesh.vertices, np.float64),
                  np.asarray(mesh.faces, np.int64))


def check_cage_path(path: str | Path, features: SharpFeatures = NO_FEATURES, drop_features: bool = False) -> None:
    """Raise ValueError unless ``write_cage`` can write a cage with these features to ``path``.

    OBJ and USD hold every feature; OFF and PLY hold none, so features (anything but no creases,
    corners, holes and OBJ's default options) there need ``drop_features=True``.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in CAGE_SUFFIXES:
        raise ValueError(f"unsupported cage format {Path(path).suffix!r}; "
                         f"use {', '.join(CAGE_SUFFIXES)} (polygons kept)")
    if suffix in (".off", ".ply") and has_features(features) and not drop_features:
        raise ValueError(
            f"{path}: {suffix[1:].upper()} cannot store the cage's sharp features ({describe_features(features)}); "
            "write .obj or .usda to keep them, or drop them explicitly (drop_features=True, the CLI's --drop-features)"
        )


def write_cage(path: str | Path, vertices: Float[np.ndarray, "V 3"] | Cage,
               faces: Sequence[Sequence[int]] | None = None, *, features: SharpFeatures | None = None, scheme_hint: str | None = None,
               drop_features: bool = False) -> None:
    """Write a polygon mesh as OBJ, OFF, PLY or USD, faces exactly as given (counter-clockwise, 0-based in).

    Args:
        path: ``.obj`` (features as ``t`` lines, which ``load_cage`` reads back equal), ``.off``, ``.ply``
            (no features), or ``.usda``/``.usdc``/``.usd`` (UsdGeomMesh; needs ``subdiv-jax[usd]``;
            positions and sharpness are float32 there).
        vertices: (V, 3) positions, or a ``Cage`` (then faces, features and scheme hint default to its own).
        faces: the faces (any polygon sizes).
        features: sharp features to write (default: the cage's, or none).
        scheme_hint: for USD, the ``subdivisionScheme`` to author (default: the cage's hint, or none).
        drop_features: write no features; needed to write a cage with features to OFF or PLY.

    Raises:
        ValueError: an unsupported suffix, features OFF/PLY cannot store, or a sharpness the format
            cannot hold exactly (e.g. 1/3 as a decimal).
    """
    if isinstance(vertices, Cage):
        cage = vertices
        vertices, faces = cage.vertices, cage.faces if faces is None else faces
        features = cage.features if features is None else features
        scheme_hint = cage.scheme_hint if scheme_hint is None else scheme_hint
    if faces is None:
        raise ValueError("write_cage needs faces (or a Cage)")
    features = NO_FEATURES if features is None or drop_features else features
    check_cage_path(path, features)
    path = Path(path)
    vertices = np.asarray(vertices, dtype=np.float64)
    suffix = path.suffix.lower()
    if suffix in USD_SUFFIXES:
        from subdiv_jax.topology.usd import write_usd

        write_usd(path, vertices, faces, features, scheme_hint)
        return
    if suffix == ".obj":
        lines = ["# written by subdiv-jax fit"]
        lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in vertices]
        lines += ["f " + " ".join(str(v + 1) for v in face) for face in faces]
        lines += obj_tag_lines(features)
    elif suffix == ".off":
        lines = ["OFF", f"{len(vertices)} {len(faces)} 0"]
        lines += [f"{x:.17g} {y:.17g} {z:.17g}" for x, y, z in vertices]
        lines += [f"{len(face)} " + " ".join(str(v) for v in face) for face in faces]
    else:
        from plyfile import PlyData, PlyElement

        vertex = np.array([tuple(v) for v in vertices], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
        face = np.empty(len(faces), dtype=[("vertex_indices", "O")])
        face["vertex_indices"] = [np.asarray(f, dtype=np.int32) for f in faces]
        PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")]).write(str(path))
        return
    path.write_text("\n".join(lines) + "\n")


def perturbed_cage(cage: Cage, scale: float | Sequence[float] = 1.0, noise: float = 0.0, seed: int = 0, *,
                   diagonal: float | None = None, centre: float | Sequence[float] | None = None,
                   model: str = "gaussian") -> Cage:
    """A perturbed copy of a cage (a fit's rough start): ``c + (P - c) s + E``, features and mesh kept.

    Args:
        cage: the cage whose vertices P are moved.
        scale: s, one factor or one per axis.
        noise: the noise's amplitude a as a fraction of ``diagonal``.
        seed: the seed of ``numpy.random.default_rng`` that draws E.
        diagonal: the length the amplitude is a fraction of (default: the cage's bounding-box diagonal;
            a fit's target's, say).
        centre: c (default: the cage's bounding-box centre; ``0``: the origin).
        model: E per vertex: ``"gaussian"``, every coordinate N(0, a^2); ``"uniform"``, every coordinate
            uniform in [-a, a]; ``"direction"``, length a along a uniformly random direction.
    """
    if model not in NOISE_MODELS:
        raise ValueError(f"unknown noise model {model!r}; choose one of {NOISE_MODELS}")
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise must be a finite fraction >= 0, got {noise!r}")
    vertices = cage.vertices
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    amplitude = noise * (float(np.linalg.norm(high - low)) if diagonal is None else diagonal)
    rng = np.random.default_rng(seed)
    if model == "gaussian":
        offsets = rng.normal(scale=amplitude, size=vertices.shape)
    elif model == "uniform":
        offsets = rng.uniform(-amplitude, amplitude, size=vertices.shape)
    else:
        direction = rng.normal(size=vertices.shape)
        offsets = amplitude * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    scale = np.asarray(scale, dtype=np.float64)
    if np.all(scale == 1):  # unscaled: the vertices as they are (about a centre they would round)
        moved = vertices + offsets
    else:
        c = (low + high) / 2 if centre is None else np.asarray(centre, dtype=np.float64)
        moved = c + (vertices - c) * scale + offsets
    return Cage(moved, cage.mesh, cage.features, cage.scheme_hint)
