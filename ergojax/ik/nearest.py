"""Closest surface vertex of every support vertex, the search the relaxation repeats per outer loop.

The same brute-force search and result as ``ergojax.mesh.closest_vertices`` (the lowest index
among equally close vertices, distances recomputed exactly), with the winner of each row found by
two plain reductions, the row minimum and the lowest index attaining it, instead of XLA's
``argmin``: on CPU the variadic reduce behind ``argmin`` costs several times more than the rank
matrix product itself (3584 × 2025 points: about 5× faster).
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

_CHUNK = 256  # points per step: the rank block is [_CHUNK, V]


def nearest_vertices(
    points: Float[Array, "P 3"], V: Float[Array, "V 3"]
) -> tuple[Int[Array, " P"], Float[Array, " P"]]:
    """Index of, and distance to, the vertex of ``V`` closest to each point (jit-able).

    Args:
        points: query points [P, 3].
        V: vertex positions [V, 3], at least one.

    Returns:
        ``(index, distance)`` [P] each, as ``ergojax.mesh.closest_vertices``.
    """
    n_points, n_vertices = points.shape[0], V.shape[0]
    chunk = max(1, min(_CHUNK, n_points))
    n_chunks = -(-n_points // chunk)
    centre = jnp.mean(V, axis=0, keepdims=True)
    centred = V - centre  # limits cancellation in |p|² − 2 p·v + |v|²
    squared = jnp.sum(centred * centred, axis=1)
    padded = jnp.pad(points - centre, ((0, n_chunks * chunk - n_points), (0, 0)))
    order = jnp.arange(n_vertices, dtype=jnp.int32)

    def nearest_in_chunk(block):
        ranking = squared[None, :] - 2 * block @ centred.T
        best = jnp.min(ranking, axis=1, keepdims=True)
        return jnp.min(jnp.where(ranking == best, order[None, :], n_vertices), axis=1)

    index = jax.lax.map(nearest_in_chunk, padded.reshape(n_chunks, chunk, 3)).reshape(-1)
    index = index[:n_points]
    return index, jnp.linalg.norm(points - V[index], axis=-1)
