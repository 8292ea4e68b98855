"""nearest_vertices agrees with ergojax.mesh.closest_vertices, ties included."""

import jax
import jax.numpy as jnp
import numpy as np

from ergojax.ik.nearest import nearest_vertices
from ergojax.mesh import closest_vertices


def test_nearest_vertices_matches_the_mesh_search_including_ties():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(300, 3))
    V = np.concatenate([V, V[:40]])  # duplicates: equally close vertices, the lower index wins
    points = np.concatenate([rng.normal(size=(600, 3)), V[:40] + 1e-3, V[5:6]])
    with jax.enable_x64(True):
        index, distance = jax.jit(nearest_vertices)(jnp.asarray(points), jnp.asarray(V))
        reference, reference_distance = closest_vertices(jnp.asarray(points), jnp.asarray(V))
    np.testing.assert_array_equal(index, reference)
    assert int(np.asarray(index).max()) < 300  # never a duplicate's higher index
    brute = np.linalg.norm(points[:, None, :] - V[None], axis=-1)
    np.testing.assert_allclose(distance, brute.min(axis=1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(distance, reference_distance, rtol=0, atol=1e-12)
