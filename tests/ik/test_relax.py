"""relax_pose: settles forearms onto a table plane inside exact bounds; rejects bad input."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares

from ergojax.body import SEGMENTS, pose_body, pose_bounds, pose_vector
from ergojax.errors import MeshError, NameLookupError, RangeError, ShapeError
from ergojax.ik import pose_jacobian, pose_residual, posed_support, relax_pose
from ergojax.ik.relax import (
    SEARCH_COUNT,
    SEARCH_GROUP_SIZE,
    _check_weights,
    _closest,
    _match,
    _problem,
    _Search,
)
from ergojax.mesh import closest_vertices, vertex_groups, vertex_normals
from ergojax.solvers import BoundedLM, bounded_least_squares

COST_RTOL = 1e-6
FOREARMS = ("LeftForeArm", "RightForeArm")
ARMS = ("LeftArm", "LeftForeArm", "RightArm", "RightForeArm")


def grid_surface(x_range, z_range, height, n=24):
    """A flat quad grid at ``height`` (y up), wound so that its normals point up (+y)."""
    xs = np.linspace(*x_range, n)
    zs = np.linspace(*z_range, n)
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    V = np.stack([X.ravel(), np.full(X.size, height), Z.ravel()], axis=1)
    index = np.arange(n * n).reshape(n, n)
    quads = np.stack(
        [index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]], axis=-1
    ).reshape(-1, 4)
    return V, quads.astype(np.int32)


@pytest.fixture(scope="module")
def table(body):
    """The 'armrests' pose, its forearm undersides as support, and a table 2 cm below them.

    Only the arm angles are free; every other parameter is fixed by equal bounds.
    """
    with jax.enable_x64(True):
        pose = pose_vector(body, "armrests")
        posed = pose_body(body, pose)
    W = np.asarray(body.weights)
    forearm = W[:, [SEGMENTS.index(name) for name in FOREARMS]].max(axis=1) > 0.5
    underside = np.asarray(posed.normals)[:, 1] < -0.3
    # 5 N per vertex: a firm support, so the distance terms outweigh the pose similarity.
    support = np.where(forearm & underside, 5.0, 0.0)
    vertices = np.asarray(posed.vertices)[support > 0]
    lo, hi = vertices.min(axis=0) - 0.1, vertices.max(axis=0) + 0.1
    surface = grid_surface((lo[0], hi[0]), (lo[2], hi[2]), vertices[:, 1].min() - 0.02)
    lower, upper = pose_bounds()
    free = np.zeros(66, bool)
    for name in ARMS:
        free[3 * SEGMENTS.index(name) : 3 * SEGMENTS.index(name) + 3] = True
    lower[~free] = upper[~free] = np.asarray(pose)[~free]
    return pose, surface, support, (lower, upper)


@pytest.fixture(scope="module")
def relaxed(body, table):
    pose, surface, support, bounds = table
    with jax.enable_x64(True):
        return relax_pose(body, pose, surface, support, bounds=bounds)


def test_relaxation_lowers_the_energy_and_settles_the_forearms_on_the_table(relaxed):
    assert bool(relaxed.converged)
    assert float(relaxed.energy) < 0.5 * float(relaxed.initial_energy)
    before = np.asarray(relaxed.initial_plane_distance)
    after = np.asarray(relaxed.plane_distance)
    assert before.min() >= 0.02 - 1e-12  # the forearms hovered 2 cm above the table
    # Settled: the lowest forearm vertices touch the table (within 3 mm above it) and none sinks
    # past the arctan inflection (b / a = 1 cm behind the plane); the rest came down too.
    assert -0.01 < after.min() < 0.003
    assert np.median(after) < 0.6 * np.median(before)
    history = np.asarray(relaxed.energy_history)[: int(relaxed.outer_iterations) + 1]
    assert np.all(np.isfinite(history)) and history[-1] < history[0]


def test_bounds_are_honoured_exactly(relaxed, table):
    _, _, _, (lower, upper) = table
    pose = np.asarray(relaxed.pose)
    assert np.all((pose >= lower) & (pose <= upper))
    np.testing.assert_array_equal(pose[63:], lower[63:])  # a fixed parameter stays bit-equal
    moved = np.abs(pose - np.asarray(relaxed.initial_pose)) > 1e-3
    assert moved[:63].any()  # the angles did the work


def test_repeated_calls_give_the_same_result_and_see_arrays_changed_in_place(body, table, relaxed):
    """relax_pose keeps its host preprocessing for equal inputs (keyed on their values): a
    repeated call returns the first call's result bit for bit, and arrays changed in place
    between calls are seen as the new values they are."""
    pose, (V, F), support, bounds = table
    surface_V, magnitudes = V.copy(), support.copy()
    with jax.enable_x64(True):
        again = relax_pose(body, pose, (surface_V, F), magnitudes, bounds=bounds)
        surface_V[:, 1] -= 0.01  # the table 1 cm lower, same array object
        magnitudes[magnitudes > 0] = 2.0
        lowered = relax_pose(body, pose, (surface_V, F), magnitudes, bounds=bounds)
    np.testing.assert_array_equal(again.pose, relaxed.pose)
    assert float(again.energy) == float(relaxed.energy)
    np.testing.assert_allclose(
        lowered.initial_plane_distance, np.asarray(relaxed.initial_plane_distance) + 0.01
    )
    np.testing.assert_array_equal(lowered.support_weights, 2.0)


def test_start_outside_the_bounds_is_clamped_with_a_warning(body, table):
    pose, surface, support, (lower, upper) = table
    elbow = 3 * SEGMENTS.index("LeftForeArm") + 1
    outside = np.asarray(pose).copy()
    outside[elbow] = upper[elbow] + 0.3
    with jax.enable_x64(True), pytest.warns(UserWarning, match="clamped"):
        result = relax_pose(body, outside, surface, support, bounds=(lower, upper))
    assert float(result.initial_pose[elbow]) == upper[elbow]
    assert float(result.pose[elbow]) <= upper[elbow]


@pytest.mark.slow  # scipy trf on the full 66-parameter problem: ~100 s on 2 cores
def test_inner_solve_is_at_least_as_good_as_scipy_trf(body, table):
    """One inner problem of the relaxation, solved by our bounded LM and by scipy's trf.

    The anatomical box of ``pose_bounds`` (scipy needs lower < upper everywhere).
    """
    pose, surface, support, _ = table
    lower, upper = pose_bounds()
    chosen = np.flatnonzero(support)[::4]
    V, F = (jnp.asarray(x) for x in surface)
    weights = _check_weights((0.2, 0.2, 0.5, 0.1), 1000.0, 10.0, jnp.float64)
    problem = _problem(body, chosen, support, pose, weights)
    index, _ = closest_vertices(posed_support(pose, problem), V)
    problem = eqx.tree_at(
        lambda p: p.match, problem, _match(index, problem, V, vertex_normals(V, F))
    )
    ours = bounded_least_squares(
        pose_residual,
        pose,
        lower,
        upper,
        problem,
        jac=pose_jacobian,
        solver=BoundedLM(max_steps=300, scaling="levenberg"),  # relax_pose's default
    )
    residual, jacobian = jax.jit(pose_residual), jax.jit(pose_jacobian)
    reference = least_squares(
        lambda x: np.asarray(residual(jnp.asarray(x), problem)),
        np.asarray(pose),
        jac=lambda x: np.asarray(jacobian(jnp.asarray(x), problem)),
        bounds=(lower, upper),
        method="trf",
    )
    assert float(ours.cost) <= reference.cost * (1.0 + COST_RTOL)
    x = np.asarray(ours.x)
    assert np.all((x >= lower) & (x <= upper))


def test_bad_input_raises_clear_errors(body, table):
    pose, surface, support, bounds = table
    V, F = surface
    nan_pose = np.asarray(pose).copy()
    nan_pose[5] = np.nan
    with pytest.raises(RangeError, match="NaN"):
        relax_pose(body, nan_pose, surface, support, bounds=bounds)
    with pytest.raises(ShapeError, match="66"):
        relax_pose(body, np.zeros(65), surface, support, bounds=bounds)
    nan_V = V.copy()
    nan_V[3] = np.nan
    with pytest.raises(MeshError):
        relax_pose(body, pose, (nan_V, F), support, bounds=bounds)
    with pytest.raises(RangeError, match="within reach"):
        relax_pose(body, pose, (V + np.array([0.0, -5.0, 0.0]), F), support, bounds=bounds)
    with pytest.raises(ShapeError, match="support"):
        relax_pose(body, pose, surface, support[:-1], bounds=bounds)
    with pytest.raises(RangeError, match="empty"):
        relax_pose(body, pose, surface, np.zeros_like(support), bounds=bounds)
    with pytest.raises(RangeError, match="NaN"):
        relax_pose(body, pose, surface, np.where(support > 0, np.nan, 0.0), bounds=bounds)
    with pytest.raises(NameLookupError, match="jacobian"):
        relax_pose(body, pose, surface, support, bounds=bounds, jacobian="numeric")
    lower, upper = bounds
    with pytest.raises(RangeError, match="exceeds"):
        relax_pose(body, pose, surface, support, bounds=(upper + 1.0, lower))
    with pytest.raises(RangeError, match="weights"):
        relax_pose(body, pose, surface, support, bounds=bounds, weights=(0.2, -0.2, 0.5, 0.1))


def test_warm_started_closest_points_equal_brute_force():
    """The outer loop's search, warm-started from the last one, against brute force: after
    small moves (groups kept, clearance proves most), a few or some large ones (those searched
    again) and a large move of all (every point searched again)."""
    rng = np.random.default_rng(3)
    xs = np.linspace(-0.5, 0.5, 30)
    X, Z = np.meshgrid(xs, xs, indexing="ij")
    surface = np.stack([X.ravel(), 0.1 * np.sin(3 * X.ravel()) * Z.ravel(), Z.ravel()], axis=1)
    groups = jnp.asarray(vertex_groups(surface, size=SEARCH_GROUP_SIZE))
    surface = jnp.asarray(surface)
    points = jnp.asarray(rng.uniform([-0.6, 0.0, -0.6], [0.6, 0.3, 0.6], size=(512, 3)))
    closest = jax.jit(_closest)
    nothing = _Search(points, jnp.zeros((512, SEARCH_COUNT), jnp.int32), jnp.full(512, -jnp.inf))
    _, last = closest(points, surface, groups, nothing)  # proves nothing: a full search
    few, some = np.zeros((512, 1)), np.zeros((512, 1))
    few[:8] = some[:64] = 0.2  # 8 (64) of 512 move 20 cm: fewer than 1/16 (1/4), searched again
    for shift in (0.002, 0.002 + few, 0.002 + some, 0.1):
        moved = points + jnp.asarray(shift * rng.normal(size=(512, 3)))
        index, renewed = closest(moved, surface, groups, last)
        expected = np.asarray(closest_vertices(moved, surface)[0])
        np.testing.assert_array_equal(np.asarray(index), expected)
        # the renewed groups prove those points where they are now
        again, _ = closest(moved, surface, groups, renewed)
        np.testing.assert_array_equal(np.asarray(again), expected)
