"""The importance map of sec. 3.3.2: normal reactions of a body fully enveloped by its support.

Each vertex whose normal points down or sideways carries the normal reaction
``r_n = −(n · f) n`` of the local load ``f = (0, −A, 0)`` (A its vertex area); the map is
``ρ_k = ‖r_k‖ / max_i ‖r_i‖`` (sec. 3.4), i.e. proportional to ``A_k · max(−n_y, 0)``.
Friction and the body weight are ignored (sec. 3.3.2), so only the shape of the distribution
is meaningful, not its units.
"""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ergojax.body.skeleton import N_SEGMENTS, SEGMENTS
from ergojax.errors import NameLookupError, RangeError, ShapeError
from ergojax.mesh import vertex_normals
from ergojax.mesh.areas import per_mesh_vertex_areas
from ergojax.mesh.validate import check_arrays

#: Segments of each body part that sec. 3.6.1 lets the designer support or not.
BODY_PARTS: dict[str, tuple[str, ...]] = {
    "torso": ("Hips", "Spine", "Spine1", "Spine2", "Spine3", "RightShoulder", "LeftShoulder"),
    "legs": ("RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot"),
    "arms": ("RightArm", "RightForeArm", "RightHand", "LeftArm", "LeftForeArm", "LeftHand"),
    "head": ("Neck", "Head"),
}


def part_membership(
    skinning: Float[Array, "V 21"], parts: tuple[str, ...] | list[str]
) -> Float[Array, " V"]:
    """How much each vertex belongs to the chosen body parts: the sum of their skinning weights.

    Args:
        skinning: skinning weights α [V, 21] (rows sum to 1).
        parts: names from `BODY_PARTS` ("torso", "legs", "arms", "head"), any combination.

    Returns:
        Membership in [0, 1] per vertex [V].

    Raises:
        NameLookupError: an unknown part name.
    """
    selected = np.zeros(N_SEGMENTS)
    for part in parts:
        if part not in BODY_PARTS:
            raise NameLookupError(f"unknown body part {part!r}; choose from {sorted(BODY_PARTS)}.")
        for name in BODY_PARTS[part]:
            selected[SEGMENTS.index(name)] = 1.0
    return skinning @ jnp.asarray(selected, skinning.dtype)


def _importance(V, F, membership, exclusion):
    """The map of `importance_map`; ``None`` weights count as 1 (fewer arrays to dispatch)."""
    normals = vertex_normals(V, F)
    areas = per_mesh_vertex_areas(V, F)  # one map per call: the per-mesh fast scatter
    magnitude = areas * jnp.maximum(-normals[:, 1], 0.0)
    for weight in (membership, exclusion):
        if weight is not None:
            magnitude = magnitude * weight
    peak = jnp.max(magnitude)
    return jnp.where(peak > 0, magnitude / jnp.where(peak > 0, peak, 1.0), 0.0)


_importance_jit = jax.jit(_importance)


def importance_map(
    V: Float[Array, "V 3"],
    F: Int[Array, "F 3"],
    *,
    skinning: Float[Array, "V 21"] | None = None,
    parts: tuple[str, ...] | list[str] | None = None,
    exclusion: Float[Array, " V"] | None = None,
) -> Float[Array, " V"]:
    """Normalised importance ρ ∈ [0, 1] of every vertex (sec. 3.3.2 and the ρ_k of sec. 3.4).

    Args:
        V: body vertex positions [V, 3] (y up).
        F: triangles [F, 3] (or quads [F, 4]).
        skinning: skinning weights [V, 21]; needed when ``parts`` is given.
        parts: body parts to support (sec. 3.6.1), e.g. ``("torso", "legs")``; default all.
            Vertices count with the share of their skinning weight in these parts.
        exclusion: user weights v^R ∈ [0, 1] per vertex [V] (A.3), e.g. 0 on the face, chin or
            abdomen; default 1.

    Returns:
        ρ [V]: ``A |n_y|`` on downward and sideward vertices times the weights, divided by its
        maximum; 0 on upward-facing vertices (and everywhere if nothing can be supported).

    Raises:
        ShapeError: mismatched shapes, or ``parts`` without ``skinning``.
        NameLookupError: an unknown body part.
        RangeError: exclusion weights outside [0, 1].
        MeshError: see `ergojax.mesh.check_mesh`.

    Implements sec. 3.3.2.
    """
    V = jnp.asarray(V)
    F = jnp.asarray(F)
    check_arrays(V, F)
    n = V.shape[0]
    membership = None
    if parts is not None:
        if skinning is None:
            raise ShapeError("parts needs skinning weights [V, 21]: pass skinning=posed.weights.")
        skinning = jnp.asarray(skinning, V.dtype)
        if skinning.shape != (n, N_SEGMENTS):
            raise ShapeError(
                f"skinning must have shape [{n}, {N_SEGMENTS}], got {list(skinning.shape)}."
            )
        membership = part_membership(skinning, tuple(parts))
    if exclusion is not None:
        exclusion = jnp.asarray(exclusion, V.dtype)
        if exclusion.shape != (n,):
            raise ShapeError(
                f"exclusion must have one weight per vertex, shape [{n}], got "
                f"{list(exclusion.shape)}."
            )
        if not isinstance(exclusion, jax.core.Tracer):
            values = np.asarray(exclusion)
            if not (np.isfinite(values).all() and (values >= 0).all() and (values <= 1).all()):
                raise RangeError("exclusion weights must lie in [0, 1] (0 excludes a vertex).")
    return _importance_jit(V, F, membership, exclusion)
