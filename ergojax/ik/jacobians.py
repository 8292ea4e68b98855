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
from ergojax.ik.skin import segment_transforms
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
    total = jnp.zeros((N_SEGMENTS + 1, N_SEGMENTS + 1, 4, 4), r.dtype)
    for start, stop, columns in _branches(problem):  # a branch's rows only meet its segments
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


def lever_weights(problem: RelaxationProblem) -> tuple[Float[Array, "c b"], ...]:
    """Pose-independent weights that give every branch's levers of A.2 in one product per pose.

    For a branch with segments j (``problem.branches``; one branch of all rows and segments
    without), the rows w(i, j) x̂_i (x̂_i = (rest position, 1)), ordered (j, coordinate), then
    ρ_ik = Σ_j δ(j, k) w(i, j) for each segment k, as columns of its b vertices [5 nb, b]: the
    lever l_ik = Σ_j δ(j, k) w(i, j) T_j x̂_i − ρ_ik p_k is a linear map of these whose
    coefficients are the segment transforms T_j and origins p_k (``pose_normal_equations``).
    Cache them in ``problem.lever_weights`` when many normal equations share the skin.
    """
    skin = problem.skin
    homogeneous = jnp.concatenate([skin.rest_vertices, jnp.ones_like(skin.weights[:, :1])], axis=1)
    weights = []
    for start, stop, columns in _branches(problem):
        segments = np.asarray(columns[:-3:3]) // 3
        w = skin.dense_weights[start:stop][:, segments]  # [b, nb]
        moves = jnp.asarray(DESCENDANTS[np.ix_(segments, segments)].T, w.dtype)  # δ(j, k)
        carried = (w[:, :, None] * homogeneous[start:stop, None, :]).reshape(stop - start, -1)
        weights.append(jnp.concatenate([carried, w @ moves], axis=1).T)
    return tuple(weights)


def _branches(problem: RelaxationProblem):
    if problem.branches is None:
        return ((0, problem.match.support.shape[0], tuple(range(3 * N_SEGMENTS + 3))),)
    return problem.branches


def _plane_terms(vertices, normals, targets, offsets, r, weights: EnergyWeights, point_norm: bool):
    """``vertex_terms`` on coordinates first: vertices, normals and targets [3, m]."""
    height = jnp.sum(normals * vertices, axis=0) - offsets
    argument = weights.a * height + weights.b
    slope = -weights.a * r / (_PI * (argument**2 + 1.0))
    penetration = r * (0.5 - jnp.arctan(argument) / _PI)
    plane_weight = weights.plane * r**2 + weights.penetration * slope**2
    along_normal = weights.plane * r**2 * height + weights.penetration * slope * penetration
    offset = vertices - targets
    pull = weights.point * (r**2)[None] * offset + along_normal[None] * normals
    direction = safe_normalize(offset, axis=0) if point_norm else None
    return plane_weight, pull, direction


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
    plane_weight, pull, direction = _plane_terms(
        vertices.T,
        match.normals.T,
        match.targets.T,
        match.offsets,
        match.support,
        weights,
        point_norm,
    )
    return plane_weight, pull.T, None if direction is None else direction.T


def _cross_rows(lever, e):
    """The rows of l_k × e [3 nb, b] (coordinate, segment), from l [3, nb, b] and e [3, b]."""
    x, y, z = lever
    ex, ey, ez = e[0][None], e[1][None], e[2][None]
    return jnp.concatenate([y * ez - z * ey, z * ex - x * ez, x * ey - y * ex])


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
      (l_ik × n^s_i, n^s_i) in world coordinates, weighted by λ_dt r_i² + λ_p (∂E^p_i/∂h)²,
      turned by the joint axes afterwards (A Q Aᵀ, A block-diagonal of the axes): the vertex
      sum never sees the axes;
    - Jᵀr: the per-vertex pull (the gradient of the energy with respect to v_i) as one moment
      Σ_i l_ik × pull_i per segment, dotted with the axes.

    Each branch of ``problem.branches`` uses only its own segments: its levers are one product
    of the transforms with the pose-independent ``lever_weights``, and its vertices are the
    levers of the root segment (which moves them all); everything per vertex is laid out
    coordinates first, so the products are plain matrix products over the branch's vertices.
    ``normal_equations`` for ``ergojax.solvers.bounded_least_squares``.

    Args:
        pose: θ [66].
        problem: the relaxation data (``RelaxationProblem``); ``problem.point_moments`` and
            ``problem.lever_weights`` are used when set, else computed.

    Returns:
        (JᵀJ [66, 66], Jᵀr [66]), equal to those of ``pose_jacobian`` and ``pose_residual``.
    """
    match, weights = problem.match, problem.weights
    n = pose.shape[0]
    rotations, origins = forward_kinematics(problem.rest_joints, pose, problem.euler_orders)
    axes = angle_axes(pose, problem.euler_orders)  # [21, 3 (angle), 3]
    transforms = segment_transforms(rotations, origins, problem.rest_joints)
    eye = jnp.eye(3, dtype=pose.dtype)
    levers = lever_weights(problem) if problem.lever_weights is None else problem.lever_weights

    # In world coordinates: the 3 columns of a segment are the x, y, z of its lever moments.
    normal = jnp.zeros((n, n), pose.dtype)
    gradient = jnp.zeros(n, pose.dtype)
    for (start, stop, columns), carried in zip(_branches(problem), levers, strict=True):
        segments = np.asarray(columns[:-3:3]) // 3  # the branch's segments, sorted: root first
        count = segments.size
        moves = np.asarray(DESCENDANTS[np.ix_(segments, segments)].T, float)  # δ(j, k)
        # l_ik,d = Σ_ja δ(j, k) T_j,da w(i, j) x̂_ia − p_k,d ρ_ik: rows (d, k), columns (j, a; k').
        moved = moves.T[None, :, :, None] * jnp.transpose(transforms[segments], (1, 0, 2))[:, None]
        moved = moved.reshape(3 * count, 4 * count)  # [d, k, j, a]
        offsets = -np.eye(count)[None] * origins[segments].T[:, :, None]  # [d, k, k']
        lever = jnp.concatenate([moved, offsets.reshape(3 * count, count)], axis=1) @ carried
        lever = lever.reshape(3, count, stop - start)  # [d, k, i]
        rows = slice(start, stop)
        normals, r = match.normals[rows].T, match.support[rows]
        vertices = lever[:, 0] + carried[4 * count][None] * origins[segments[0]][:, None]  # [3, b]
        plane_weight, pull, direction = _plane_terms(
            vertices,
            normals,
            match.targets[rows].T,
            match.offsets[rows],
            r,
            weights,
            problem.point_norm,
        )
        features = jnp.concatenate([_cross_rows(lever, normals), normals])  # [3 nb + 3, b]
        block = (features * plane_weight[None]) @ features.T
        if problem.point_norm:
            features = jnp.concatenate([_cross_rows(lever, direction), direction])
            block = block + (features * (weights.point * r**2)[None]) @ features.T
        outer = (lever.reshape(3 * count, -1) @ pull.T).reshape(3, count, 3)  # Σ_i l_ikd pull_ie
        moment = jnp.concatenate(  # Σ_i l_ik × pull_i, then Σ_i pull_i
            [outer[1, :, 2] - outer[2, :, 1], outer[2, :, 0] - outer[0, :, 2]]
            + [outer[0, :, 1] - outer[1, :, 0], jnp.sum(pull, axis=1)]
        )
        world = np.concatenate([(3 * segments + np.arange(3)[:, None]).reshape(-1), columns[-3:]])
        normal = normal.at[np.ix_(world, world)].add(block)
        gradient = gradient.at[world].add(moment)
    turn = jnp.concatenate([axes, eye[None]])  # the root translation: world coordinates
    turn = turn[:, :, None, :] * jnp.eye(N_SEGMENTS + 1, dtype=pose.dtype)[:, None, :, None]
    turn = turn.reshape(n, n)  # block-diagonal: row 3k + c is the axis a_kc
    normal = turn @ normal @ turn.T
    gradient = turn @ gradient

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
