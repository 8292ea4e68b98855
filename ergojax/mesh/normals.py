"""Face and vertex normals of triangle and quad meshes, safe on zero-area faces."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ergojax.mesh._safe import safe_normalize
from ergojax.mesh.validate import checked_arrays


def face_area_vectors(V: Float[Array, "V 3"], F: Int[Array, "F k"]) -> Float[Array, "F 3"]:
    """Vector area of each face: its length is the area, its direction the unit normal.

    For a quad (a, b, c, d) this is ½ (c − a) × (d − b), the vector area of the closed polygon,
    exact for planar quads and independent of how a non-planar quad is split.

    Args:
        V: vertex positions [V, 3].
        F: triangles [F, 3] or quads [F, 4], counter-clockwise seen from outside.

    Returns:
        Vector areas [F, 3], in units of V squared.
    """
    return jnp.stack(_area_vector_components(V, F), axis=-1)


def _corner_coordinates(V, F) -> list[tuple[jax.Array, jax.Array, jax.Array]]:
    """``P[i][k] = V[F[:, i], k]``: the coordinates of every face corner as [F] arrays.

    Structure of arrays: gathering from the three [V] columns of V, then computing on [F]
    arrays, runs several times faster on XLA CPU than gathering [F, 3] rows and working on a
    minor axis of 3 (measured on the ~10k-vertex manikin, issue 4).
    """
    columns = [V[:, k] for k in range(3)]
    return [tuple(column[F[:, i]] for column in columns) for i in range(F.shape[1])]


def _minus(a, b):
    """Componentwise ``a − b`` of two vectors given as tuples of arrays."""
    return tuple(x - y for x, y in zip(a, b, strict=True))


def _dot(a, b):
    """``a · b`` of two vectors given as tuples of arrays."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    """``a × b`` of two vectors given as tuples of arrays."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _area_vector_components(V, F):
    P = _corner_coordinates(V, F)
    if F.shape[1] == 3:
        return tuple(0.5 * c for c in _cross(_minus(P[1], P[0]), _minus(P[2], P[0])))
    return tuple(0.5 * c for c in _cross(_minus(P[2], P[0]), _minus(P[3], P[1])))


def face_normals(V: Float[Array, "V 3"], F: Int[Array, "F k"]) -> Float[Array, "F 3"]:
    """Unit normal of each face (right-hand rule on the corner order).

    Args:
        V: vertex positions [V, 3].
        F: triangles [F, 3] or quads [F, 4].

    Returns:
        Unit normals [F, 3]; a zero-area face gets the zero vector, with finite gradients.

    Raises:
        ShapeError, MeshError: see `check_mesh` (values are checked only outside jit).
    """
    V, F = checked_arrays(V, F)
    return _face_normals(V, F)


def vertex_normals(V: Float[Array, "V 3"], F: Int[Array, "F k"]) -> Float[Array, "V 3"]:
    """Area-weighted unit vertex normals: the normalized sum of the incident faces' vector areas.

    Pure JAX (jit, vmap, grad); one scatter-add per face corner and component, so the cost is
    linear in the number of faces. Used for the vertex normals n of the reaction-force frames
    (eq. 4.7) and the tangent planes of the fitting and relaxation energies (sec. 3.4-3.5).

    Args:
        V: vertex positions [V, 3].
        F: triangles [F, 3] or quads [F, 4], counter-clockwise seen from outside.

    Returns:
        Unit normals [V, 3]. Zero-area faces add nothing; a vertex whose faces all have zero
        area (or that no face uses) gets the zero vector. Values and gradients stay finite.

    Raises:
        ShapeError, MeshError: see `check_mesh` (values are checked only outside jit).

    Example:
        >>> V = jnp.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
        >>> vertex_normals(V, jnp.array([[0, 1, 2]]))[0].tolist()
        [0.0, 0.0, 1.0]
    """
    V, F = checked_arrays(V, F)
    return _vertex_normals(V, F)


@jax.jit
def _face_normals(V, F):
    return safe_normalize(face_area_vectors(V, F))


def _add_at_corners(values, F, n):
    """``Σ_f values[i][f]`` at vertex ``F[f, i]`` over faces f and corners i, as a [n] array.

    One in-place scatter per corner: for one mesh this is ~1.5x faster than one scatter over
    all k·F corners, but under vmap it is fast only for the vertex normals (for the vertex
    areas it is ~10x slower, so `vertex_areas` keeps the single scatter).
    """
    total = jnp.zeros(n, values[0].dtype)
    for i, value in enumerate(values):
        total = total.at[F[:, i]].add(value, mode="drop", wrap_negative_indices=False)
    return total


@jax.jit
def _vertex_normals(V, F):
    # Componentwise: one [V] sum per component, then the norm without a reduction over a minor
    # axis of 3.
    k = F.shape[1]
    summed = [_add_at_corners([c] * k, F, V.shape[0]) for c in _area_vector_components(V, F)]
    squared = _dot(summed, summed)
    length = jnp.sqrt(jnp.where(squared > jnp.finfo(V.dtype).tiny, squared, 1))
    return jnp.stack([component / length for component in summed], axis=-1)
