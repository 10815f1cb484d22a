"""Attitude conventions of the project: this module owns them, tests pin them.

Frames
  world   local ENU in metres: x East, y North, z Up.
  camera  OpenCV optical frame: x right, y down, z forward (REP-103 ``_optical``).
  body    FLU (x forward, y left, z up), the frame of an IMU orientation (REP-145).
  gimbal  x along the optical axis, y left, z up (REP-103 ``camera_link``): the frame
          gimbal drivers report; ``R_GIMBAL_OPTICAL`` maps optical vectors into it.

Camera attitude ``(yaw, pitch, roll)`` in degrees
  yaw    heading of the optical axis, clockwise from North (0 = North, 90 = East).
  pitch  depression of the optical axis below the horizon, positive down,
         0 = level, 90 = nadir (the DECO paper's convention).
  roll   right-handed rotation about the optical axis (+z_c): positive roll turns
         the image x axis towards the image y axis, i.e. the right side of the
         camera goes down, as an aircraft rolling right.

Rotations are 3x3 numpy arrays. ``R_wc`` maps camera-frame vectors into the world
(its columns are the camera axes in ENU); ``R_cw = R_wc.T``. Quaternions use the ROS
order ``(x, y, z, w)``.

Gravity ``g_c`` is the unit vector pointing *down* (towards the Earth) expressed in
the camera frame: level camera (0, 1, 0), nadir (0, 0, 1), pitch 45 (0, .707, .707).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # north needs pyproj, which the export and training environment lacks
    from deco_core.north import NorthAlignment

WORLD_DOWN = np.array([0.0, 0.0, -1.0])

# Columns: the optical x (right), y (down), z (forward) axes in the gimbal frame.
R_GIMBAL_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# Below this |cos(pitch)| the camera looks (almost) straight up or down: yaw and roll
# are then the same rotation and roll is folded into yaw.
_GIMBAL_LOCK_EPS = 1e-9


@dataclass(frozen=True)
class Attitude:
    """Camera attitude in the project's convention, degrees."""

    yaw: float
    pitch: float
    roll: float

    def __post_init__(self) -> None:
        for name in ("yaw", "pitch", "roll"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"attitude {name} must be finite, got {value!r}")
        if not -90.0 <= self.pitch <= 90.0:
            raise ValueError(f"attitude pitch must be in [-90, 90] degrees, got {self.pitch!r}")

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.yaw, self.pitch, self.roll)


def camera_to_world(attitude: Attitude) -> np.ndarray:
    """R_wc of a camera with the given attitude (columns: camera x, y, z in ENU)."""
    psi, theta, phi = np.radians([attitude.yaw, attitude.pitch, attitude.roll])
    heading = np.array([np.sin(psi), np.cos(psi), 0.0])
    right = np.array([np.cos(psi), -np.sin(psi), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    forward = np.cos(theta) * heading - np.sin(theta) * up
    down = -np.sin(theta) * heading - np.cos(theta) * up
    x_axis = np.cos(phi) * right + np.sin(phi) * down
    y_axis = -np.sin(phi) * right + np.cos(phi) * down
    return np.column_stack([x_axis, y_axis, forward])


def attitude_from_camera_to_world(R_wc: np.ndarray) -> Attitude:
    """Inverse of :func:`camera_to_world`. At nadir/zenith roll is folded into yaw."""
    R_wc = _check_rotation(R_wc, "R_wc")
    x_axis, y_axis, forward = R_wc[:, 0], R_wc[:, 1], R_wc[:, 2]
    pitch = np.degrees(np.arcsin(np.clip(-forward[2], -1.0, 1.0)))
    cos_pitch = np.hypot(forward[0], forward[1])
    if cos_pitch > _GIMBAL_LOCK_EPS:
        yaw = np.degrees(np.arctan2(forward[0], forward[1]))
        # x_z = -sin(roll) cos(pitch), y_z = -cos(roll) cos(pitch)
        roll = np.degrees(np.arctan2(-x_axis[2], -y_axis[2]))
    else:
        # With roll folded into yaw the image x axis is the horizontal "right" vector.
        yaw = np.degrees(np.arctan2(-x_axis[1], x_axis[0]))
        roll = 0.0
    return Attitude(yaw=_wrap_degrees(yaw), pitch=float(pitch), roll=_wrap_degrees(roll))


def gravity_in_camera(R_wc: np.ndarray) -> np.ndarray:
    """Unit down vector in the camera frame, g_c = R_cw (0, 0, -1) (paper eq. 5)."""
    R_wc = _check_rotation(R_wc, "R_wc")
    return R_wc.T @ WORLD_DOWN


def gravity_from_attitude(attitude: Attitude) -> np.ndarray:
    """g_c from the attitude; only pitch and roll matter, as in the paper."""
    return gravity_in_camera(camera_to_world(attitude))


def gravity_from_imu(q_world_body: np.ndarray, R_body_camera: np.ndarray) -> np.ndarray:
    """g_c from an IMU orientation (body FLU in ENU, REP-145) and the camera mount.

    ``R_body_camera`` maps camera optical vectors into the body frame: it is the
    rotation of the tf transform ``body -> camera_optical`` (parent body).
    """
    R_wb = quaternion_to_matrix(q_world_body)
    R_bc = _check_rotation(R_body_camera, "R_body_camera")
    return gravity_in_camera(R_wb @ R_bc)


def attitude_from_imu(q_world_body: np.ndarray, R_body_camera: np.ndarray,
                      north: NorthAlignment | None = None) -> Attitude:
    """Camera attitude in the map grid from an orientation against true north (body in
    ENU, or in gimbal mode the gimbal's own) composed with the body -> camera rotation
    (the mount, or the gimbal frame -> optical frame); ``north`` turns true north into
    the map's grid north (deco_core.north; None: a map whose grid north is true north)."""
    R_wb = quaternion_to_matrix(q_world_body)
    if north is not None:
        R_wb = north.to_grid(R_wb)
    return attitude_from_camera_to_world(R_wb @ _check_rotation(R_body_camera, "R_body_camera"))


def attitude_from_dji_gimbal(gimbal_yaw: float, gimbal_pitch: float, gimbal_roll: float) -> Attitude:
    """DJI gimbal angles (yaw clockwise from North, pitch -90 = nadir, roll right-down
    positive) to the project's attitude: only the pitch sign differs."""
    return Attitude(yaw=_wrap_degrees(gimbal_yaw), pitch=-float(gimbal_pitch), roll=float(gimbal_roll))


def dji_gimbal_from_attitude(attitude: Attitude) -> tuple[float, float, float]:
    """Inverse of :func:`attitude_from_dji_gimbal`: (gimbal_yaw, gimbal_pitch, gimbal_roll)."""
    return (attitude.yaw, -attitude.pitch, attitude.roll)


def attitude_from_extrinsic(world_to_camera: np.ndarray) -> Attitude:
    """Attitude from a 3x4 (or 4x4) world->camera matrix [R | t] in an ENU world,
    OpenCV camera axes (OrthoLoC ``extrinsics``, AnyVisLoc ``pose_w2c`` after its
    y-south world is flipped to y-north by the dataset adapter)."""
    R_cw = _extrinsic_rotation(world_to_camera)
    return attitude_from_camera_to_world(R_cw.T)


def camera_centre_from_extrinsic(world_to_camera: np.ndarray) -> np.ndarray:
    """Camera centre c = -R^T t of a world->camera [R | t]."""
    M = np.asarray(world_to_camera, dtype=float)
    R_cw = _extrinsic_rotation(M)
    return -R_cw.T @ M[:3, 3]


def extrinsic_from_pose(attitude: Attitude, centre: np.ndarray) -> np.ndarray:
    """3x4 world->camera [R | t] of a camera at ``centre`` with ``attitude``."""
    R_cw = camera_to_world(attitude).T
    centre = np.asarray(centre, dtype=float).reshape(3)
    return np.hstack([R_cw, (-R_cw @ centre)[:, None]])


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w); it is normalised first."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have 4 components (x, y, z, w), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion has non-finite components: {q.tolist()}")
    norm = np.linalg.norm(q)
    if norm < 1e-9:
        raise ValueError(f"quaternion has zero norm: {q.tolist()}")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) with w >= 0 of a rotation matrix."""
    R = _check_rotation(R, "R")
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def rotation_about_axis(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """Right-handed rotation by ``angle_deg`` about ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, dtype=float).reshape(3)
    axis = axis / np.linalg.norm(axis)
    a = np.radians(angle_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def angle_between_deg(u: np.ndarray, v: np.ndarray) -> float:
    """Angle between two vectors in degrees."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    c = np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of a rotation matrix, degrees in [0, 180]."""
    c = (np.trace(np.asarray(R, dtype=float)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _extrinsic_rotation(world_to_camera: np.ndarray) -> np.ndarray:
    M = np.asarray(world_to_camera, dtype=float)
    if M.shape not in ((3, 4), (4, 4)):
        raise ValueError(f"world->camera extrinsic must be 3x4 or 4x4, got shape {M.shape}")
    return _check_rotation(M[:3, :3], "extrinsic rotation")


def _check_rotation(R: np.ndarray, name: str) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be 3x3, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} has non-finite entries")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} is not a proper rotation (R^T R != I or det < 0): {R.tolist()}")
    return R


def _wrap_degrees(angle: float) -> float:
    """Wrap to [-180, 180)."""
    return float((angle + 180.0) % 360.0 - 180.0)
