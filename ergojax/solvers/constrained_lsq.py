"""Dense primal–dual interior-point solver for inequality-constrained least squares.

Solves the convex quadratic program

    min_x  ½ xᵀ P x + qᵀ x   subject to   G x ≥ h,

and, through it, the constrained linear least-squares problem of thesis eq. 3.1
``min ||A x − b||² + λ||x||²  s.t.  G x ≥ h`` (MATLAB's ``lsqlin``, which the thesis uses,
runs an interior-point method too). The method is Mehrotra's predictor–corrector on the slack
form ``G x − s = h, s ≥ 0`` (Nocedal & Wright 2006, Alg. 16.4) with Gondzio's centrality
correctors (Colombo & Gondzio 2008): every iteration factors the reduced Newton matrix
``P + Gᵀ diag(z / s) G`` once (Cholesky, n × n) and uses it for the affine and the centred
step and for up to ``correctors`` corrections of the latter, each only a solve. It is meant for
a few hundred unknowns and thousands of constraints, the size of one surface-fitting step
(sec. 3.4, A.1), where the factorisation is the cost of an iteration.

The solution is differentiable with respect to ``P, q, G, h`` by implicit differentiation of
the KKT conditions at the solution (Amos & Kolter 2017, OptNet): no unrolling.
"""

import enum
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve
from jaxtyping import Array, ArrayLike, Float, Int

from ergojax.errors import ShapeError

_STEP_TO_BOUNDARY = 0.99  # fraction of the longest feasible step taken (keeps s, z > 0)
# Gondzio's centrality correctors (Colombo & Gondzio 2008): a corrector aims at the step
# min(1, growth · α + reach), moves the products s_i z_i outside [band, 1/band] · σμ back to
# the band's edge, and is kept where its step is at least α + gain · (aim − α). Chosen on
# the ten QPs of the surface-fitting benchmark's fit: 74 iterations instead of 102.
_CORRECTOR_GROWTH = 1.5
_CORRECTOR_REACH = 0.1
_CORRECTOR_BAND = 0.3
_CORRECTOR_GAIN = 0.1
# The derivative holds a row as an equality where its barrier weight z/s exceeds this (its
# slack then moves 1e-6 as much as its multiplier); the other rows keep their barrier curvature.
_HARD_ROW = 1e6


class QPStatus(enum.IntEnum):
    """Why an interior-point solve stopped (``ConstrainedLSQResult.status``)."""

    SOLVED = 0  #: primal, dual residuals and the duality gap below ``tol`` (relative)
    MAX_ITERATIONS = 1  #: ``max_iterations`` reached before the tolerances were met
    NUMERICAL_ERROR = 2  #: the Newton matrix lost positive definiteness or a value is not finite
    INFEASIBLE = 3  #: a Farkas certificate z ≥ 0, Gᵀz ≈ 0, hᵀz > 0 was found: no x has Gx ≥ h


class ConstrainedLSQResult(eqx.Module):
    """Solution of ``min ½ xᵀPx + qᵀx  s.t.  Gx ≥ h`` (or of the least-squares form).

    Attributes:
        x: the minimiser [n].
        multipliers: Lagrange multipliers z ≥ 0 of ``G x ≥ h`` [m] (of the problem as posed:
            for `constrained_lsq` they belong to ``||Ax − b||² + λ||x||²``).
        slack: ``G x − h`` at the solution [m] (≥ 0 up to ``primal_residual``).
        objective: the objective at ``x`` (``||Ax − b||² + λ||x||²`` for `constrained_lsq`).
        primal_residual: ``max(0, max(h − G x))``, the largest constraint violation.
        dual_residual: ``||P x + q − Gᵀ z||∞``, the stationarity error.
        gap: ``sᵀ z / m``, the mean complementarity product.
        iterations: interior-point iterations taken.
        status: a `QPStatus` code.
    """

    x: Float[Array, " n"]
    multipliers: Float[Array, " m"]
    slack: Float[Array, " m"]
    objective: Float[Array, ""]
    primal_residual: Float[Array, ""]
    dual_residual: Float[Array, ""]
    gap: Float[Array, ""]
    iterations: Int[Array, ""]
    status: Int[Array, ""]


class _State(eqx.Module):
    x: Float[Array, " n"]
    s: Float[Array, " m"]  # slack of G x − s = h
    z: Float[Array, " m"]  # multipliers
    r_dual: Float[Array, " n"]  # P x + q − Gᵀ z
    r_primal: Float[Array, " m"]  # G x − s − h
    iteration: Int[Array, ""]
    status: Int[Array, ""]  # −1 while running


def inequality_qp(
    P: Float[ArrayLike, "n n"],
    q: Float[ArrayLike, " n"],
    G: Float[ArrayLike, "m n"],
    h: Float[ArrayLike, " m"],
    *,
    tol: float | Float[ArrayLike, ""] = 1e-9,
    max_iterations: int = 60,
    correctors: int = 3,
    x_start: Float[ArrayLike, " n"] | None = None,
    weighted_gram: Callable[[Float[Array, " m"], Float[Array, "n n"]], Float[Array, "n n"]]
    | None = None,
    products: tuple[Callable[[Float[Array, " n"]], Float[Array, " m"]], Callable] | None = None,
    largest_entry: Float[ArrayLike, ""] | None = None,
) -> ConstrainedLSQResult:
    """Minimise ``½ xᵀPx + qᵀx`` subject to ``G x ≥ h`` with a primal–dual interior-point method.

    Pure JAX: jit-able and vmappable; it never raises inside jit, a failure comes back as
    ``status``. ``x`` is differentiable (forward and reverse mode) with respect to ``P, q, G, h``
    through the KKT conditions at the solution.

    Args:
        P: symmetric positive definite Hessian [n, n] (semidefinite works where ``[P; G]`` has
            full column rank).
        q: linear term [n].
        G: constraint matrix [m, n].
        h: constraint bounds [m].
        tol: relative tolerance on the primal and dual residuals and the duality gap (may
            be traced, e.g. to tighten the solves of a loop as it converges).
        max_iterations: most interior-point iterations (usually 10–25 are taken).
        correctors: most centrality correctors per iteration (Gondzio's; 0: Mehrotra's
            predictor–corrector alone). Each costs a solve with the iteration's factorisation
            and is kept only where it lengthens the step enough: on the QPs of a surface fit,
            3 took 27 % fewer iterations than none, at about a tenth of an iteration each.
        x_start: where the start's slacks ``G x − h`` and multipliers are taken, in place of
            Mehrotra's penalty solution (which costs a factorisation); e.g. the iterate a
            loop linearised the problem at (at least one iteration is then taken, so the
            result is never the start itself). The solution does not depend on it. On the
            surface fit's QPs, starting at the linearisation point took 62 iterations instead
            of 74 (16 % fewer), besides the factorisation saved per solve.
        weighted_gram: ``(d, M) ↦ M + Gᵀ diag(d) G`` [n, n] computed from the structure of
            ``G`` (the cost of every iteration; e.g. rows that are Kronecker products of sparse
            stencils); default the dense product, m n² per iteration. ``M`` is ``P`` (given so
            that a scattered product can add into a copy of it rather than into zeros). Only
            the result's upper triangle (with the diagonal) is read: the strictly lower part
            may hold anything.
        products: ``(x ↦ G x, z ↦ Gᵀ z)`` computed from the structure of ``G`` (three of
            each per iteration and one per corrector; for sparse rows far cheaper than the
            dense m × n products, which are the default). The derivative and the returned
            residuals use ``G`` itself.
        largest_entry: ``max |G_ij|`` where the structure gives it (the scale of the
            infeasibility test); default computed from ``G``. With it, ``weighted_gram`` and
            ``products``, the iterations never read ``G``: a caller that takes neither the
            derivative nor the residuals lets XLA drop a dense ``G`` it built.

    Returns:
        A `ConstrainedLSQResult`.

    Raises:
        ShapeError: the shapes of ``P, q, G, h`` do not match (checked at trace time).

    Troubleshooting:
        ``MAX_ITERATIONS`` with a large ``primal_residual`` means the constraints are
        (nearly) infeasible; a ``NUMERICAL_ERROR`` means ``P + GᵀDG`` stopped being positive
        definite, usually a singular ``P`` with constraints that do not fix every direction:
        add a small regularisation to ``P``. Rows of ``G`` of very different norms slow the
        method down; scale them to comparable size. A ``tol`` below about 1e-11 asks for more
        than float64 round-off allows in the dual residual: the solve then stops with
        ``NUMERICAL_ERROR`` at its last (finite, accurate) iterate.

    References:
        Nocedal & Wright, *Numerical Optimization*, 2nd ed. (2006), sec. 16.6.
        Colombo & Gondzio, "Further development of multiple centrality correctors for
        interior point methods", *Comput. Optim. Appl.* 41 (2008).
        Amos & Kolter, "OptNet: Differentiable Optimization as a Layer" (ICML 2017).
    """
    P, q, G, h = (jnp.asarray(a) for a in (P, q, G, h))
    _check_shapes(P, q, G, h)
    # The iterations run on constants; the derivative comes from the KKT conditions below.
    P0, q0, G0, h0 = jax.lax.stop_gradient((P, q, G, h))

    def newton_matrix(d):  # P + Gᵀ diag(d) G
        if weighted_gram is None:
            return P0 + _weighted_gram(G0, d)
        return jax.lax.stop_gradient(weighted_gram(d, P0))

    if products is None:
        products = (lambda x: G0 @ x, lambda z: G0.T @ z)
    else:
        products = tuple(lambda v, f=f: jax.lax.stop_gradient(f(v)) for f in products)
    if largest_entry is None:
        largest_entry = jnp.max(jnp.abs(G0), initial=0.0)
    scale_G = 1.0 + jax.lax.stop_gradient(largest_entry)
    if x_start is not None:
        x_start = jax.lax.stop_gradient(jnp.asarray(x_start, q0.dtype))
        if x_start.shape != q0.shape:
            raise ShapeError(f"x_start must be [{q0.shape[0]}]; got {x_start.shape}.")
    state = _interior_point(
        P0, q0, h0, products, scale_G, tol, max_iterations, correctors, newton_matrix, x_start
    )
    x = _implicit_solution(P, q, G, h, state.x, state.z, state.s)
    slack = G @ x - h
    z = state.z
    return ConstrainedLSQResult(
        x=x,
        multipliers=z,
        slack=slack,
        objective=0.5 * x @ (P @ x) + q @ x,
        primal_residual=jnp.maximum(0.0, jnp.max(-slack, initial=0.0)),
        dual_residual=jnp.max(jnp.abs(P @ x + q - G.T @ z), initial=0.0),
        gap=jnp.sum(state.s * z) / max(G.shape[0], 1),
        iterations=state.iteration,
        status=state.status,
    )


def constrained_lsq(
    A: Float[ArrayLike, "k n"],
    b: Float[ArrayLike, " k"],
    G: Float[ArrayLike, "m n"],
    h: Float[ArrayLike, " m"],
    *,
    regularization: float | Float[ArrayLike, ""] = 0.0,
    tol: float = 1e-9,
    max_iterations: int = 60,
) -> ConstrainedLSQResult:
    """Minimise ``||A x − b||² + λ ||x||²`` subject to ``G x ≥ h``.

    Implements the linearised fitting step of thesis eq. 3.1 (A.1) for a dense ``A``; it forms
    the normal equations ``P = 2(AᵀA + λI)``, ``q = −2Aᵀb`` and calls `inequality_qp`, whose
    notes (differentiability, status, troubleshooting) apply.

    Args:
        A: design matrix [k, n].
        b: right-hand side [k].
        G: constraint matrix [m, n].
        h: constraint bounds [m].
        regularization: λ ≥ 0, Tikhonov weight (needed when ``A`` has deficient column rank).
        tol: relative tolerance of the interior-point method.
        max_iterations: most interior-point iterations.

    Returns:
        A `ConstrainedLSQResult` whose ``objective`` is ``||Ax − b||² + λ||x||²`` and whose
        multipliers belong to that objective.
    """
    A, b = jnp.asarray(A), jnp.asarray(b)
    if A.ndim != 2 or b.shape != (A.shape[0],):
        raise ShapeError(f"A must be [k, n] and b [k]; got {A.shape} and {b.shape}.")
    n = A.shape[1]
    P = 2.0 * (A.T @ A + regularization * jnp.eye(n, dtype=A.dtype))
    result = inequality_qp(P, -2.0 * (A.T @ b), G, h, tol=tol, max_iterations=max_iterations)
    return eqx.tree_at(lambda r: r.objective, result, result.objective + b @ b)


def _check_shapes(P, q, G, h) -> None:
    n = q.shape[0] if q.ndim == 1 else -1
    if q.ndim != 1 or P.shape != (n, n):
        raise ShapeError(f"P must be [n, n] and q [n]; got {P.shape} and {q.shape}.")
    if G.ndim != 2 or G.shape[1] != n or h.shape != (G.shape[0],):
        raise ShapeError(f"G must be [m, {n}] and h [m]; got {G.shape} and {h.shape}.")
    dtypes = {a.dtype for a in (P, q, G, h)}
    if len(dtypes) != 1 or not jnp.issubdtype(P.dtype, jnp.floating):
        raise ShapeError(
            f"P, q, G, h must share one floating dtype; got {sorted(map(str, dtypes))}."
        )


def _weighted_gram(G: Float[Array, "m n"], d: Float[Array, " m"]) -> Float[Array, "n n"]:
    """Gᵀ diag(d) G, the cost of every iteration.

    The barriers keep XLA from fusing the row scaling into the product and the product into
    its consumer: fused, the CPU backend emits a plain loop nest instead of its GEMM, several
    times slower at the sizes of surface fitting.
    """
    scaled = jax.lax.optimization_barrier(d[:, None] * G)
    return jax.lax.optimization_barrier(G.T @ scaled)


def _upper_cholesky(M: Float[Array, "n n"]) -> tuple[Float[Array, "n n"], bool]:
    """`cho_factor` of a symmetric M from its upper triangle alone (the strictly lower part is
    never read, so a ``weighted_gram`` may leave it unassembled).

    LAPACK reads column-major arrays: Mᵀ in that layout is M as XLA stores it, so the
    factorisation of Mᵀ (whose lower triangle is M's upper one) needs no transposed copy of
    M each iteration (≈ 1 ms at n = 432 for the transposed sum and P's copy).
    """
    return jax.lax.linalg.cholesky(M.T, symmetrize_input=False), True


def _max_step(v: Float[Array, " m"], dv: Float[Array, " m"]) -> Float[Array, ""]:
    """Largest α ≤ 1 with v + α dv ≥ 0 (v > 0)."""
    ratios = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratios, initial=jnp.inf))


def _initial_point(P, q, h, products, newton_matrix, x_start):
    """Mehrotra's start (Nocedal & Wright 2006, sec. 14.2, for the pairs s, z): the penalty
    solution (or ``x_start``), its slacks and multipliers shifted into the positive orthant,
    then balanced.

    From ``x_start`` the multipliers are the negated slacks too: shifted, they are largest
    on the rows nearest to (or beyond) their bound, the likely active ones.

    The balancing shift ½ sᵀz / Σz (½ sᵀz / Σs) sizes the start by the problem's own
    complementarity, whatever the units of s and z (a shift by 1 put slacks in metres a
    metre from their constraints: ≈ 20 % more iterations in the surface fit).
    """
    G_times, G_transpose_times = products
    if x_start is None:
        x = cho_solve(_upper_cholesky(newton_matrix(jnp.ones_like(h))), G_transpose_times(h) - q)
    else:
        x = x_start
    s = G_times(x) - h
    z = -s
    s = s + jnp.maximum(-1.5 * jnp.min(s, initial=0.0), 0.0)
    z = z + jnp.maximum(-1.5 * jnp.min(z, initial=0.0), 0.0)
    # sᵀz = 0 only where every row is tight at the penalty solution (s = z = 0).
    complementarity = s @ z
    tight = complementarity <= 0
    one = jnp.ones((), q.dtype)

    def balance(v, other):
        shift = 0.5 * complementarity / jnp.where(tight, one, jnp.sum(other))
        return jnp.where(tight, one, v + shift)

    return x, balance(s, z), balance(z, s)


def _interior_point(
    P, q, h, products, scale_G, tol, max_iterations: int, correctors: int, newton_matrix, x_start
) -> _State:
    m = h.shape[0]
    G_times, G_transpose_times = products
    scale_q = 1.0 + jnp.max(jnp.abs(q), initial=0.0)
    scale_h = 1.0 + jnp.max(jnp.abs(h), initial=0.0)

    # The products with G are the cost of an iteration besides the factorisation: the
    # residuals are kept in the state (two more products go into each Newton solve). The
    # primal one is linear in the step: a step α along a Newton direction, whose ds is
    # G dx + r_primal, scales it by 1 − α, so only the start computes G x.
    def point(x, s, z, r_primal, iteration, status):
        r_dual = P @ x + q - G_transpose_times(z)
        return _State(x, s, z, r_dual, r_primal, iteration, status)

    def converged(state):
        r_dual, r_primal = state.r_dual, state.r_primal
        objective = 0.5 * state.x @ (P @ state.x) + q @ state.x
        gap = jnp.sum(state.s * state.z)
        return (
            (jnp.max(jnp.abs(r_dual), initial=0.0) <= tol * scale_q)
            & (jnp.max(jnp.abs(r_primal), initial=0.0) <= tol * scale_h)
            & (gap <= tol * (1.0 + jnp.abs(objective)))
        )

    def infeasible(state):
        # Farkas: z ≥ 0 with Gᵀz = 0 and hᵀz > 0 proves Gx ≥ h empty; the multipliers of an
        # infeasible problem diverge along such a z.
        largest = jnp.max(state.z, initial=1.0)
        G_direction = (P @ state.x + q - state.r_dual) / largest  # Gᵀz / max z
        direction = state.z / largest
        return (jnp.max(jnp.abs(G_direction), initial=0.0) <= tol * scale_G) & (
            h @ direction > tol * scale_h
        )

    def step(state):
        r_dual, r_primal = state.r_dual, state.r_primal
        s, z = state.s, state.z
        mu = jnp.sum(s * z) / max(m, 1)
        factor = _upper_cholesky(newton_matrix(z / s))

        def newton(r_complementarity):
            rhs = -r_dual + G_transpose_times((r_complementarity - z * r_primal) / s)
            dx = cho_solve(factor, rhs)
            ds = G_times(dx) + r_primal
            dz = (r_complementarity - z * ds) / s
            return dx, ds, dz

        def step_length(direction):
            _, ds, dz = direction
            return jnp.minimum(_max_step(s, ds), _max_step(z, dz))

        affine = newton(-s * z)
        alpha = step_length(affine)
        _, ds, dz = affine
        mu_affine = jnp.sum((s + alpha * ds) * (z + alpha * dz)) / max(m, 1)
        centring = jnp.where(mu > 0, mu_affine / jnp.where(mu > 0, mu, 1.0), 0.0) ** 3
        r_complementarity = -s * z - ds * dz + centring * mu
        direction = newton(r_complementarity)
        alpha = step_length(direction)
        target = centring * mu

        def correct(carry):
            # Gondzio's corrector: the products s⊙z at a longer trial step, pushed back into
            # [band, 1/band] · σμ, give a second-order term whose step reuses the factorisation.
            k, direction, r_complementarity, alpha, _ = carry
            _, ds, dz = direction
            trial = jnp.minimum(1.0, _CORRECTOR_GROWTH * alpha + _CORRECTOR_REACH)
            pairs = (s + trial * ds) * (z + trial * dz)  # the products s_i z_i at that step
            low, high = _CORRECTOR_BAND * target, target / _CORRECTOR_BAND
            shift = jnp.where(
                pairs < low,
                low - pairs,
                jnp.where(pairs > high, jnp.maximum(high - pairs, -high), 0.0),
            )
            corrected = newton(r_complementarity + shift)
            longer = step_length(corrected)
            better = longer >= alpha + _CORRECTOR_GAIN * (trial - alpha)
            keep = lambda new, old: jnp.where(better, new, old)  # noqa: E731
            return (
                k + 1,
                jax.tree.map(keep, corrected, direction),
                keep(r_complementarity + shift, r_complementarity),
                keep(longer, alpha),
                better,
            )

        _, (dx, ds, dz), _, alpha, _ = jax.lax.while_loop(
            lambda carry: (carry[0] < correctors) & carry[4] & (carry[3] < 1.0),
            correct,
            (0, direction, r_complementarity, alpha, jnp.ones((), bool)),
        )
        alpha = _STEP_TO_BOUNDARY * alpha
        x = state.x + alpha * dx
        s = s + alpha * ds
        z = z + alpha * dz
        # Round-off can push s or z to 0 once the tolerance is below what float allows.
        finite = jnp.isfinite(x).all() & (s > 0).all() & (z > 0).all() & jnp.isfinite(s * z).all()
        new = point(x, s, z, (1 - alpha) * r_primal, state.iteration + 1, state.status)
        status = jnp.where(
            ~finite,
            QPStatus.NUMERICAL_ERROR,
            jnp.select(
                [converged(new), infeasible(new), new.iteration >= max_iterations],
                [QPStatus.SOLVED, QPStatus.INFEASIBLE, QPStatus.MAX_ITERATIONS],
                -1,
            ),
        )
        # A failed step keeps the last finite iterate, so the result is never NaN.
        kept = jax.tree.map(lambda old, new: jnp.where(finite, new, old), state, new)
        return eqx.tree_at(
            lambda st: (st.iteration, st.status),
            kept,
            (new.iteration, status.astype(state.status.dtype)),
        )

    x, s, z = _initial_point(P, q, h, products, newton_matrix, x_start)
    start = point(
        x, s, z, G_times(x) - s - h, jnp.zeros((), jnp.int32), jnp.full((), -1, jnp.int32)
    )
    if x_start is None:
        start = eqx.tree_at(
            lambda st: st.status,
            start,
            jnp.where(converged(start), QPStatus.SOLVED, -1).astype(jnp.int32),
        )
    # else at least one iteration: a loop's iterate that already meets a loose tol would
    # come back as its own solution, a zero step.
    return jax.lax.while_loop(lambda st: st.status < 0, step, start)


@jax.custom_jvp
def _implicit_solution(P, q, G, h, x, z, s):
    """Returns ``x``; its derivative is that of the QP solution (implicit function theorem)."""
    del P, q, G, h, z, s
    return x


@_implicit_solution.defjvp
def _implicit_solution_jvp(primals, tangents):
    """Differentiates the KKT conditions ``Px + q − Gᵀz = 0``, ``z ⊙ (Gx − h) = 0``.

    The returned point solves the KKT conditions with the products ``z_i s_i`` of its last
    iterate, whose tangent gives every row the barrier curvature ``z/s``. With the rows A of
    ``z > _HARD_ROW · s`` held as equalities (their curvature is numerically infinite) the
    tangent solves ``P̃ dx − G_Aᵀ dz_A = r``, ``G_A dx = dh_A − dG_A x`` where
    ``r = −dP x − dq + dGᵀz`` and ``P̃ = P + G_Iᵀ diag(z/s) G_I`` keeps the barrier curvature
    of the other rows I: of the inactive ones (vanishing) and of weakly active ones, whose
    z and s are both small at the tolerance (with ``z > s`` as the split, one such row of the
    surface fit, z = 1.8e-5 and s = 7.9e-7 at tol 1e-10, put the derivative 0.15 % away from
    the central differences of the solve, against 4e-5 now). It is solved through the Schur
    complement of ``P̂ = P̃ + ρ G_AᵀG_A`` (an augmented Lagrangian term, which leaves the
    solution unchanged and makes P̂ definite when ``[P; G_A]`` has full column rank), not
    through ``P + Gᵀ diag(z/s) G``, whose huge active entries would cost ~1e-5 relative
    accuracy.
    At most n rows can be active at a regular solution: the n rows of largest ``z − s`` are the
    candidates, so all shapes are static. Exact under strict complementarity, like every
    active-set derivative.
    """
    P, q, G, h, x, z, s = primals
    dP, dq, dG, dh = tangents[:4]
    n, m = x.shape[0], z.shape[0]
    active = z > _HARD_ROW * s
    barrier = jnp.where(active, 0.0, z / jnp.where(active, 1.0, s))
    _, candidates = jax.lax.top_k(z - s, min(n, m))
    mask = active[candidates]
    G_active = jnp.where(mask[:, None], G[candidates], 0.0)
    target = jnp.where(mask, (dh - dG @ x)[candidates], 0.0)
    rho = (1.0 + jnp.max(jnp.abs(jnp.diagonal(P)), initial=0.0)) / (
        1.0 + jnp.max(jnp.sum(G * G, axis=1), initial=0.0)
    )
    P_hat = P + _weighted_gram(G, barrier) + rho * (G_active.T @ G_active)
    r = -dP @ x - dq + dG.T @ z - G.T @ (barrier * (dG @ x - dh)) + rho * (G_active.T @ target)
    factor = cho_factor(P_hat)
    Y = cho_solve(factor, G_active.T)
    u = cho_solve(factor, r)
    schur = G_active @ Y + jnp.diag(jnp.where(mask, 0.0, 1.0))
    multipliers = cho_solve(cho_factor(schur), target - G_active @ u)
    return x, u + Y @ multipliers
