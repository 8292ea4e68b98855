"""Pose relaxation (thesis sec. 3.5): one relaxation with 66 parameters and ≥ 3k support vertices.

The default manikin (about 10k vertices) in the "armrests" pose relaxes onto a chair (the
one-sheet ``chair_control_mesh`` seat and backrest, Catmull–Clark subdivided twice); the
supportable vertices are those whose posed normals face down or back (r_i = 1 N each; those out
of reach of the chair are dropped by ``relax_pose``). Measured in one run: ``relax_pose`` with the
analytic A.2 Jacobian (as its normal equations JᵀJ, Jᵀr, once per accepted step) after
compilation (the whole outer loop of closest points and bounded Levenberg–Marquardt solves is one
jitted function), and, as the peer, the same lift and outer loop in Python around
``scipy.optimize.least_squares(method="trf", bounds=...)`` with the same jitted residual and
analytic Jacobian, the same bounds, closest points and step budget. Ours is timed from the
pose and from four starts 1e-9 away (the LM step count is rounding-sensitive) and reported as
the median over those starts; both final energies are reported. Prints one JSON line of medians
in seconds.

Run: ``python benchmarks/ik.py [--repeats N]``.
"""

import argparse
import json
import time
from functools import partial

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import machine, median_seconds  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from ergojax.body import manikin, pose_body, pose_bounds, pose_vector  # noqa: E402
from ergojax.fit import chair_control_mesh  # noqa: E402
from ergojax.ik import pose_jacobian, pose_residual, posed_support, relax_pose  # noqa: E402
from ergojax.ik.relax import _check_weights, _match, _problem  # noqa: E402
from ergojax.mesh import closest_vertices, vertex_normals  # noqa: E402
from ergojax.subdiv import catmull_clark  # noqa: E402

OUTER = 16
INNER = 20  # the relax_pose defaults: 16 closest-point updates, 20 LM steps each; the loop
ENERGY_TOLERANCE = 3e-3  # stops once two solves in a row each lower the energy by less than
LIFT = 80  # this fraction, and at most 80 steps of the root-translation lift before them
STARTS = 5  # ours is timed from the pose and from 4 starts 1e-9 away from it


def scenario():
    body = manikin()
    pose = pose_vector(body, "armrests")
    posed = pose_body(body, pose)
    normals = np.asarray(posed.normals)
    support = np.where((normals[:, 1] < -0.2) | (normals[:, 2] < -0.5), 1.0, 0.0)
    V0, Q = chair_control_mesh(12, 12, width=0.6, seat_height=0.43, back_z=-0.2, recline=0.2)
    V, F = catmull_clark(jnp.asarray(V0), Q, 2)
    return body, pose, (np.asarray(V), np.asarray(F)), support


def scipy_relaxation(body, pose, surface, support, chosen):
    """The lift and outer loop of relax_pose with scipy's trf as the solver."""
    lower, upper = pose_bounds()
    weights = _check_weights((0.2, 0.2, 0.5, 0.1), 1000.0, 10.0, jnp.float64)
    problem = _problem(body, chosen, support, jnp.asarray(pose), weights)
    V = jnp.asarray(surface[0])
    N = vertex_normals(V, jnp.asarray(surface[1]))
    residual, jacobian = jax.jit(pose_residual), jax.jit(pose_jacobian)
    nearest = jax.jit(lambda x, p: closest_vertices(posed_support(x, p), V)[0])
    x, previous, slow = np.asarray(pose), None, False
    # relax_pose's lift: the root translation alone, on the start's closest points.
    index = nearest(jnp.asarray(x), problem)
    start = eqx.tree_at(lambda p: p.match, problem, _match(index, problem, V, N))

    def with_translation(t):
        return jnp.asarray(np.concatenate([x[:63], t]))

    lift = least_squares(
        lambda t: np.asarray(residual(with_translation(t), start)),
        x[63:],
        jac=lambda t: np.asarray(jacobian(with_translation(t), start))[:, 63:],
        bounds=(lower[63:], upper[63:]),
        method="trf",
        max_nfev=LIFT,
        ftol=1e-12,
        xtol=1e-12,
        gtol=1e-10,
    )
    x = np.concatenate([x[:63], lift.x])
    for _ in range(OUTER):
        index = nearest(jnp.asarray(x), problem)
        if previous is not None and np.array_equal(index, previous):
            break
        current = eqx.tree_at(lambda p: p.match, problem, _match(index, problem, V, N))
        solution = least_squares(
            lambda x, p=current: np.asarray(residual(jnp.asarray(x), p)),
            x,
            jac=lambda x, p=current: np.asarray(jacobian(jnp.asarray(x), p)),
            bounds=(lower, upper),
            method="trf",
            max_nfev=INNER,
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-10,
        )
        start_cost = 0.5 * float(np.sum(np.asarray(residual(jnp.asarray(x), current)) ** 2))
        x, previous = solution.x, index
        small = start_cost - solution.cost <= ENERGY_TOLERANCE * start_cost
        if small and slow:
            break  # relax_pose's energy_tolerance
        slow = small
    index = nearest(jnp.asarray(x), problem)
    final = eqx.tree_at(lambda p: p.match, problem, _match(index, problem, V, N))
    return x, float(np.sum(np.asarray(residual(jnp.asarray(x), final)) ** 2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    body, pose, surface, support = scenario()

    def ours(start=pose):
        result = relax_pose(body, start, surface, support)  # the defaults above
        return jax.block_until_ready(result)

    start = time.perf_counter()
    result = ours()
    first_call = time.perf_counter() - start
    # The number of LM steps is sensitive to rounding (a 1e-9 change of the start moves it by
    # up to ±25 %), so one start is a lottery: the median is taken over STARTS starts too.
    rng = np.random.default_rng(0)
    starts = [pose] + [pose + 1e-9 * rng.normal(size=pose.shape) for _ in range(STARTS - 1)]
    per_start = [median_seconds(partial(ours, s), args.repeats) for s in starts]
    per_start_energy = [float(ours(s).energy) for s in starts]
    ours_median = float(np.median(per_start))
    chosen = np.asarray(result.support)
    peer_repeats = max(1, args.repeats // 2)
    peer_runs = []  # the timed runs' (pose, energy): scipy is slow, so it is not run extra

    def peer():
        peer_runs.append(scipy_relaxation(body, pose, surface, support, chosen))
        return peer_runs[-1][0]

    peer_median = median_seconds(peer, peer_repeats)
    scipy_energy = peer_runs[-1][1]
    print(
        json.dumps(
            {
                "name": "ik",
                "problem": "relax_pose, default manikin, 'armrests' pose onto a subdivided chair",
                "parameters": 66,
                "body_vertices": int(body.rest_vertices.shape[0]),
                "support_vertices": int(chosen.size),
                "surface_vertices": int(surface[0].shape[0]),
                "outer_iterations": int(result.outer_iterations),
                "lift_steps": int(result.lift_steps),
                "inner_steps": [int(s) for s in result.inner_steps],
                "status": int(result.status),
                "first_call_s": first_call,
                "relax_median_s": ours_median,
                "relax_per_start_s": per_start,
                "energy_per_start": per_start_energy,
                "initial_energy": float(result.initial_energy),
                "energy": float(result.energy),
                "peer": "same root-translation lift and outer loop around scipy "
                "least_squares(method='trf', bounds) with the jitted residual and analytic "
                "Jacobian, max_nfev = 20 per solve",
                "peer_median_s": peer_median,
                "peer_energy": scipy_energy,
                "ratio_peer_over_relax": peer_median / ours_median,
                "repeats": args.repeats,
                "peer_repeats": peer_repeats,
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
