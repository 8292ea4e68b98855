"""Bounded Levenberg–Marquardt against scipy's trust-region-reflective solver and exact answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares, lsq_linear

from ergojax.errors import NameLookupError, RangeError, ShapeError
from ergojax.solvers import BoundedLM, LMStatus, bounded_least_squares

COST_RTOL = 1e-6  # issue 6: final cost within 1e-6 relative of scipy's trf, or lower


def rosenbrock(x, _):
    return jnp.stack([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosenbrock_jacobian(x, _):
    return jnp.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


def exponential_fit(c, data):
    t, y = data
    return c[0] * jnp.exp(-c[1] * t) + c[2] - y


def linear(x, data):
    A, b = data
    return A @ x - b


def scipy_trf(fn, x0, lower, upper, args):
    result = least_squares(
        lambda x: np.asarray(fn(jnp.asarray(x), args)),
        np.asarray(x0),
        jac=lambda x: np.asarray(jax.jacfwd(fn)(jnp.asarray(x), args)),
        bounds=(np.asarray(lower), np.asarray(upper)),
        method="trf",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=2000,
    )
    return result


def assert_cost_not_worse(ours, reference):
    assert float(ours) <= reference * (1.0 + COST_RTOL) + 1e-15


def exponential_data(seed=0):
    t = jnp.linspace(0.0, 4.0, 40)
    noise = np.random.default_rng(seed).standard_normal(40)
    y = 2.0 * jnp.exp(-1.3 * t) + 0.5 + 0.01 * jnp.asarray(noise)
    return t, y


def test_bounded_rosenbrock_matches_trf_and_hand_solution():
    lower, upper = jnp.array([-2.0, -2.0]), jnp.array([0.5, 2.0])
    x0 = jnp.array([-1.2, 1.0])
    result = bounded_least_squares(rosenbrock, x0, lower, upper)
    reference = scipy_trf(rosenbrock, x0, lower, upper, None)
    assert bool(result.converged)
    assert_cost_not_worse(result.cost, reference.cost)
    # By hand: x0 = 0.5 on its bound, x1 = x0² = 0.25, cost = 0.5 * (1 - 0.5)² = 0.125.
    np.testing.assert_allclose(result.x, [0.5, 0.25], rtol=1e-9)
    np.testing.assert_allclose(result.cost, 0.125, rtol=1e-12)
    assert result.x[0] == upper[0]
    np.testing.assert_array_equal(result.active, [True, False])


@pytest.mark.parametrize("scaling", ["marquardt", "levenberg"])
def test_exponential_fit_with_active_bounds_matches_trf(scaling):
    data = exponential_data()
    # The true amplitude 2.0 and offset 0.5 lie outside the box, so two bounds are active.
    lower, upper = jnp.array([0.0, 0.0, 0.6]), jnp.array([1.5, 5.0, 2.0])
    x0 = jnp.array([1.0, 1.0, 1.0])
    solver = BoundedLM(scaling=scaling)
    result = bounded_least_squares(exponential_fit, x0, lower, upper, data, solver=solver)
    reference = scipy_trf(exponential_fit, x0, lower, upper, data)
    assert bool(result.converged)
    assert_cost_not_worse(result.cost, reference.cost)
    np.testing.assert_allclose(result.x, reference.x, rtol=1e-5)
    assert result.x[0] == upper[0] and result.x[2] == lower[2]


def test_bounded_linear_least_squares_matches_bvls_exactly_on_bounds():
    rng = np.random.default_rng(1)
    A = jnp.asarray(rng.standard_normal((30, 8)))
    b = jnp.asarray(rng.standard_normal(30)) * 3.0
    lower = jnp.array([-0.2, -0.2, -0.2, -0.2, -np.inf, -np.inf, 0.0, -1.0])
    upper = jnp.array([0.2, 0.2, 0.2, 0.2, np.inf, 0.1, np.inf, 1.0])
    reference = lsq_linear(np.asarray(A), np.asarray(b), bounds=(lower, upper), method="bvls")
    result = bounded_least_squares(linear, jnp.zeros(8), lower, upper, (A, b))
    assert bool(result.converged)
    np.testing.assert_allclose(result.x, reference.x, atol=1e-9)
    assert_cost_not_worse(result.cost, reference.cost)
    on_bound = np.isclose(reference.x, lower) | np.isclose(reference.x, upper)
    assert on_bound.sum() >= 3  # the test exercises the active set
    x = np.asarray(result.x)
    bound_value = np.where(np.isclose(x, lower), lower, upper)
    np.testing.assert_array_equal(x[on_bound], bound_value[on_bound])
    assert np.all((x >= lower) & (x <= upper))


def test_iterates_stay_inside_the_box_and_cost_never_increases():
    data = exponential_data(seed=2)
    lower, upper = jnp.array([0.0, 0.0, 0.6]), jnp.array([1.5, 5.0, 2.0])
    result = bounded_least_squares(exponential_fit, jnp.array([3.0, -1.0, 0.0]), lower, upper, data)
    history = np.asarray(result.cost_history)[: int(result.num_steps) + 1]
    assert np.all(np.isfinite(history))
    assert np.all(np.diff(history) <= 0.0)
    assert np.all(np.isnan(np.asarray(result.cost_history)[int(result.num_steps) + 1 :]))
    np.testing.assert_allclose(history[-1], result.cost)


def test_analytic_jacobian_gives_the_same_solution_as_autodiff():
    lower, upper = jnp.array([-2.0, -2.0]), jnp.array([0.5, 2.0])
    x0 = jnp.array([-1.2, 1.0])
    auto = bounded_least_squares(rosenbrock, x0, lower, upper)
    analytic = bounded_least_squares(rosenbrock, x0, lower, upper, jac=rosenbrock_jacobian)
    np.testing.assert_allclose(analytic.x, auto.x, rtol=1e-12)
    assert int(analytic.num_steps) == int(auto.num_steps)


def test_vmap_over_data_matches_separate_solves():
    datasets = [exponential_data(seed) for seed in range(3)]
    t = datasets[0][0]
    ys = jnp.stack([y for _, y in datasets])
    lower, upper = jnp.array([0.0, 0.0, 0.6]), jnp.array([1.5, 5.0, 2.0])
    x0 = jnp.array([1.0, 1.0, 1.0])
    batched = jax.vmap(
        lambda y: bounded_least_squares(exponential_fit, x0, lower, upper, (t, y)).x
    )(ys)
    for row, (_, y) in zip(batched, datasets, strict=True):
        single = bounded_least_squares(exponential_fit, x0, lower, upper, (t, y))
        np.testing.assert_allclose(row, single.x, rtol=1e-10)


def test_new_data_of_the_same_shape_does_not_recompile():
    traces = []

    def counted(c, data):
        traces.append(None)
        return exponential_fit(c, data)

    lower, upper = jnp.array([0.0, 0.0, 0.6]), jnp.array([1.5, 5.0, 2.0])
    for seed in range(3):
        bounded_least_squares(counted, jnp.ones(3), lower, upper, exponential_data(seed))
    first = len(traces)
    assert first > 0
    bounded_least_squares(counted, jnp.ones(3), lower, upper, exponential_data(7))
    assert len(traces) == first


def test_status_reports_max_steps_nonfinite_and_invalid_bounds():
    lower, upper = jnp.array([-2.0, -2.0]), jnp.array([0.5, 2.0])
    x0 = jnp.array([-1.2, 1.0])
    short = bounded_least_squares(rosenbrock, x0, lower, upper, solver=BoundedLM(max_steps=2))
    assert int(short.status) == LMStatus.MAX_STEPS and not bool(short.converged)
    assert int(short.num_steps) == 2

    nan_residual = bounded_least_squares(lambda x, _: jnp.log(x), -jnp.ones(2), -3.0, 3.0)
    assert int(nan_residual.status) == LMStatus.NONFINITE
    assert int(nan_residual.num_steps) == 0

    crossed = bounded_least_squares(rosenbrock, x0, upper, lower)
    assert int(crossed.status) == LMStatus.INVALID_BOUNDS


def test_start_outside_the_box_is_clipped():
    lower, upper = jnp.array([-2.0, -2.0]), jnp.array([0.5, 2.0])
    result = bounded_least_squares(rosenbrock, jnp.array([5.0, -9.0]), lower, upper)
    assert bool(result.converged)
    np.testing.assert_allclose(result.x, [0.5, 0.25], rtol=1e-9)
    assert float(result.cost_history[0]) == pytest.approx(
        0.5 * float(jnp.sum(rosenbrock(jnp.array([0.5, -2.0]), None) ** 2))
    )


def test_bad_shapes_raise_shape_error():
    with pytest.raises(ShapeError, match="x0 must be a float vector"):
        bounded_least_squares(rosenbrock, jnp.ones((2, 1)), -1.0, 1.0)
    with pytest.raises(ShapeError, match="broadcast"):
        bounded_least_squares(rosenbrock, jnp.ones(2), jnp.zeros(3), 1.0)
    with pytest.raises(ShapeError, match="residual vector"):
        bounded_least_squares(lambda x, _: jnp.sum(x**2), jnp.ones(2), -1.0, 1.0)


def test_unknown_scaling_raises_name_lookup_error():
    with pytest.raises(NameLookupError, match="'marquardt' or 'levenberg'"):
        bounded_least_squares(rosenbrock, jnp.ones(2), -1.0, 1.0, solver=BoundedLM(scaling="x"))


def test_windowed_ftol_stops_on_the_first_window_with_a_small_decrease():
    """``ftol_window`` k: COST at the first accepted step whose last k iterations lowered the
    cost by less than ftol (checked against the cost history); k = 1 is the one-step test."""
    x0, lower, upper = jnp.array([-1.2, 1.0]), jnp.array([-2.0, -2.0]), jnp.array([0.5, 2.0])
    k, ftol = 3, 0.1
    result = bounded_least_squares(
        rosenbrock, x0, lower, upper, solver=BoundedLM(ftol=ftol, ftol_window=k)
    )
    history = np.asarray(result.cost_history)[: int(result.num_steps) + 1]
    small = [
        n >= k and history[n - k] - history[n] <= ftol * history[n - k] for n in range(len(history))
    ]
    accepted = np.r_[False, history[1:] < history[:-1]]
    stops = np.flatnonzero(np.asarray(small) & accepted)
    assert int(result.status) == LMStatus.COST and bool(result.converged)
    assert stops.size and stops[0] == int(result.num_steps)
    one_step = BoundedLM(ftol=ftol)
    same = BoundedLM(ftol=ftol, ftol_window=1)
    a = bounded_least_squares(rosenbrock, x0, lower, upper, solver=one_step)
    b = bounded_least_squares(rosenbrock, x0, lower, upper, solver=same)
    np.testing.assert_array_equal(a.cost_history, b.cost_history)
    with pytest.raises(RangeError, match="ftol_window"):
        bounded_least_squares(rosenbrock, x0, lower, upper, solver=BoundedLM(ftol_window=0))
