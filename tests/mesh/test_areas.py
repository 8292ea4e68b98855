import jax
import jax.numpy as jnp
import jax.test_util
import numpy as np
import pytest
import trimesh
from scipy.spatial import Delaunay

from ergojax.mesh import face_areas, vertex_areas
from ergojax.mesh.areas import per_mesh_vertex_areas


def _triangle_area(a, b, c):
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a))


def _circumcentre(a, b, c):
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    return a + (np.dot(ac, ac) * np.cross(n, ab) + np.dot(ab, ab) * np.cross(ac, n)) / (
        2 * np.dot(n, n)
    )


@pytest.mark.parametrize(
    ("corners", "expected"),
    [
        # obtuse at the third corner: ½ of the area there, ¼ at the others (area 2)
        ([[0.0, 0, 0], [4, 0, 0], [1, 1, 0]], [0.5, 0.5, 1.0]),
        # right angle at the first corner: the circumcentre is the hypotenuse midpoint
        ([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [0.25, 0.125, 0.125]),
        # equilateral: a third each
        ([[0.0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]], [np.sqrt(3) / 12] * 3),
    ],
)
def test_single_triangle_areas_by_hand(corners, expected):
    areas = vertex_areas(jnp.array(corners), jnp.array([[0, 1, 2]]))
    np.testing.assert_allclose(areas, expected, rtol=1e-13)


def test_acute_triangles_give_the_voronoi_cells_of_the_circumcentre():
    rng = np.random.default_rng(1)
    checked = 0
    while checked < 20:
        a, b, c = rng.normal(size=(3, 3))
        if min(np.dot(b - a, c - a), np.dot(a - b, c - b), np.dot(a - c, b - c)) <= 0:
            continue
        o = _circumcentre(a, b, c)
        cells = [
            _triangle_area(p, (p + q) / 2, o) + _triangle_area(p, o, (p + r) / 2)
            for p, q, r in ((a, b, c), (b, c, a), (c, a, b))
        ]
        np.testing.assert_allclose(
            vertex_areas(jnp.asarray(np.stack([a, b, c])), jnp.array([[0, 1, 2]])),
            cells,
            rtol=1e-10,
        )
        checked += 1


def test_mixed_areas_sum_to_the_surface_area_of_obtuse_and_curved_meshes():
    rng = np.random.default_rng(2)
    points = rng.uniform(size=(200, 2))
    F = Delaunay(points).simplices
    height = np.sin(3 * points[:, 0]) * np.cos(2 * points[:, 1])
    V = np.column_stack([points, height])
    corners = V[F]
    dots = np.einsum(
        "tij,tij->ti",
        np.roll(corners, -1, axis=1) - corners,
        np.roll(corners, -2, axis=1) - corners,
    )
    assert (dots < 0).any(axis=1).sum() > 50  # the random triangulation is mostly obtuse
    areas = np.asarray(vertex_areas(jnp.asarray(V), jnp.asarray(F)))
    assert (areas > 0).all()
    np.testing.assert_allclose(areas.sum(), trimesh.Trimesh(V, F, process=False).area, rtol=1e-12)


def test_quad_areas_sum_to_the_area_of_a_planar_quad_grid():
    n = 6
    x, y = np.meshgrid(np.linspace(0, 2, n), np.linspace(0, 1, n), indexing="ij")
    rng = np.random.default_rng(3)
    V = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3)
    ids = np.arange(n * n).reshape(n, n)
    interior = ids[1:-1, 1:-1].reshape(-1)
    V[interior, :2] += rng.uniform(-0.05, 0.05, size=(interior.size, 2))
    Q = np.stack([ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]], -1).reshape(-1, 4)
    areas = vertex_areas(jnp.asarray(V), jnp.asarray(Q))
    np.testing.assert_allclose(jnp.sum(areas), 2.0, rtol=1e-12)
    np.testing.assert_allclose(jnp.sum(face_areas(jnp.asarray(V), jnp.asarray(Q))), 2.0, rtol=1e-12)


def test_areas_of_degenerate_triangles_are_zero_with_finite_gradients():
    V = jnp.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 0], [3, 3, 0], [4, 4, 0], [1, 0, 0]])
    F = jnp.array([[0, 1, 2], [1, 6, 3], [3, 4, 5]])
    areas = vertex_areas(V, F)
    np.testing.assert_allclose(areas, [0.25, 0.125, 0.125, 0, 0, 0, 0], atol=1e-15)
    grad = jax.jit(
        jax.grad(lambda V: jnp.sum(vertex_areas(V, F) ** 2) + jnp.sum(face_areas(V, F)))
    )(V)
    assert jnp.isfinite(grad).all()


def test_area_gradients_match_central_differences():
    sphere = trimesh.creation.icosphere(1)
    V = jnp.asarray(sphere.vertices) * jnp.array([[1.0, 0.7, 1.3]])
    F = jnp.asarray(sphere.faces)
    jax.test_util.check_grads(jax.jit(lambda V: vertex_areas(V, F)), (V,), order=1, modes=["rev"])


def test_per_mesh_areas_equal_vertex_areas_with_the_same_gradient():
    # quads: their split into four triangles is the harder case; importance_map's tests cover
    # per_mesh_vertex_areas on triangle meshes
    n = 5
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    V = jnp.asarray(np.stack([x, y, np.sin(2 * x) * y], -1).reshape(-1, 3))
    ids = np.arange(n * n).reshape(n, n)
    F = np.stack([ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]], -1).reshape(-1, 4)
    F = jnp.asarray(F)
    weights = jnp.linspace(0.5, 1.5, V.shape[0])

    @jax.jit
    def values_and_gradients(V):
        return [
            (a(V, F), jax.grad(lambda V, a=a: weights @ a(V, F))(V))
            for a in (vertex_areas, per_mesh_vertex_areas)
        ]

    (reference, reference_gradient), (value, gradient) = values_and_gradients(V)
    np.testing.assert_allclose(value, reference, rtol=1e-13)
    np.testing.assert_allclose(gradient, reference_gradient, rtol=1e-12, atol=1e-15)
