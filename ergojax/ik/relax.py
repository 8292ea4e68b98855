"""Pose relaxation: let the supported parts of a pose settle onto a surface (thesis sec. 3.5).

The outer loop finds, for every supportable body vertex, the closest surface vertex and its
tangent plane; the inner loop minimises the sec. 3.5 energy over the 66 pose parameters with the
bounded Levenberg–Marquardt solver of ``ergojax.solvers`` (the box is the anatomical joint
range); the loop repeats until the correspondences stop changing. It starts from the pose moved
rigidly by its best root translation (a three-parameter solve on the start's closest points): a
start that sinks into the surface has every support vertex deep behind the arctan step of E^p,
where the full solve can only take millimetre steps through the 1/a-wide zone of each vertex.
Host code selects the support and validates inputs once; the loop itself is one jitted
function.
"""

import dataclasses
import warnings
from functools import cached_property, lru_cache, partial
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ergojax.body import POSE_SIZE, Body, pose_bounds, pose_vector
from ergojax.errors import ErgoJaxError, NameLookupError, RangeError, ShapeError
from ergojax.ik.jacobians import (
    lever_weights,
    point_moments,
    pose_normal_equations,
    vertex_terms,
)
from ergojax.ik.residuals import (
    Correspondence,
    EnergyWeights,
    RelaxationProblem,
    energy_terms,
    plane_distances,
    pose_residual,
    posed_support,
    relaxation_residual,
)
from ergojax.ik.skin import SparseSkin, branch_order, sparse_skin
from ergojax.mesh import check_mesh, grouped_closest_vertices, vertex_groups, vertex_normals
from ergojax.mesh._safe import safe_norm
from ergojax.mesh.closest import closest_in_groups, redo_unproven
from ergojax.solvers import BoundedLM, LMStatus, bounded_least_squares

JACOBIANS = ("analytic", "autodiff")
_PAD = 256  # support sizes are padded to a multiple of this, so similar supports share a compile
#: The fixed surface is split once into groups of at most this many vertices, and each support
#: vertex searches the groups of its `SEARCH_COUNT` nearest boxes (exact, see
#: `ergojax.mesh.closest.grouped_closest_vertices`); later searches start from those groups
#: (`_closest`).
SEARCH_GROUP_SIZE = 32
SEARCH_COUNT = 6


class RelaxResult(eqx.Module):
    """A relaxed pose and what changed (thesis sec. 3.5).

    Attributes:
        pose: the relaxed pose θ [66], inside the bounds: of the poses the inner solves ended
            at (and θ⁰), the one with the lowest energy with its own closest points, so
            ``energy <= initial_energy`` always.
        initial_pose: θ⁰ [66] (clamped onto the bounds).
        energy: the sec. 3.5 energy at ``pose``, closest points recomputed there.
        initial_energy: the same energy at ``initial_pose``.
        terms: (λ_dp ||E^dp||², λ_dt ||E^dt||², λ_p ||E^p||², λ_s ||E^s||²) at ``pose`` [4].
        initial_terms: the same at ``initial_pose`` [4].
        support: indices of the supportable body vertices used [m], grouped by body branch.
        support_weights: their reaction magnitudes r_i [m].
        closest: closest surface vertex of each, at ``pose`` [m].
        distance: distance to it, at ``pose`` [m], metres.
        plane_distance: signed distance to its tangent plane at ``pose`` [m] (negative: the
            vertex is behind the surface, i.e. penetrates).
        initial_distance: ``distance`` at ``initial_pose`` [m].
        initial_plane_distance: ``plane_distance`` at ``initial_pose`` [m].
        status: ``LMStatus`` of the last inner solve.
        lift_steps: Levenberg–Marquardt steps of the root-translation solve before the loop.
        outer_iterations: closest-point updates performed.
        inner_steps: Levenberg–Marquardt steps of each outer iteration [max outer]; 0 after last.
        energy_history: energy before the first and after each inner solve, with the closest
            points that solve used [max outer + 1]; NaN after the last.
        converged: the last inner solve converged and the outer loop settled: the closest points
            stopped changing, or the last two solves each lowered the energy by less than
            ``energy_tolerance``.
    """

    pose: Float[Array, " 66"]
    initial_pose: Float[Array, " 66"]
    energy: Float[Array, ""]
    initial_energy: Float[Array, ""]
    terms: Float[Array, " 4"]
    initial_terms: Float[Array, " 4"]
    support: Int[Array, " m"]
    support_weights: Float[Array, " m"]
    closest: Int[Array, " m"]
    distance: Float[Array, " m"]
    plane_distance: Float[Array, " m"]
    initial_distance: Float[Array, " m"]
    initial_plane_distance: Float[Array, " m"]
    status: Int[Array, ""]
    lift_steps: Int[Array, ""]
    outer_iterations: Int[Array, ""]
    inner_steps: Int[Array, " K"]
    energy_history: Float[Array, " K1"]
    converged: Bool[Array, ""]


class _Evaluation(eqx.Module):
    closest: Int[Array, " m"]
    distance: Float[Array, " m"]
    plane_distance: Float[Array, " m"]
    energy: Float[Array, ""]
    terms: Float[Array, " 4"]


def _match(index, problem, surface_vertices, surface_normals) -> Correspondence:
    """Correspondences with the surface vertices ``index`` and their tangent planes."""
    targets = surface_vertices[index]
    normals = surface_normals[index]
    return Correspondence(
        targets=targets,
        normals=normals,
        offsets=jnp.sum(normals * targets, axis=-1),
        support=problem.match.support,
    )


def _rematched(problem, index, surface_vertices, surface_normals):
    """``problem`` with its correspondences moved to the surface vertices ``index``."""
    match = _match(index, problem, surface_vertices, surface_normals)
    return eqx.tree_at(lambda p: p.match, problem, match)


class _Search(NamedTuple):
    """Where each support vertex last had its vertex groups searched (``points``), the
    ``SEARCH_COUNT`` groups with the nearest boxes there and the distance from there to the
    nearest box left out (``clearance``; 0 where brute force decided)."""

    points: Float[Array, "m 3"]
    groups: Int[Array, "m k"]
    clearance: Float[Array, " m"]


def _search(vertices, surface_vertices, groups):
    """Closest surface vertex of each support vertex, searched in the nearest vertex groups."""
    index, _, near, clearance = grouped_closest_vertices(
        vertices,
        surface_vertices,
        groups,
        count=SEARCH_COUNT,
        fallback=1 / 16,
        chunk=4096,
        return_groups=True,
    )
    return index, _Search(vertices, near, clearance)


def _closest(vertices, surface_vertices, groups, last: _Search):
    """``_search``'s closest vertices, warm-started from ``last``: the body moves little between
    outer iterations, so each vertex first searches its groups of ``last`` again. The best
    there is the closest of all when it is nearer than the clearance minus the distance the
    vertex moved since (every vertex left out is at least that far); the vertices without that
    proof (up to 1/16 or 1/4 of them, else all) are searched again, groups and clearance
    renewed."""
    index, distance = closest_in_groups(vertices, surface_vertices, groups, last.groups)
    proven = distance < last.clearance - safe_norm(vertices - last.points)

    def search(rows):
        return _search(vertices if rows is None else vertices[rows], surface_vertices, groups)

    m = vertices.shape[0]
    return redo_unproven(proven, (m // 16, m // 4), search, (index, last))


def _evaluate(vertices, pose, problem, surface_vertices, surface_normals, index):
    """Energy terms and distances at ``pose`` (support ``vertices``) with the closest surface
    vertices ``index``."""
    match = _match(index, problem, surface_vertices, surface_normals)
    terms = energy_terms(vertices, pose, problem.initial_pose, match, problem.weights)
    return _Evaluation(
        closest=index,
        distance=safe_norm(vertices - surface_vertices[index]),
        plane_distance=plane_distances(vertices, match),
        energy=jnp.sum(terms),
        terms=terms,
    )


class _OuterState(NamedTuple):
    pose: Float[Array, " 66"]
    closest: Int[Array, " m"]  # correspondences the last inner solve used (-1 before the first)
    iteration: Int[Array, ""]
    stable: Bool[Array, ""]  # the correspondences stopped changing, or two slow solves in a row
    slow: Bool[Array, ""]  # the last inner solve lowered the energy by less than the tolerance
    status: Int[Array, ""]  # LMStatus of the last inner solve
    inner_converged: Bool[Array, ""]
    inner_steps: Int[Array, " K"]
    energy_history: Float[Array, " K1"]
    best_pose: Float[Array, " 66"]  # the lowest energy so far, closest points recomputed there
    best_energy: Float[Array, ""]
    search: _Search  # the closest-point search's groups, warm start of the next one


def _lift_residual(translation, args):
    """The residual with only the root translation changed from ``pose``: a rigid shift.

    Every u(i, j) moves by the change of translation, so v_i moves by Σ_j w(i, j) times it; no
    forward kinematics per evaluation.
    """
    problem, vertices, pose = args
    shift = translation - pose[-3:]
    carried = jnp.sum(problem.skin.weights, axis=1)
    return relaxation_residual(
        vertices + carried[:, None] * shift[None, :],
        pose.at[-3:].set(translation),
        problem.initial_pose,
        problem.match,
        problem.weights,
        point_norm=problem.point_norm,
    )


def _lift_normal_equations(translation, args):
    """JᵀJ [3, 3] and Jᵀr [3] of ``_lift_residual``: ∂v_i/∂t = c_i I with c_i = Σ_j w(i, j).

    E^dp's rows give λ_dp r_i² c_i² I (the m norms: the unit offset's outer product instead of
    I), E^dt's and E^p's (λ_dt r_i² + λ_p (∂E^p_i/∂h)²) c_i² n_i n_iᵀ, E^s's λ_s I; Jᵀr is the
    per-vertex pull of ``vertex_terms`` times c_i.
    """
    problem, vertices, pose = args
    match, weights = problem.match, problem.weights
    carried = jnp.sum(problem.skin.weights, axis=1)
    moved = vertices + carried[:, None] * (translation - pose[-3:])[None, :]
    plane_weight, pull, direction = vertex_terms(moved, match, weights, problem.point_norm)
    squared = carried**2
    normal = jnp.einsum("m,md,me->de", plane_weight * squared, match.normals, match.normals)
    point_weight = weights.point * match.support**2 * squared
    eye = jnp.eye(3, dtype=translation.dtype)
    if problem.point_norm:
        normal = normal + jnp.einsum("m,md,me->de", point_weight, direction, direction)
    else:
        normal = normal + jnp.sum(point_weight) * eye
    normal = normal + weights.similarity * eye
    gradient = jnp.sum(carried[:, None] * pull, axis=0)
    gradient = gradient + weights.similarity * (translation - problem.initial_pose[-3:])
    return normal, gradient


@eqx.filter_jit
def _start_matches(problem, surface_vertices, groups):
    """Closest surface vertex of each supportable vertex and its distance, at the start pose."""
    vertices = posed_support(problem.initial_pose, problem)
    index, _ = _search(vertices, surface_vertices, groups)
    return index, safe_norm(vertices - surface_vertices[index])


@eqx.filter_jit
def _relax(
    problem,
    surface_vertices,
    surface_normals,
    groups,
    start_closest,
    lower,
    upper,
    solver,
    outer,
    analytic,
    tolerance,
    lift_steps,
):
    """Root-translation lift, then the outer loop of closest points around the bounded inner
    solve (one compiled function)."""
    normal_equations = pose_normal_equations if analytic else None  # else jacfwd's J
    if analytic:  # the pose-independent parts of every step's normal equations, computed once
        problem = eqx.tree_at(
            lambda p: (p.point_moments, p.lever_weights),
            problem,
            (point_moments(problem), lever_weights(problem)),
            is_leaf=lambda x: x is None,
        )
    start = problem.initial_pose
    start_support = posed_support(start, problem)
    before = _evaluate(
        start_support, start, problem, surface_vertices, surface_normals, start_closest
    )
    if lift_steps:
        with_start_match = _rematched(problem, before.closest, surface_vertices, surface_normals)
        lift = bounded_least_squares(
            _lift_residual,
            start[-3:],
            lower[-3:],
            upper[-3:],
            (with_start_match, start_support, start),
            normal_equations=_lift_normal_equations,
            solver=dataclasses.replace(solver, max_steps=lift_steps),
        )
        lifted, lift_count = start.at[-3:].set(lift.x), lift.num_steps
    else:
        lifted, lift_count = start, jnp.asarray(0, jnp.int32)

    def iterate(state: _OuterState) -> _OuterState:
        # The energy at this pose with its own closest points: new closest points can raise the
        # energy the last inner solve lowered, so the lowest one seen is kept.
        vertices = posed_support(state.pose, problem)
        index, search = _closest(vertices, surface_vertices, groups, state.search)
        here = _evaluate(vertices, state.pose, problem, surface_vertices, surface_normals, index)
        better = here.energy < state.best_energy
        state = state._replace(
            search=search,
            stable=jnp.all(here.closest == state.closest),
            best_pose=jnp.where(better, state.pose, state.best_pose),
            best_energy=jnp.where(better, here.energy, state.best_energy),
        )

        def solve() -> _OuterState:
            current = _rematched(problem, here.closest, surface_vertices, surface_normals)
            inner = bounded_least_squares(
                pose_residual,
                state.pose,
                lower,
                upper,
                current,
                normal_equations=normal_equations,
                solver=solver,
            )
            start_cost = inner.cost_history[0]
            slow = start_cost - inner.cost <= tolerance * start_cost
            return state._replace(
                pose=inner.x,
                closest=here.closest,
                iteration=state.iteration + 1,
                # Two solves in a row that could barely improve on new closest points: settled.
                # (One is not enough: a short solve can gain little and the next one much.)
                stable=slow & state.slow,
                slow=slow,
                status=inner.status,
                inner_converged=inner.converged,
                inner_steps=state.inner_steps.at[state.iteration].set(inner.num_steps),
                energy_history=state.energy_history.at[state.iteration + 1].set(2.0 * inner.cost),
            )

        return jax.lax.cond(state.stable, lambda: state, solve)

    m = problem.match.support.shape[0]
    state = jax.lax.while_loop(
        lambda state: (state.iteration < outer) & ~state.stable,
        iterate,
        _OuterState(
            pose=lifted,
            closest=jnp.full(m, -1, jnp.int32),
            iteration=jnp.asarray(0, jnp.int32),
            stable=jnp.asarray(False),
            slow=jnp.asarray(False),
            status=jnp.asarray(LMStatus.MAX_STEPS, jnp.int32),
            inner_converged=jnp.asarray(False),
            inner_steps=jnp.zeros(outer, jnp.int32),
            energy_history=jnp.full(outer + 1, jnp.nan, dtype=start.dtype),
            best_pose=start,
            best_energy=before.energy,
            search=_Search(  # proves nothing: the first search is a full one
                start_support,
                jnp.zeros((m, min(SEARCH_COUNT, groups.shape[0])), jnp.int32),
                jnp.full(m, -jnp.inf, start.dtype),
            ),
        ),
    )

    def evaluate(pose):
        vertices = posed_support(pose, problem)
        index, _ = _closest(vertices, surface_vertices, groups, state.search)
        return _evaluate(vertices, pose, problem, surface_vertices, surface_normals, index)

    last = evaluate(state.pose)
    keep_last = last.energy <= state.best_energy
    best = jax.lax.cond(keep_last, lambda: last, lambda: evaluate(state.best_pose))
    settled = state.stable | jnp.all(last.closest == state.closest)
    converged = settled & state.inner_converged
    history = state.energy_history.at[0].set(before.energy)
    pose = jnp.where(keep_last, state.pose, state.best_pose)
    state = state._replace(pose=pose, energy_history=history)
    return state, before, best, converged, lift_count


def relax_pose(
    body: Body,
    pose: Float[ArrayLike, " 66"] | str,
    surface: tuple[Float[ArrayLike, "N 3"], Int[ArrayLike, "F k"]],
    support,
    *,
    weights: tuple[float, float, float, float] = (0.2, 0.2, 0.5, 0.1),
    a: float = 1000.0,
    b: float = 10.0,
    bounds: tuple[Float[ArrayLike, " 66"], Float[ArrayLike, " 66"]] | None = None,
    jacobian: str = "analytic",
    outer_iterations: int = 16,
    energy_tolerance: float = 3e-3,
    reach: float = 0.3,
    min_support: float = 1e-3,
    point_norm: bool = False,
    solver: BoundedLM | None = None,
    lift_steps: int = 80,
) -> RelaxResult:
    """Relax a pose onto a surface by bounded inverse kinematics (thesis sec. 3.5).

    Minimises λ_dp ||E^dp||² + λ_dt ||E^dt||² + λ_p ||E^p||² + λ_s ||E^s||² over the 66 pose
    parameters (``ergojax.ik.residuals`` has the terms) on the supportable body vertices, those
    with reaction magnitude r_i above ``min_support * max r``. The closest surface vertices and
    their tangent planes are recomputed in an outer loop until they stop changing; each inner
    solve is a bounded Levenberg–Marquardt (``ergojax.solvers.bounded_least_squares``) that keeps
    every parameter inside ``bounds`` exactly (sec. 3.5, last paragraph).

    Repeated calls with equal surface, body and support arrays (e.g. many starts onto one seat)
    reuse the host preprocessing of the first (mesh check, search groups, the support's skin and
    branch order), keyed on the arrays' values; the result is the same either way.

    Args:
        body: the skinned ``Body`` (``ergojax.body.manikin``).
        pose: the start θ⁰ [66] or a name in ``ergojax.body.POSES``. A start outside ``bounds``
            is clamped onto them with a ``UserWarning``.
        surface: ``(V, F)``, the surface to settle on: a fitted seat (``FitResult`` vertices and
            quads) or any triangle or quad mesh, metres, with faces wound so that the vertex
            normals point to the side where the body belongs (the sitter's side of a seat).
        support: where the body wants support: reaction magnitudes r [V] (N), reaction forces
            [V, 3], or an ``ergojax.pressure.Reactions`` (its ``force`` is used); V is the
            body's vertex count.
        weights: (λ_dp, λ_dt, λ_p, λ_s), the thesis defaults.
        a: steepness of the arctan penetration step (1/m).
        b: shift of the step's inflection behind the tangent plane (b / a metres).
        bounds: ``(lower, upper)`` [66] each; ``None`` uses the anatomical joint range of
            ``ergojax.body`` and leaves the root translation free. ``±inf`` leaves a parameter
            free on that side.
        jacobian: ``"analytic"`` (thesis A.2, handed to the solver as the normal equations of
            ``pose_normal_equations``) or ``"autodiff"`` (``jax.jacfwd`` of the residual).
        outer_iterations: most closest-point updates.
        energy_tolerance: stop the outer loop once two inner solves in a row each lower the
            energy of their closest points by less than this fraction (or once these stop
            changing); 0 runs on until they are stable or ``outer_iterations`` is reached. With
            one such solve as the stop, the short default solves ended some starts early (7.92
            on the benchmark scene).
        reach: metres; supportable vertices farther than this from every surface vertex at the
            start are left out (they cannot be supported by this surface).
        min_support: relative threshold on r_i that makes a vertex supportable.
        point_norm: solve with E^dp as the m norms of sec. 3.5 instead of the 3m coordinates
            r_i (v_i − v^s_i); same energy, the default converges in fewer steps
            (``ergojax.ik.residuals``).
        solver: inner solver settings; default ``BoundedLM(max_steps=20,
            scaling="levenberg", ftol=2e-5, ftol_window=5)``: Marquardt's damping barely damps
            joints that barely move the residual; a solve stops (``LMStatus.COST``) once five
            iterations together lowered the cost by less than 2e-5 of it. A one-step ``ftol``
            of 1e-4 made the result sensitive to rounding (7.79 to 8.16 on the benchmark
            scene); the five-step window at 2e-5 ends at 7.765–7.789, inside the spread that
            a 1e-9 change of θ⁰ gives with no early stop (7.754–7.786), in 10–25 % fewer steps.
            Solves of 20 steps, re-matching the closest points between them, reach a lower
            energy in fewer steps than solves of 40 (7.71–7.74 against 7.75–7.83 over five
            starts on the benchmark scene, in about 0.8 times the time).
        lift_steps: most steps of the root-translation solve that moves the start rigidly
            before the loop (on the start's closest points, translation bounds honoured); 0
            starts the loop at θ⁰. The lift only changes where the loop starts: the result is
            never worse than θ⁰. It converges in about 60 steps on the benchmark scene; cut at
            40, it left the loop more work (10–25 % more inner steps).

    Returns:
        A ``RelaxResult`` with the relaxed pose, energies and distances before and after.

    Raises:
        ShapeError: a pose, bound, support or surface array of the wrong shape.
        MeshError: the surface has NaN vertices or bad faces (``ergojax.mesh.check_mesh``).
        RangeError: NaN in pose, bounds or support; negative weights; no supportable vertex;
            no supportable vertex within ``reach`` of the surface; bad settings.
        NameLookupError: unknown pose name or ``jacobian``.

    Example:
        >>> result = relax_pose(body, "upright", (seat_V, seat_F), reactions)  # doctest: +SKIP
        >>> result.energy < result.initial_energy  # doctest: +SKIP
    """
    if not isinstance(body, Body):
        raise ErgoJaxError(f"body must be an ergojax.body.Body, got {type(body).__name__}.")
    if jacobian not in JACOBIANS:
        raise NameLookupError(f"unknown jacobian {jacobian!r}; use one of {JACOBIANS}.")
    if not isinstance(outer_iterations, int) or outer_iterations < 1:
        raise RangeError(f"outer_iterations must be a positive int, got {outer_iterations!r}.")
    if isinstance(lift_steps, bool) or not isinstance(lift_steps, int) or lift_steps < 0:
        raise RangeError(f"lift_steps must be a non-negative int, got {lift_steps!r}.")
    if not (np.isfinite(energy_tolerance) and 0.0 <= energy_tolerance < 1.0):
        raise RangeError(f"energy_tolerance must lie in [0, 1), got {energy_tolerance!r}.")
    dtype = body.rest_vertices.dtype
    theta = _check_pose(body, pose)
    lower, upper = _check_bounds(bounds)
    clamped = np.clip(theta, lower, upper)
    if not np.array_equal(clamped, theta):
        outside = np.flatnonzero(clamped != theta)
        warnings.warn(
            f"the start pose lies outside the bounds at parameters {outside.tolist()}; clamped "
            "onto them (pass bounds= to widen the range).",
            UserWarning,
            stacklevel=2,
        )
    energy_weights = _check_weights(weights, a, b, dtype)
    surface_V, surface_F = surface
    surface_V, surface_N, groups = _surface(_frozen(surface_V), _frozen(surface_F), dtype.str)
    magnitudes = _check_support(support, body.rest_vertices.shape[0])
    if not (np.isfinite(reach) and reach > 0):
        raise RangeError(f"reach must be a positive distance in metres, got {reach!r}.")
    if not (0.0 <= min_support < 1.0):
        raise RangeError(f"min_support must lie in [0, 1), got {min_support!r}.")
    candidates = np.flatnonzero(magnitudes > min_support * magnitudes.max())
    rest_vertices, skin_weights = np.asarray(body.rest_vertices), np.asarray(body.weights)
    skin = _candidate_skin(
        _frozen(rest_vertices[candidates]),
        _frozen(skin_weights[candidates]),
        _frozen(magnitudes[candidates]),
    )
    problem = _padded_problem(skin.everything, body, jnp.asarray(clamped, dtype), energy_weights)
    start_index, start_distance = map(np.asarray, _start_matches(problem, surface_V, groups))
    within = start_distance[: candidates.size] <= reach
    if not within.any():
        raise RangeError(
            f"no supportable vertex lies within reach={reach} m of the surface (closest: "
            f"{start_distance[: candidates.size].min():.3f} m); move the surface or the pose "
            "closer, or raise reach."
        )
    rows = skin.within(within.tobytes(), bool(point_norm))
    chosen = candidates[rows.order]  # each body branch's rows together: JᵀJ from small blocks
    problem = _padded_problem(rows, body, problem.initial_pose, energy_weights)
    start_index = start_index[rows.order]
    padding = problem.match.support.shape[0] - chosen.size  # the padding repeats row 0
    start_index = np.concatenate([start_index, np.full(padding, start_index[0])])
    if solver is None:
        solver = BoundedLM(max_steps=20, scaling="levenberg", ftol=2e-5, ftol_window=5)
    state, before, after, converged, lift_count = _relax(
        problem,
        surface_V,
        surface_N,
        groups,
        jnp.asarray(start_index, jnp.int32),
        jnp.asarray(lower, dtype),
        jnp.asarray(upper, dtype),
        solver,
        outer_iterations,
        jacobian == "analytic",
        energy_tolerance,
        lift_steps,
    )
    m = chosen.size
    closest, distance, plane_distance, initial_distance, initial_plane_distance, weights_used = (
        _unpadded(
            (
                after.closest,
                after.distance,
                after.plane_distance,
                before.distance,
                before.plane_distance,
                problem.match.support,
            ),
            m,
        )
    )
    return RelaxResult(
        pose=state.pose,
        initial_pose=problem.initial_pose,
        energy=after.energy,
        initial_energy=before.energy,
        terms=after.terms,
        initial_terms=before.terms,
        support=jnp.asarray(chosen, jnp.int32),
        support_weights=weights_used,
        closest=closest,
        distance=distance,
        plane_distance=plane_distance,
        initial_distance=initial_distance,
        initial_plane_distance=initial_plane_distance,
        status=state.status,
        lift_steps=lift_count,
        outer_iterations=state.iteration,
        inner_steps=state.inner_steps,
        energy_history=state.energy_history,
        converged=converged,
    )


@partial(jax.jit, static_argnums=1)
def _unpadded(arrays, m):
    """The first ``m`` rows of each array: the support without ``_problem``'s padding."""
    return tuple(array[:m] for array in arrays)


def _frozen(array) -> tuple[str, tuple[int, ...], bytes]:
    """A host array as a hashable key: dtype, shape and bytes (for the caches below)."""
    array = np.ascontiguousarray(array)
    return array.dtype.str, array.shape, array.tobytes()


def _thawed(key: tuple[str, tuple[int, ...], bytes]) -> np.ndarray:
    dtype, shape, data = key
    return np.frombuffer(data, dtype).reshape(shape)


# Host preprocessing that depends on the surface, or on the body and support, alone is kept for
# the next call with the same arrays (keyed on their bytes, so equal inputs give equal results):
# a caller relaxing many poses onto one surface pays the validation, search groups, skin and
# transfers once. Pure data; the compiled loop is the same either way.
@lru_cache(maxsize=4)
def _surface(vertices, faces, dtype: str):
    """Validated surface on the device: vertices, vertex normals and the search groups."""
    V, F = _thawed(vertices), _thawed(faces)
    check_mesh(V, F)
    surface_V = jnp.asarray(V, dtype)
    groups = vertex_groups(np.asarray(surface_V), size=SEARCH_GROUP_SIZE)
    return surface_V, vertex_normals(surface_V, jnp.asarray(F)), jnp.asarray(groups)


class _Rows(NamedTuple):
    """Support rows ready for ``_padded_problem``: skin and magnitudes padded to ``_PAD``."""

    order: np.ndarray  # the candidates these rows are, in this order
    skin: SparseSkin
    match: Correspondence  # the magnitudes, no correspondences yet (``_relax`` sets them)
    point_norm: bool
    branches: tuple | None


class _CandidateSkin:
    """The supportable vertices' skin for one body and support (host, built once, cached)."""

    def __init__(self, rest_vertices, skin_weights, magnitudes):
        self.rest_vertices = rest_vertices
        self.skin_weights = skin_weights
        self.magnitudes = magnitudes
        self._within = {}

    @cached_property
    def everything(self) -> _Rows:
        """Every candidate, in the given order (the start's closest-point search)."""
        return self.rows(np.arange(self.magnitudes.size), False, None)

    def rows(self, order, point_norm, branches) -> _Rows:
        """The candidates ``order``, padded with copies of the first (support 0)."""
        padded = -(-order.size // _PAD) * _PAD
        rows = np.concatenate([order, np.full(padded - order.size, order[0])])
        support = np.zeros(padded)
        support[: order.size] = self.magnitudes[order]
        skin = sparse_skin(self.rest_vertices[rows], self.skin_weights[rows])
        dtype = self.rest_vertices.dtype
        zeros = jnp.zeros((padded, 3), dtype)
        match = Correspondence(
            targets=zeros,
            normals=zeros,
            offsets=jnp.zeros(padded, dtype),
            support=jnp.asarray(support, dtype),
        )
        return _Rows(order, skin, match, point_norm, branches)

    def within(self, mask: bytes, point_norm: bool) -> _Rows:
        """The candidates of ``mask`` (within reach), sorted by body branch."""
        key = (mask, point_norm)
        if key not in self._within:
            if len(self._within) == 8:  # the oldest goes: poses whose reach differs
                self._within.pop(next(iter(self._within)))
            kept = np.flatnonzero(np.frombuffer(mask, bool))
            order, branches = branch_order(self.skin_weights[kept])
            self._within[key] = self.rows(kept[order], point_norm, branches)
        return self._within[key]


@lru_cache(maxsize=4)
def _candidate_skin(rest_vertices, skin_weights, magnitudes) -> _CandidateSkin:
    return _CandidateSkin(_thawed(rest_vertices), _thawed(skin_weights), _thawed(magnitudes))


def _padded_problem(rows: _Rows, body, initial_pose, energy_weights) -> RelaxationProblem:
    """The relaxation data of ``rows``, correspondences zero (``_relax`` sets them)."""
    return RelaxationProblem(
        skin=rows.skin,
        rest_joints=body.rest_joints,
        initial_pose=initial_pose,
        match=rows.match,
        weights=energy_weights,
        point_norm=rows.point_norm,
        euler_orders=body.euler_orders,
        branches=rows.branches,
    )


def _problem(
    body, chosen, magnitudes, initial_pose, energy_weights, point_norm=False, branches=None
) -> RelaxationProblem:
    """The relaxation data for the chosen vertices, padded with unsupported rows to ``_PAD``.

    ``branches``: those of ``branch_order`` for ``chosen`` (already in that order), or ``None``.
    """
    skin = _CandidateSkin(
        np.asarray(body.rest_vertices)[chosen], np.asarray(body.weights)[chosen], magnitudes[chosen]
    )
    rows = skin.rows(np.arange(chosen.size), point_norm, branches)
    return _padded_problem(rows, body, initial_pose, energy_weights)


def _check_pose(body, pose) -> np.ndarray:
    if isinstance(pose, str):
        pose = pose_vector(body, pose)
    theta = np.asarray(pose)
    if theta.shape != (POSE_SIZE,) or not np.issubdtype(theta.dtype, np.floating):
        raise ShapeError(
            f"pose must be a float vector of {POSE_SIZE} numbers (21 x 3 Euler angles + root "
            f"translation), got shape {theta.shape} {theta.dtype}."
        )
    if not np.all(np.isfinite(theta)):
        raise RangeError("the pose contains NaN or infinite values; pass a finite pose.")
    return theta.astype(np.float64)


def _check_bounds(bounds) -> tuple[np.ndarray, np.ndarray]:
    if bounds is None:
        bounds = pose_bounds()
    lower, upper = (np.broadcast_to(np.asarray(x, np.float64), (POSE_SIZE,)) for x in bounds)
    if np.isnan(lower).any() or np.isnan(upper).any():
        raise RangeError("bounds contain NaN; use ±inf for a free parameter.")
    if (lower > upper).any():
        bad = np.flatnonzero(lower > upper).tolist()
        raise RangeError(f"lower bound exceeds upper bound at parameters {bad}.")
    return lower, upper


def _check_weights(weights, a, b, dtype) -> EnergyWeights:
    values = np.asarray(weights, dtype=np.float64)
    if values.shape != (4,) or not np.all(np.isfinite(values)) or (values < 0).any():
        raise RangeError(
            f"weights must be four non-negative numbers (λ_dp, λ_dt, λ_p, λ_s), got {weights!r}."
        )
    if not (np.isfinite(a) and a > 0 and np.isfinite(b)):
        raise RangeError(f"a must be positive and b finite, got a={a!r}, b={b!r}.")
    return _energy_weights(tuple(values.tolist()), float(a), float(b), np.dtype(dtype).str)


@lru_cache(maxsize=8)
def _energy_weights(values, a, b, dtype: str) -> EnergyWeights:
    point, plane, penetration, similarity = (jnp.asarray(w, dtype) for w in values)
    return EnergyWeights(
        point=point,
        plane=plane,
        penetration=penetration,
        similarity=similarity,
        a=jnp.asarray(a, dtype),
        b=jnp.asarray(b, dtype),
    )


def _check_support(support, n_vertices) -> np.ndarray:
    values = np.asarray(getattr(support, "force", support), dtype=np.float64)
    if values.ndim == 2 and values.shape[1] == 3:
        values = np.linalg.norm(values, axis=1)
    if values.shape != (n_vertices,):
        raise ShapeError(
            f"support must be reaction magnitudes [{n_vertices}] or forces [{n_vertices}, 3] "
            f"(one per body vertex), got shape {values.shape}."
        )
    if not np.all(np.isfinite(values)):
        raise RangeError("support contains NaN or infinite values.")
    if (values < 0).any():
        raise RangeError("support magnitudes must be non-negative.")
    if values.max() <= 0:
        raise RangeError(
            "support is empty (all reaction magnitudes are zero); nothing would be relaxed."
        )
    return values
