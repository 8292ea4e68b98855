"""The interior-point constrained least-squares solver against Clarabel, closed forms and FD."""

from functools import cache, partial

import cvxpy as cp
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ergojax.errors import ShapeError
from ergojax.solvers import QPStatus, constrained_lsq, inequality_qp

RTOL_X = 1e-6  # Clarabel's own default accuracy is ~1e-8 relative
FD_RTOL = 1e-5

solve_lsq = jax.jit(constrained_lsq)
solve_qp = jax.jit(inequality_qp)


def _random_problem(seed, n=12, k=20, m=30, offset=-1.0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(k, n))
    b = rng.normal(size=k)
    G = rng.normal(size=(m, n))
    h = rng.normal(size=m) + offset
    return A, b, G, h


def _clarabel(A, b, G, h):
    x = cp.Variable(A.shape[1])
    constraint = G @ x >= h
    problem = cp.Problem(cp.Minimize(cp.sum_squares(A @ x - b)), [constraint])
    problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return x.value, constraint.dual_value, problem.value


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_clarabel(seed):
    A, b, G, h = _random_problem(seed, offset=-0.5)
    result = solve_lsq(A, b, G, h)
    x_ref, z_ref, objective_ref = _clarabel(A, b, G, h)
    assert int(result.status) == QPStatus.SOLVED
    assert np.sum(np.asarray(result.slack) < 1e-7) >= 2  # the test exercises active constraints
    np.testing.assert_allclose(result.x, x_ref, rtol=RTOL_X, atol=RTOL_X)
    np.testing.assert_allclose(result.multipliers, z_ref, rtol=RTOL_X, atol=1e-6)
    np.testing.assert_allclose(result.objective, objective_ref, rtol=1e-8)
    assert float(result.primal_residual) < 1e-9
    assert float(result.dual_residual) < 1e-7


def test_projection_onto_orthant_closed_form():
    # min ||x − c||² s.t. x ≥ 0 has x = max(c, 0) and multipliers 2 max(−c, 0).
    c = jnp.array([1.5, -2.0, 0.25, -0.5, 3.0])
    eye = jnp.eye(5)
    result = solve_lsq(eye, c, eye, jnp.zeros(5))
    np.testing.assert_allclose(result.x, np.maximum(c, 0), atol=1e-9)
    np.testing.assert_allclose(result.multipliers, 2 * np.maximum(-c, 0), atol=1e-8)


def test_without_constraints_is_least_squares():
    A, b, _, _ = _random_problem(3)
    result = solve_lsq(A, b, jnp.zeros((0, A.shape[1])), jnp.zeros(0))
    np.testing.assert_allclose(result.x, np.linalg.lstsq(A, b, rcond=None)[0], rtol=1e-10)
    assert int(result.status) == QPStatus.SOLVED


def test_regularization_is_ridge():
    A, b, _, _ = _random_problem(4)
    lam = 0.7
    G = jnp.zeros((1, A.shape[1]))
    result = solve_lsq(A, b, G, -jnp.ones(1), regularization=lam)
    ridge = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ b)
    np.testing.assert_allclose(result.x, ridge, rtol=1e-8)


def test_infeasible_is_reported_without_nan():
    # x ≥ 1 and −x ≥ 0 cannot both hold.
    G = jnp.array([[1.0], [-1.0]])
    h = jnp.array([1.0, 0.0])
    result = solve_qp(jnp.eye(1), jnp.zeros(1), G, h)
    assert int(result.status) == QPStatus.INFEASIBLE
    assert np.isfinite(np.asarray(result.x)).all()


def test_vmap_over_right_hand_sides():
    A, b, G, h = _random_problem(5)
    bs = jnp.stack([b, 2 * b, -b])
    batched = jax.jit(jax.vmap(constrained_lsq, in_axes=(None, 0, None, None)))(A, bs, G, h)
    for i in range(3):
        # vmap runs every solve until the slowest converges: equal to the tolerance, not bitwise.
        np.testing.assert_allclose(batched.x[i], solve_lsq(A, bs[i], G, h).x, rtol=1e-7)


def test_solution_derivatives_match_central_differences():
    A, b, G, h = _random_problem(6, offset=-0.5)
    weights = jnp.asarray(np.random.default_rng(7).normal(size=A.shape[1]))

    @jax.jit
    def loss(A, b, G, h):
        return weights @ constrained_lsq(A, b, G, h, tol=1e-10).x

    # Strict complementarity: the active set, hence the derivative, is locally constant.
    solution = solve_lsq(A, b, G, h)
    assert np.min(np.maximum(solution.slack, solution.multipliers)) > 1e-2
    assert np.sum(np.asarray(solution.slack) < 1e-8) >= 3
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(A, b, G, h)
    rng = np.random.default_rng(8)
    eps = 1e-3  # x is smooth (rational) in the data while the active set holds
    for i, arg in enumerate((A, b, G, h)):
        direction = rng.normal(size=arg.shape)
        args_plus = [A, b, G, h]
        args_minus = [A, b, G, h]
        args_plus[i] = arg + eps * direction
        args_minus[i] = arg - eps * direction
        central = (loss(*args_plus) - loss(*args_minus)) / (2 * eps)
        np.testing.assert_allclose(np.sum(grads[i] * direction), central, rtol=FD_RTOL)


def test_forward_mode_matches_reverse_mode():
    A, b, G, h = _random_problem(9, offset=-0.5)

    def solution(b):
        return constrained_lsq(A, b, G, h).x

    jacobian_forward = jax.jit(jax.jacfwd(solution))(b)
    jacobian_reverse = jax.jit(jax.jacrev(solution))(b)
    np.testing.assert_allclose(jacobian_forward, jacobian_reverse, rtol=1e-9, atol=1e-12)


def test_bad_shapes_raise():
    A, b, G, h = _random_problem(10)
    with pytest.raises(ShapeError, match="G must be"):
        constrained_lsq(A, b, G[:, :-1], h)
    with pytest.raises(ShapeError, match="b"):
        constrained_lsq(A, b[:-1], G, h)
    with pytest.raises(ShapeError, match="dtype"):
        inequality_qp(jnp.eye(2), jnp.zeros(2), jnp.eye(2, dtype=jnp.float32), jnp.zeros(2))
    with pytest.raises(ShapeError, match="x_start"):
        inequality_qp(jnp.eye(2), jnp.zeros(2), jnp.eye(2), jnp.zeros(2), x_start=jnp.zeros(3))


def test_structured_products_give_the_dense_solution():
    # `products` and `weighted_gram` replace the dense products with G inside the iterations:
    # the same iterates.
    A, b, G, h = (jnp.asarray(a) for a in _random_problem(3, offset=-0.5))
    P, q = 2.0 * A.T @ A, -2.0 * A.T @ b
    dense = solve_lsq(A, b, G, h)  # the same QP, compiled for test_matches_clarabel
    # The products as a gather and a segment sum over G's entries, not G @ x.
    row, col = np.nonzero(np.ones(G.shape))
    values = G[row, col]

    def times(x):
        return jax.ops.segment_sum(values * x[col], row, G.shape[0])

    def transpose_times(z):
        return jax.ops.segment_sum(values * z[row], col, G.shape[1])

    # `weighted_gram` adds Gᵀ diag(d) G into P; only its upper triangle may be read, so the
    # strictly lower part is filled with garbage here.
    lower = jnp.tril(jnp.ones((G.shape[1],) * 2), -1)

    def newton_matrix(d, M):
        return jnp.where(lower > 0, jnp.nan, M + G.T @ (d[:, None] * G))

    structured = jax.jit(
        partial(inequality_qp, products=(times, transpose_times), weighted_gram=newton_matrix)
    )(P, q, G, h)
    assert structured.status == QPStatus.SOLVED
    assert int(structured.iterations) == int(dense.iterations)
    np.testing.assert_allclose(structured.x, dense.x, rtol=1e-10, atol=1e-12)


@cache
def _many_rows_problem():
    """A fitting step's shape: 40 unknowns, 400 rows, a tenth of them active at the solution;
    ``(P, q, G, h)`` of ``||Ax − b||²`` and Clarabel's ``x`` and multipliers."""
    rng = np.random.default_rng(0)
    n, k, m = 40, 60, 400
    A, b, G = rng.normal(size=(k, n)), rng.normal(size=k), rng.normal(size=(m, n))
    h = G @ rng.normal(size=n) - rng.exponential(size=m)  # feasible: that point satisfies all
    x_ref, z_ref, _ = _clarabel(A, b, G, h)
    assert np.sum(z_ref > 1e-6) >= 30
    return 2.0 * A.T @ A, -2.0 * A.T @ b, G, h, x_ref, z_ref


def test_centrality_correctors_shorten_the_solve():
    # With Gondzio's correctors (the default) and with Mehrotra's predictor–corrector alone,
    # the solution is Clarabel's, and the correctors take fewer iterations.
    P, q, G, h, x_ref, z_ref = _many_rows_problem()
    plain = jax.jit(partial(inequality_qp, correctors=0))(P, q, G, h)
    corrected = solve_qp(P, q, G, h)
    for result in (plain, corrected):
        assert int(result.status) == QPStatus.SOLVED
        np.testing.assert_allclose(result.x, x_ref, rtol=RTOL_X, atol=RTOL_X)
        np.testing.assert_allclose(result.multipliers, z_ref, rtol=RTOL_X, atol=1e-6)
    assert int(corrected.iterations) < int(plain.iterations)


def test_start_point_changes_the_path_not_the_solution():
    # `x_start` replaces the penalty solution of Mehrotra's start: from near the solution
    # (as a loop's linearisation point is) the solve is shorter than the cold start; from
    # anywhere it reaches Clarabel's solution.
    P, q, G, h, x_ref, z_ref = _many_rows_problem()
    rng = np.random.default_rng(1)
    cold = solve_qp(P, q, G, h)
    near = solve_qp(P, q, G, h, x_start=x_ref + 1e-2 * rng.normal(size=x_ref.shape))
    far = solve_qp(P, q, G, h, x_start=10.0 * rng.normal(size=x_ref.shape))
    for result in (cold, near, far):
        assert int(result.status) == QPStatus.SOLVED
        np.testing.assert_allclose(result.x, x_ref, rtol=RTOL_X, atol=RTOL_X)
        # An inactive row's multiplier is ≈ gap / slack, which a start far off leaves larger.
        np.testing.assert_allclose(result.multipliers, z_ref, rtol=RTOL_X, atol=1e-5)
    assert int(near.iterations) < int(cold.iterations)


def test_weakly_active_row_derivative_follows_the_returned_point():
    # min ½||x − c||² s.t. x ≥ 0 with c_0 = −1e-6: row 0 is active with a multiplier of 1e-6,
    # so at tol 1e-10 its s and z are both small and the returned x_0 = s_0 moves with c_0
    # (s (s − c) = μ on the central path). Its derivative is the returned point's at fixed
    # products s z, not the 0 of the exact, hard constraint (the last products move with c
    # too: measured 2 % apart); the other rows are strictly inactive or active.
    c = jnp.array([-1e-6, 0.3, -0.4])
    P, G, h = jnp.eye(3), jnp.eye(3), jnp.zeros(3)
    solve = jax.jit(lambda c: inequality_qp(P, -c, G, h, tol=1e-10).x)
    result = inequality_qp(P, -c, G, h, tol=1e-10)
    assert 1e-9 < result.slack[0] < result.multipliers[0] < 1e-5
    _, tangent = jax.jvp(solve, (c,), (jnp.array([1.0, 0.0, 0.0]),))
    eps = 1e-10
    central = (solve(c.at[0].add(eps)) - solve(c.at[0].add(-eps))) / (2 * eps)
    np.testing.assert_allclose(tangent, central, rtol=0.05, atol=1e-6)
    assert 0.05 < tangent[0] < 0.95  # neither held (0) nor free (1)
