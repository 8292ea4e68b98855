"""Face areas and the mixed Voronoi vertex areas of Meyer et al. (2003)."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ergojax.mesh._safe import safe_divide, safe_norm
from ergojax.mesh.normals import (
    _add_at_corners,
    _corner_coordinates,
    _cross,
    _dot,
    _minus,
    face_area_vectors,
)
from ergojax.mesh.triangulate import both_diagonal_triangles
from ergojax.mesh.validate import checked_arrays


def face_areas(V: Float[Array, "V 3"], F: Int[Array, "F k"]) -> Float[Array, " F"]:
    """Area of each face (for a quad, the length of its vector area; exact when planar).

    Args:
        V: vertex positions [V, 3].
        F: triangles [F, 3] or quads [F, 4].

    Returns:
        Areas [F], in units of V squared; gradients are finite on zero-area faces.

    Raises:
        ShapeError, MeshError: see `check_mesh` (values are checked only outside jit).
    """
    V, F = checked_arrays(V, F)
    return _face_areas(V, F)


@jax.jit
def _face_areas(V, F):
    return safe_norm(face_area_vectors(V, F))


def mixed_triangle_areas(V: Float[Array, "V 3"], T: Int[Array, "T 3"]) -> Float[Array, "T 3"]:
    """The share of each triangle's area that goes to each of its corners (Meyer et al. 2003).

    A non-obtuse triangle gives corner P its Voronoi area ⅛ (|PR|² cot Q + |PQ|² cot R); an
    obtuse one gives half its area to the obtuse corner and a quarter to each other corner.
    The three shares always sum to the triangle's area. A zero-area triangle gives 0, with
    finite gradients.

    Args:
        V: vertex positions [V, 3].
        T: triangles [T, 3].

    Returns:
        Corner areas [T, 3].
    """
    # Componentwise arithmetic on [T] arrays gathered from the columns of V: XLA fuses it into
    # vectorised loops, where [T, 3, 3] arrays with a minor axis of 3 run several times slower.
    P = _corner_coordinates(V, T)
    opposite = [_minus(P[(i + 2) % 3], P[(i + 1) % 3]) for i in range(3)]  # edge facing corner i
    corner_dots = [-_dot(opposite[(i + 2) % 3], opposite[(i + 1) % 3]) for i in range(3)]
    normal = _cross(_minus(P[1], P[0]), _minus(P[2], P[0]))
    squared = _dot(normal, normal)
    nonzero = squared > jnp.finfo(V.dtype).tiny
    double_area = jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, squared, 1)), 0)
    area = 0.5 * double_area
    term = [
        _dot(opposite[i], opposite[i]) * safe_divide(corner_dots[i], double_area) for i in range(3)
    ]
    obtuse_here = [dot < 0 for dot in corner_dots]
    obtuse_triangle = obtuse_here[0] | obtuse_here[1] | obtuse_here[2]
    shares = [
        jnp.where(
            obtuse_here[i],
            area / 2,
            jnp.where(obtuse_triangle, area / 4, (term[(i + 1) % 3] + term[(i + 2) % 3]) / 8),
        )
        for i in range(3)
    ]
    return jnp.stack(shares, axis=1)


def vertex_areas(V: Float[Array, "V 3"], F: Int[Array, "F k"]) -> Float[Array, " V"]:
    """Mixed Voronoi area of each vertex (Meyer et al. 2003), obtuse triangles handled.

    These are the areas A_i that turn reaction forces into pressures (sec. 3.3, eq. 4.8). They
    sum to the surface area. Quads are split along both diagonals, each split weighted ½.
    Pure JAX (jit, vmap, grad) with one `segment_sum` scatter.

    Args:
        V: vertex positions [V, 3].
        F: triangles [F, 3] or quads [F, 4].

    Returns:
        Areas [V], in units of V squared; 0 for vertices no face uses.

    Raises:
        ShapeError, MeshError: see `check_mesh` (values are checked only outside jit).

    References:
        M. Meyer, M. Desbrun, P. Schröder, A. Barr, "Discrete differential-geometry operators
        for triangulated 2-manifolds", VisMath 2003, fig. 4 (mixed area).
    """
    V, F = checked_arrays(V, F)
    return _vertex_areas(V, F)


@jax.jit
def _vertex_areas(V, F):
    # One scatter over all corners in face order: fast under vmap (pose_body), see
    # `per_mesh_vertex_areas` for the variant that is faster for a single mesh.
    T, weight = both_diagonal_triangles(F)
    shares = weight * mixed_triangle_areas(V, T)
    return jax.ops.segment_sum(shares.reshape(-1), T.reshape(-1), num_segments=V.shape[0])


def per_mesh_vertex_areas(V: Float[Array, "V 3"], F: Int[Array, "F k"]) -> Float[Array, " V"]:
    """`vertex_areas` (same values) with one scatter per triangle corner, for one mesh at a time.

    About 1.5x faster than `vertex_areas` on one ~10k-vertex mesh but about 10x slower under
    vmap (XLA CPU); meant for per-mesh callers such as `importance_map`. Unchecked: call it
    inside jit on arrays that `check_arrays` has seen.
    """
    T, weight = both_diagonal_triangles(F)
    shares = weight * mixed_triangle_areas(V, T)
    return _add_at_corners([shares[:, i] for i in range(3)], T, V.shape[0])
