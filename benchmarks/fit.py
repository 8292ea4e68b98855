"""Surface fitting (Algorithm 3.1): a full fit, our interior-point solves vs Clarabel's.

A 12 × 12 chair control grid at subdivision level 3 (7921 fine vertices) fitted to the default
manikin (~10k vertices) in the "upright" sitting pose, torso and legs supported. Measured in one
run: the jitted `solve_fit` after compilation (median of ``--repeats``), and, as the peer, the
same steps (each constrained least-squares problem of eq. 3.1 solved by Clarabel on the host,
then the same line search; the linearisation and the QP assembly stay jitted JAX, so the
difference is the solver and the loop running on the host; our early steps stop their
interior-point solves at `FitSettings.step_tol`, Clarabel's stop at its default accuracy, so
the two paths part slightly from the first step). The thesis reports "one to
several seconds" per fit in MATLAB (sec. 3.6.1); the target here is 0.5 s. Prints one JSON
line of medians in seconds.

The Cholesky factorisations inside the jitted loop call LAPACK (OpenBLAS), whose own threads
contend with XLA's thread pool: on a loaded 2-core machine a 432 × 432 factorisation took
80 ms of CPU instead of 2 ms. ``OPENBLAS_NUM_THREADS=1`` avoids that (Clarabel uses no BLAS);
the JSON line records the setting.

Run: ``[OPENBLAS_NUM_THREADS=1] python benchmarks/fit.py [--repeats N]``.
"""

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import clarabel  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from _common import machine, median_seconds  # noqa: E402

from ergojax.body import manikin, pose_body  # noqa: E402
from ergojax.fit import FitSettings, chair_control_mesh, fit_problem, fit_target, solve_fit  # noqa: E402
from ergojax.fit.fitting import (  # noqa: E402
    PENETRATION_TOLERANCE,
    _energy,
    _violation,
    linearise,
    linearised_qp,
)

SIGMA = 1e-4
SETTINGS = FitSettings(iterations=10)


def scenario():
    posed = pose_body(manikin(), "upright")
    target = fit_target(posed, parts=("torso", "legs"))
    V, Q = chair_control_mesh(12, 12, seat_height=0.38, back_z=-0.24, recline=0.15)
    problem = fit_problem(V, Q, target, levels=3)
    return posed, problem


def clarabel_fit(problem, steps: int):
    """The steps `solve_fit` tried (line search included), every QP solved by Clarabel.

    Returns the control vertices, the solver statuses and the E^sds of the accepted iterates.
    """
    sigma = jnp.asarray(SIGMA)
    lin_jit = jax.jit(linearise)
    qp_jit = jax.jit(linearised_qp, static_argnums=6)
    energy_jit = jax.jit(_energy)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    X = problem.initial
    lin = lin_jit(problem, X)
    statuses = []
    energies = [float(energy_jit(problem, X, lin, 0.0, problem.importance, sigma))]
    for step in range(1, steps + 1):
        tau = problem.tau_max * min(step, SETTINGS.tau_steps) / SETTINGS.tau_steps
        P, q, G, h = (
            np.asarray(a) for a in qp_jit(problem, X, lin, tau, problem.importance, sigma, SETTINGS)
        )
        rows = np.flatnonzero(np.any(G != 0, axis=1))  # the constraint rows that exist
        solver = clarabel.DefaultSolver(
            sp.triu(sp.csc_matrix(P)).tocsc(),
            q,
            sp.csc_matrix(-G[rows]),
            -h[rows],
            [clarabel.NonnegativeConeT(rows.size)],
            settings,
        )
        solution = solver.solve()
        statuses.append(str(solution.status))
        direction = jnp.asarray(np.asarray(solution.x).reshape(3, -1).T) - X
        energy_old = energy_jit(problem, X, lin, tau, problem.importance, sigma)
        for halving in range(SETTINGS.line_search + 1):
            X_trial = X + 0.5**halving * direction
            lin_trial = lin_jit(problem, X_trial)
            energy = energy_jit(problem, X_trial, lin_trial, tau, problem.importance, sigma)
            if _violation(lin_trial) <= PENETRATION_TOLERANCE and energy < energy_old:
                X, lin = X_trial, lin_trial
                energies.append(float(energy))
                break
        else:
            break  # no acceptable step: `solve_fit` stops here too
    return X, statuses, energies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    posed, problem = scenario()
    sigma = jnp.asarray(SIGMA)

    def ours():
        return jax.block_until_ready(solve_fit(problem, problem.importance, sigma, SETTINGS))

    start = time.perf_counter()
    trace = ours()
    compile_s = time.perf_counter() - start
    ours_s = median_seconds(ours, args.repeats)
    steps = int(trace.accepted)
    tried = int(np.sum(np.asarray(trace.qp_status) >= 0))
    X_clarabel, statuses, clarabel_energy = clarabel_fit(problem, tried)  # compiles too
    clarabel_s = median_seconds(lambda: clarabel_fit(problem, tried), max(1, args.repeats // 2))
    print(
        json.dumps(
            {
                "name": "fit",
                "problem": {
                    "body_vertices": int(posed.vertices.shape[0]),
                    "samples": int(problem.samples.shape[0]),
                    "control_vertices": int(problem.initial.shape[0]),
                    "fine_vertices": int(problem.subdivision.shape[0]),
                    "levels": 3,
                    "steps": steps,
                    "steps_tried": tried,
                },
                "median_s": {"solve_fit": ours_s, "clarabel_steps": clarabel_s},
                "compile_s": compile_s,
                "ratio_clarabel_over_ours": clarabel_s / ours_s,
                "target_s": 0.5,
                "energy": [float(e) for e in np.asarray(trace.energy)[: steps + 1]],
                "penetrating_samples": int(trace.penetrating),
                "max_penetration_m": float(trace.max_penetration),
                "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
                "step_tol": SETTINGS.step_tol,
                "max_control_difference_m": float(
                    jnp.max(jnp.abs(trace.control_vertices - X_clarabel))
                ),
                "clarabel_status": sorted(set(statuses)),
                # The two loops take the same steps up to the solvers' accuracy (~1e-6), but
                # the closest-vertex matches are piecewise constant, so the paths part after a
                # few steps; a loop that finds no acceptable step stops early, and then the
                # control difference is that of a whole step.
                "clarabel_energy": clarabel_energy,
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
