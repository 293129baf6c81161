"""Other ways XLA:CPU could evaluate regular tensor-product patches, timed against the one Surface uses.

    python experiments/bench_formulations.py [--n 16] [--faces 11712]

Catmull-Clark's regular patch is a tensor product, so its (n-1)^2 interior
samples can be formed in two passes of 4 control points each (4x fewer
multiply-adds than the 16-point product Surface uses). This script times, on
B-spline weights and random near-planar control points of the benchmark's size (positions + unit
normals, float32, jitted, median of 9 after compilation):

* ``dense``: the 16-point product shared by all faces, ``einsum("ksm,fmd->ksfd")``,
  then the normals; what Surface does, here without its blocks.
* ``separable, xyz minor``: the two passes, arrays laid out (..., faces, 3).
* ``separable, faces minor``: the two passes as broadcast multiply-adds on
  (3, ..., faces) arrays, so that XLA fuses them with the normals and
  vectorises over faces; with and without the transpose back to (points, 3).
* ``separable, dots``: the two passes as einsums.

Peer in the same run: ``Surface.points_and_normals`` on the benchmark's
11712-quad cage (all samples, edges and EVs included; blocks in cache); the
default ``--faces`` is that cage's face count, so that the sizes match.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_surface import SHARED, _median, _refined  # noqa: E402

from subdiv_jax.evaluation.surface import Surface  # noqa: E402
from subdiv_jax.topology.cage import load_cage  # noqa: E402


def _normals(du, dv, axis):
    """Unit ``du x dv`` with the xyz components along ``axis`` (0 or -1)."""
    take = (lambda a, k: a[k]) if axis == 0 else (lambda a, k: a[..., k])
    nx = take(du, 1) * take(dv, 2) - take(du, 2) * take(dv, 1)
    ny = take(du, 2) * take(dv, 0) - take(du, 0) * take(dv, 2)
    nz = take(du, 0) * take(dv, 1) - take(du, 1) * take(dv, 0)
    r = jax.lax.rsqrt(nx * nx + ny * ny + nz * nz)
    return jnp.stack([nx * r, ny * r, nz * r], axis=axis)


def formulations(curve: jax.Array, faces: int):
    """``curve``: (2, m, 4) cubic weights and derivatives at the m interior parameters."""
    m = curve.shape[1]
    tensor = jnp.stack([
        jnp.einsum("ia,jb->ijab", curve[0], curve[0]).reshape(m * m, 16),
        jnp.einsum("ia,jb->ijab", curve[1], curve[0]).reshape(m * m, 16),
        jnp.einsum("ia,jb->ijab", curve[0], curve[1]).reshape(m * m, 16),
    ])

    def dense(P):  # P: (F, 4, 4, 3)
        out = jnp.einsum("ksm,fmd->ksfd", tensor, P.reshape(faces, 16, 3))
        return out[0], _normals(out[1], out[2], -1)

    def separable_xyz_minor(P):
        T = jnp.einsum("kia,fabd->kibfd", curve, P)  # (2, m, 4, F, 3)

        def second(t, w):
            return sum(t[:, None, b] * w[None, :, b, None, None] for b in range(4))

        return second(T[0], curve[0]), _normals(second(T[1], curve[0]), second(T[0], curve[1]), -1)

    def separable_faces_minor(PT):  # PT: (3, 4, 4, F)
        T = [sum(curve[k][None, :, a, None, None] * PT[:, None, a] for a in range(4)) for k in range(2)]  # (3, m, 4, F)

        def second(t, w):
            return sum(t[:, :, None, b] * w[None, None, :, b, None] for b in range(4))  # (3, m, m, F)

        return second(T[0], curve[0]), _normals(second(T[1], curve[0]), second(T[0], curve[1]), 0)

    def separable_faces_minor_transposed(PT):
        points, normals = separable_faces_minor(PT)
        return points.transpose(1, 2, 3, 0), normals.transpose(1, 2, 3, 0)

    def separable_dots(P):
        T = jnp.einsum("kia,fabd->kfibd", curve, P)
        points = jnp.einsum("fibd,jb->ijfd", T[0], curve[0])
        du, dv = jnp.einsum("fibd,jb->ijfd", T[1], curve[0]), jnp.einsum("fibd,jb->ijfd", T[0], curve[1])
        return points, _normals(du, dv, -1)

    return {
        "dense (Surface's product, unblocked)": (dense, False),
        "separable, xyz minor": (separable_xyz_minor, False),
        "separable, faces minor, no transpose": (separable_faces_minor, True),
        "separable, faces minor, transposed back": (separable_faces_minor_transposed, True),
        "separable, dots": (separable_dots, False),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=16)
    parser.add_argument("--faces", type=int, default=11712)
    args = parser.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} logical cores, jax {jax.__version__} {jax.default_backend()}")
    rng = np.random.default_rng(0)
    m, faces = args.n - 1, args.faces
    # Uniform cubic B-spline weights and derivatives at t = i/n (any weights would time the same).
    t = np.arange(1, args.n)[:, None] / args.n
    weights = np.hstack([(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3]) / 6
    slopes = np.hstack([-3 * (1 - t) ** 2, 9 * t**2 - 12 * t, -9 * t**2 + 6 * t + 3, 3 * t**2]) / 6
    curve = jnp.asarray(np.stack([weights, slopes]), jnp.float32)
    # Near-planar patches (a grid plus noise), so that du x dv stays away from 0 and the normals compare.
    grid = np.stack([*np.meshgrid(np.arange(4.0), np.arange(4.0), indexing="ij"), np.zeros((4, 4))], axis=-1)
    P = jnp.asarray(grid + 0.1 * rng.standard_normal((faces, 4, 4, 3)), jnp.float32)
    PT = jnp.asarray(np.asarray(P).transpose(3, 1, 2, 0))
    interior_triangles = 2 * m * m * faces
    times = {}
    print(f"{'formulation':>42} {'ms':>8} {'M tri/s':>8} {'vs dense':>8}")
    reference = None
    for name, (function, faces_minor) in formulations(curve, faces).items():
        run = jax.jit(function)
        # Every variant orders the points (i, j, face) with s = i m + j: compare them row by row.
        outputs = [np.asarray(x) for x in run(PT if faces_minor else P)]
        outputs = [x.reshape(3, -1).T if faces_minor and x.shape[-1] == faces else x.reshape(-1, 3) for x in outputs]
        if reference is None:
            reference = outputs
        for got, want in zip(outputs, reference):  # points, then normals; equal up to float32 rounding
            assert np.allclose(got, want, atol=1e-3 * np.abs(want).max()), name
        times[name] = _median(run, PT if faces_minor else P, repeats=9)
        dense = times[next(iter(times))]
        print(f"{name:>42} {times[name] * 1e3:8.1f} {interior_triangles / times[name] / 1e6:8.1f} {dense / times[name]:8.2f}")
    cage = _refined(load_cage(SHARED / "cages" / "spot_control_mesh.obj"), "bilinear", 3)
    surface = Surface(cage, "catmull-clark", args.n, progress=True)
    control = jnp.asarray(cage.vertices, jnp.float32)
    seconds = _median(jax.jit(surface.points_and_normals), control, repeats=9)
    triangles = len(surface.triangles)
    print(f"{'peer: Surface.points_and_normals, cage':>42} {seconds * 1e3:8.1f} {triangles / seconds / 1e6:8.1f} "
          f"{'-':>8}  ({len(cage.mesh.faces)} faces, all {triangles} triangles)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
