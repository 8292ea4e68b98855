"""Analytic Jacobians of thesis A.2 against jax.jacfwd, central differences and ergojax.body."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ergojax import body as bodylib
from ergojax.ik import (
    Correspondence,
    EnergyWeights,
    RelaxationProblem,
    point_moments,
    pose_jacobian,
    pose_normal_equations,
    pose_residual,
    posed_support,
    relaxation_jacobian,
    relaxation_residual,
)
from ergojax.ik.jacobians import lever_weights
from ergojax.ik.relax import _lift_normal_equations, _lift_residual
from ergojax.ik.skin import branch_order, skin_vertices, sparse_skin
from ergojax.solvers import check_jacobian

AUTODIFF_RTOL = 1e-9  # issue 6: analytic and autodiff Jacobians agree to 1e-9 relative (float64)
# Central differences with step cbrt(eps) see the arctan term's third derivative (a = 1000 /m).
CENTRAL_RTOL = 1e-5
SEEDS = (0, 1, 2)


def random_pose(rng):
    return jnp.asarray(np.concatenate([rng.uniform(-0.8, 0.8, 63), rng.uniform(-0.1, 0.1, 3)]))


def random_problem(body, pose, rng, count=200, point_norm=True):
    """Support vertices with random targets and tangent planes within 2 cm of the posed ones.

    Plane distances straddle the arctan transition (inflection at -1 cm), so all three distance
    terms have large, varying derivatives.
    """
    rows = rng.choice(body.rest_vertices.shape[0], count, replace=False)
    skin = sparse_skin(body.rest_vertices[rows], body.weights[rows])
    placeholder = Correspondence(
        targets=jnp.zeros((count, 3)),
        normals=jnp.zeros((count, 3)),
        offsets=jnp.zeros(count),
        support=jnp.asarray(rng.uniform(0.5, 2.0, count)),
    )
    problem = RelaxationProblem(
        skin=skin,
        rest_joints=body.rest_joints,
        initial_pose=jnp.zeros(66),
        match=placeholder,
        weights=EnergyWeights(),
    )
    vertices = np.asarray(posed_support(pose, problem))
    normals = rng.standard_normal((count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    targets = vertices + rng.uniform(-0.02, 0.02, (count, 3))
    heights = rng.uniform(-0.025, 0.02, count)
    match = Correspondence(
        targets=jnp.asarray(targets),
        normals=jnp.asarray(normals),
        offsets=jnp.asarray(np.sum(normals * vertices, axis=1) - heights),
        support=placeholder.support,
    )
    return RelaxationProblem(
        skin=skin,
        rest_joints=body.rest_joints,
        initial_pose=random_pose(rng),
        match=match,
        weights=EnergyWeights(),
        point_norm=point_norm,
    )


residual = jax.jit(pose_residual)
analytic = jax.jit(pose_jacobian)


@pytest.mark.parametrize("point_norm", [True, False])
@pytest.mark.parametrize("seed", SEEDS)
def test_analytic_jacobian_matches_autodiff_and_central_differences(body, seed, point_norm):
    rng = np.random.default_rng(seed)
    pose = random_pose(rng)
    problem = random_problem(body, pose, rng, point_norm=point_norm)
    check = check_jacobian(residual, analytic, pose, problem)
    assert float(check.autodiff_error) < AUTODIFF_RTOL
    assert float(check.central_difference_error) < CENTRAL_RTOL
    # Every block is exercised: the distance rows move with the angles and the translation.
    m = problem.match.support.shape[0]
    starts = np.cumsum([0, m if point_norm else 3 * m, m, m])
    for start, stop in zip(starts[:-1], starts[1:], strict=True):
        rows = np.asarray(check.analytic)[start:stop]
        assert np.abs(rows[:, :63]).max() > 1e-3 and np.abs(rows[:, 63:]).max() > 1e-3


@pytest.mark.parametrize("point_norm", [True, False])
def test_normal_equations_equal_the_products_of_the_jacobian(body, point_norm):
    """The solver's JᵀJ and Jᵀr, built without J, against those of pose_jacobian (A.2)."""
    rng = np.random.default_rng(5)
    pose = random_pose(rng)
    problem = random_problem(body, pose, rng, point_norm=point_norm)
    J, r = analytic(pose, problem), residual(pose, problem)
    cached = eqx.tree_at(
        lambda p: p.point_moments, problem, point_moments(problem), is_leaf=lambda x: x is None
    )
    # Rows sorted by body branch, JᵀJ from per-branch blocks (as relax_pose does): JᵀJ and Jᵀr
    # do not depend on the order of the rows.
    dense = np.zeros((problem.skin.weights.shape[0], 21))
    np.put_along_axis(dense, np.asarray(problem.skin.segments), problem.skin.weights, axis=1)
    order, branches = branch_order(dense)
    sort = functools.partial(jax.tree_util.tree_map, lambda x: x[order])
    branched = RelaxationProblem(
        skin=sort(cached.skin),
        rest_joints=cached.rest_joints,
        initial_pose=cached.initial_pose,
        match=sort(cached.match),
        weights=cached.weights,
        point_norm=point_norm,
        point_moments=cached.point_moments,
        branches=branches,
    )
    assert len(branches) >= 5 and min(len(c) for *_, c in branches) == 15
    moments = np.asarray(cached.point_moments)  # E^dp's moments, branch by branch: the same
    np.testing.assert_allclose(
        jax.jit(point_moments)(branched), moments, atol=1e-12 * np.abs(moments).max()
    )
    # Per call (one branch of every row), with the moments cached, and by branch with the levers'
    # weights cached too (as relax_pose does): the same products.
    levered = eqx.tree_at(
        lambda p: p.lever_weights, branched, lever_weights(branched), is_leaf=lambda x: x is None
    )
    for args in (problem, cached, levered):
        normal, gradient = jax.jit(pose_normal_equations)(pose, args)
        np.testing.assert_allclose(
            normal, J.T @ J, rtol=0, atol=1e-12 * float(jnp.abs(J.T @ J).max())
        )
        np.testing.assert_allclose(
            gradient, J.T @ r, rtol=0, atol=1e-12 * float(jnp.abs(J.T @ r).max())
        )


def test_vertex_on_its_target_gives_finite_equal_jacobians():
    """The norm form of E^dp has a cone at zero distance: both Jacobians give 0 there, no NaN."""
    rng = np.random.default_rng(3)
    m, n = 6, 66
    V = jnp.asarray(rng.standard_normal((m, 3)))
    A = jnp.asarray(rng.standard_normal((m, 3, n)))  # v(θ) = V + A θ, exactly V at θ = 0
    normals = rng.standard_normal((m, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    match = Correspondence(
        targets=V.at[1:].add(0.01),  # vertex 0 sits on its target
        normals=jnp.asarray(normals),
        offsets=jnp.zeros(m),
        support=jnp.ones(m),
    )
    theta0 = jnp.zeros(n)

    def residual_of_pose(theta):
        vertices = V + jnp.einsum("mdn,n->md", A, theta)
        return relaxation_residual(vertices, theta, theta0, match, EnergyWeights(), point_norm=True)

    J = relaxation_jacobian(V, A, match, EnergyWeights(), point_norm=True)
    auto = jax.jacfwd(residual_of_pose)(theta0)
    assert np.all(np.isfinite(J)) and np.all(np.isfinite(auto))
    np.testing.assert_array_equal(J[0], 0.0)
    np.testing.assert_allclose(J, auto, atol=1e-12 * float(jnp.abs(auto).max()))


def test_sparse_skin_equals_the_dense_body_skinning(body):
    """The support's sparse skin and Jacobian against ergojax.body's dense ones (all 21 weights)."""
    rng = np.random.default_rng(4)
    pose = random_pose(rng)
    rows = rng.choice(body.rest_vertices.shape[0], 64, replace=False)
    V0, W = body.rest_vertices[rows], body.weights[rows]
    skin = sparse_skin(V0, W)
    assert skin.segments.shape[1] < W.shape[1]  # the skin is sparse
    rotations, origins = bodylib.forward_kinematics(body.rest_joints, pose)
    np.testing.assert_allclose(
        skin_vertices(skin, body.rest_joints, rotations, origins),
        bodylib.blend_vertices(V0, W, body.rest_joints, rotations, origins),
        atol=1e-13,
    )
    np.testing.assert_allclose(
        bodylib.skinning_jacobian(
            skin.rest_vertices, skin.weights, body.rest_joints, pose, segments=skin.segments
        ),
        bodylib.skinning_jacobian(V0, W, body.rest_joints, pose),
        atol=1e-12,
    )


@pytest.mark.parametrize("point_norm", [True, False])
def test_lift_normal_equations_equal_those_of_autodiff(body, point_norm):
    """The root-translation lift's closed-form JᵀJ, Jᵀr against jax.jacfwd of its residual."""
    rng = np.random.default_rng(6)
    pose = random_pose(rng)
    problem = random_problem(body, pose, rng, point_norm=point_norm)
    args = (problem, posed_support(pose, problem), pose)
    translation = pose[-3:] + jnp.asarray(rng.uniform(-0.01, 0.01, 3))
    J = jax.jacfwd(_lift_residual)(translation, args)
    r = _lift_residual(translation, args)
    normal, gradient = _lift_normal_equations(translation, args)
    np.testing.assert_allclose(normal, J.T @ J, rtol=0, atol=1e-12 * float(jnp.abs(J.T @ J).max()))
    np.testing.assert_allclose(
        gradient, J.T @ r, rtol=0, atol=1e-12 * float(jnp.abs(J.T @ r).max())
    )
