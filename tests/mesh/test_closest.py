import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from ergojax.errors import RangeError, ShapeError
from ergojax.mesh import closest_vertices, point_to_plane_distances

closest_jit = jax.jit(closest_vertices, static_argnames="chunk")


def test_closest_vertices_match_a_kd_tree():
    rng = np.random.default_rng(4)
    V = rng.normal(size=(1500, 3)) + 10.0  # off-centre, to exercise the centring
    points = rng.normal(size=(2001, 3)) * 1.5 + 10.0
    index, distance = closest_jit(jnp.asarray(points), jnp.asarray(V), chunk=256)
    expected_distance, expected_index = cKDTree(V).query(points)
    np.testing.assert_array_equal(index, expected_index)
    np.testing.assert_allclose(distance, expected_distance, rtol=1e-13)


def test_points_on_vertices_have_zero_distance_and_finite_gradients():
    rng = np.random.default_rng(5)
    V = jnp.asarray(rng.normal(size=(50, 3)))
    points = V[::5]
    index, distance = closest_vertices(points, V, chunk=3)
    np.testing.assert_array_equal(index, np.arange(0, 50, 5))
    np.testing.assert_allclose(distance, 0.0, atol=1e-15)
    grad = jax.jit(jax.grad(lambda p: jnp.sum(closest_vertices(p, V)[1])))(points)
    assert jnp.isfinite(grad).all()


def test_bad_queries_raise_clear_errors():
    V = jnp.zeros((4, 3))
    with pytest.raises(ShapeError, match=r"points must have shape \[n, 3\]"):
        closest_vertices(jnp.zeros((5, 2)), V)
    with pytest.raises(ShapeError, match="V has no vertices"):
        closest_vertices(jnp.zeros((5, 3)), V[:0])
    with pytest.raises(RangeError, match="chunk must be a positive int"):
        closest_vertices(jnp.zeros((5, 3)), V, chunk=0)


def test_point_to_plane_distance_is_signed_along_the_normal():
    rng = np.random.default_rng(6)
    q = rng.normal(size=(10, 3))
    n = rng.normal(size=(10, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    tangent = np.cross(n, rng.normal(size=(10, 3)))
    offsets = rng.normal(size=10)
    points = q + offsets[:, None] * n + tangent
    np.testing.assert_allclose(
        point_to_plane_distances(jnp.asarray(points), jnp.asarray(q), jnp.asarray(n)),
        offsets,
        atol=1e-12,
    )


def test_ties_go_to_the_lowest_index():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(300, 3))
    V = np.concatenate([V, V[:40]])  # duplicates: equally close vertices
    points = np.concatenate([rng.normal(size=(600, 3)), V[:40] + 1e-3, V[5:6]])
    index, distance = closest_vertices(jnp.asarray(points), jnp.asarray(V))
    assert int(np.asarray(index).max()) < 300  # never a duplicate's higher index
    brute = np.linalg.norm(points[:, None, :] - V[None], axis=-1)
    np.testing.assert_array_equal(index, brute.argmin(axis=1))
    np.testing.assert_allclose(distance, brute.min(axis=1), rtol=0, atol=1e-12)
