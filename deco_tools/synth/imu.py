"""IMU samples along a trajectory: body (FLU) orientation in ENU per REP-145,
angular velocity and specific force in the body frame, with configurable noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core.attitude import Attitude, camera_to_world, matrix_to_quaternion, quaternion_to_matrix
from deco_tools.synth.trajectory import TrajectoryPlan

GRAVITY = 9.80665
# Camera optical -> body FLU with the body x axis along the optical axis:
# columns are the camera axes x_c, y_c, z_c expressed in the body frame.
R_BODY_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class ImuNoise:
    gyro_rad_s: float = 0.0
    accel_m_s2: float = 0.0
    orientation_deg: float = 0.0


@dataclass(frozen=True)
class ImuSamples:
    stamp_ns: np.ndarray     # (N,) int64
    quaternion: np.ndarray   # (N, 4) x, y, z, w of R_wb
    gyro: np.ndarray         # (N, 3) rad/s, body frame
    accel: np.ndarray        # (N, 3) m/s^2, body frame, specific force (gravity reaction included)


def body_rotation(R_wc: np.ndarray) -> np.ndarray:
    """R_wb = R_wc R_bc^T of the rigid camera mount."""
    return R_wc @ R_BODY_CAMERA.T


def simulate_imu(plan: TrajectoryPlan, rate_hz: float, t_end: float, noise: ImuNoise,
                 rng: np.random.Generator) -> ImuSamples:
    """Sample the IMU at ``rate_hz`` over ``[0, t_end]`` (stamps in ns from 0)."""
    dt = 1.0 / rate_hz
    n = int(np.floor(t_end * rate_hz + 1e-9)) + 1
    t = np.arange(n) * dt
    h = 0.5 * dt
    # derivatives by central differences of the continuous trajectory, taken inside its
    # keys (the plan holds still beyond them: a sample at 0 would see the flight start
    # from rest)
    td = np.clip(t, plan.key_times[0] + h, plan.key_times[-1] - h)
    p_m, a_m = plan.sample(td - h)
    p_0, a_0 = plan.sample(t)
    p_p, a_p = plan.sample(td + h)
    acc_w = (p_p - 2 * plan.sample(td)[0] + p_m) / (h * h)
    R_m = np.array([body_rotation(camera_to_world(Attitude(*a))) for a in a_m])
    R_0 = np.array([body_rotation(camera_to_world(Attitude(*a))) for a in a_0])
    R_p = np.array([body_rotation(camera_to_world(Attitude(*a))) for a in a_p])
    gyro = np.array([_log_so3(Rm.T @ Rp) / (2 * h) for Rm, Rp in zip(R_m, R_p)])
    f_w = acc_w + np.array([0.0, 0.0, GRAVITY])
    accel = np.einsum("nji,nj->ni", R_0, f_w)
    quats = []
    for R in R_0:
        if noise.orientation_deg > 0:
            R = R @ _exp_so3(rng.normal(0.0, np.radians(noise.orientation_deg), 3))
        quats.append(matrix_to_quaternion(R))
    gyro = gyro + rng.normal(0.0, noise.gyro_rad_s, gyro.shape) if noise.gyro_rad_s > 0 else gyro
    accel = accel + rng.normal(0.0, noise.accel_m_s2, accel.shape) if noise.accel_m_s2 > 0 else accel
    stamps = np.round(t * 1e9).astype(np.int64)
    return ImuSamples(stamp_ns=stamps, quaternion=np.array(quats), gyro=gyro, accel=accel)


def write_imu_csv(path, samples: ImuSamples) -> None:
    lines = ["stamp_ns,qx,qy,qz,qw,wx,wy,wz,ax,ay,az"]
    for s, q, w, a in zip(samples.stamp_ns, samples.quaternion, samples.gyro, samples.accel):
        vals = ",".join(f"{v:.9g}" for v in (*q, *w, *a))
        lines.append(f"{int(s)},{vals}")
    with open(path, "w", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")


def _log_so3(R: np.ndarray) -> np.ndarray:
    q = matrix_to_quaternion(R)
    v, w = q[:3], q[3]
    s = np.linalg.norm(v)
    if s < 1e-12:
        return 2.0 * v
    return 2.0 * np.arctan2(s, w) * v / s


def _exp_so3(w: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(w)
    if a < 1e-12:
        return np.eye(3)
    axis = w / a
    return quaternion_to_matrix(np.concatenate([axis * np.sin(a / 2), [np.cos(a / 2)]]))
