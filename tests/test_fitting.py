"""Fitting cages to targets: recovery of a known cage, gradients and Jacobians, bad input, I/O."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import SHARED

CAGES = SHARED / "data" / "cages"
TARGETS = SHARED / "data" / "targets"


@pytest.fixture(scope="module")
def torus():
    """The 5x5 quad torus under Catmull-Clark at n = 2 (no EVs; built once, float tables both dtypes)."""
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(CAGES / "torus_quad_cgal.off")
    return cage, Surface(cage, "catmull-clark", 2, progress=False)


@pytest.fixture(scope="module")
def pyramid():
    """A small cage with extraordinary vertices and non-quads (4 triangles, 1 quad)."""
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.topology.cage import load_cage

    cage = load_cage(SHARED / "data" / "opensubdiv" / "shapes" / "catmark_pyramid.obj")
    return cage, Surface(cage, "catmull-clark", 2, progress=False)


def _assembled_points_matrix(surface) -> np.ndarray:
    """A (points, V) with points = A @ P, scattered from the layout's group tables (independent of the einsums)."""
    layout = surface.layout
    extension = layout.extension()
    rows = []
    for group in layout.groups:
        values = np.asarray(group.values, np.float64)
        for f, s in zip(*group.output_rows()):  # rows kept, in output order
            row = np.zeros(extension.shape[0])
            np.add.at(row, group.gather[f], (values if group.shared else values[group.bank_index[f]])[s])
            rows.append(row)
    return np.array(rows) @ extension


def _args(surface, control, target, target_normals=None, reference=None, stiffness=0.0):
    import jax.numpy as jnp

    from subdiv_jax.fitting import FitArgs, nearest_correspondences

    points = np.asarray(surface.points(control))
    corr = nearest_correspondences(points, target)
    normals = np.asarray(surface.normals(control))
    return FitArgs(
        target=jnp.asarray(target), target_normals=jnp.asarray(target_normals if target_normals is not None else 0 * target),
        has_target_normals=jnp.asarray(target_normals is not None),
        surface_of_target=jnp.asarray(corr.surface_of_target), target_of_surface=jnp.asarray(corr.target_of_surface),
        normals=jnp.asarray(normals), reference=jnp.asarray(control if reference is None else reference),
        scale=jnp.asarray(float(np.linalg.norm(np.ptp(target, axis=0)))), stiffness=jnp.asarray(stiffness),
    )


def test_recovers_a_known_cage_exactly(x64, torus):
    """Samples of a cage's limit surface as the target; a perturbed cage converges back to it."""
    from subdiv_jax.fitting import fit, perturbed_cage

    cage, surface = torus
    truth = cage.vertices
    target = np.asarray(surface.points(truth))
    normals = np.asarray(surface.normals(truth))
    diagonal = np.linalg.norm(np.ptp(target, axis=0))
    start = perturbed_cage(cage, noise=0.01, seed=1, diagonal=diagonal)
    result = fit(start, "catmull-clark", target, normals, surfaces={2: surface}, solver="gauss-newton",
                 iterations=20, tol=0.0, progress=False)
    assert np.abs(result.control - truth).max() < 1e-6 * diagonal
    assert result.report.max_percent < 1e-5 and result.report.history[0].rms_percent > 0.1
    # Noise of 1%: the first correspondences show no folds, so the default stiffness="auto" does not anneal.
    assert result.report.folded is not None and result.report.folded < 1e-3 and not result.report.annealed
    assert all(r.stiffness == 0 for r in result.report.history) and result.report.weights["stiffness"] == []
    assert result.report.final.result in ("iteration limit", "converged", "best iterate")


def test_annealed_stiffness_untangles_a_heavily_perturbed_cage(x64, torus):
    """Noise of 10% of the diagonal: plain ICP ends in a tangle; the annealed membrane term recovers the cage.

    The default stiffness="auto" sees the folds in the first correspondences and anneals; an explicit
    schedule (``()`` included) is used as given, without the fold test. The annealing iterations carry
    their weight in the history and are not taken as the best iterate.
    """
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.fitting import FOLD_THRESHOLD, fit, perturbed_cage, stiffness_schedule

    cage, surface = torus
    truth = cage.vertices
    target, normals = np.asarray(surface.points(truth)), np.asarray(surface.normals(truth))
    diagonal = np.linalg.norm(np.ptp(target, axis=0))
    schedule = stiffness_schedule()
    assert schedule == [0.5**k for k in range(12)]
    for seed in (1, 2):
        start = perturbed_cage(cage, noise=0.1, seed=seed, diagonal=diagonal)
        plain = fit(start, "catmull-clark", target, normals, surfaces={2: surface}, iterations=30, progress=False,
                    stiffness=())
        annealed = fit(start, "catmull-clark", target, normals, surfaces={2: surface}, iterations=30, progress=False)
        assert np.abs(plain.control - truth).max() > 0.05 * diagonal and plain.report.max_percent > 1
        assert plain.report.folded is None and not plain.report.annealed
        assert all(r.stiffness == 0 for r in plain.report.history) and "not annealed" in plain.report.summary()
        assert np.abs(annealed.control - truth).max() < 1e-6 * diagonal
        assert annealed.report.annealed and annealed.report.folded > FOLD_THRESHOLD
        assert f"annealed, {100 * annealed.report.folded:.2f}% of the first pairs folded" in annealed.report.summary()
        history = annealed.report.history
        assert [r.stiffness for r in history[: len(schedule)]] == schedule
        assert all(r.stiffness == 0 for r in history[len(schedule):]) and len(history) > len(schedule)
        assert annealed.report.weights["stiffness"] == schedule
    # Above the measured fraction the trigger stays off.
    held = fit(start, "catmull-clark", target, normals, surfaces={2: surface}, iterations=2, progress=False,
               fold_threshold=annealed.report.folded)
    assert held.report.folded == annealed.report.folded and not held.report.annealed
    # Two levels: the schedule runs on the first only.
    coarse = Surface(cage, "catmull-clark", 1, progress=False)
    two = fit(start, "catmull-clark", target, normals, levels=(1, 2), surfaces={1: coarse, 2: surface}, iterations=20,
              progress=False, stiffness=stiffness_schedule(steps=4))
    assert [r.stiffness for r in two.report.history if r.level == 1][:4] == stiffness_schedule(steps=4)
    assert all(r.stiffness == 0 for r in two.report.history if r.level == 2)
    assert two.report.folded is None and two.report.annealed and two.report.weights["stiffness"] == stiffness_schedule(steps=4)
    for bad, message in (([1.0, -1.0], "finite and >= 0"), (1.0, "sequence of weights"), ("on", "'auto' or a sequence"),
                         (stiffness_schedule(steps=20), "shorter than iterations")):
        with pytest.raises(ValueError, match=message):
            fit(start, "catmull-clark", target, surfaces={2: surface}, stiffness=bad, iterations=20, progress=False)
    with pytest.raises(ValueError, match="fold_threshold"):
        fit(start, "catmull-clark", target, surfaces={2: surface}, fold_threshold=2.0, progress=False)
    with pytest.raises(ValueError, match="factor"):
        stiffness_schedule(factor=1.5)


@pytest.mark.parametrize("solver", ["levenberg-marquardt", "bfgs"])
def test_fixed_correspondences_are_a_linear_problem(x64, torus, solver):
    """Known correspondences (the true samples): one inner solve recovers the cage from far away."""
    import jax.numpy as jnp

    from subdiv_jax.fitting import EnergyWeights, FitEnergy
    from subdiv_jax.fitting.solve import _inner, _solver

    cage, surface = torus
    truth = jnp.asarray(cage.vertices)
    target = np.asarray(surface.points(truth))
    args = _args(surface, truth, target)  # correspondences of the truth: i <-> i
    assert np.array_equal(np.asarray(args.surface_of_target), np.arange(len(target)))
    energy = FitEnergy(surface, EnergyWeights(smoothness=0.0))
    start = truth + 0.3 * jnp.sin(7.0 * truth[:, ::-1])
    control, solution = _inner(energy, _solver(solver, 1e-12, 1e-14, "cg"), start, args, 200)  # unpreconditioned
    assert np.abs(np.asarray(control) - np.asarray(truth)).max() < 1e-6


def test_huber_resists_outliers_and_one_direction_works(x64, torus):
    """5% of the target replaced by far outliers: Huber's fit stays close, least squares is pulled away."""
    from subdiv_jax.fitting import fit
    from subdiv_jax.topology.cage import Cage

    cage, surface = torus
    truth = cage.vertices
    target = np.asarray(surface.points(truth)).copy()
    diagonal = np.linalg.norm(np.ptp(target, axis=0))
    rng = np.random.default_rng(5)
    # Drawn from the points sorted by position: the same outliers whatever the layout's point numbering.
    by_position = np.lexsort(target.T[::-1])
    outliers = by_position[rng.choice(len(target), size=len(target) // 20, replace=False)]
    target[outliers] += rng.normal(scale=0.2 * diagonal, size=(len(outliers), 3))
    start = Cage(truth + rng.normal(scale=0.005 * diagonal, size=truth.shape), cage.mesh)
    errors = {}
    for delta in (None, 0.002):
        result = fit(start, "catmull-clark", target, surfaces={2: surface}, huber=delta, iterations=15,
                     directions=("target-to-surface",), progress=False)
        errors[delta] = np.abs(result.control - truth).max() / diagonal
        assert result.report.weights["directions"] == ["target-to-surface"]
    assert errors[0.002] < 0.1 * errors[None] and errors[0.002] < 0.02


def test_energy_gradients(x64, pyramid):
    """jax.test_util.check_grads on the energy, normals differentiated, Huber, smoothness and stiffness on."""
    import jax
    import jax.numpy as jnp
    from jax.test_util import check_grads

    from subdiv_jax.fitting import EnergyWeights, FitEnergy

    cage, surface = pyramid
    rng = np.random.default_rng(2)
    truth = jnp.asarray(cage.vertices)
    target = np.asarray(surface.points(truth)) + rng.normal(scale=0.05, size=(surface.layout.num_points, 3))
    control = truth + 0.1 * jnp.asarray(rng.normal(size=truth.shape))
    args = _args(surface, control, target, target_normals=rng.normal(size=target.shape), reference=truth, stiffness=0.3)
    weights = EnergyWeights(point_weight=0.3, plane_weight=1.0, smoothness=0.5, huber=0.02, stiffness=True)
    energy = FitEnergy(surface, weights, differentiate_normals=True, faces=cage.faces)
    residual = energy.residuals(control, args)
    assert set(residual) == {"target_to_surface_point", "target_to_surface_plane", "surface_to_target_point",
                             "surface_to_target_plane", "smoothness", "stiffness"}
    value = jax.jit(lambda p: energy.value(p, args))
    check_grads(value, (control,), order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)


def test_residual_jacobian_is_the_assembled_matrix(x64, pyramid):
    """Point-to-point, smoothness and stiffness residuals are affine: their Jacobians are kron(A, I_3), kron(L, I_3)."""
    import jax
    import jax.numpy as jnp

    from subdiv_jax.fitting import EnergyWeights, FitEnergy

    cage, surface = pyramid
    V = surface.layout.num_vertices
    control = jnp.asarray(cage.vertices)
    rng = np.random.default_rng(3)
    target = np.asarray(surface.points(control)) + rng.normal(scale=0.1, size=(surface.layout.num_points, 3))
    alpha, lam, mu = 0.4, 0.7, 0.25
    args = _args(surface, control, target, stiffness=mu)
    energy = FitEnergy(surface, EnergyWeights(point_weight=alpha, plane_weight=0.0, smoothness=lam, stiffness=True),
                       faces=cage.faces)
    jacobian = jax.jacfwd(energy.residuals)(control, args)

    A = _assembled_points_matrix(surface)
    assert np.abs(A @ cage.vertices - np.asarray(surface.points(control))).max() < 1e-12
    scale = float(args.scale)
    n_t, n_s = len(target), len(A)
    rows = {
        "target_to_surface_point": np.sqrt(alpha / n_t) / scale * A[np.asarray(args.surface_of_target)],
        "surface_to_target_point": np.sqrt(alpha / n_s) / scale * A,
    }
    L = np.eye(V)
    for face in cage.faces:
        for k in range(len(face)):
            L[face[k], face[(k + 1) % len(face)]] = L[face[(k + 1) % len(face)], face[k]] = 1  # mark edges
    neighbours = (L - np.eye(V)) > 0
    L = np.eye(V) - neighbours / neighbours.sum(axis=1, keepdims=True)
    rows["smoothness"] = np.sqrt(lam / V) / scale * L
    rows["stiffness"] = np.sqrt(mu / V) / scale * L
    assert set(jacobian) == set(rows)
    for name, matrix in rows.items():
        expected = np.einsum("ij,kl->ikjl", matrix, np.eye(3))  # d r[i, k] / d P[j, l]
        assert np.abs(np.asarray(jacobian[name]) - expected).max() < 1e-12, name


def test_gauss_newton_matrix_is_jt_j(x64, pyramid):
    """The sparse-assembled preconditioner H equals J^T J of the solver-unit residuals (frozen normals, no Huber),
    rows of target points past an open surface's rim included."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from subdiv_jax.fitting import EnergyWeights, FitEnergy
    from subdiv_jax.fitting.solve import _gauss_newton_matrix, _points_matrix, _Scaled

    cage, surface = pyramid
    control = jnp.asarray(cage.vertices)
    rng = np.random.default_rng(6)
    target = np.asarray(surface.points(control)) + rng.normal(scale=0.1, size=(surface.layout.num_points, 3))
    target_past = jnp.asarray((rng.random(len(target)) < 0.3).astype(float))
    surface_past = jnp.asarray((rng.random(surface.layout.num_points) < 0.3).astype(float))
    for target_normals, smoothness, rims in ((None, 0.2, (None, None)), (rng.normal(size=target.shape), 0.2,
                                             (target_past, None)), (None, 0.0, (target_past, surface_past))):
        args = _args(surface, control, target, target_normals=target_normals, stiffness=0.6)
        args = eqx.tree_at(lambda a: (a.target_past_rim, a.surface_past_rim), args, rims, is_leaf=lambda x: x is None)
        energy = FitEnergy(surface, EnergyWeights(point_weight=0.3, plane_weight=0.8, smoothness=smoothness,
                                                  stiffness=True, rim_weight=1.7), faces=cage.faces)
        H = _gauss_newton_matrix(energy, _points_matrix(surface), args)
        y = control / args.scale
        jacobian = jax.jacfwd(_Scaled(energy).residuals)(y, (args, None))
        J = np.concatenate([np.asarray(j).reshape(-1, y.size) for j in jax.tree_util.tree_leaves(jacobian)])
        assert np.abs(H - J.T @ J).max() < 1e-9 * np.abs(H).max()


def test_perturbed_cage_scales_about_its_centre_and_draws_seeded_noise_of_each_model():
    """Without noise: the bounding box keeps its centre and scales per axis (or about the origin); with it, the
    same seed gives the same cage, another seed another; each model's offsets have its size; bad input refused."""
    from subdiv_jax.data import example_path
    from subdiv_jax.fitting import NOISE_MODELS, perturbed_cage
    from subdiv_jax.topology.cage import load_cage

    spot = load_cage(example_path("spot"))
    box = lambda v: (v.min(axis=0), v.max(axis=0))  # noqa: E731
    low, high = box(spot.vertices)
    scale = np.array([1.1, 0.9, 1.05])
    scaled_low, scaled_high = box(perturbed_cage(spot, scale).vertices)
    np.testing.assert_allclose((scaled_low + scaled_high) / 2, (low + high) / 2, atol=1e-12)
    np.testing.assert_allclose((scaled_high - scaled_low) / (high - low), scale)
    np.testing.assert_allclose(perturbed_cage(spot, 2.0, centre=0).vertices, 2 * spot.vertices, rtol=1e-15)
    assert perturbed_cage(spot).mesh is spot.mesh and np.array_equal(perturbed_cage(spot).vertices, spot.vertices)
    diagonal = float(np.linalg.norm(high - low))
    for model in NOISE_MODELS:
        moved = perturbed_cage(spot, noise=0.01, seed=3, model=model).vertices
        np.testing.assert_array_equal(moved, perturbed_cage(spot, noise=0.01, seed=3, model=model).vertices)
        assert not np.array_equal(moved, perturbed_cage(spot, noise=0.01, seed=4, model=model).vertices)
        offsets = (moved - spot.vertices) / (0.01 * diagonal)
        if model == "direction":
            np.testing.assert_allclose(np.linalg.norm(offsets, axis=1), 1, rtol=1e-9)
        elif model == "uniform":
            assert np.abs(offsets).max() <= 1 + 1e-9 and np.abs(offsets).max() > 0.9
        else:
            assert 0.8 < offsets.std() < 1.2  # 564 draws of N(0, 1)
    twice = perturbed_cage(spot, noise=0.01, seed=3, diagonal=2 * diagonal).vertices - spot.vertices
    np.testing.assert_allclose(twice, 2 * (perturbed_cage(spot, noise=0.01, seed=3).vertices - spot.vertices), rtol=1e-9)
    with pytest.raises(ValueError, match="noise model"):
        perturbed_cage(spot, noise=0.01, model="cauchy")
    with pytest.raises(ValueError, match="noise must be"):
        perturbed_cage(spot, noise=-0.01)


def test_folded_fraction_counts_pairs_with_opposing_normals():
    """A grid of samples on its own target: no pair opposed; a flipped patch of samples (a fold) is opposed
    in both directions, so the pooled fraction is the patch's share of the samples; it needs both directions."""
    from subdiv_jax.fitting import folded_fraction, nearest_correspondences

    u, v = np.meshgrid(np.linspace(0, 1, 11), np.linspace(0, 1, 11))
    points = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    target = points + [0.0, 0.0, 1e-3]  # each sample's nearest target point is its own, and back
    pairs = nearest_correspondences(points, target)
    assert folded_fraction(normals, normals, pairs) == 0.0
    fold = (points[:, 0] < 0.35) & (points[:, 1] < 0.55)
    flipped = np.where(fold[:, None], -normals, normals)
    assert folded_fraction(flipped, normals, pairs) == fold.mean() > 0
    tilted = np.where(fold[:, None], [0.0, 0.99, 0.141], normals)  # steep but not opposed: not a fold
    assert folded_fraction(tilted, normals, pairs) == 0.0
    with pytest.raises(ValueError, match="both directions"):
        folded_fraction(flipped, normals, pairs.only(("surface-to-target",)))


def test_cli_stiffness_option():
    from subdiv_jax.cli import build_parser

    parse = build_parser().parse_args
    args = ["fit", "cage.obj", "target.obj", "--scheme", "catmull-clark", "-o", "out.obj"]
    assert parse(args).stiffness == "auto"
    assert parse([*args, "--stiffness", "0"]).stiffness == 0.0 and parse([*args, "--stiffness", "1.5"]).stiffness == 1.5
    for bad in ("-1", "inf", "nan", "on"):
        with pytest.raises(SystemExit):
            parse([*args, "--stiffness", bad])


def test_huber_is_quadratic_then_linear(x64):
    import jax.numpy as jnp

    from subdiv_jax.fitting import huber

    r = jnp.array([[0.5, 0.0], [3.0, 4.0]])
    out = np.asarray(huber(r, 1.0))
    assert np.allclose(out[0], [0.5, 0.0])
    assert np.isclose(0.5 * np.sum(out[1] ** 2), 1.0 * (5.0 - 0.5))
    assert huber(r, None) is r


def test_point_mesh_distance_matches_dense_sampling():
    from scipy.spatial import cKDTree

    from subdiv_jax.fitting import point_mesh_distance

    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    triangles = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    rng = np.random.default_rng(4)
    points = rng.normal(size=(500, 3))
    u = rng.random((200_000, 2))
    u[u.sum(1) > 1] = 1 - u[u.sum(1) > 1]
    corners = vertices[triangles]
    dense = np.concatenate([c[0] + u[:, :1] * (c[1] - c[0]) + u[:, 1:] * (c[2] - c[0]) for c in corners])
    reference, _ = cKDTree(dense).query(points)
    exact = point_mesh_distance(points, vertices, triangles)
    assert np.all(exact <= reference + 1e-12) and np.all(reference - exact < 5e-3)


def test_bad_inputs_are_clear_errors(x64, torus):
    from subdiv_jax.fitting import fit
    from subdiv_jax.topology.cage import Cage

    cage, surface = torus
    target = np.asarray(surface.points(cage.vertices), np.float64)
    with pytest.raises(ValueError, match="no points"):
        fit(cage, "catmull-clark", np.zeros((0, 3)), progress=False)
    bad = target.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="target point 7 is not finite"):
        fit(cage, "catmull-clark", bad, progress=False)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        fit(cage, "catmull-clark", target[:, :2], progress=False)
    with pytest.raises(ValueError, match="normal 0 is zero"):
        fit(cage, "catmull-clark", target, np.zeros_like(target), progress=False)
    with pytest.raises(ValueError, match="needs a triangle mesh"):
        fit(cage, "loop", target, progress=False)
    with pytest.raises(ValueError, match="unknown solver"):
        fit(cage, "catmull-clark", target, solver="adam", progress=False)
    with pytest.raises(ValueError, match="both 0"):
        fit(cage, "catmull-clark", target, point_weight=0, plane_weight=0, progress=False)
    from subdiv_jax.rules.sharpness import SharpFeatures

    creased = Cage.from_arrays([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2, 3]],
                               features=SharpFeatures({(0, 1): 10}))
    with pytest.raises(ValueError, match="sharp features"):  # Kobbelt evaluates boundaries, not creases
        fit(creased, "kobbelt", target, progress=False)
    with pytest.raises(ValueError, match="iterations"):
        fit(cage, "catmull-clark", target, iterations=0, progress=False)


def test_scale_warning_and_progress_lines(x64, torus, capsys):
    from subdiv_jax.fitting import fit

    cage, surface = torus
    target = np.asarray(surface.points(cage.vertices), np.float64)
    with pytest.warns(UserWarning, match="wildly different scales"):
        fit(cage, "catmull-clark", 100 * target, surfaces={2: surface}, iterations=1, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = fit(cage, "catmull-clark", target, surfaces={2: surface}, iterations=2)
    err = capsys.readouterr().err
    assert "iter   0  energy" in err and "RMS" in err and err.strip().splitlines()[-1].startswith("fit catmull-clark")
    data = result.report.to_dict()
    assert data["history"][0]["level"] == 2 and data["rms_percent"] < 1e-6
    fit(cage, "catmull-clark", target, surfaces={2: surface}, iterations=1, progress=False)
    assert capsys.readouterr().err == ""


def test_targets_and_polygon_cages_round_trip(tmp_path):
    from subdiv_jax.fitting import load_target, write_cage
    from subdiv_jax.topology.cage import load_cage

    mesh = load_target(TARGETS / "spot_triangulated.obj")  # has vt: welded back to 2930 vertices
    assert mesh.points.shape == (2930, 3) and mesh.normals.shape == (2930, 3) and mesh.triangles.shape == (5856, 3)
    cloud = load_target(TARGETS / "kitten_points_cgal.off")
    assert cloud.points.shape == (5210, 3) and cloud.normals is None and cloud.triangles is None
    sampled = load_target(TARGETS / "spot_triangulated.obj", samples=100)
    assert sampled.points.shape == (3030, 3)
    cage = load_cage(CAGES / "spot_control_mesh.obj")
    for suffix in (".obj", ".off", ".ply"):
        write_cage(tmp_path / f"cage{suffix}", cage.vertices, cage.faces)
        again = load_cage(tmp_path / f"cage{suffix}")
        assert again.faces == cage.faces and np.array_equal(again.vertices, cage.vertices)
    with pytest.raises(ValueError, match="unsupported cage format"):
        write_cage(tmp_path / "cage.stl", cage.vertices, cage.faces)
    with pytest.raises(ValueError, match="no such file"):
        load_target(tmp_path / "missing.ply")


def test_lazy_public_name():
    import subdiv_jax

    assert subdiv_jax.fit is __import__("subdiv_jax.fitting", fromlist=["fit"]).fit


def test_boundary_points_are_the_vertices_of_edges_of_one_triangle():
    from subdiv_jax.fitting import boundary_edges, boundary_points

    def on_boundary(triangles, count):
        return boundary_points(boundary_edges(triangles), count)

    # Two triangles sharing the edge (1, 2), plus an unused point 4: every used point is on the boundary,
    # and a closed tetrahedron has none.
    assert on_boundary(np.array([[0, 1, 2], [2, 1, 3]]), 5).tolist() == [True, True, True, True, False]
    tetrahedron = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    assert not on_boundary(tetrahedron, 4).any()
    # A 3x3 grid of points in a square of 8 triangles: only the centre point 4 is interior.
    grid = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [3, 4, 7], [3, 7, 6], [4, 5, 8], [4, 8, 7]])
    assert np.flatnonzero(~on_boundary(grid, 9)).tolist() == [4]
    with pytest.raises(ValueError, match="edges must be"):
        boundary_points(grid, 9)  # triangles, not their boundary edges


def test_samples_that_pair_with_the_target_s_boundary_are_left_out():
    """Target: the unit square; surface: a larger square. Samples past the target's rim pair with rim
    points (left out), the others with inner points (kept); target points are never left out."""
    from subdiv_jax.fitting import nearest_correspondences

    def square(low, high, count):
        axis = np.linspace(low, high, count)
        x, y = np.meshgrid(axis, axis)
        points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
        rim = (np.isclose(x, low) | np.isclose(x, high) | np.isclose(y, low) | np.isclose(y, high)).ravel()
        return points, rim

    target, target_rim = square(0.0, 1.0, 11)
    surface, _ = square(-0.5, 1.5, 21)
    corr = nearest_correspondences(surface, target, target_boundary=target_rim)
    inside = (np.abs(surface[:, :2] - 0.5) < 0.5 - 1e-9).all(axis=1)  # nearest target point is off the rim
    assert np.array_equal(corr.surface_kept, inside) and 0 < inside.sum() < len(surface)
    assert len(corr.surface_of_target) == len(target)  # every target point keeps its pair
    # A target rim far from every sample's nearest point leaves nothing out; no mask leaves the field None.
    assert nearest_correspondences(target, surface, target_boundary=square(-0.5, 1.5, 21)[1]).surface_kept.all()
    assert nearest_correspondences(surface, target).surface_kept is None


def test_pairs_left_out_are_zero_residuals(x64, torus):
    import equinox as eqx
    import jax.numpy as jnp

    from subdiv_jax.fitting import EnergyWeights, FitEnergy

    cage, surface = torus
    control = jnp.asarray(cage.vertices)
    target = np.asarray(surface.points(control)) * 1.01
    args = _args(surface, control, target)
    energy = FitEnergy(surface, EnergyWeights(), False, cage.faces)
    full = energy.residuals(control, args)
    kept = np.ones(len(args.target_of_surface))
    kept[::3] = 0
    trimmed = energy.residuals(control, eqx.tree_at(lambda a: a.surface_kept, args, jnp.asarray(kept),
                                                    is_leaf=lambda x: x is None))
    for name in ("surface_to_target_point", "surface_to_target_plane"):
        assert np.all(np.asarray(trimmed[name])[::3] == 0) and np.any(np.asarray(full[name])[::3] != 0)
        np.testing.assert_array_equal(np.asarray(trimmed[name])[1::3], np.asarray(full[name])[1::3])
    np.testing.assert_array_equal(trimmed["target_to_surface_point"], full["target_to_surface_point"])


def test_target_points_past_an_open_surface_s_rim_pull_it_out(x64):
    """A flat open cage shrunk to 80% about its centre, fitted to samples of its own flat limit surface: the
    plane terms see nothing in the plane, so without the rim term (``rim_weight=0``) only the weak point term
    pulls; with it the target points past the rim pull point-to-point and the surface covers the target."""
    from subdiv_jax.evaluation.surface import Surface
    from subdiv_jax.fitting import fit, point_mesh_distance
    from subdiv_jax.topology.cage import Cage

    grid = [(i, j, 0.0) for j in range(5) for i in range(5)]
    faces = [(5 * j + i, 5 * j + i + 1, 5 * (j + 1) + i + 1, 5 * (j + 1) + i) for j in range(4) for i in range(4)]
    cage = Cage.from_arrays(grid, faces)
    surface = Surface(cage, "catmull-clark", 4, progress=False)
    target = np.asarray(surface.points(cage.vertices))
    centre = cage.vertices.mean(axis=0)
    start = Cage.from_arrays(centre + 0.8 * (cage.vertices - centre), faces)
    uncovered = {}
    for weight in (0.0, 1.0):
        result = fit(start, "catmull-clark", target, levels=(2,), iterations=8, rim_weight=weight,
                     surfaces={2: Surface(cage, "catmull-clark", 2, progress=False)}, progress=False)
        points = np.asarray(result.surface.points(result.control))
        uncovered[weight] = point_mesh_distance(target, points, result.surface.triangles).max()
    size = np.ptp(target, axis=0).max()
    assert uncovered[1.0] < 0.01 * size and uncovered[0.0] > 0.04 * size, uncovered


def test_past_rim_is_outside_the_rim_only():
    """A unit square of 2 triangles, normal +z: points beyond an edge are past the rim, points above
    the square and points whose nearest point is the inner diagonal's end are not; closed: none."""
    from subdiv_jax.fitting import boundary_edges, past_rim, rim_conormals

    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    target = np.array([[1.3, 0.1, 0], [-0.2, 1.1, 0], [0.9, 0.9, 0.5], [0.8, 0.2, 0.0], [0.2, -0.4, 0]])
    nearest = np.array([1, 3, 2, 1, 0])
    edges = boundary_edges(triangles)
    assert sorted(map(tuple, edges.tolist())) == [(0, 1), (1, 2), (2, 3), (3, 0)]  # as in their triangles
    outward = rim_conormals(points, normals, edges)
    assert np.array_equal(outward, [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    assert past_rim(target, nearest, points, outward).tolist() == [True, True, False, False, True]
    tetrahedron = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    assert boundary_edges(tetrahedron).shape == (0, 2)
    assert not rim_conormals(points, normals, boundary_edges(tetrahedron)).any()
