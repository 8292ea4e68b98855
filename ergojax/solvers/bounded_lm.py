"""Bounded Levenberg–Marquardt: nonlinear least squares inside a box, bounds honoured exactly.

Minimises ``0.5 * ||r(x)||²`` subject to ``lower <= x <= upper`` (entries may be ``±inf``). Each
step is the projected Newton step of Bertsekas (1982) with the Gauss–Newton Hessian ``JᵀJ`` damped
in Marquardt's scaling (or Levenberg's, ``BoundedLM.scaling``): variables that sit at (or within ε
of) a bound and are pushed outward by the gradient form the active set and take a diagonally
scaled gradient step; the free variables take the damped Gauss–Newton step of their own block;
the trial point is the projection of the sum onto the box. The damping follows the gain ratio
(Nielsen 1999). The iterate never leaves the box, and variables that end on a bound equal it bit
for bit, since projection is ``clip``.

optimistix has no bounds for its multivariate least-squares solvers (ARCHITECTURE.md, rule 4);
this is the bounded solver the inverse-kinematics relaxation of thesis sec. 3.5 needs ("we use
empirically chosen box constraints for the joint angle vector").
"""

import enum
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ergojax.errors import NameLookupError, RangeError, ShapeError

Residual = Callable[[Float[Array, " n"], Any], Float[Array, " m"]]
Jacobian = Callable[[Float[Array, " n"], Any], Float[Array, "m n"]]
NormalEquations = Callable[
    [Float[Array, " n"], Any], tuple[Float[Array, "n n"], Float[Array, " n"]]
]

_MIN_GAIN = 1e-4  # accept a step when it achieves this fraction of the predicted decrease
_MAX_DAMPING = 1e30  # beyond this the step is zero and the step test ends the solve


class LMStatus(enum.IntEnum):
    """Why a bounded Levenberg–Marquardt solve stopped (``BoundedLMResult.status``)."""

    GRADIENT = 0  #: projected gradient below ``gtol``: a first-order (KKT) point
    COST = 1  #: relative decrease of the cost below ``ftol`` (over ``ftol_window`` iterations)
    STEP = 2  #: step below ``xtol`` relative to ``x``
    MAX_STEPS = 3  #: ``max_steps`` reached before any test passed
    NONFINITE = 4  #: the residual or Jacobian at the start is not finite
    INVALID_BOUNDS = 5  #: some ``lower > upper``, or a bound is NaN


_RUNNING = -1


class BoundedLM(eqx.Module):
    """Settings of the bounded Levenberg–Marquardt solver.

    Attributes:
        max_steps: most iterations (each costs one residual evaluation, plus one Jacobian and its
            normal matrix when the step is accepted).
        gtol: stop when ``max |x - clip(x - Jᵀr)| <= gtol`` (the projected gradient; zero exactly
            at a KKT point of the box-constrained problem).
        ftol: stop when an accepted step lowers the cost by less than ``ftol * cost``, or with
            ``ftol_window`` k > 1: when the last k iterations (ending on an accepted step)
            together lowered it by less than ``ftol`` times the cost k iterations ago.
        ftol_window: k of the ``ftol`` test; 1 is the one-step test of MINPACK and scipy. A
            window makes a loose ``ftol`` robust to a single poor step (one small decrease
            between good ones does not end the solve).
        xtol: stop when the step is shorter than ``xtol * (xtol + ||x||)``.
        initial_damping: μ₀, relative to the running maximum of ``diag(JᵀJ)`` (Marquardt scaling).
        active_tolerance: ε of the ε-active set (in units of ``x``), capped by the projected
            gradient norm so that it vanishes at a solution (Bertsekas 1982).
        scaling: the damping matrix D in ``JᵀJ + μ D``. ``"marquardt"``: the running max of
            ``diag(JᵀJ)`` (invariant to the units of each variable). ``"levenberg"``: the largest
            entry of ``diag(JᵀJ)`` at the current ``x`` times the identity; better when some
            variables are barely determined by the residual (small ``diag(JᵀJ)``), which
            Marquardt's scaling barely damps, so their steps overshoot and get rejected.
    """

    max_steps: int = eqx.field(static=True, default=100)
    gtol: float = eqx.field(static=True, default=1e-10)
    ftol: float = eqx.field(static=True, default=1e-12)
    ftol_window: int = eqx.field(static=True, default=1)
    xtol: float = eqx.field(static=True, default=1e-12)
    initial_damping: float = eqx.field(static=True, default=1e-3)
    active_tolerance: float = eqx.field(static=True, default=1e-3)
    scaling: str = eqx.field(static=True, default="marquardt")


class BoundedLMResult(eqx.Module):
    """Solution of a bounded nonlinear least-squares problem.

    Attributes:
        x: the solution [n], inside ``[lower, upper]``.
        cost: ``0.5 * ||r(x)||²`` (the convention of ``scipy.optimize.least_squares``).
        residual: ``r(x)`` [m].
        projected_gradient: ``x - clip(x - Jᵀr, lower, upper)`` [n]; zero at a KKT point.
        active: variables held at a bound by the gradient at the solution [n].
        status: an ``LMStatus`` code (int32 scalar).
        num_steps: iterations taken.
        cost_history: cost at the start and after each iteration [max_steps + 1]; NaN after
            the last.
        damping_history: μ at the start and after each iteration [max_steps + 1]; NaN after
            the last.
    """

    x: Float[Array, " n"]
    cost: Float[Array, ""]
    residual: Float[Array, " m"]
    projected_gradient: Float[Array, " n"]
    active: Bool[Array, " n"]
    status: Int[Array, ""]
    num_steps: Int[Array, ""]
    cost_history: Float[Array, " S"]
    damping_history: Float[Array, " S"]

    @property
    def converged(self) -> Bool[Array, ""]:
        """True when a convergence test (gradient, cost or step) ended the solve."""
        return self.status <= LMStatus.STEP


class _State(NamedTuple):
    x: Float[Array, " n"]
    residual: Float[Array, " m"]
    cost: Float[Array, ""]
    normal: Float[Array, "n n"]  # JᵀJ
    gradient: Float[Array, " n"]  # Jᵀr
    fresh: Bool[Array, ""]  # `normal` and `gradient` were evaluated at `x`
    damping: Float[Array, ""]  # μ, relative to `scale`
    growth: Float[Array, ""]  # ν: factor applied to μ after the next rejection
    scale: Float[Array, " n"]  # running max of diag(JᵀJ), or its max entry now (BoundedLM.scaling)
    step: Int[Array, ""]
    pending: Int[Array, ""]  # a cost or step test passed: stop once J is evaluated at x
    status: Int[Array, ""]  # _RUNNING while iterating
    cost_history: Float[Array, " S"]
    damping_history: Float[Array, " S"]


def _projected_gradient(x, gradient, lower, upper):
    return x - jnp.clip(x - gradient, lower, upper)


def _active_set(x, gradient, lower, upper, epsilon):
    return ((x <= lower + epsilon) & (gradient > 0)) | ((x >= upper - epsilon) & (gradient < 0))


def _damped_step(normal, gradient, scale, damping, active):
    """Projected-Newton direction: damped Gauss–Newton on the free block, scaled gradient else."""
    damped = normal + damping * jnp.diag(scale)
    free = ~active
    system = jnp.where(free[:, None] & free[None, :], damped, 0.0)
    system = system + jnp.diag(jnp.where(active, jnp.diag(damped), 0.0))
    return -cho_solve(cho_factor(system), gradient)


def _iterate(state: _State, fn, normal_equations, args, lower, upper, solver: BoundedLM) -> _State:
    # JᵀJ and Jᵀr are evaluated at the top of an iteration, once per accepted step (a rejected
    # step reuses them); the loop ends only here, so the result carries those of its own x.
    normal, gradient = jax.lax.cond(
        state.fresh,
        lambda: (state.normal, state.gradient),
        lambda: normal_equations(state.x, args),
    )
    x = state.x
    projected = _projected_gradient(x, gradient, lower, upper)
    status = jnp.select(
        [
            ~(jnp.all(jnp.isfinite(normal)) & jnp.all(jnp.isfinite(gradient))),
            jnp.max(jnp.abs(projected), initial=0.0) <= solver.gtol,
            state.pending != _RUNNING,
            state.step >= solver.max_steps,
        ],
        [LMStatus.NONFINITE, LMStatus.GRADIENT, state.pending, LMStatus.MAX_STEPS],
        _RUNNING,
    ).astype(jnp.int32)
    checked = state._replace(
        normal=normal, gradient=gradient, fresh=jnp.asarray(True), status=status
    )

    def take_step() -> _State:
        diagonal = jnp.diag(normal)
        if solver.scaling == "levenberg":
            scale = jnp.full_like(diagonal, jnp.max(diagonal))
        else:
            scale = jnp.maximum(state.scale, diagonal)
        scale = jnp.where(scale > 0, scale, 1.0)
        epsilon = jnp.minimum(solver.active_tolerance, jnp.linalg.norm(projected))
        active = _active_set(x, gradient, lower, upper, epsilon)
        direction = _damped_step(normal, gradient, scale, state.damping, active)

        trial = jnp.clip(x + direction, lower, upper)
        step = trial - x
        trial_residual = fn(trial, args)
        trial_cost = 0.5 * jnp.sum(trial_residual**2)
        predicted = -(gradient @ step + 0.5 * step @ (normal @ step))  # ||J step||² = stepᵀJᵀJ step
        # ½(‖r‖² − ‖r̃‖²) factored: exact where residual entries do not change (e.g. on bounds).
        change = (trial_residual - state.residual) * (trial_residual + state.residual)
        actual = -0.5 * jnp.sum(change)
        gain = jnp.where(predicted > 0, actual / jnp.where(predicted > 0, predicted, 1.0), -1.0)
        accepted = jnp.isfinite(trial_cost) & (gain > _MIN_GAIN)

        shrink = jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
        damping = jnp.where(accepted, state.damping * shrink, state.damping * state.growth)
        damping = jnp.minimum(damping, _MAX_DAMPING)
        cost = jnp.where(accepted, trial_cost, state.cost)
        number = state.step + 1
        if solver.ftol_window == 1:
            cost_small = accepted & (actual <= solver.ftol * state.cost)
        else:  # cost_history[number - k]: the cost k iterations ago (NaN before the start)
            earlier = state.cost_history[jnp.maximum(number - solver.ftol_window, 0)]
            window_full = number >= solver.ftol_window
            cost_small = accepted & window_full & (earlier - cost <= solver.ftol * earlier)
        step_small = jnp.linalg.norm(step) <= solver.xtol * (solver.xtol + jnp.linalg.norm(x))
        return _State(
            x=jnp.where(accepted, trial, x),
            residual=jnp.where(accepted, trial_residual, state.residual),
            cost=cost,
            normal=normal,
            gradient=gradient,
            fresh=~accepted,
            damping=damping,
            growth=jnp.where(accepted, 2.0, 2.0 * state.growth),
            scale=scale,
            step=number,
            pending=jnp.select(
                [cost_small, step_small], [LMStatus.COST, LMStatus.STEP], _RUNNING
            ).astype(jnp.int32),
            status=status,
            cost_history=state.cost_history.at[number].set(cost),
            damping_history=state.damping_history.at[number].set(damping),
        )

    return jax.lax.cond(status == _RUNNING, take_step, lambda: checked)


@eqx.filter_jit
def bounded_least_squares(
    fn: Residual,
    x0: Float[ArrayLike, " n"],
    lower: Float[ArrayLike, " n"],
    upper: Float[ArrayLike, " n"],
    args: Any = None,
    *,
    jac: Jacobian | None = None,
    normal_equations: NormalEquations | None = None,
    solver: BoundedLM | None = None,
) -> BoundedLMResult:
    """Minimise ``0.5 * ||fn(x, args)||²`` subject to ``lower <= x <= upper``.

    Args:
        fn: residual ``fn(x, args) -> r`` [m]; pure and jit-able. Pass data through ``args`` (a
            pytree), not a fresh closure per call, so the compiled solver is reused.
        x0: start [n]; clipped onto the box.
        lower: lower bounds [n] (or a scalar); ``-inf`` for none.
        upper: upper bounds [n] (or a scalar); ``+inf`` for none.
        args: data for ``fn`` and ``jac``.
        jac: Jacobian ``jac(x, args) -> ∂r/∂x`` [m, n]; ``None`` uses ``jax.jacfwd(fn)``. Check a
            hand-written one with ``ergojax.solvers.check_jacobian``.
        normal_equations: ``normal_equations(x, args) -> (JᵀJ [n, n], Jᵀr [n])``, all the solver
            uses of the Jacobian; pass it instead of ``jac`` when the structure of J makes these
            cheaper than forming J (m ≫ n with repeated rows). ``None`` builds them from ``jac``.
        solver: settings; ``None`` means ``BoundedLM()``.

    Returns:
        A ``BoundedLMResult``; ``result.status`` says why the solve stopped (never raises in jit).

    Raises:
        ShapeError: ``x0`` is not a vector, the bounds do not broadcast to it, or ``fn`` does not
            return a vector (checked while tracing).
        NameLookupError: unknown ``solver.scaling``.
        RangeError: ``solver.ftol_window`` is not a positive int.

    Troubleshooting:
        ``MAX_STEPS``: raise ``max_steps`` or inspect ``cost_history``; a residual with a kink (a
        norm at zero) can slow the final steps. ``NONFINITE``: the residual or Jacobian is NaN/inf
        at the clipped start. ``STEP`` with a large ``projected_gradient``: the Jacobian is
        inconsistent with the residual; run ``check_jacobian``.

    References:
        D. P. Bertsekas, "Projected Newton methods for optimization problems with simple
        constraints", SIAM J. Control Optim. 20(2), 1982. H. B. Nielsen, "Damping parameter in
        Marquardt's method", IMM-REP-1999-05, DTU, 1999.

    Example:
        >>> import jax.numpy as jnp
        >>> rosenbrock = lambda x, _: jnp.stack([10 * (x[1] - x[0] ** 2), 1 - x[0]])
        >>> lo, hi = jnp.array([-2.0, -2.0]), jnp.array([0.5, 2.0])
        >>> result = bounded_least_squares(rosenbrock, jnp.array([-1.2, 1.0]), lo, hi)
        >>> print(f"{float(result.x[0]):.3f} {float(result.x[1]):.3f}")
        0.500 0.250
    """
    solver = BoundedLM() if solver is None else solver
    window = solver.ftol_window
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise RangeError(f"ftol_window must be a positive int, got {window!r}.")
    if solver.scaling not in ("marquardt", "levenberg"):
        raise NameLookupError(
            f"unknown BoundedLM scaling {solver.scaling!r}; use 'marquardt' or 'levenberg'."
        )
    x0 = jnp.asarray(x0)
    if x0.ndim != 1 or not jnp.issubdtype(x0.dtype, jnp.floating):
        raise ShapeError(f"x0 must be a float vector [n], got shape {x0.shape} {x0.dtype}.")
    try:
        lower = jnp.broadcast_to(jnp.asarray(lower, x0.dtype), x0.shape)
        upper = jnp.broadcast_to(jnp.asarray(upper, x0.dtype), x0.shape)
    except ValueError as error:
        raise ShapeError(f"lower and upper must broadcast to x0's shape {x0.shape}.") from error
    out = jax.eval_shape(fn, x0, args)
    if out.ndim != 1:
        raise ShapeError(f"fn must return a residual vector [m], got shape {out.shape}.")
    if normal_equations is None:
        jac = jax.jacfwd(fn) if jac is None else jac

        def normal_equations(x, args):
            jacobian = jac(x, args)
            return jacobian.T @ jacobian, jacobian.T @ fn(x, args)

    x = jnp.clip(x0, lower, upper)
    residual = fn(x, args)
    cost = 0.5 * jnp.sum(residual**2)
    history = jnp.full(solver.max_steps + 1, jnp.nan, dtype=x0.dtype)
    damping = jnp.asarray(solver.initial_damping, x0.dtype)
    bad_bounds = jnp.any((lower > upper) | jnp.isnan(lower) | jnp.isnan(upper))
    status = jnp.select(
        [bad_bounds, ~jnp.isfinite(cost)], [LMStatus.INVALID_BOUNDS, LMStatus.NONFINITE], _RUNNING
    ).astype(jnp.int32)
    state = _State(
        x=x,
        residual=residual,
        cost=cost,
        normal=jnp.zeros((x.shape[0], x.shape[0]), x.dtype),
        gradient=jnp.zeros_like(x),
        fresh=jnp.asarray(False),
        damping=damping,
        growth=jnp.asarray(2.0, x0.dtype),
        scale=jnp.zeros_like(x),
        step=jnp.asarray(0, jnp.int32),
        pending=jnp.asarray(_RUNNING, jnp.int32),
        status=status,
        cost_history=history.at[0].set(cost),
        damping_history=history.at[0].set(damping),
    )
    state = jax.lax.while_loop(
        lambda s: s.status == _RUNNING,
        lambda s: _iterate(s, fn, normal_equations, args, lower, upper, solver),
        state,
    )
    gradient = state.gradient
    return BoundedLMResult(
        x=state.x,
        cost=state.cost,
        residual=state.residual,
        projected_gradient=_projected_gradient(state.x, gradient, lower, upper),
        active=_active_set(state.x, gradient, lower, upper, 0.0),
        status=state.status,
        num_steps=state.step,
        cost_history=state.cost_history,
        damping_history=state.damping_history,
    )
