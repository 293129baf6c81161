"""Correspondences between a limit surface's exact samples and target points, and mesh distances.

Plain NumPy arrays in and out (libigl style). Nearest neighbours come from
``scipy.spatial.cKDTree``:

* target -> surface: for every target point ``t_j`` the index ``s(j)`` of
  the nearest exact limit sample ``x_s(j)``;
* surface -> target: for every limit sample ``x_i`` the index ``t(i)`` of
  the nearest target point.

Using one direction alone lets the surface shrink (surface -> target: every
sample finds *some* target point, parts of the target may stay uncovered) or
fold (target -> surface: samples no target point chooses are free), so the
fit uses both by default.

Open targets (boundary rejection, as in Turk and Levoy's zippering): a
sample whose nearest target point lies on the target's boundary is left
out. Such a sample lies past the target's rim; kept, it would drag the
surface's boundary onto the rim and bunch it there. Target points are never
left out: each lies on the target, so its pull cannot drag the surface
past the target's boundary. (Leaving out target points whose nearest sample
is on the surface's boundary, the mirror rule, let the open Spot fit retract
its boundary step by step: once the rim recedes, the target points it
uncovers pair with the rim and are dropped, so nothing pulls it back.)
Where the two rims disagree, rim meets rim (:func:`past_rim`): a target
point past the surface's rim lies where the surface is too short, and a
point of the surface's rim past the target's rim where it is too long; both
pull point-to-point (:mod:`subdiv_jax.fitting.energy`, ``rim_weight``). Only
the surface's rim is pulled back, not the strip behind it, which follows.

``point_mesh_distance`` gives the exact distance from points to a triangle
mesh (closest point on triangles, candidates from a KD-tree of triangle
centroids); it is the measure behind the reported RMS and Hausdorff figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import Bool, Float, Int
from scipy.spatial import cKDTree

__all__ = ["Correspondences", "boundary_edges", "boundary_points", "folded_fraction", "nearest_correspondences", "past_rim",
           "point_mesh_distance", "rim_conormals"]

DIRECTIONS = ("target-to-surface", "surface-to-target")


@dataclass(frozen=True)
class Correspondences:
    """Index pairs for both directions (either may be None when unused).

    Attributes:
        surface_of_target: (N_t,) for each target point, its nearest surface point.
        target_of_surface: (N_s,) for each surface point, its nearest target point.
        target_distance: (N_t,) the distances |t_j - x_s(j)|.
        surface_distance: (N_s,) the distances |x_i - t_t(i)|.
        surface_kept: (N_s,) False where the pair is left out (its target point is on the target's boundary).
    """

    surface_of_target: Int[np.ndarray, " targets"] | None
    target_of_surface: Int[np.ndarray, " points"] | None
    target_distance: Float[np.ndarray, " targets"] | None
    surface_distance: Float[np.ndarray, " points"] | None
    surface_kept: Bool[np.ndarray, " points"] | None = None

    def only(self, directions: tuple[str, ...]) -> "Correspondences":
        """These pairs with the directions not in ``directions`` left out (None)."""
        keep_t, keep_s = (DIRECTIONS[0] in directions), (DIRECTIONS[1] in directions)
        return Correspondences(self.surface_of_target if keep_t else None, self.target_of_surface if keep_s else None,
                               self.target_distance if keep_t else None, self.surface_distance if keep_s else None,
                               self.surface_kept if keep_s else None)


def boundary_edges(triangles: Int[np.ndarray, "T 3"]) -> Int[np.ndarray, "E 2"]:
    """The edges of exactly one triangle, each directed as in its triangle (its outside on its right when
    the triangle is counter-clockwise)."""
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    directed = triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    _, index, uses = np.unique(np.sort(directed, axis=1), axis=0, return_index=True, return_counts=True)
    return directed[np.sort(index[uses == 1])]


def boundary_points(edges: Int[np.ndarray, "E 2"], count: int) -> Bool[np.ndarray, " count"]:
    """Which of ``count`` points are ends of the boundary edges ``edges`` (:func:`boundary_edges` of the
    triangles, found once and shared with :func:`rim_conormals`)."""
    edges = np.asarray(edges, dtype=np.int64)
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"edges must be (E, 2) (boundary_edges of the triangles), got shape {edges.shape}")
    out = np.zeros(count, dtype=bool)
    out[edges.ravel()] = True
    return out


def rim_conormals(
    points: Float[np.ndarray, "points 3"], normals: Float[np.ndarray, "points 3"], edges: Int[np.ndarray, "E 2"],
) -> Float[np.ndarray, "points 3"]:
    """Outward conormals at the boundary points of a triangulated surface, zero elsewhere.

    At a point b: the sum of ``d x n_b`` over the boundary edges at b (``edges``, from
    :func:`boundary_edges`: they depend on the topology alone, so a fit finds them once),
    ``d`` the edge's direction in its (counter-clockwise) triangle, whose outside lies on its right.
    """
    points, normals = np.asarray(points, dtype=np.float64), np.asarray(normals, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    outward = np.zeros_like(points)
    direction = points[edges[:, 1]] - points[edges[:, 0]]
    for end in (0, 1):
        np.add.at(outward, edges[:, end], np.cross(direction, normals[edges[:, end]]))
    return outward


def past_rim(
    queries: Float[np.ndarray, "n 3"], nearest: Int[np.ndarray, " n"], anchors: Float[np.ndarray, "m 3"],
    outward: Float[np.ndarray, "m 3"],
) -> Bool[np.ndarray, " n"]:
    """Which queries lie past a rim: their nearest anchor ``a`` is on it and ``(q - a) . o_a > 0``
    (``outward`` from :func:`rim_conormals`, zero off the rim)."""
    nearest = np.asarray(nearest)
    return np.einsum("ij,ij->i", np.asarray(queries) - np.asarray(anchors)[nearest], np.asarray(outward)[nearest]) > 0


def nearest_correspondences(
    surface_points: Float[np.ndarray, "points 3"],
    target: Float[np.ndarray, "targets 3"],
    directions: tuple[str, ...] = DIRECTIONS,
    target_tree: cKDTree | None = None,
    workers: int = 1,
    target_boundary: Bool[np.ndarray, " targets"] | None = None,
) -> Correspondences:
    """Nearest exact samples for target points and nearest target points for samples.

    Args:
        surface_points: (N_s, 3) the current global limit points.
        target: (N_t, 3) the target points.
        directions: any of ``"target-to-surface"``, ``"surface-to-target"``.
        target_tree: a ``cKDTree(target)`` to reuse (the target does not move).
        workers: threads for the queries (``-1``: all cores).
        target_boundary: optional mask of the target points on the target's boundary
            (:func:`boundary_points` of its triangles): samples paired with them are left out.
    """
    unknown = set(directions) - set(DIRECTIONS)
    if unknown or not directions:
        raise ValueError(f"directions must be a non-empty subset of {DIRECTIONS}, got {directions}")
    surface_points = np.asarray(surface_points, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    s_of_t = t_of_s = d_t = d_s = kept_s = None
    if "target-to-surface" in directions:
        d_t, s_of_t = cKDTree(surface_points).query(target, workers=workers)
    if "surface-to-target" in directions:
        tree = target_tree if target_tree is not None else cKDTree(target)
        d_s, t_of_s = tree.query(surface_points, workers=workers)
        if target_boundary is not None and target_boundary.any():
            kept_s = ~np.asarray(target_boundary, dtype=bool)[t_of_s]
    return Correspondences(s_of_t, t_of_s, d_t, d_s, kept_s)


def folded_fraction(
    surface_normals: Float[np.ndarray, "points 3"], target_normals: Float[np.ndarray, "targets 3"],
    pairs: Correspondences,
) -> float:
    """The fraction of nearest pairs, both directions pooled, whose normals oppose: ``n_i . m_t(i) < 0``
    for samples ``x_i`` and their nearest target points, ``m_j . n_s(j) < 0`` for target points and theirs.

    ``pairs``: :func:`nearest_correspondences` in both directions (the caller's, not queried again).
    Zero for a surface on its target; where the surface folds over (or its patches face away from the
    target), whole regions pair against the target's orientation.
    """
    if pairs.surface_of_target is None or pairs.target_of_surface is None:
        raise ValueError("folded_fraction pools both directions: pairs must hold both (nearest_correspondences' default)")
    normals, target_normals = np.asarray(surface_normals, np.float64), np.asarray(target_normals, np.float64)
    opposed = np.concatenate([np.einsum("ij,ij->i", normals, target_normals[pairs.target_of_surface]) < 0,
                              np.einsum("ij,ij->i", target_normals, normals[pairs.surface_of_target]) < 0])
    return float(opposed.mean())


def _closest_on_triangles(p, a, b, c):
    """Closest points to p on triangles (a, b, c), row by row (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom  # interior
        # Ericson's regions are tested in order a, b, ab, c, ac, bc, inside; assigning in reverse, the first wins.
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    out = a + ab * v[:, None] + ac * w[:, None]
    edge_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out[edge_bc] = (b + (c - b) * t_bc[:, None])[edge_bc]
    edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out[edge_ac] = (a + ac * t_ac[:, None])[edge_ac]
    corner_c = (d6 >= 0) & (d5 <= d6)
    out[corner_c] = c[corner_c]
    edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out[edge_ab] = (a + ab * t_ab[:, None])[edge_ab]
    corner_b = (d3 >= 0) & (d4 <= d3)
    out[corner_b] = b[corner_b]
    corner_a = (d1 <= 0) & (d2 <= 0)
    out[corner_a] = a[corner_a]
    return out


def point_mesh_distance(
    points: Float[np.ndarray, "n 3"],
    vertices: Float[np.ndarray, "V 3"],
    triangles: Int[np.ndarray, "T 3"],
    candidates: int = 16,
) -> Float[np.ndarray, " n"]:
    """Distance from each point to a triangle mesh: ``min_T |p - closest(p, T)|``.

    Candidate triangles are the ``candidates`` nearest by centroid; the true
    nearest triangle is among them unless triangles are very uneven in size
    (the result is then an upper bound, never an underestimate of accuracy).
    """
    points = np.asarray(points, dtype=np.float64)
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles)
    corners = vertices[triangles]  # (T, 3, 3)
    k = min(candidates, len(triangles))
    _, nearest = cKDTree(corners.mean(axis=1)).query(points, k=k)
    nearest = nearest.reshape(len(points), k)
    best = np.full(len(points), np.inf)
    for column in range(k):
        tri = corners[nearest[:, column]]
        closest = _closest_on_triangles(points, tri[:, 0], tri[:, 1], tri[:, 2])
        best = np.minimum(best, np.linalg.norm(points - closest, axis=1))
    return best
