"""The pose-relaxation energy of thesis sec. 3.5 as a stacked residual vector, and its Jacobian.

    min_θ  λ_dp ||E^dp||² + λ_dt ||E^dt||² + λ_p ||E^p||² + λ_s ||E^s||²

    E^dp_i = r_i ||v_i(θ) − v^s_i||                          point to point
    E^dt_i = r_i (n^s_i · v_i(θ) − d^s_i)                    point to tangent plane
    E^p_i  = r_i (1/2 − arctan(a (n^s_i · v_i(θ) − d^s_i) + b) / π)   penetration
    E^s    = θ − θ⁰                                           pose similarity

over the m supportable body vertices v_i (reaction magnitude r_i > 0) and their closest surface
vertices v^s_i, whose tangent planes are n^s_i · x = d^s_i. The residual handed to least squares is
``[√λ_dp E^dp, √λ_dt E^dt, √λ_p E^p, √λ_s E^s]``, so its squared norm is the energy above.

E^dp comes in two forms with the same squared norm: the m scalar norms of sec. 3.5 and A.2
(``point_norm=True``), or the 3m coordinates r_i (v_i − v^s_i) (the default). The second is
linear in v, so the Gauss–Newton model of the solver is exact for this term and does not see the
cone of ||·|| at a vertex that reaches its target; both have the same minimisers.

The surface normals must point to the side where the body belongs: there ``n · v − d > 0`` and
E^p ≈ 0; it rises to r_i inside the surface, with the inflection ``b / a`` (1 cm for the
thesis' a = 1000, b = 10) behind the tangent plane.
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ergojax.body import EULER_ORDERS, forward_kinematics
from ergojax.ik.skin import SparseSkin, skin_vertices
from ergojax.mesh._safe import safe_norm

_PI = 3.141592653589793


class EnergyWeights(eqx.Module):
    """The weights λ and penetration parameters of sec. 3.5 (thesis defaults).

    Attributes:
        point: λ_dp, point-to-point distance.
        plane: λ_dt, point-to-tangent-plane distance.
        penetration: λ_p, arctan penetration term.
        similarity: λ_s, change of the pose vector.
        a: steepness of the arctan step, 1/m.
        b: shift of its inflection point into the surface, dimensionless.
    """

    point: float = 0.2
    plane: float = 0.2
    penetration: float = 0.5
    similarity: float = 0.1
    a: float = 1000.0
    b: float = 10.0


class Correspondence(eqx.Module):
    """Closest surface vertex and tangent plane of each supportable body vertex.

    Attributes:
        targets: closest surface vertices v^s [m, 3].
        normals: unit surface normals n^s at the targets [m, 3].
        offsets: plane offsets d^s = n^s · v^s [m].
        support: reaction magnitudes r [m] (0 switches a vertex off).
    """

    targets: Float[Array, "m 3"]
    normals: Float[Array, "m 3"]
    offsets: Float[Array, " m"]
    support: Float[Array, " m"]


class RelaxationProblem(eqx.Module):
    """Everything the relaxation residual needs besides the pose: the residual's ``args``.

    Attributes:
        skin: the m supportable body vertices and their skinning (``skin.sparse_skin``).
        rest_joints: the body's rest segment origins [21, 3] (``Body.rest_joints``).
        initial_pose: θ⁰ [66].
        match: closest surface vertices and tangent planes, updated by the outer loop.
        weights: λ's and a, b.
        point_norm: E^dp as the scalar norms of sec. 3.5 (True) or per coordinate (False, the
            default; same energy, see the module docstring). Static.
        euler_orders: the body's Euler order per segment (``Body.euler_orders``). Static.
        point_moments: ``ergojax.ik.point_moments`` of ``skin`` and ``match.support``, cached
            for ``pose_normal_equations`` [22, 22, 4, 4]; ``None`` computes them per call.
        lever_weights: ``ergojax.ik.jacobians.lever_weights`` of ``skin`` and ``branches``, cached
            for ``pose_normal_equations``; ``None`` computes them per call.
        branches: the rows sorted by body branch (``ergojax.ik.skin.branch_order``): for each
            branch ``(start, stop, columns)``, so that ``pose_normal_equations`` forms JᵀJ from
            small dense blocks; rows outside every branch must have zero support. ``None``: one
            66-wide product over all rows. Static.
    """

    skin: SparseSkin
    rest_joints: Float[Array, "21 3"]
    initial_pose: Float[Array, " 66"]
    match: Correspondence
    weights: EnergyWeights
    point_norm: bool = eqx.field(static=True, default=False)
    euler_orders: tuple[str, ...] = eqx.field(static=True, default=EULER_ORDERS)
    point_moments: Float[Array, "22 22 4 4"] | None = None
    lever_weights: tuple[Float[Array, "c b"], ...] | None = None
    branches: tuple[tuple[int, int, tuple[int, ...]], ...] | None = eqx.field(
        static=True, default=None
    )


def posed_support(pose: Float[Array, " 66"], problem: RelaxationProblem) -> Float[Array, "m 3"]:
    """World positions v(θ) of the supportable vertices (forward kinematics and skinning)."""
    rotations, origins = forward_kinematics(problem.rest_joints, pose, problem.euler_orders)
    return skin_vertices(problem.skin, problem.rest_joints, rotations, origins)


def pose_residual(pose: Float[Array, " 66"], problem: RelaxationProblem) -> Float[Array, " r"]:
    """The relaxation residual as a function of the pose, ``fn(x, args)`` for least squares.

    Implements the energy of thesis sec. 3.5 (see ``relaxation_residual``).
    """
    return relaxation_residual(
        posed_support(pose, problem),
        pose,
        problem.initial_pose,
        problem.match,
        problem.weights,
        point_norm=problem.point_norm,
    )


def plane_distances(vertices: Float[Array, "m 3"], match: Correspondence) -> Float[Array, " m"]:
    """Signed distances ``n^s_i · v_i − d^s_i`` of the body vertices to the tangent planes."""
    return jnp.sum(match.normals * vertices, axis=-1) - match.offsets


def relaxation_residual(
    vertices: Float[Array, "m 3"],
    pose: Float[Array, " n"],
    initial_pose: Float[Array, " n"],
    match: Correspondence,
    weights: EnergyWeights,
    *,
    point_norm: bool = False,
) -> Float[Array, " r"]:
    """Stacked, √λ-weighted residual of the pose-relaxation energy.

    Implements the energy of thesis sec. 3.5 (E^dp, E^dt, E^p, E^s).

    Args:
        vertices: posed supportable body vertices v(θ) [m, 3], metres.
        pose: θ [n].
        initial_pose: θ⁰ [n].
        match: closest surface vertices, tangent planes and reaction magnitudes.
        weights: λ's and the penetration parameters a, b.
        point_norm: E^dp as m norms (sec. 3.5) instead of 3m coordinates (module docstring).

    Returns:
        ``[√λ_dp E^dp, √λ_dt E^dt, √λ_p E^p, √λ_s E^s]``, [3m + n] with ``point_norm`` else
        [5m + n] (E^dp vertex-major: x, y, z of vertex 0 first).
    """
    r = match.support
    height = plane_distances(vertices, match)
    offset = vertices - match.targets
    if point_norm:
        point = r * safe_norm(offset)
    else:
        point = (r[:, None] * offset).reshape(-1)
    plane = r * height
    penetration = r * (0.5 - jnp.arctan(weights.a * height + weights.b) / _PI)
    similarity = pose - initial_pose
    return jnp.concatenate(
        [
            jnp.sqrt(weights.point) * point,
            jnp.sqrt(weights.plane) * plane,
            jnp.sqrt(weights.penetration) * penetration,
            jnp.sqrt(weights.similarity) * similarity,
        ]
    )


def energy_terms(
    vertices: Float[Array, "m 3"],
    pose: Float[Array, " n"],
    initial_pose: Float[Array, " n"],
    match: Correspondence,
    weights: EnergyWeights,
) -> Float[Array, " 4"]:
    """The four weighted terms λ_dp ||E^dp||², λ_dt ||E^dt||², λ_p ||E^p||², λ_s ||E^s||².

    Their sum is the sec. 3.5 energy, the squared norm of ``relaxation_residual`` (either form).
    """
    residual = relaxation_residual(vertices, pose, initial_pose, match, weights, point_norm=True)
    m = vertices.shape[0]
    blocks = (residual[:m], residual[m : 2 * m], residual[2 * m : 3 * m], residual[3 * m :])
    return jnp.stack([jnp.sum(block**2) for block in blocks])
