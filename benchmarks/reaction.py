"""Benchmark: reaction_forces (sec. 4.2.2) vs Clarabel on the same QP; vmap; importance_map.

Measures, on a posed 75 kg manikin (~9.5k vertices, every downward/sideward vertex a
candidate), after compilation:

* ``reaction_forces`` (structured interior point, eager call: the QP lives on the contact set);
* Clarabel called directly (its Python API, scipy.sparse matrices) on the same QP in the
  thesis' own sparse form (eq. 4.3-4.8 with explicit joint forces and moments, A.3) — the
  optimum is the same, which the script checks;
* ``jax.vmap`` of pose_body + reaction_forces over 16 poses (time per batch and per pose);
* ``importance_map`` (sec. 3.3.2).

Prints one JSON line. Targets (issue 4): reaction_forces ≤ 0.2 s, ≥ 5× faster than Clarabel,
importance_map ≤ 1 ms.
"""

import json

import jax

jax.config.update("jax_enable_x64", True)

import clarabel  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from _common import machine, median_seconds  # noqa: E402

from ergojax.body import manikin, pose_body, pose_vector  # noqa: E402
from ergojax.pressure import importance_map, reaction_forces  # noqa: E402

LAM, MU = 0.013, 0.5
GRAVITY = np.array([0.0, -9.81, 0.0])


def _skew(a):
    """[a]× for a batch of vectors [n, 3] -> [n, 3, 3]."""
    zero = np.zeros(len(a))
    return np.stack(
        [
            np.stack([zero, -a[:, 2], a[:, 1]], -1),
            np.stack([a[:, 2], zero, -a[:, 0]], -1),
            np.stack([-a[:, 1], a[:, 0], zero], -1),
        ],
        -2,
    )


def thesis_qp(posed, reactions):
    """P, q, A, b, cones of eq. 4.3-4.8 (A.3) in Clarabel's form, sparse, on the contact set."""
    contact = np.flatnonzero(np.asarray(reactions.contact))
    frames = np.asarray(reactions.frames)[contact]
    weights = np.asarray(reactions.weights)[contact]
    V = np.asarray(posed.vertices)[contact]
    areas = np.asarray(posed.areas)[contact]
    alpha = np.asarray(posed.weights)[contact]
    com, mass = np.asarray(posed.segment_com), np.asarray(posed.segment_mass)
    joints = np.asarray(posed.joint_positions)
    parent, child = np.asarray(posed.joint_segments).T
    nj, nc, nb = len(joints), len(contact), len(mass)
    n = 12 * nj + 3 * nc
    reaction0 = 12 * nj
    rows, cols, vals = [], [], []

    def block(r0, c0, blocks):  # add 3×3 blocks [k, 3, 3] at rows r0[k], cols c0[k]
        i, j = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        rows.append((r0[:, None, None] + i).ravel())
        cols.append((c0[:, None, None] + j).ravel())
        vals.append(blocks.ravel())

    identity = np.broadcast_to(np.eye(3), (nj, 3, 3))
    for side, offset in ((child, 0), (parent, 3 * nj)):
        j = np.arange(nj)
        block(6 * side, offset + 3 * j, identity)  # eq. 4.3
        block(6 * side + 3, offset + 3 * j, _skew(joints - com[side]))  # eq. 4.4
        block(6 * side + 3, 6 * nj + offset + 3 * j, identity)
    k, b = np.nonzero(alpha > 0)
    world = alpha[k, b, None, None] * frames[k].transpose(0, 2, 1)
    block(6 * b, reaction0 + 3 * k, world)
    block(6 * b + 3, reaction0 + 3 * k, _skew(V[k] - com[b]) @ world)
    balance0 = 6 * nb
    for group in (0, 6 * nj):  # eq. 4.5
        j = np.arange(nj)
        block(balance0 + group + 3 * j, group + 3 * j, identity)
        block(balance0 + group + 3 * j, group + 3 * nj + 3 * j, identity)
    n_eq = 6 * nb + 12 * nj
    equality = sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_eq, n)
    )
    rhs = np.zeros(n_eq)
    rhs[(6 * np.arange(nb)[:, None] + np.arange(3)).ravel()] = (-mass[:, None] * GRAVITY).ravel()

    # Inequalities G x ≥ 0 per vertex: r_y, μn ∓ t1, μn ∓ t2, n (eq. 4.6-4.7).
    local = np.array(
        [[0, 0, 0], [MU, -1, 0], [MU, 1, 0], [MU, 0, -1], [MU, 0, 1], [1, 0, 0]], float
    )
    local = np.broadcast_to(local, (nc, 6, 3)).copy()
    local[:, 0, :] = frames[:, :, 1]
    i, j = np.meshgrid(np.arange(6), np.arange(3), indexing="ij")
    kk = np.arange(nc)[:, None, None]
    inequality = sp.csc_matrix(
        (local.ravel(), ((6 * kk + i).ravel(), (reaction0 + 3 * kk + j).ravel())),
        shape=(6 * nc, n),
    )
    diagonal = np.concatenate(
        [np.zeros(6 * nj), 2 * np.ones(6 * nj), (2 * LAM * weights**2 / areas[:, None]).ravel()]
    )
    P = sp.diags(diagonal).tocsc()
    A = sp.vstack([equality, -inequality]).tocsc()
    b = np.concatenate([rhs, np.zeros(6 * nc)])
    cones = [clarabel.ZeroConeT(n_eq), clarabel.NonnegativeConeT(6 * nc)]
    return P, np.zeros(n), A, b, cones


def main():
    body = manikin(mass=75.0)
    posed = pose_body(body, "upright")
    reactions = reaction_forces(posed, lam=LAM, mu=MU)  # compile
    ours = median_seconds(lambda: reaction_forces(posed, lam=LAM, mu=MU).force, 15)

    P, q, A, b, cones = thesis_qp(posed, reactions)
    settings = clarabel.DefaultSettings()
    settings.verbose = False

    def clarabel_solve():
        return clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()

    solution = clarabel_solve()
    peer = median_seconds(clarabel_solve, 7)
    objective_gap = abs(solution.obj_val - float(reactions.objective)) / abs(solution.obj_val)

    rng = np.random.default_rng(0)
    base = np.asarray(pose_vector(body, "upright"))
    poses = np.repeat(base[None], 16, axis=0)
    poses[:, :63] += np.radians(3.0) * rng.standard_normal((16, 63))
    poses = jnp.asarray(poses)
    batched = jax.jit(
        jax.vmap(lambda pose: reaction_forces(pose_body(body, pose), lam=LAM, mu=MU).status)
    )
    statuses = batched(poses)
    batch = median_seconds(lambda: batched(poses), 3)

    V, F = posed.vertices, posed.faces
    importance_map(V, F)
    importance = median_seconds(lambda: importance_map(V, F), 300)

    print(
        json.dumps(
            {
                "name": "reaction",
                "vertices": int(V.shape[0]),
                "contact_vertices": int(np.sum(np.asarray(reactions.contact))),
                "reaction_forces_median_s": ours,
                "iterations": int(reactions.iterations),
                "status": int(reactions.status),
                "peer": "clarabel (direct, scipy.sparse, thesis form of the same QP)",
                "clarabel_median_s": peer,
                "clarabel_status": str(solution.status),
                "objective_relative_gap": objective_gap,
                "speedup_vs_clarabel": peer / ours,
                "vmap16_median_s": batch,
                "vmap16_per_pose_s": batch / 16,
                "vmap16_solved": int(np.sum(np.asarray(statuses) == 0)),
                "importance_map_median_s": importance,
                "targets": {"reaction_s": 0.2, "speedup": 5.0, "importance_s": 1e-3},
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
