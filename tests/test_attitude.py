import numpy as np
import pytest

from deco_core.attitude import (
    Attitude,
    angle_between_deg,
    attitude_from_camera_to_world,
    attitude_from_dji_gimbal,
    attitude_from_extrinsic,
    attitude_from_imu,
    camera_centre_from_extrinsic,
    camera_to_world,
    dji_gimbal_from_attitude,
    extrinsic_from_pose,
    gravity_from_attitude,
    gravity_from_imu,
    matrix_to_quaternion,
    quaternion_to_matrix,
    rotation_about_axis,
)
from deco_core.north import NorthAlignment

# Camera optical axes in a body FLU frame whose x is the optical axis.
MOUNT_FORWARD = np.column_stack([(0, -1, 0), (0, 0, -1), (1, 0, 0)]).astype(float)
MOUNT_NADIR = np.column_stack([(0, -1, 0), (-1, 0, 0), (0, 0, -1)]).astype(float)


@pytest.mark.parametrize(
    "pitch, expected",
    [(0.0, (0, 1, 0)), (90.0, (0, 0, 1)), (45.0, (0, np.sqrt(0.5), np.sqrt(0.5)))],
)
@pytest.mark.parametrize("yaw", [0.0, 73.0, -140.0])
def test_named_gravity_cases(pitch, expected, yaw):
    np.testing.assert_allclose(gravity_from_attitude(Attitude(yaw, pitch, 0.0)), expected, atol=1e-12)


def test_roll_sign():
    # Positive roll turns the image x axis towards image y: the right side of the
    # camera goes down, so "down" now has a component towards image right (+x):
    # a level camera rolled by +10 degrees sees g_c = (sin 10, cos 10, 0).
    g = gravity_from_attitude(Attitude(0.0, 0.0, 10.0))
    np.testing.assert_allclose(g, (np.sin(np.radians(10)), np.cos(np.radians(10)), 0.0), atol=1e-12)


def test_yaw_is_clockwise_from_north():
    forward = lambda yaw: camera_to_world(Attitude(yaw, 0.0, 0.0))[:, 2]
    np.testing.assert_allclose(forward(0.0), (0, 1, 0), atol=1e-12)
    np.testing.assert_allclose(forward(90.0), (1, 0, 0), atol=1e-12)
    np.testing.assert_allclose(forward(180.0), (0, -1, 0), atol=1e-12)
    # Level camera: image x points to the right of the heading, image y down.
    R = camera_to_world(Attitude(0.0, 0.0, 0.0))
    np.testing.assert_allclose(R[:, 0], (1, 0, 0), atol=1e-12)
    np.testing.assert_allclose(R[:, 1], (0, 0, -1), atol=1e-12)


def test_nadir_image_top_points_along_yaw():
    R = camera_to_world(Attitude(90.0, 90.0, 0.0))
    np.testing.assert_allclose(-R[:, 1], (1, 0, 0), atol=1e-12)  # image up -> East


def test_rotation_is_proper():
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = camera_to_world(Attitude(rng.uniform(-180, 180), rng.uniform(-90, 90), rng.uniform(-180, 180)))
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def _assert_same_attitude(a: Attitude, b: Attitude):
    # Compare as rotations: at nadir yaw and roll are one degree of freedom.
    assert angle_between_deg(camera_to_world(a)[:, 2], camera_to_world(b)[:, 2]) < 1e-6
    np.testing.assert_allclose(camera_to_world(a), camera_to_world(b), atol=1e-9)


def test_matrix_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(200):
        att = Attitude(rng.uniform(-180, 180), rng.uniform(-89.9, 89.9), rng.uniform(-180, 180))
        back = attitude_from_camera_to_world(camera_to_world(att))
        assert back.yaw == pytest.approx(att.yaw, abs=1e-7)
        assert back.pitch == pytest.approx(att.pitch, abs=1e-7)
        assert back.roll == pytest.approx(att.roll, abs=1e-7)
    for att in (Attitude(30.0, 90.0, 0.0), Attitude(30.0, 90.0, 15.0), Attitude(-10.0, -90.0, 0.0)):
        _assert_same_attitude(att, attitude_from_camera_to_world(camera_to_world(att)))


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(100):
        R = rotation_about_axis(rng.normal(size=3), rng.uniform(-180, 180))
        q = matrix_to_quaternion(R)
        assert q[3] >= 0
        np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, 0, 1]), np.eye(3))
    # 90 degrees about z (ENU yaw left): x -> y
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, np.sqrt(0.5), np.sqrt(0.5)]) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [np.nan, 0, 0, 1], [0, 0, 1]])
def test_quaternion_rejects_bad_input(bad):
    with pytest.raises(ValueError, match="quaternion"):
        quaternion_to_matrix(bad)


def test_imu_identity_body_with_forward_camera():
    # REP-145: identity orientation = body x East, y North, z Up.
    att = attitude_from_imu([0, 0, 0, 1], MOUNT_FORWARD)
    assert (att.yaw, att.pitch, att.roll) == pytest.approx((90.0, 0.0, 0.0), abs=1e-9)
    np.testing.assert_allclose(gravity_from_imu([0, 0, 0, 1], MOUNT_FORWARD), (0, 1, 0), atol=1e-12)


def test_imu_yaw_is_counter_clockwise_in_enu():
    # Body yawed +30 deg about Up turns the nose from East towards North: heading 60.
    q = matrix_to_quaternion(rotation_about_axis([0, 0, 1], 30.0))
    assert attitude_from_imu(q, MOUNT_FORWARD).yaw == pytest.approx(60.0)


def test_imu_nose_down_pitch_and_nadir_mount():
    # Nose down by 40 deg: a positive rotation about body y (left) turns x towards -z.
    q = matrix_to_quaternion(rotation_about_axis([0, 1, 0], 40.0))
    att = attitude_from_imu(q, MOUNT_FORWARD)
    assert att.pitch == pytest.approx(40.0)
    np.testing.assert_allclose(gravity_from_imu([0, 0, 0, 1], MOUNT_NADIR), (0, 0, 1), atol=1e-12)
    att = attitude_from_imu([0, 0, 0, 1], MOUNT_NADIR)
    assert att.pitch == pytest.approx(90.0)
    assert att.yaw == pytest.approx(90.0)  # image top towards the body nose (East)


def test_imu_roll_right_wing_down():
    # Right wing down in FLU = positive rotation about body x (y/left turns towards
    # z/up); the camera, looking along body x, rolls right by the same angle.
    q = matrix_to_quaternion(rotation_about_axis([1, 0, 0], 8.0))
    assert attitude_from_imu(q, MOUNT_FORWARD).roll == pytest.approx(8.0)


def test_imu_heading_against_true_north_turns_into_the_map_grid():
    # A true bearing a is the grid bearing a + convergence (deco_core.north); pitch and
    # roll do not depend on where north is.
    q = matrix_to_quaternion(rotation_about_axis([0, 1, 0], 40.0) @ rotation_about_axis([1, 0, 0], 8.0))
    true = attitude_from_imu(q, MOUNT_FORWARD)
    grid = attitude_from_imu(q, MOUNT_FORWARD, NorthAlignment(convergence_deg=-1.9))
    assert grid.yaw == pytest.approx(true.yaw - 1.9)
    assert (grid.pitch, grid.roll) == pytest.approx((true.pitch, true.roll))


def test_dji_gimbal_round_trip():
    assert attitude_from_dji_gimbal(120.0, -90.0, 0.0).pitch == 90.0
    assert attitude_from_dji_gimbal(120.0, -30.0, 2.0).as_tuple() == (120.0, 30.0, 2.0)
    rng = np.random.default_rng(4)
    for _ in range(50):
        g = (rng.uniform(-180, 180), rng.uniform(-90, 0), rng.uniform(-5, 5))
        assert dji_gimbal_from_attitude(attitude_from_dji_gimbal(*g)) == pytest.approx(g)


def test_extrinsic_round_trip():
    rng = np.random.default_rng(5)
    for _ in range(50):
        att = Attitude(rng.uniform(-180, 180), rng.uniform(0, 89), rng.uniform(-5, 5))
        c = rng.uniform(-500, 500, 3)
        M = extrinsic_from_pose(att, c)
        back = attitude_from_extrinsic(M)
        assert back.as_tuple() == pytest.approx(att.as_tuple(), abs=1e-7)
        np.testing.assert_allclose(camera_centre_from_extrinsic(M), c, atol=1e-9)
        np.testing.assert_allclose(camera_centre_from_extrinsic(np.vstack([M, [0, 0, 0, 1]])), c, atol=1e-9)


def test_extrinsic_projects_like_opencv():
    # A point straight ahead of the camera must land at positive camera z.
    att = Attitude(30.0, 50.0, 0.0)
    c = np.array([10.0, 20.0, 150.0])
    M = extrinsic_from_pose(att, c)
    target = c + 100.0 * camera_to_world(att)[:, 2]
    np.testing.assert_allclose(M[:, :3] @ target + M[:, 3], (0, 0, 100.0), atol=1e-9)


def test_invalid_attitude_is_rejected():
    with pytest.raises(ValueError, match="pitch"):
        Attitude(0.0, 120.0, 0.0)
    with pytest.raises(ValueError, match="yaw"):
        Attitude(float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError, match="3x4 or 4x4"):
        attitude_from_extrinsic(np.eye(3))
    with pytest.raises(ValueError, match="proper rotation"):
        attitude_from_camera_to_world(np.diag([1.0, 1.0, -1.0]))
