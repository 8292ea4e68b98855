"""Surface fitting (Algorithm 3.1) on synthetic targets with known answers.

Every fit uses a 6 × 6 control grid at level 2 and 15 × 15 = 225 samples, so one compiled
loop serves all single-target tests (ρ, γ and the fixed mask are traced, not static).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from ergojax.errors import MeshError, RangeError, ShapeError
from ergojax.fit import (
    PENETRATION_TOLERANCE,
    FitSettings,
    FitTarget,
    final_solve,
    fit_problem,
    fit_surface,
    flat_patch,
    solve_fit,
)
from ergojax.fit.fitting import CONTACT_BAND, linearise
from ergojax.solvers import QPStatus

LEVELS = 2
SIGMA = 1e-5
SPHERE_CENTRE = np.array([0.0, 0.4, 0.0])
SPHERE_RADIUS = 0.3
FLAT_HEIGHT = 0.1
CREASE_OFFSET = 0.12  # the two caps of the crease target sit at x = ±0.12
N_SIDE = 15  # samples per side of the target grid
# The derivative check runs the loop with exact solves throughout: the loose early steps end
# this fit at another iterate, where one row is weakly active (z ≈ 1e-9, s ≈ 1e-11 at
# tol 1e-11) and the active-set derivative reads 0.19 % off the central differences — the
# strict-complementarity limit of `inequality_qp`'s derivative, not a property of the loop.
SETTINGS = FitSettings(iterations=8, step_tol=1e-8)
# The reference solves of the central differences: at qp_tol 1e-8 the interior-point method
# stops on the central path with the weakly active rows of this symmetric target at
# z ≈ s ≈ 2e-5, and where it stops moves with ρ — the differences were 2.5 % off the exact
# derivative. At 1e-10 they agree with the implicit derivative to 4e-5 (ρ) and 2e-5 (σ).
TIGHT_SETTINGS = dataclasses.replace(SETTINGS, qp_tol=1e-10, qp_iterations=100)


def _grid_xz(half_width=0.2, centre=(0.0, 0.0, 0.0)):
    x = np.linspace(-half_width, half_width, N_SIDE)
    X, Z = np.meshgrid(x + centre[0], x + centre[2])
    return X.ravel(), Z.ravel()


def sphere_target(centre=SPHERE_CENTRE, importance=None, half_width=0.2) -> FitTarget:
    """The lower cap of a sphere (a buttock-like bump) sampled on an xz grid."""
    X, Z = _grid_xz(half_width, centre)
    Y = centre[1] - np.sqrt(SPHERE_RADIUS**2 - (X - centre[0]) ** 2 - (Z - centre[2]) ** 2)
    points = np.stack([X, Y, Z], axis=1)
    normals = (points - centre) / SPHERE_RADIUS
    rho = np.ones(len(points)) if importance is None else importance
    return FitTarget(
        jnp.asarray(points), jnp.asarray(normals), jnp.asarray(rho), jnp.ones(len(points), bool)
    )


def crease_target() -> FitTarget:
    """Two overlapping sphere caps, one body: a buttock-like crease where their planes disagree."""
    X, Z = _grid_xz(half_width=0.12)
    caps = []
    for dx in (-CREASE_OFFSET, CREASE_OFFSET):
        centre = SPHERE_CENTRE + [dx, 0.0, 0.0]
        Y = centre[1] - np.sqrt(SPHERE_RADIUS**2 - (X - centre[0]) ** 2 - (Z - centre[2]) ** 2)
        caps.append((np.stack([X, Y, Z], axis=1), centre))
    lower = caps[0][0][:, 1] <= caps[1][0][:, 1]  # the body's underside is the lower cap
    points = np.where(lower[:, None], caps[0][0], caps[1][0])
    centres = np.where(lower[:, None], caps[0][1], caps[1][1])
    normals = (points - centres) / SPHERE_RADIUS
    rho, support = np.ones(len(points)), np.ones(len(points), bool)
    return FitTarget(*(jnp.asarray(a) for a in (points, normals, rho, support)))


def box_target() -> FitTarget:
    """A box with a flat bottom at y = 0.1; only the downward-facing bottom is supported."""
    X, Z = _grid_xz()
    bottom = np.stack([X, np.full_like(X, FLAT_HEIGHT), Z], axis=1)
    top = bottom + [0.0, 0.2, 0.0]
    points = np.concatenate([bottom, top])
    normals = np.concatenate(
        [np.tile([0.0, -1.0, 0.0], (len(X), 1)), np.tile([0, 1.0, 0], (len(X), 1))]
    )
    bottom_only = np.arange(len(points)) < len(X)
    return FitTarget(
        jnp.asarray(points), jnp.asarray(normals), jnp.ones(len(points)), jnp.asarray(bottom_only)
    )


PATCH_V, PATCH_Q = flat_patch(6, 6, width=0.6, depth=0.6)


def fit(target, **options):
    options.setdefault("sigma", SIGMA)
    return fit_surface(PATCH_V, PATCH_Q, target, levels=LEVELS, iterations=8, **options)


@functools.cache
def _sphere_fit():
    return fit(sphere_target())


@pytest.fixture
def sphere_fit():
    # Computed inside a test (not a module fixture), so under the float64 test config.
    return _sphere_fit()


def test_flat_patch_converges_to_flat_bottomed_target():
    result = fit(box_target())
    assert result.status == QPStatus.SOLVED
    # The whole patch is lifted onto the plane y = 0.1 (its limit surface is then that plane).
    # Every fine vertex then touches the plane: 441 active rows for 108 unknowns, a degenerate
    # QP the interior-point method solves to within the penetration tolerance.
    np.testing.assert_allclose(result.fine_vertices[:, 1], FLAT_HEIGHT, atol=PENETRATION_TOLERANCE)
    np.testing.assert_allclose(np.abs(result.limit_normals[:, 1]), 1.0, atol=1e-6)
    assert result.penetrating_samples == 0


def test_closest_fine_vertices_match_brute_force():
    # The host search (k-d trees) against every sample-to-fine-vertex distance, on a crumpled
    # surface (samples near and far, patches overlapping).
    problem = fit_problem(PATCH_V, PATCH_Q, sphere_target(), levels=LEVELS)
    search = jax.jit(linearise)
    rng = np.random.default_rng(0)
    for scale in (0.0, 0.02, 0.2):
        X = problem.initial + scale * rng.standard_normal(problem.initial.shape)
        fine = np.asarray(problem.subdivision @ X)
        found = np.asarray(search(problem, X).closest)
        distances = np.linalg.norm(np.asarray(problem.samples)[:, None] - fine[None], axis=2)
        mine = distances[np.arange(len(found)), found]
        np.testing.assert_allclose(mine, distances.min(axis=1), rtol=0, atol=1e-12)


def _two_bump_targets():
    """Two bumps at different heights, each its own body (2 × 112 + 1 = 225 samples)."""
    centres = (SPHERE_CENTRE + [-0.15, 0.0, 0.0], SPHERE_CENTRE + [0.15, 0.05, 0.0])
    whole = [sphere_target(centre=c, half_width=0.1) for c in centres]
    return [
        FitTarget(t.vertices, t.normals, t.importance, t.support.at[keep:].set(False))
        for t, keep in zip(whole, (113, 112), strict=True)
    ]


def test_planes_and_rows_match_brute_force():
    # Every fine vertex's planes against all distances to every body's points: for each body it
    # is matched to or lies within CONTACT_BAND of, the value (v − p)·n + margin at the body's
    # closest point (clearance, of the body it lies deepest behind) and the least over its 4
    # closest points (slack); the rows are the fine vertices of least slack.
    V, Q = flat_patch(6, 6, width=0.4, depth=0.3)  # most fine vertices within the band
    problem = fit_problem(V, Q, _two_bump_targets(), levels=LEVELS, margin=0.01)
    search = jax.jit(linearise)
    points, normals, owner = (
        np.asarray(a) for a in (problem.body_points, problem.body_normals, problem.body_owner)
    )
    rng = np.random.default_rng(1)
    for scale in (0.0, 0.03):
        X = np.asarray(problem.initial) + [0.0, 0.2, 0.0]
        X = X + scale * rng.standard_normal(X.shape)
        lin = search(problem, X)
        fine = np.asarray(problem.subdivision @ X)
        closest = np.asarray(lin.closest)
        clearance, slack = np.full((2, len(fine)), np.inf)
        for body in np.unique(owner):
            P, N = points[owner == body], normals[owner == body]
            distances = np.linalg.norm(fine[:, None] - P[None], axis=2)
            four = np.argsort(distances, axis=1)[:, :4]
            value = np.sum((fine[:, None] - P[four]) * N[four], axis=2) + float(problem.margin)
            candidate = distances.min(axis=1) <= CONTACT_BAND
            candidate[closest[np.asarray(problem.owner) == body]] = True
            deeper = candidate & (value[:, 0] < clearance)
            clearance[deeper] = value[deeper, 0]
            slack = np.where(candidate, np.minimum(slack, value.min(axis=1)), slack)
        np.testing.assert_allclose(lin.clearance, clearance, rtol=0, atol=1e-12)
        np.testing.assert_allclose(lin.slack, slack, rtol=0, atol=1e-12)
        rows = np.asarray(lin.rows)
        assert len(np.unique(rows)) == len(rows) == len(closest)
        assert np.isfinite(slack).sum() > len(rows)  # the K of least slack are a real choice
        np.testing.assert_array_equal(np.sort(rows), np.sort(np.argsort(slack)[: len(rows)]))


def test_energy_never_increases_and_falls(sphere_fit):
    energy = np.asarray(sphere_fit.energy)
    assert len(energy) >= 3
    assert np.all(np.diff(energy) <= 0)
    assert energy[-1] < 0.05 * energy[0]
    assert float(sphere_fit.mean_distance) < 0.01


def _deepest_wrong_side(target, fine):
    """Independent check with k-d trees: every sample's closest fine vertex, that vertex's
    closest sample, and how far the vertex lies behind that sample's tangent plane."""
    samples, normals = np.asarray(target.vertices), np.asarray(target.normals)
    _, closest = cKDTree(fine).query(samples)
    _, plane = cKDTree(samples).query(fine[closest])
    side = np.sum((fine[closest] - samples[plane]) * normals[plane], axis=1)
    return max(0.0, -side.min())


def test_no_vertex_on_the_wrong_side_of_a_body_tangent_plane(sphere_fit):
    fine = np.asarray(sphere_fit.fine_vertices)
    assert _deepest_wrong_side(sphere_target(), fine) <= PENETRATION_TOLERANCE
    assert sphere_fit.penetrating_samples == 0
    # And no fine vertex under the target footprint lies inside the sphere.
    under = np.max(np.abs(fine[:, [0, 2]]), axis=1) <= 0.2
    depth = SPHERE_RADIUS - np.linalg.norm(fine[under] - SPHERE_CENTRE, axis=1)
    assert depth.max() <= 2e-3


def test_no_vertex_on_the_wrong_side_in_a_crease():
    # The benchmark's failure mode: where a body folds (buttocks, thighs), the tangent
    # planes of neighbouring samples disagree and a surface pushed up into the fold can end
    # behind the plane of a sample it becomes matched to after the last solve.
    target = crease_target()
    result = fit(target)
    fine = np.asarray(result.fine_vertices)
    assert _deepest_wrong_side(target, fine) <= PENETRATION_TOLERANCE
    assert result.penetrating_samples == 0
    under = np.max(np.abs(fine[:, [0, 2]]), axis=1) <= 0.12
    for dx in (-CREASE_OFFSET, CREASE_OFFSET):
        centre = SPHERE_CENTRE + [dx, 0.0, 0.0]
        depth = SPHERE_RADIUS - np.linalg.norm(fine[under] - centre, axis=1)
        assert depth.max() <= 2e-3
    assert float(result.mean_distance) < 0.02  # from ~0.11 m: it does fit into the fold
    # Every iterate was feasible, so the line search kept E^sds from rising even here.
    assert np.all(np.diff(np.asarray(result.energy)) <= 0)


def test_fixed_vertices_stay_put(sphere_fit):
    boundary = np.flatnonzero((np.abs(PATCH_V[:, 0]) > 0.29) | (np.abs(PATCH_V[:, 2]) > 0.29))
    result = fit(sphere_target(), fixed=boundary)
    V = np.asarray(result.control_vertices)
    np.testing.assert_array_equal(V[boundary], PATCH_V[boundary])
    interior = np.setdiff1d(np.arange(len(PATCH_V)), boundary)
    assert np.abs(V[interior] - PATCH_V[interior]).max() > 0.05
    # Fixing the rim changes the design: the free fit moved the rim too.
    free_rim = np.asarray(sphere_fit.control_vertices)[boundary]
    assert np.abs(free_rim - PATCH_V[boundary]).max() > 0.01


def test_gamma_pulls_toward_the_initial_design(sphere_fit):
    deviations = [float(np.abs(sphere_fit.control_vertices - PATCH_V).max())]
    for gamma in (1.0, 100.0):
        result = fit(sphere_target(), gamma=gamma)
        deviations.append(float(np.abs(result.control_vertices - PATCH_V).max()))
    assert deviations[0] > deviations[1] > deviations[2]
    assert deviations[2] < 0.1 * deviations[0]


def test_larger_sigma_gives_a_smoother_surface(sphere_fit):
    smooth = fit(sphere_target(), sigma=1e-3)
    problem = fit_problem(PATCH_V, PATCH_Q, sphere_target(), levels=LEVELS)

    def roughness(V):
        return float(jnp.sum((problem.laplacian @ V) ** 2))

    assert roughness(smooth.control_vertices) < 0.5 * roughness(sphere_fit.control_vertices)


def test_two_bodies_are_both_supported():
    # 225 samples keep the compiled loop of the single-target tests.
    targets = _two_bump_targets()
    result = fit(targets)
    fine = np.asarray(result.fine_vertices)
    for target in targets:
        distance, _ = cKDTree(fine).query(np.asarray(target.vertices)[np.asarray(target.support)])
        assert np.median(distance) < 0.02  # from ~0.12 m; one 6 × 6 patch spans both bumps
    assert result.penetrating_samples == 0
    assert np.all(np.diff(np.asarray(result.energy)) <= 0)


def _weighted_sum(problem, rho, log_sigma, weights):
    trace = solve_fit(problem, rho, jnp.exp(log_sigma), SETTINGS)
    return jnp.sum(weights * trace.control_vertices)


def _weighted_final_solve(problem, trace, rho, log_sigma, weights):
    X = final_solve(problem, trace, rho, jnp.exp(log_sigma), TIGHT_SETTINGS)
    return jnp.sum(weights * X)


@pytest.mark.slow  # ~100 s of compilation on 2 cores
def test_derivatives_in_rho_and_sigma_match_central_differences():
    problem = fit_problem(PATCH_V, PATCH_Q, sphere_target(), levels=LEVELS)
    weights = jnp.asarray(np.random.default_rng(0).normal(size=PATCH_V.shape))
    rho, log_sigma = problem.importance, jnp.log(jnp.asarray(1e-4))
    gradient = jax.jit(jax.grad(_weighted_sum, argnums=(1, 2)))
    grad_rho, grad_log_sigma = gradient(problem, rho, log_sigma, weights)
    # Central differences of the final constrained least-squares solve, its linearisation
    # frozen: what implicit differentiation of that solve promises.
    trace = jax.jit(solve_fit, static_argnums=3)(problem, rho, jnp.exp(log_sigma), SETTINGS)
    assert int(trace.accepted) >= 2
    final = jax.jit(_weighted_final_solve)
    direction = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, size=rho.shape))
    eps = 1e-3  # the solve is smooth in ρ and σ while its active set holds
    central_rho = (
        final(problem, trace, rho + eps * direction, log_sigma, weights)
        - final(problem, trace, rho - eps * direction, log_sigma, weights)
    ) / (2 * eps)
    np.testing.assert_allclose(jnp.sum(grad_rho * direction), central_rho, rtol=1e-3)
    central_sigma = (
        final(problem, trace, rho, log_sigma + eps, weights)
        - final(problem, trace, rho, log_sigma - eps, weights)
    ) / (2 * eps)
    np.testing.assert_allclose(grad_log_sigma, central_sigma, rtol=1e-3)
    # The whole iteration moves its normals, matches and band rows with the design too: the
    # same derivative in sign and size only. Measured from 5 % to 1.9× apart as the loop's path
    # changed (its final design moves by ≈ 0.5 mm in directions E^sds hardly constrains);
    # 9 % now (−5.01e-3 against −4.58e-3). A known gap. The loop is piecewise smooth in σ (its
    # matches and rows switch): the differences are taken where it is smooth (switches were
    # measured 1e-4 and 2e-3 away).
    eps_whole = 1e-5
    whole = [_weighted_sum(problem, rho, log_sigma + k * eps_whole, weights) for k in (-1, 0, 1)]
    forward, backward = whole[2] - whole[1], whole[1] - whole[0]
    np.testing.assert_allclose(forward, backward, rtol=1e-2, err_msg="a switch within ε")
    loop = (forward + backward) / (2 * eps_whole)
    assert 1 / 3 < grad_log_sigma / loop < 3, (grad_log_sigma, loop)


def test_bad_input_raises():
    target = sphere_target()
    triangles = np.array([[0, 1, 6], [1, 7, 6]])
    with pytest.raises(ShapeError, match="quad"):
        fit_problem(PATCH_V, triangles, target, levels=LEVELS)
    nan_V = PATCH_V.copy()
    nan_V[3, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        fit_problem(nan_V, PATCH_Q, target, levels=LEVELS)
    # In float32 the interior-point solves cannot reach their tolerance: said up front.
    with jax.enable_x64(False), pytest.raises(ShapeError, match="jax_enable_x64"):
        fit_problem(PATCH_V, PATCH_Q, target, levels=LEVELS)
    empty = FitTarget(target.vertices, target.normals, target.importance, jnp.zeros(225, bool))
    with pytest.raises(RangeError, match="support mask is empty"):
        fit_problem(PATCH_V, PATCH_Q, empty, levels=LEVELS)
    below = FitTarget(
        target.vertices * jnp.array([[1.0, -1.0, 1.0]]),
        -target.normals,
        target.importance,
        target.support,
    )
    with pytest.raises(MeshError, match="behind the initial surface"):
        fit_problem(PATCH_V, PATCH_Q, below, levels=LEVELS)
    nan_samples = FitTarget(
        target.vertices.at[0, 0].set(jnp.nan), target.normals, target.importance, target.support
    )
    with pytest.raises(MeshError, match="NaN"):
        fit_problem(PATCH_V, PATCH_Q, nan_samples, levels=LEVELS)
    negative = FitTarget(target.vertices, target.normals, -target.importance, target.support)
    with pytest.raises(RangeError, match="importance"):
        fit_problem(PATCH_V, PATCH_Q, negative, levels=LEVELS)
    with pytest.raises(RangeError, match="sigma"):
        fit_surface(PATCH_V, PATCH_Q, target, sigma=-1.0)
    with pytest.raises(RangeError, match="tau_max"):
        fit_problem(PATCH_V, PATCH_Q, target, tau_max=1.5)
