"""Closest-vertex queries in bounded memory and point-to-tangent-plane distances (sec. 3.4-3.5)."""

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ergojax.errors import RangeError, ShapeError
from ergojax.mesh._safe import safe_norm


def closest_vertices(
    points: Float[Array, "P 3"], V: Float[Array, "V 3"], *, chunk: int = 256
) -> tuple[Int[Array, " P"], Float[Array, " P"]]:
    """Index of, and distance to, the vertex of `V` closest to each point (brute force).

    The points are processed `chunk` at a time with `lax.map`, so memory is O(chunk · V)
    whatever the number of points (20k × 20k in float64 with `chunk=256`: 41 MB per step).
    Each chunk ranks vertices by |p − v|² = |p|² − 2 p·v + |v|² (one matrix product, after
    centring both sets on the mean of `V` to limit cancellation), then recomputes the distance
    of the winner directly, so distances are exact and differentiable in `points` and `V`;
    among equally close vertices the lowest index wins.
    This is the nearest-neighbour assignment of the surface fitting (algorithm 3.1, step 3)
    and pose relaxation (sec. 3.5). Jit-able; `chunk` is static.

    Args:
        points: query points [P, 3].
        V: vertex positions [V, 3], at least one.
        chunk: number of points per step (a positive int).

    Returns:
        `(index, distance)`: closest vertex [P] (int32) and Euclidean distance [P].

    Raises:
        ShapeError: `points` or `V` is not [n, 3] floating point, or `V` is empty.
        RangeError: `chunk` is not a positive integer.
    """
    points, V = jnp.asarray(points), jnp.asarray(V)
    for name, array in (("points", points), ("V", V)):
        if array.ndim != 2 or array.shape[1] != 3:
            raise ShapeError(f"{name} must have shape [n, 3], got {tuple(array.shape)}.")
        if not jnp.issubdtype(array.dtype, jnp.floating):
            raise ShapeError(f"{name} must be floating point, got dtype {array.dtype}.")
    if V.shape[0] == 0:
        raise ShapeError("V has no vertices; pass at least one vertex to search.")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise RangeError(f"chunk must be a positive int, got {chunk!r}.")
    return _closest_vertices(points, V, max(1, min(chunk, points.shape[0])))


@functools.partial(jax.jit, static_argnums=2)
def _closest_vertices(points, V, chunk):
    n_points = points.shape[0]
    n_chunks = -(-n_points // chunk)
    centre = jnp.mean(V, axis=0, keepdims=True)
    centred_V = V - centre
    V_squared = jnp.sum(centred_V * centred_V, axis=1)
    padded = jnp.pad(points - centre, ((0, n_chunks * chunk - n_points), (0, 0)))

    def nearest_in_chunk(block: Float[Array, "C 3"]) -> Int[Array, " C"]:
        return first_argmin(V_squared[None, :] - 2 * block @ centred_V.T)

    index = jax.lax.map(nearest_in_chunk, padded.reshape(n_chunks, chunk, 3))
    index = index.reshape(-1)[:n_points]
    return index, safe_norm(points - V[index])


def first_argmin(values: Float[Array, "N M"]) -> Int[Array, " N"]:
    """``jnp.argmin(values, axis=1)`` (the first index attaining each row's minimum), as int32.

    The row minimum, then the lowest index attaining it: two plain reductions instead of
    XLA's variadic argmin reduce, ≈ 5× faster on CPU for the rank matrices of the searches.
    """
    best = jnp.min(values, axis=1, keepdims=True)
    order = jnp.arange(values.shape[1], dtype=jnp.int32)
    return jnp.min(jnp.where(values == best, order[None, :], values.shape[1]), axis=1)


def point_to_plane_distances(
    points: Float[Array, "P 3"],
    plane_points: Float[Array, "P 3"],
    plane_normals: Float[Array, "P 3"],
) -> Float[Array, " P"]:
    """Signed distance of each point to the tangent plane through `plane_points` with normal n.

    d_k = n_k · (p_k − q_k): positive on the side the normal points to. With unit normals this
    is the tangential distance of E^sds (sec. 3.4) and n_i^s · v_i^b − d_i^s of E^dt and E^p
    (sec. 3.5, A.2). Pair the planes with the points first, e.g.
    `index, _ = closest_vertices(points, V)` and pass `V[index], N[index]`.

    Args:
        points: points [P, 3].
        plane_points: a point on each plane [P, 3].
        plane_normals: unit plane normals [P, 3].

    Returns:
        Signed distances [P], in units of the points.
    """
    return jnp.sum(plane_normals * (points - plane_points), axis=-1)
