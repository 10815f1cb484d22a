"""IMU samples along a trajectory: body (FLU) orientation in ENU per REP-145,
angular velocity and specific force in the body frame, with configurable noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core.attitude import Attitude, camera_to_world, matrix_to_quaternion, quaternion_to_matrix, rotation_about_axis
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
class AttitudeError:
    """The error of the IMU's orientation (an AHRS's tilt and heading), applied in
    the world frame: R_measured = E(t) R_true. Each angle is a bias that wanders by a
    quarter of itself over a slow period; 0 everywhere is no error."""

    tilt_east_deg: float = 0.0      # about the east axis
    tilt_north_deg: float = 0.0     # about the north axis
    yaw_deg: float = 0.0            # about up (heading)
    period_s: float = 120.0
    phase: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def draw(cls, tilt_range_deg: tuple[float, float], yaw_range_deg: tuple[float, float],
             rng: np.random.Generator) -> "AttitudeError":
        """Each tilt axis and the heading of magnitude uniform in its range, of random sign."""
        mags = rng.uniform(*tilt_range_deg, 2), rng.uniform(*yaw_range_deg)
        signs = rng.choice([-1.0, 1.0], 3)
        return cls(float(signs[0] * mags[0][0]), float(signs[1] * mags[0][1]), float(signs[2] * mags[1]),
                   float(rng.uniform(60.0, 240.0)), tuple(float(p) for p in rng.uniform(0.0, 2 * np.pi, 3)))

    def angles(self, t: float) -> tuple[float, float, float]:
        w = 2.0 * np.pi * t / self.period_s
        return tuple(a * (1.0 + 0.25 * np.sin(w + p))
                     for a, p in zip((self.tilt_east_deg, self.tilt_north_deg, self.yaw_deg), self.phase))

    def matrix(self, t: float) -> np.ndarray:
        e, n, u = self.angles(t)
        return (rotation_about_axis([0.0, 0.0, 1.0], u) @ rotation_about_axis([0.0, 1.0, 0.0], n)
                @ rotation_about_axis([1.0, 0.0, 0.0], e))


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
                 rng: np.random.Generator, error: AttitudeError = AttitudeError()) -> ImuSamples:
    """Sample the IMU at ``rate_hz`` over ``[0, t_end]`` (stamps in ns from 0); its
    orientation carries ``error`` (the rates and forces are the true ones)."""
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
    with_error = error != AttitudeError()
    for ti, R in zip(t, R_0):
        if with_error:
            R = error.matrix(ti) @ R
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
