"""Linear blend skinning: smooth weights over the 21 segments, and the blend (thesis sec. 4.2.1).

The weights are smooth functions of the rest position, written as products of smoothsteps along
the body's chains, so they are continuous across every joint (no cracks at any angle) and form a
partition of unity by construction:

* domains: each leg below a tilted hip line (0.49H at the back, 0.53H, the hip-joint height, at
  the side, 0.57H at the front; blend half-width 0.05H, wide so a 90° hip flexion spreads over
  the buttocks); the rest is trunk. The line runs through the joints at
  the side so the flank just below and in front of them turns rigidly with the thigh: a lower
  line folds the side of the hip over itself in sitting poses, and the crease is left at the
  groin, which faces up. The legs split at the midline over |x| < 0.02H, widened to 0.05H
  behind the hip joints from the crotch up (the back of the crotch, where a seat reaches the
  seam between thighs flexed by different angles);
* legs: UpLeg | Leg | Foot along the height, blended at the knee (half-width 0.03H) and just
  above the ankle;
* trunk: Hips | Spine | Spine1 | Spine2 | Spine3 | Neck | Head along the height, blended at the
  joint heights; above the armpits the chain Shoulder | Arm | ForeArm | Hand takes over along
  |x| (the T-pose arm axis), above 0.70H only (the hips of wide bodies reach past the
  shoulder joints' |x|).

At most four weights per vertex are kept (the largest), then renormalised.
"""

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ergojax.body.skeleton import N_SEGMENTS, SEGMENTS

MAX_INFLUENCES = 4


def _step(u: np.ndarray) -> np.ndarray:
    """Smoothstep from 0 (u <= -1) to 1 (u >= 1), C¹."""
    t = 0.5 * (np.clip(u, -1.0, 1.0) + 1.0)
    return t * t * (3.0 - 2.0 * t)


def _chain(coordinate: np.ndarray, transitions: list[tuple[float, float]]) -> np.ndarray:
    """Weights [N, n+1] of n+1 consecutive segments along a coordinate.

    ``transitions`` lists (position, half-width) of each joint in increasing order; segment i
    gets P_i - P_(i+1) with P_i the product of the first i steps, so the rows sum to one.
    """
    steps = [_step((coordinate - c) / w) for c, w in transitions]
    cumulative = [np.ones_like(coordinate)]
    for s in steps:
        cumulative.append(cumulative[-1] * s)
    cumulative.append(np.zeros_like(coordinate))
    return np.stack([cumulative[i] - cumulative[i + 1] for i in range(len(steps) + 1)], axis=1)


def skinning_weights(V: np.ndarray, joints: np.ndarray, stature: float) -> np.ndarray:
    """Smooth skinning weights of rest-pose vertices (see the module docstring).

    Args:
        V: rest vertices [V, 3], metres (T-pose, y up, facing +z).
        joints: rest segment origins [21, 3] (`anthropometry.rest_joints`).
        stature: metres.

    Returns:
        Weights [V, 21]: non-negative, rows sum to one, at most four non-zeros per row.
    """
    H = stature
    x, y, z = V[:, 0], V[:, 1], V[:, 2]
    idx = SEGMENTS.index
    height = joints[:, 1]
    W = np.zeros((len(V), N_SEGMENTS))

    fold = H * (0.530 + 0.040 * np.clip(z / (0.05 * H), -1.0, 1.0))
    leg = _step((fold - y) / (0.05 * H))
    # Behind the hip joints and from the crotch (0.47H) up, the two thighs share the seam
    # between them over a wider band: in crossed legs one thigh is flexed ~30° more than the
    # other and a narrow blend folds the back of the crotch just above the seat. Below the
    # crotch the inner thighs (|x| >= 0.012H) and in front the groin keep the narrow blend.
    behind_crotch = _step((y - 0.47 * H) / (0.02 * H)) * (1.0 - _step(z / (0.02 * H)))
    right_leg = _step(-x / ((0.02 + 0.03 * behind_crotch) * H))
    sides = {"Right": leg * right_leg, "Left": leg * (1.0 - right_leg)}
    trunk = 1.0 - leg

    spine_names = ["Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head"]
    spine = _chain(
        y,
        [
            (height[idx("Spine")], 0.025 * H),
            (height[idx("Spine1")], 0.025 * H),
            (height[idx("Spine2")], 0.025 * H),
            (height[idx("Spine3")], 0.025 * H),
            (height[idx("Neck")] + 0.008 * H, 0.015 * H),
            (height[idx("Head")] + 0.005 * H, 0.012 * H),
        ],
    )
    reach = np.abs(x)
    shoulder_x = abs(joints[idx("RightArm"), 0])
    above_armpit = _step((y - 0.745 * H) / (0.012 * H))
    # Beyond the shoulder joint, but only at arm height: wide hips and bellies (female, heavy
    # bodies) reach past |x| of the shoulder joint and must stay with the trunk.
    at_arm_height = _step((y - 0.70 * H) / (0.02 * H))
    beyond_shoulder = at_arm_height * _step((reach - shoulder_x - 0.01 * H) / (0.02 * H))
    arm_zone = 1.0 - (1.0 - above_armpit) * (1.0 - beyond_shoulder)
    arm = _chain(
        reach,
        [
            (0.06 * H, 0.03 * H),
            (shoulder_x, 0.025 * H),
            (abs(joints[idx("RightForeArm"), 0]), 0.025 * H),
            (abs(joints[idx("RightHand"), 0]), 0.015 * H),
        ],
    )
    arm_share = arm_zone * (1.0 - arm[:, 0])
    for i, name in enumerate(spine_names):
        W[:, idx(name)] += trunk * (1.0 - arm_share) * spine[:, i]
    right = _step(-x / (0.02 * H))
    for side, share in (("Right", right), ("Left", 1.0 - right)):
        for i, name in enumerate(["Shoulder", "Arm", "ForeArm", "Hand"]):
            W[:, idx(side + name)] += trunk * arm_zone * share * arm[:, i + 1]
        knee, ankle = height[idx(side + "Leg")], height[idx(side + "Foot")]
        chain = _chain(-y, [(-knee, 0.03 * H), (-(ankle + 0.012 * H), 0.012 * H)])
        for i, name in enumerate(["UpLeg", "Leg", "Foot"]):
            W[:, idx(side + name)] += sides[side] * chain[:, i]
    return keep_largest_weights(W, MAX_INFLUENCES)


def keep_largest_weights(W: np.ndarray, k: int) -> np.ndarray:
    """Zero all but the k largest weights of each row and renormalise."""
    threshold = -np.sort(-W, axis=1)[:, k - 1 : k]
    kept = np.where(W >= threshold, W, 0.0)
    order = np.argsort(-kept, axis=1, kind="stable")
    kept[np.arange(len(W))[:, None], order[:, k:]] = 0.0  # ties at the threshold
    kept[kept < 1e-6] = 0.0
    return kept / kept.sum(axis=1, keepdims=True)


def blend_vertices(
    rest_vertices: Float[Array, "V 3"],
    weights: Float[Array, "V 21"],
    rest_joints: Float[Array, "21 3"],
    rotations: Float[Array, "21 3 3"],
    origins: Float[Array, "21 3"],
) -> Float[Array, "V 3"]:
    """Linear blend skinning v = Σ_b α_(b,v) T_b v⁰ (thesis sec. 4.2.1).

    T_b maps a rest point x to ``rotations[b] @ (x - rest_joints[b]) + origins[b]``.

    Args:
        rest_vertices: v⁰ [V, 3]. weights: α [V, 21].
        rest_joints: segment origins in the rest pose [21, 3].
        rotations: world rotation of each segment [21, 3, 3]. origins: world origins [21, 3].

    Returns:
        Posed vertices [V, 3].
    """
    translations = origins - jnp.einsum("bij,bj->bi", rotations, rest_joints)
    blended_rotation = jnp.einsum("vb,bij->vij", weights, rotations)
    blended_translation = weights @ translations
    return jnp.einsum("vij,vj->vi", blended_rotation, rest_vertices) + blended_translation
