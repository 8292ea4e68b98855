"""The design session without a browser: scenario, control mesh, evaluation, export."""

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from conftest import grid_mesh, small_session
from scipy.spatial import cKDTree

from ergojax.app import FIXED, FREE, HELD, DesignParameters, DesignSession, place_posed
from ergojax.body import load_bvh, motion_from_poses, pose_body, pose_vector, save_bvh
from ergojax.errors import FileFormatError, MeshError, NameLookupError, RangeError
from ergojax.mesh import load_mesh, save_mesh
from ergojax.pressure import part_membership
from ergojax.pressure.reaction import GRAVITY


@pytest.fixture
def session(app_body):
    """One upright body over a flat patch under its feet (importance map as ρ).

    Function-scoped on purpose: built under the test-wide x64 setting (not a thread-local
    ``jax.enable_x64`` context), its jitted calls share compiles with the app's worker thread.
    """
    return small_session(app_body)


def _supported_distance(session) -> float:
    """ρ-weighted mean distance from the supported body vertices to the surface (k-d tree)."""
    V, _ = session.surface()
    rho = session.importance(0)
    body = np.asarray(session.posed(0).vertices)[rho > 0]
    distance, _ = cKDTree(V).query(body)
    return float(np.sum(rho[rho > 0] * distance) / np.sum(rho))


def _rotation_y(degrees):
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_placement_is_a_rigid_motion(app_body):
    posed = pose_body(app_body, "upright")
    R, t = _rotation_y(30.0), np.array([0.2, 0.05, -0.1])
    placed = place_posed(posed, jnp.asarray(R), jnp.asarray(t))
    np.testing.assert_allclose(placed.vertices, np.asarray(posed.vertices) @ R.T + t, atol=1e-12)
    np.testing.assert_allclose(placed.normals, np.asarray(posed.normals) @ R.T, atol=1e-12)
    np.testing.assert_allclose(
        placed.segment_com, np.asarray(posed.segment_com) @ R.T + t, atol=1e-12
    )
    np.testing.assert_allclose(
        placed.joint_positions, np.asarray(posed.joint_positions) @ R.T + t, atol=1e-12
    )
    np.testing.assert_array_equal(placed.areas, posed.areas)


def test_session_places_bodies(session):
    before = np.asarray(session.posed(0).vertices)
    session.place(0, rotation=_rotation_y(90.0), translation=(0.1, 0.0, 0.0))
    after = np.asarray(session.posed(0).vertices)
    np.testing.assert_allclose(after, before @ _rotation_y(90.0).T + [0.1, 0.0, 0.0], atol=1e-12)
    session.place(0, rotation=np.eye(3), translation=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(session.posed(0).vertices, before, atol=1e-12)


def test_supported_parts_select_where_rho_lives(session):
    posed = session.posed(0)
    legs = np.asarray(part_membership(posed.weights, ("legs",)))
    session.set_parts(0, ("legs",))
    rho_legs = session.importance(0)
    session.set_parts(0, ("torso", "legs"))
    rho_both = session.importance(0)
    assert rho_legs.max() == pytest.approx(1.0)
    assert np.all(rho_legs[legs == 0] == 0)  # nothing outside the legs needs support
    assert np.count_nonzero(rho_both) > np.count_nonzero(rho_legs)
    # The importance-map support distributes the body weight (sec. 3.3.2 gives its shape only).
    weight = float(np.sum(posed.segment_mass)) * GRAVITY
    assert session.support_force(0).sum() == pytest.approx(weight)


def test_bvh_pose_keeps_its_angles_and_rests_on_the_floor(app_body, tmp_path):
    session = DesignSession(support="importance")
    angles = np.asarray(pose_vector(app_body, "crossed_legs"))
    path = save_bvh(
        tmp_path / "take.bvh", motion_from_poses(np.asarray(app_body.rest_joints), angles[None])
    )
    session._presets["male 50th percentile"] = app_body  # reuse the coarse manikin
    index = session.add_bvh(path, frame=0)
    pose = session.entries[index].pose
    np.testing.assert_allclose(pose[:-3], load_bvh(path).poses()[0, :-3], atol=1e-9)
    V = np.asarray(session.posed(index).vertices)
    assert V[:, 1].min() == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(RangeError, match="frame 3"):
        session.add_bvh(path, frame=3)


def test_selection_constraints_and_moves():
    session = DesignSession(support="importance")
    V, quads = grid_mesh(4, width=1.0, depth=1.0, height=0.4)
    session.set_control_mesh(V, quads)
    session.select_boundary()
    assert session.selected.sum() == 16  # 4 · 4 boundary vertices of a 5 × 5 grid
    assert not session.selected[12]  # the centre vertex
    session.set_constraint(FIXED)
    session.select([12])
    session.set_constraint(FREE)
    # A new control mesh is held everywhere (γ); here 16 fixed, 1 free, 8 still held.
    assert np.bincount(session.constraint, minlength=3).tolist() == [1, 8, 16]
    session.move_selected((0.0, 0.1, 0.0))
    expected = V.copy()
    expected[12, 1] += 0.1
    np.testing.assert_allclose(session.control_V, expected)
    session.toggle(12)
    session.set_constraint(HELD)
    assert session.constraint[12] == FREE  # nothing selected any more
    with pytest.raises(RangeError):
        session.select([25])


def test_flat_control_mesh_gives_a_flat_surface():
    session = DesignSession(support="importance")
    session.set_control_mesh(*grid_mesh(3, width=0.6, depth=0.6, height=0.4))
    session.set_parameters(levels=2)
    V, quads = session.surface()
    assert quads.shape == (9 * 16, 4)
    np.testing.assert_allclose(V[:, 1], 0.4, atol=1e-12)
    assert np.abs(V[:, [0, 2]]).max() == pytest.approx(0.3)


def test_quad_obj_upload(tmp_path):
    V, quads = grid_mesh(3, width=0.5, depth=0.5, height=0.3)
    save_mesh(tmp_path / "design.obj", V, quads)
    session = DesignSession(support="importance")
    session.load_control_mesh(tmp_path / "design.obj")
    np.testing.assert_allclose(session.control_V, V)
    np.testing.assert_array_equal(session.quads, quads)
    triangles = np.concatenate([quads[:, :3], quads[:, [0, 2, 3]]])
    save_mesh(tmp_path / "triangles.obj", V, triangles)
    with pytest.raises(MeshError, match="quads"):
        session.load_control_mesh(tmp_path / "triangles.obj")
    with pytest.raises(FileFormatError):
        session.load_control_mesh(tmp_path / "design.stl")


def test_evaluation_balances_the_body_and_maps_pressure_to_the_seat(session):
    session.set_parameters(levels=2)
    # A flat seat 1 cm under the buttocks (start_flat_patch puts it under the feet).
    V = session.control_V.copy()
    buttocks = np.asarray(session.posed(0).vertices)[session.importance(0) >= 0.5]
    V[:, 1] = buttocks[:, 1].min() - 0.01
    session.set_control_mesh(V, session.quads)
    evaluation = session.evaluate()
    assert evaluation.notes == ()
    posed = session.posed(0)
    reactions_weight = evaluation.body_pressure[0] @ np.asarray(posed.areas)
    # Only buttocks and thighs touch a flat seat: their normal forces carry most of the weight
    # (friction and the tilt of the contact normals carry the rest).
    weight = float(np.sum(posed.segment_mass)) * GRAVITY
    assert 0.5 * weight < reactions_weight < 1.5 * weight
    metrics = evaluation.metrics[0]  # ergojax.seat.comfort_metrics
    assert metrics["max_pressure"] >= metrics["avg_pressure"] > 0
    assert metrics["max_moment"] >= metrics["avg_moment"] > 0
    V, _ = session.surface()
    # table 4.1's distance: every downward- or sideward-facing body vertex to the seat
    down = np.asarray(posed.normals)[:, 1] < 0
    nearest, _ = cKDTree(V).query(np.asarray(posed.vertices)[down])
    assert metrics["avg_distance"] == pytest.approx(nearest.mean(), rel=1e-9)
    seat = evaluation.seat_pressure
    assert seat.shape == (V.shape[0],) and seat.max() > 0
    assert seat.max() <= evaluation.body_pressure[0].max()
    gap, _ = cKDTree(np.asarray(posed.vertices)).query(V)
    assert np.all(seat[gap > session.parameters.contact_distance] == 0)  # untouched seat


@pytest.fixture
def fitted(app_body):
    """The small session fitted with its corners fixed; with the distance before the fit."""
    session = small_session(app_body)
    session.select([0, 5, 30, 35])  # the corners of the 6 × 6 grid
    session.set_constraint(FIXED)
    corners = session.control_V[session.selected].copy()
    before = _supported_distance(session)
    result = session.fit()
    return session, result, corners, before


def test_fit_brings_the_patch_to_the_supported_body(fitted, app_body):
    session, result, corners, before = fitted
    assert result.status == 0
    assert _supported_distance(session) < 0.6 * before
    np.testing.assert_array_equal(session.control_V[session.selected], corners)
    # γ holds the (held) interior where it was: a stiff hold moves it much less on average
    # (the hard non-penetration rows still push the vertices the body would cross).
    free_move = np.linalg.norm(session.control_V - small_session(app_body).control_V, axis=1)
    stiff = small_session(app_body)
    stiff.set_parameters(gamma=1e3)
    start = stiff.control_V.copy()
    stiff.fit()
    stiff_move = np.linalg.norm(stiff.control_V - start, axis=1)
    assert stiff_move.mean() < 0.5 * free_move.mean()  # measured: 0.054 vs 0.214 m


def test_pressing_fit_again_after_moving_a_vertex_keeps_solving(fitted):
    # The designer's loop: move a control vertex, press Fit, again. Each refit starts where
    # the last one ended, smoothed with the starting design's Laplacian (a fitted mesh's own
    # operator can be near-degenerate: then E^sds jumped 1e5-fold and the solves failed).
    session, result = fitted[0], fitted[1]
    for vertex in (14, 21):
        session.select([vertex])
        session.move_selected([0.0, 0.01, 0.0])
        last = float(result.energy[-1])
        result = session.fit()
        assert result.status == 0 and len(result.energy) > 1
        assert float(result.energy[0]) < 3 * last  # one vertex moved by 1 cm
        assert float(result.energy[-1]) <= float(result.energy[0])


def test_relax_settles_the_pose_onto_the_fitted_surface(fitted):
    session = fitted[0]
    placement = session.entries[0].rotation.copy(), session.entries[0].translation.copy()
    start = session.entries[0].pose.copy()
    result = session.relax(0)
    assert float(result.energy) < float(result.initial_energy)
    np.testing.assert_allclose(session.entries[0].pose, result.pose)  # kept: it lowered E
    assert np.abs(session.entries[0].pose - start).max() > 1e-3
    np.testing.assert_array_equal(session.entries[0].rotation, placement[0])
    np.testing.assert_array_equal(session.entries[0].translation, placement[1])


def test_export_formats(session, tmp_path):
    session.evaluate()
    V, quads = session.surface()
    obj = session.export(tmp_path / "seat.obj")
    V_obj, F_obj = load_mesh(obj)
    np.testing.assert_allclose(V_obj, V, atol=1e-9)
    assert F_obj.shape == quads.shape  # quads kept for CAD
    stl = trimesh.load(session.export(tmp_path / "seat", "stl"))
    assert len(stl.faces) == 2 * len(quads)
    glb = trimesh.load(session.export(tmp_path / "seat.glb"), force="mesh")
    assert glb.visual.kind == "vertex"  # pressure colours
    with pytest.raises(FileFormatError, match="ply"):
        session.export(tmp_path / "seat.ply")


def test_bad_input_is_reported(session):
    with pytest.raises(NameLookupError, match="preset"):
        session.add_body("giant", "upright")
    with pytest.raises(NameLookupError, match="pose"):
        session.add_body(pose="handstand")
    with pytest.raises(NameLookupError, match="body parts"):
        session.set_parts(0, ("tail",))
    with pytest.raises(RangeError, match="at least one"):
        session.set_parts(0, ())
    with pytest.raises(RangeError, match="τ_max"):
        session.set_parameters(tau_max=1.5)
    with pytest.raises(RangeError, match="orthonormal"):
        session.place(0, rotation=2 * np.eye(3))
    with pytest.raises(RangeError, match="no body 5"):
        session.posed(5)
    with pytest.raises(NameLookupError):
        DesignSession(support="magic")
    with pytest.raises(RangeError):
        DesignParameters(levels=0)
