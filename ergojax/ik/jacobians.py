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
from ergojax.ik.skin import segment_transforms, skin_vertices
from ergojax.mesh._safe import safe_normalize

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
    homogeneous = jnp.concatenate([skin.rest_vertices, jnp.ones_like(r)[:, None]], axis=1)
    branches = problem.branches
    if branches is None:
        branches = ((0, r.shape[0], tuple(range(3 * N_SEGMENTS + 3))),)
    total = jnp.zeros((N_SEGMENTS + 1, N_SEGMENTS + 1, 4, 4), r.dtype)
    for start, stop, columns in branches:  # a branch's rows only meet its own segments
        segments = np.asarray(columns[:-3:3]) // 3
        rows = slice(start, stop)
        dense = jnp.concatenate(
            [skin.dense_weights[rows][:, segments], jnp.ones_like(r[rows])[:, None]], axis=1
        )  # [b, nb + 1]: the translation "segment" carries every vertex
        features = (r[rows, None] * dense)[:, :, None] * homogeneous[rows][:, None, :]
        block = jnp.einsum("mja,mkb->jkab", features, features)
        chosen = np.append(segments, N_SEGMENTS)
        total = total.at[np.ix_(chosen, chosen)].add(block)
    return total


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


def _branch_gram(lever, turn, direction, weight) -> Float[Array, "c c"]:
    """Σ_i weight_i g_i g_iᵀ over one branch's rows, g_i = A (l_i × e_i, e_i) for directions e_i.

    The features of every vertex are (l_ik × e_i for each segment k, e_i); A, block-diagonal of
    the joint axes ``turn`` [nb + 1, 3, 3] (the root translation's block is I), turns their Gram
    matrix into the branch's block of JᵀJ: the sum over vertices never sees the axes.
    """
    features = jnp.concatenate(
        [jnp.cross(lever, direction[:, None, :]), direction[:, None, :]], axis=1
    ).reshape(direction.shape[0], -1)
    size = turn.shape[0]
    moment = ((features * weight[:, None]).T @ features).reshape(size, 3, size, 3)
    return jnp.einsum("kcd,kdlf,lef->kcle", turn, moment, turn).reshape(3 * size, 3 * size)


def vertex_terms(
    vertices: Float[Array, "m 3"],
    match: Correspondence,
    weights: EnergyWeights,
    point_norm: bool,
) -> tuple[Float[Array, " m"], Float[Array, "m 3"], Float[Array, "m 3"] | None]:
    """Per support vertex, what the normal equations need of the energy at ``vertices``.

    Returns:
        ``(plane_weight, pull, direction)``: the Gauss–Newton weight of the tangent-plane
        normal, λ_dt r_i² + λ_p (∂E^p_i/∂h)² [m]; the pull, the gradient of the energy with
        respect to v_i [m, 3] (both E^dp forms give λ_dp r_i² (v_i − v^s_i)); and with
        ``point_norm`` the unit offset (v_i − v^s_i) / |v_i − v^s_i| along which the m norms
        of E^dp vary (zero where the offset vanishes) [m, 3], else ``None``.
    """
    r = match.support
    offset = vertices - match.targets
    height = plane_distances(vertices, match)
    argument = weights.a * height + weights.b
    slope = -weights.a * r / (_PI * (argument**2 + 1.0))
    penetration = r * (0.5 - jnp.arctan(argument) / _PI)
    plane_weight = weights.plane * r**2 + weights.penetration * slope**2
    along_normal = weights.plane * r**2 * height + weights.penetration * slope * penetration
    pull = weights.point * r[:, None] ** 2 * offset + along_normal[:, None] * match.normals
    direction = safe_normalize(offset) if point_norm else None
    return plane_weight, pull, direction


def pose_normal_equations(
    pose: Float[Array, " 66"], problem: RelaxationProblem
) -> tuple[Float[Array, "66 66"], Float[Array, " 66"]]:
    """JᵀJ and Jᵀr of ``pose_residual`` without forming J (thesis A.2).

    Every Jacobian row is a direction e at a vertex dotted with ∂v_i/∂θ, and
    e · ∂v_i/∂θ_kc = a_kc · (l_ik × e) with the lever of A.2,
    l_ik = Σ_j δ(j, k) w(i, j)(u(i, j) − p_k), for angle c of segment k (e itself for the root
    translation). So

    - E^dp (per coordinate): JᵀJ = sᵀ (Σ_jk δ δ H_jk) s from 22 × 22 blocks H_jk that are
      closed forms of the pose-independent ``point_moments`` (s_k = (a_k, p_k × a_k), the
      joint's screw) — no sum over vertices;
    - E^dt and E^p (and E^dp with ``point_norm``): the Gram matrix of the per-vertex features
      (l_ik × n^s_i, n^s_i), weighted by λ_dt r_i² + λ_p (∂E^p_i/∂h)², turned by the joint axes
      afterwards (A Q Aᵀ, A block-diagonal of the axes): the vertex sum never sees the axes;
    - Jᵀr: the per-vertex pull (the gradient of the energy with respect to v_i) as one moment
      Σ_i l_ik × pull_i per segment, dotted with the axes.

    With ``problem.branches`` each branch's rows use only its segments (dense [rows, segments]
    products, no gathers per vertex); without, one branch holds every row and segment.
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
    n = pose.shape[0]
    rotations, origins = forward_kinematics(problem.rest_joints, pose, problem.euler_orders)
    axes = angle_axes(pose, problem.euler_orders)  # [21, 3 (angle), 3]
    transforms = segment_transforms(rotations, origins, problem.rest_joints)
    eye = jnp.eye(3, dtype=pose.dtype)
    homogeneous = jnp.concatenate([skin.rest_vertices, jnp.ones_like(r)[:, None]], axis=1)
    branches = problem.branches
    if branches is None:
        branches = ((0, r.shape[0], tuple(range(n))),)

    vertices = skin_vertices(skin, problem.rest_joints, rotations, origins)
    plane_weight, pull, direction = vertex_terms(vertices, match, weights, problem.point_norm)

    normal = jnp.zeros((n, n), pose.dtype)
    gradient = jnp.zeros(n, pose.dtype)
    for start, stop, columns in branches:
        segments = np.asarray(columns[:-3:3]) // 3  # the branch's segments, sorted
        rows = slice(start, stop)
        w = skin.dense_weights[rows][:, segments]  # [b, nb]
        follow = jnp.einsum("ia,jda->ijd", homogeneous[rows], transforms[segments])  # u(i, j)
        moves = jnp.asarray(DESCENDANTS[np.ix_(segments, segments)].T, pose.dtype)  # δ(j, k)
        lever = (
            jnp.einsum("ij,jk,ijd->ikd", w, moves, follow)
            - (w @ moves)[..., None] * (origins[segments][None])
        )  # [b, nb, 3]
        turn = jnp.concatenate([axes[segments], eye[None]])  # [nb + 1, 3 (angle), 3]
        block = _branch_gram(lever, turn, match.normals[rows], plane_weight[rows])
        if problem.point_norm:
            block = block + _branch_gram(lever, turn, direction[rows], weights.point * r[rows] ** 2)
        embed = jnp.asarray(np.eye(n)[:, columns], pose.dtype)  # the branch's columns of θ
        normal = normal + embed @ block @ embed.T
        outer = jnp.einsum("ikb,ic->kbc", lever, pull[rows])  # Σ_i l_ik pull_iᵀ, one product
        torque = jnp.stack(  # Σ_i l_ik × pull_i [nb, 3]
            [outer[:, b, c] - outer[:, c, b] for b, c in ((1, 2), (2, 0), (0, 1))], axis=-1
        )
        moment = jnp.concatenate(
            [jnp.einsum("kd,kcd->kc", torque, axes[segments]).reshape(-1), jnp.sum(pull[rows], 0)]
        )
        gradient = gradient + embed @ moment

    if not problem.point_norm:
        moments = point_moments(problem) if problem.point_moments is None else problem.point_moments
        screws = jnp.concatenate(
            [
                jnp.concatenate([axes, jnp.cross(origins[:, None, :], axes)], axis=-1),
                jnp.concatenate([jnp.zeros_like(eye), eye], axis=-1)[None],
            ]
        )  # [22, 3, 6]: the 63 angles, then the root translation
        lifted_transforms = jnp.concatenate([transforms, jnp.zeros((1, 3, 4), pose.dtype)])
        blocks = _point_wrench_moments(moments, lifted_transforms)  # translation carries u = 0
        lifted = jnp.asarray(_MOVES, pose.dtype)
        blocks = jnp.einsum("jK,jkab,kL->KLab", lifted, blocks, lifted)
        point = jnp.einsum("Kca,KLab,Ldb->KcLd", screws, blocks, screws)
        normal = normal + weights.point * point.reshape(normal.shape)
    normal = normal + weights.similarity * jnp.eye(n, dtype=pose.dtype)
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
