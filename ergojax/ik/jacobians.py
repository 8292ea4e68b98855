"""Analytic Jacobians of the pose-relaxation energy (thesis A.2).

The vertex derivatives ∂v_i/∂θ_k = a_k × Σ_j δ(j, k) w(i, j)(u(i, j) − p_k) (rotations) and a_k
(root translation) come from ``ergojax.body.skinning_jacobian`` on the sparse skin of the
support; this module chains them into J^dp, J^dt and J^p of A.2 (and J^s = I), and into the
normal equations JᵀJ, Jᵀr that the solver uses (``pose_normal_equations``: the same products
without forming J or ∂v/∂θ: a direction e at vertex i gives e · ∂v_i/∂θ_k = s_k · W_ik, the
joint's screw s_k = (a_k, p_k × a_k) times the wrench W_ik = Σ_j δ(j, k) w(i, j)(u(i, j) × e, e),
the wrench-per-vertex structure of the reaction-force QP). Autodiff
(``jax.jacfwd(pose_residual)``) gives the same matrix;
``ergojax.solvers.check_jacobian(pose_residual, pose_jacobian, pose, problem)`` shows it.
"""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ergojax.body import (
    DESCENDANTS,
    SEGMENTS,
    angle_axes,
    forward_kinematics,
    skinning_jacobian,
)
from ergojax.ik.residuals import (
    Correspondence,
    EnergyWeights,
    RelaxationProblem,
    plane_distances,
    posed_support,
)

_PI = 3.141592653589793
N_SEGMENTS = len(SEGMENTS)
# δ(j, K) of A.2 as [j, K], with the root translation as a 22nd segment that moves every vertex.
_MOVES = np.eye(N_SEGMENTS + 1)
_MOVES[:N_SEGMENTS, :N_SEGMENTS] = DESCENDANTS.T


def relaxation_jacobian(
    vertices: Float[Array, "m 3"],
    vertex_jacobian: Float[Array, "m 3 n"],
    match: Correspondence,
    weights: EnergyWeights,
    *,
    point_norm: bool = False,
) -> Float[Array, "r n"]:
    """Jacobian of ``relaxation_residual`` with respect to θ, from ∂v_i/∂θ.

    Implements J^dp, J^dt and J^p of thesis A.2 (and J^s = I), rows scaled by √λ:

        J^dp_ik = r_i (v_i − v^s_i)ᵀ ∂v_i/∂θ_k / ||v_i − v^s_i||
        J^dt_ik = r_i n^s_i · ∂v_i/∂θ_k
        J^p_ik  = −a r_i n^s_i · ∂v_i/∂θ_k / (π ((a (n^s_i · v_i − d^s_i) + b)² + 1))

    Where a body vertex coincides with its target, J^dp_i is 0 (the value autodiff of the safe
    norm in ``relaxation_residual`` returns too). Without ``point_norm`` the E^dp rows are
    r_i ∂v_i/∂θ, coordinate by coordinate.

    Args:
        vertices: posed supportable body vertices [m, 3].
        vertex_jacobian: ∂v_i/∂θ_k [m, 3, n].
        match: closest surface vertices, tangent planes and reaction magnitudes.
        weights: λ's and a, b.
        point_norm: the form of E^dp (``relaxation_residual``).

    Returns:
        ∂(residual)/∂θ, [3m + n, n] with ``point_norm`` else [5m + n, n].
    """
    r = match.support
    if point_norm:
        difference = vertices - match.targets
        squared = jnp.sum(difference * difference, axis=-1)
        positive = squared > 0
        distance = jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 1.0)
        direction = jnp.where(positive[:, None], difference / distance[:, None], 0.0)
        point = r[:, None] * jnp.einsum("md,mdn->mn", direction, vertex_jacobian)
    else:
        point = (r[:, None, None] * vertex_jacobian).reshape(-1, vertex_jacobian.shape[-1])
    normal_rate = jnp.einsum("md,mdn->mn", match.normals, vertex_jacobian)
    plane = r[:, None] * normal_rate
    argument = weights.a * plane_distances(vertices, match) + weights.b
    slope = -weights.a * r / (_PI * (argument**2 + 1.0))
    penetration = slope[:, None] * normal_rate
    n = vertex_jacobian.shape[-1]
    return jnp.concatenate(
        [
            jnp.sqrt(weights.point) * point,
            jnp.sqrt(weights.plane) * plane,
            jnp.sqrt(weights.penetration) * penetration,
            jnp.sqrt(weights.similarity) * jnp.eye(n, dtype=vertex_jacobian.dtype),
        ]
    )


def _support_jacobian(pose, problem: RelaxationProblem):
    """Posed support v(θ) [m, 3] and ∂v/∂θ [m, 3, 66] (thesis A.2), sparse skin."""
    skin = problem.skin
    derivatives = skinning_jacobian(
        skin.rest_vertices,
        skin.weights,
        problem.rest_joints,
        pose,
        problem.euler_orders,
        segments=skin.segments,
    )
    return posed_support(pose, problem), derivatives


def _skew(v: Float[Array, "... 3"]) -> Float[Array, "... 3 3"]:
    """[v]×, the matrix with [v]× x = v × x."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = jnp.zeros_like(x)
    rows = [[zero, -z, y], [z, zero, -x], [-y, x, zero]]
    return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)


def point_moments(problem: RelaxationProblem) -> Float[Array, "22 22 4 4"]:
    """Pose-independent moments of the support that give E^dp's JᵀJ in O(1) per pose.

    M_jk = Σ_i r_i² w(i, j) w(i, k) x̂_i x̂_iᵀ with x̂_i = (rest position, 1) and a 22nd segment,
    the root translation, that carries every vertex with weight 1 (``pose_normal_equations``).
    They depend on the skin and the reaction magnitudes ``problem.match.support`` only; cache
    them in ``problem.point_moments`` when many normal equations share those.
    """
    skin, r = problem.skin, problem.match.support
    dense = jnp.einsum(
        "mc,mcj->mj", skin.weights, jax.nn.one_hot(skin.segments, N_SEGMENTS, dtype=r.dtype)
    )
    dense = jnp.concatenate([dense, jnp.ones_like(r)[:, None]], axis=1)  # [m, 22]
    homogeneous = jnp.concatenate([skin.rest_vertices, jnp.ones_like(r)[:, None]], axis=1)
    features = (r[:, None] * dense)[:, :, None] * homogeneous[:, None, :]  # [m, 22, 4]
    return jnp.einsum("mja,mkb->jkab", features, features)


def _point_wrench_moments(moments, transforms):
    """Σ_i r_i² w(i, j) w(i, k) Σ_d h_ij^d h_ik^dᵀ [22, 22, 6, 6] for the unit directions e_d.

    h_ij^d = (u(i, j) × e_d, e_d) is the wrench of coordinate d on segment j; with u = T_j x̂
    the sums are closed forms of the moments: (tr A) I − Aᵀ, [b]×, −[b']×, z I.
    """
    A = jnp.einsum("jab,jkbc,kdc->jkad", transforms, moments, transforms)
    b = jnp.einsum("jab,jkb->jka", transforms, moments[..., :, 3])
    b_other = jnp.einsum("kab,jkb->jka", transforms, moments[..., 3, :])
    z = moments[..., 3, 3]
    eye = jnp.eye(3, dtype=moments.dtype)
    trace = jnp.trace(A, axis1=-2, axis2=-1)
    top = jnp.concatenate(
        [trace[..., None, None] * eye[None, None] - jnp.swapaxes(A, -1, -2), _skew(b)], axis=-1
    )
    bottom = jnp.concatenate([-_skew(b_other), z[..., None, None] * eye[None, None]], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def pose_normal_equations(
    pose: Float[Array, " 66"], problem: RelaxationProblem
) -> tuple[Float[Array, "66 66"], Float[Array, " 66"]]:
    """JᵀJ and Jᵀr of ``pose_residual`` without forming J (thesis A.2).

    Every Jacobian row is a direction e at a vertex dotted with ∂v_i/∂θ, and
    e · ∂v_i/∂θ_k = s_k · Σ_j δ(j, k) w(i, j) (u(i, j) × e, e): the screw s_k = (a_k, p_k × a_k)
    of the angle (or (0, e_t) of the translation) times the segment wrenches of e. So

    - E^dp (per coordinate): JᵀJ = sᵀ (Σ_jk δ δ H_jk) s from 22 × 22 blocks H_jk that are
      closed forms of the pose-independent ``point_moments`` — no sum over vertices;
    - E^dt and E^p (and E^dp with ``point_norm``): one [m, 66] row block g_i = s · W_i from the
      wrenches W_i [22, 6] of n^s_i, weighted by λ_dt r_i² + λ_p (∂E^p_i/∂h)², in one product;
    - Jᵀr: the per-vertex pull (the gradient of the energy with respect to v_i) as one wrench
      per segment, dotted with the screws.

    ``normal_equations`` for ``ergojax.solvers.bounded_least_squares``.

    Args:
        pose: θ [66].
        problem: the relaxation data (``RelaxationProblem``); ``problem.point_moments`` is used
            when set, else computed (``point_moments``).

    Returns:
        (JᵀJ [66, 66], Jᵀr [66]), equal to those of ``pose_jacobian`` and ``pose_residual``.
    """
    skin, match, weights = problem.skin, problem.match, problem.weights
    r = match.support
    rotations, origins = forward_kinematics(problem.rest_joints, pose, problem.euler_orders)
    axes = angle_axes(pose, problem.euler_orders)  # [21, 3 (angle), 3]
    eye = jnp.eye(3, dtype=pose.dtype)
    screws = jnp.concatenate(
        [
            jnp.concatenate([axes, jnp.cross(origins[:, None, :], axes)], axis=-1),
            jnp.concatenate([jnp.zeros_like(eye), eye], axis=-1)[None],
        ]
    )  # [22, 3, 6]: the 63 angles, then the root translation

    segments = skin.segments
    local = skin.rest_vertices[:, None, :] - problem.rest_joints[segments]
    follow = jnp.einsum("mcij,mcj->mci", rotations[segments], local) + origins[segments]
    vertices = jnp.einsum("mc,mcd->md", skin.weights, follow)
    moves = skin.weights[:, :, None] * jnp.asarray(DESCENDANTS.T, pose.dtype)[segments]
    # The wrench W_ik of a direction e is (l_ik × e, e) with the lever of A.2,
    # l_ik = Σ_j δ(j, k) w(i, j)(u(i, j) − p_k), so s_k · W_ik = a_k · (l_ik × e) for an angle.
    lever = jnp.einsum("mcK,mcd->mKd", moves, follow) - (
        jnp.sum(moves, axis=1)[..., None] * origins[None]
    )  # [m, 21, 3]

    def rows(direction):  # e_i · ∂v_i/∂θ [m, 66] for one direction per vertex
        turning = jnp.einsum("mKd,Kcd->mKc", jnp.cross(lever, direction[:, None, :]), axes)
        return jnp.concatenate([turning.reshape(r.shape[0], -1), direction], axis=1)

    offset = vertices - match.targets
    height = plane_distances(vertices, match)
    argument = weights.a * height + weights.b
    slope = -weights.a * r / (_PI * (argument**2 + 1.0))
    penetration = r * (0.5 - jnp.arctan(argument) / _PI)

    def gram(block, weight):  # Σ_i weight_i g_i g_iᵀ [66, 66], branch by branch
        if problem.branches is None:
            return (block * weight[:, None]).T @ block
        total = jnp.zeros((block.shape[1], block.shape[1]), block.dtype)
        for start, stop, columns in problem.branches:
            part = block[start:stop][:, np.asarray(columns)]
            product = (part * weight[start:stop, None]).T @ part
            total = total.at[np.ix_(columns, columns)].add(product)
        return total

    plane_weight = weights.plane * r**2 + weights.penetration * slope**2
    normal = gram(rows(match.normals), plane_weight)
    if problem.point_norm:
        squared = jnp.sum(offset * offset, axis=-1)
        positive = squared > 0
        distance = jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 1.0)
        point_rows = rows(jnp.where(positive[:, None], offset / distance[:, None], 0.0))
        normal = normal + gram(point_rows, weights.point * r**2)
    else:
        moments = point_moments(problem) if problem.point_moments is None else problem.point_moments
        transforms = jnp.concatenate(
            [
                jnp.concatenate(
                    [
                        rotations,
                        (origins - jnp.einsum("kij,kj->ki", rotations, problem.rest_joints))[
                            ..., None
                        ],
                    ],
                    axis=-1,
                ),
                jnp.zeros((1, 3, 4), pose.dtype),
            ]
        )  # u(i, j) = T_j x̂_i; the translation "segment" carries u = 0
        blocks = _point_wrench_moments(moments, transforms)
        lifted = jnp.asarray(_MOVES, pose.dtype)
        blocks = jnp.einsum("jK,jkab,kL->KLab", lifted, blocks, lifted)
        point = jnp.einsum("Kca,KLab,Ldb->KcLd", screws, blocks, screws)
        normal = normal + weights.point * point.reshape(normal.shape)
    normal = normal + weights.similarity * jnp.eye(pose.shape[0], dtype=pose.dtype)

    # Both E^dp forms have the gradient λ_dp r_i² (v_i − v^s_i) with respect to v_i.
    along_normal = weights.plane * r**2 * height + weights.penetration * slope * penetration
    pull = weights.point * r[:, None] ** 2 * offset + along_normal[:, None] * match.normals
    torque = jnp.einsum("mKd,Kcd->Kc", jnp.cross(lever, pull[:, None, :]), axes)
    gradient = jnp.concatenate([torque.reshape(-1), jnp.sum(pull, axis=0)])
    gradient = gradient + weights.similarity * (pose - problem.initial_pose)
    return normal, gradient


def pose_jacobian(pose: Float[Array, " 66"], problem: RelaxationProblem) -> Float[Array, "r 66"]:
    """Analytic Jacobian of ``pose_residual``, ``jac(x, args)`` for least squares (thesis A.2).

    Args:
        pose: θ [66].
        problem: the relaxation data (``RelaxationProblem``).

    Returns:
        ∂(pose_residual)/∂θ [5m + 66, 66] ([3m + 66, 66] with ``problem.point_norm``).
    """
    vertices, derivatives = _support_jacobian(pose, problem)
    return relaxation_jacobian(
        vertices, derivatives, problem.match, problem.weights, point_norm=problem.point_norm
    )
