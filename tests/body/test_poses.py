import jax
import numpy as np
import pytest
from body_checks import intersecting_face_pairs, max_dihedral_deg, self_intersecting_faces
from scipy.spatial import Delaunay, cKDTree

from ergojax.body import POSES, SEGMENTS, pose_body, pose_bounds, pose_vector
from ergojax.body.poses import support_region
from ergojax.body.posing import posed_vertices

SITTING = [name for name, pose in POSES.items() if pose.kind == "sitting"]
posed_geometry = jax.jit(
    lambda body, pose: (lambda p: (p.vertices, p.normals))(pose_body(body, pose))
)


def test_library_has_the_named_poses_with_descriptions_within_joint_limits():
    required = set(
        "upright lounge reclined forward crossed_legs foot_on_foot stool armrests "
        "standing_lean supine side_lying feet_tucked".split()
    )
    assert required <= set(POSES) and len(POSES) >= 12
    lower, upper = pose_bounds()
    for name, pose in POSES.items():
        assert pose.description and "\n" not in pose.description, name
        angles = pose.angles()
        assert np.all((angles >= lower[:63] - 1e-12) & (angles <= upper[:63] + 1e-12)), name


def test_poses_rest_on_their_documented_support(body):
    for name, pose in POSES.items():
        vertices, _ = posed_geometry(body, pose_vector(body, name))
        lowest = np.asarray(vertices)[support_region(body, pose.kind), 1].min()
        np.testing.assert_allclose(lowest, pose.support_height, atol=1e-9, err_msg=name)
        if pose.kind == "sitting":  # the seat carries the body: nothing sinks below it but legs
            below = np.asarray(vertices)[:, 1] < pose.support_height - 0.01
            legs = np.asarray(body.weights)[
                :,
                [
                    SEGMENTS.index(n)
                    for n in (
                        "RightLeg",
                        "LeftLeg",
                        "RightFoot",
                        "LeftFoot",
                        "RightUpLeg",
                        "LeftUpLeg",
                    )
                ],
            ]
            assert np.all(legs[below].sum(axis=1) > 0.5), name


def test_upright_sitting_is_a_plausible_seated_configuration(body):
    posed = pose_body(body, "upright")
    joints = np.asarray(posed.joint_positions)
    hip, knee, ankle = (SEGMENTS.index(n) - 1 for n in ("RightUpLeg", "RightLeg", "RightFoot"))
    thigh, shank = joints[knee] - joints[hip], joints[ankle] - joints[knee]
    assert (
        abs(thigh[1]) < 0.05 * np.linalg.norm(thigh) and thigh[2] > 0
    )  # thigh horizontal, forward
    assert shank[1] < -0.95 * np.linalg.norm(shank)  # shank vertical
    head = np.asarray(posed.segment_com)[SEGMENTS.index("Head")]
    assert head[1] > joints[hip][1] + 0.5  # trunk upright


PRESETS = ("male 50", "female 5", "male 95")


@pytest.mark.parametrize(("preset", "name"), [(p, n) for p in PRESETS for n in SITTING])
def test_seat_region_is_smooth_and_free_of_self_intersection(bodies, preset, name):
    """The buttocks, the thigh undersides and the sides of the hips stay clean.

    Those are the faces of the seat region that do not face up (the groin crease faces up and is
    left out): no face crosses another face of the body and no two neighbours fold onto each
    other (a flipped normal shows as a dihedral angle near 180°). The seam between the thighs
    (both thigh weights ≥ 0.3) is left out where it lies more than 5 cm above the seat: no seat
    reaches it there, and a thigh raised over the other pinches it into a fold (crossed legs).
    """
    body = bodies[preset]
    vertices, _ = (np.asarray(a) for a in posed_geometry(body, pose_vector(body, name)))
    F = np.asarray(body.faces)
    W = np.asarray(body.weights)
    seat = np.zeros(len(vertices), dtype=bool)
    seat[support_region(body, "sitting")] = True
    T = vertices[F]
    normal = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    facing_up = normal[:, 1] > 0.3 * np.linalg.norm(normal, axis=1)
    thighs = W[:, [SEGMENTS.index("RightUpLeg"), SEGMENTS.index("LeftUpLeg")]].min(axis=1)
    above_seat = T[:, :, 1].min(axis=1) > POSES[name].support_height + 0.05
    seam = (thighs[F] >= 0.3).any(axis=1) & above_seat
    faces = np.flatnonzero(seat[F].all(axis=1) & ~facing_up & ~seam)
    sides = faces[np.abs(T[faces, :, 0].mean(axis=1)) > 0.12]  # lateral of the hip joints
    assert len(faces) > 500 and len(sides) > 50
    assert len(self_intersecting_faces(vertices, F, faces)) == 0
    assert max_dihedral_deg(vertices, F, faces) < 60.0


def _mostly(body, names) -> np.ndarray:
    """Faces [F] whose three vertices are skinned at least half to the named segments."""
    W = np.asarray(body.weights)[:, [SEGMENTS.index(n) for n in names]].sum(axis=1)
    return (W[np.asarray(body.faces)] >= 0.5).all(axis=1)


@pytest.mark.parametrize("preset", PRESETS)
def test_limbs_cross_neither_the_trunk_nor_each_other_in_any_pose(bodies, preset):
    """No arm face crosses a trunk face (armpits, hands in the lap), and no right-leg face
    crosses a left-leg face: the legs may touch (crossed legs, one foot on the other), not
    pass through each other."""
    body = bodies[preset]
    F = np.asarray(body.faces)
    arms = _mostly(body, [s + n for s in ("Left", "Right") for n in ("Arm", "ForeArm", "Hand")])
    trunk = _mostly(body, ["Hips", "Spine", "Spine1", "Spine2", "Spine3"])
    right = _mostly(body, ["RightUpLeg", "RightLeg", "RightFoot"])
    left = _mostly(body, ["LeftUpLeg", "LeftLeg", "LeftFoot"])
    for name in POSES:
        vertices, _ = posed_geometry(body, pose_vector(body, name))
        pairs = intersecting_face_pairs(
            np.asarray(vertices), F, np.flatnonzero(arms | right), others=trunk | left
        )
        first, second = pairs.T
        arm_trunk = np.count_nonzero(arms[first] & trunk[second])
        leg_leg = np.count_nonzero(right[first] & left[second])
        assert arm_trunk == 0, f"{preset}, {name}: {arm_trunk} arm faces cross the trunk"
        assert leg_leg == 0, f"{preset}, {name}: {leg_leg} right-leg faces cross the left leg"


def _chain_crossing(joints, first, second):
    """Where the top views (x, z) of two joint chains cross: (t, height of first, of second)."""
    for a0, a1 in zip(first[:-1], first[1:], strict=True):
        for b0, b1 in zip(second[:-1], second[1:], strict=True):
            p, r = joints[a0][[0, 2]], joints[a1][[0, 2]] - joints[a0][[0, 2]]
            q, s = joints[b0][[0, 2]], joints[b1][[0, 2]] - joints[b0][[0, 2]]
            matrix = np.stack([r, -s], axis=1)
            if abs(np.linalg.det(matrix)) < 1e-12:  # parallel, or a vertical segment
                continue
            t, u = np.linalg.solve(matrix, q - p)
            if 0 <= t <= 1 and 0 <= u <= 1:
                height = (1 - t) * joints[a0][1] + t * joints[a1][1]
                return height, (1 - u) * joints[b0][1] + u * joints[b1][1]
    return None


def test_crossed_legs_put_the_right_leg_over_the_left(body):
    _, origins = posed_vertices(body, pose_vector(body, "crossed_legs"))
    joints = {name: np.asarray(origins)[SEGMENTS.index(name)] for name in SEGMENTS}
    right = ["RightUpLeg", "RightLeg", "RightFoot"]
    left = ["LeftUpLeg", "LeftLeg", "LeftFoot"]
    crossing = _chain_crossing(joints, right, left)
    assert crossing is not None  # seen from above, the right leg crosses the left one
    assert crossing[0] > crossing[1] + 0.1  # a thigh's thickness above it


def test_foot_on_foot_rests_the_right_ankle_on_the_left_foot(body):
    vertices, origins = (
        np.asarray(a) for a in posed_vertices(body, pose_vector(body, "foot_on_foot"))
    )
    W = np.asarray(body.weights)
    left_foot = vertices[W[:, SEGMENTS.index("LeftFoot")] > 0.5]
    right_leg = vertices[
        W[:, [SEGMENTS.index("RightLeg"), SEGMENTS.index("RightFoot")]].sum(1) > 0.5
    ]
    ankle = origins[SEGMENTS.index("RightFoot")]
    # Seen from above, the right ankle lies over the left foot, and above all of it.
    assert Delaunay(left_foot[:, [0, 2]]).find_simplex(ankle[[0, 2]]) >= 0
    assert ankle[1] > left_foot[:, 1].max()
    assert cKDTree(left_foot).query(right_leg)[0].min() < 0.015  # the legs touch
