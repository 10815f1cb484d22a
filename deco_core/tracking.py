"""The last fixes carried to a later frame: the pose the DSM is rendered from when it
is tighter than the frame's own prior (issue 13, "tracking").

A DSM render is only as good as the pose it is rendered from: from a prior 10 m and
5 degrees off it lowers the inlier ratio, from a pose within 2 m and 1 degree it is
close to oracle depth. Once the localizer has fixed a frame, the next frame's pose is
known far better than any input prior: a constant-velocity Kalman filter over the
fixes carries the position (two fixes 0.2 s apart, each a few decimetres off, give a
velocity metres per second off; the filter weighs every fix since the track began),
and the attitude prior, turned by the yaw error the last fix measured in it, carries
the orientation. The same prediction seeds frame-to-map
tracking (deco_core.guided, ``Localizer``: tracking.guided).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from deco_core.attitude import Attitude, attitude_from_camera_to_world, camera_to_world
from deco_core.config import TrackingConfig


@dataclass(frozen=True)
class TrackedFix:
    stamp_ns: int
    position: np.ndarray
    """(3,) camera centre, local ENU."""
    R_wc: np.ndarray
    sigma_m: float
    """1-sigma horizontal uncertainty of the fix."""
    attitude_prior: Attitude
    """The attitude prior of the fixed frame (its yaw error is measured against the fix)."""


@dataclass(frozen=True)
class CarriedPose:
    position: np.ndarray
    attitude: Attitude
    sigma_m: float
    age_s: float
    fixes: int
    """1: the last fix alone (no plausible velocity), 2: the filter's velocity (two
    fixes or more)."""


class _ConstantVelocity:
    """Position and velocity along each axis from fixes (the axes share dynamics and
    noise, so one 2x2 covariance serves all three): discrete white-noise acceleration."""

    def __init__(self, stamp_ns: int, position: np.ndarray, sigma_m: float, velocity: np.ndarray,
                 speed_sigma_mps: float):
        self.stamp_ns = stamp_ns
        self.state = np.stack([np.asarray(position, float), np.asarray(velocity, float)])
        self.P = np.diag([sigma_m ** 2, speed_sigma_mps ** 2])

    def predicted(self, stamp_ns: int, acceleration: float) -> tuple[np.ndarray, np.ndarray]:
        dt = (stamp_ns - self.stamp_ns) / 1e9
        F = np.array([[1.0, dt], [0.0, 1.0]])
        G = np.array([[0.5 * dt * dt], [dt]])
        return F @ self.state, F @ self.P @ F.T + acceleration ** 2 * (G @ G.T)

    def update(self, stamp_ns: int, position: np.ndarray, sigma_m: float,
               predicted: tuple[np.ndarray, np.ndarray]) -> None:
        """The fix at ``stamp_ns``, given ``predicted(stamp_ns, ...)`` (the caller gates on it)."""
        state, P = predicted
        gain = P[:, 0] / (P[0, 0] + sigma_m ** 2)
        self.state = state + np.outer(gain, np.asarray(position, float) - state[0])
        self.P = P - np.outer(gain, P[0])
        self.stamp_ns = stamp_ns


class PoseTrack:
    """The fixes since the track began, in a constant-velocity filter; ``predict``
    carries them to a frame time."""

    def __init__(self, params: TrackingConfig = TrackingConfig()):
        self.params = params
        self._last: TrackedFix | None = None
        self._filter: _ConstantVelocity | None = None
        self._updates = 0

    def add(self, fix: TrackedFix) -> None:
        t = self.params
        sigma = max(fix.sigma_m, t.fix_sigma_floor_m)
        last = self._last
        if last is None or fix.stamp_ns <= last.stamp_ns or (fix.stamp_ns - last.stamp_ns) / 1e9 > t.max_age_s:
            self._restart(fix, sigma, None)
        else:
            dt = (fix.stamp_ns - last.stamp_ns) / 1e9
            step = (fix.position - last.position) / dt
            state, P = self._filter.predicted(fix.stamp_ns, t.acceleration_mps2)
            gate = max(t.max_innovation_m, t.max_innovation_sigmas * np.sqrt(P[0, 0] + sigma ** 2))
            if np.linalg.norm(step) > t.max_speed_mps:
                self._restart(fix, sigma, None)  # faster than the vehicle flies: one of the two is wrong
            elif np.linalg.norm(fix.position - state[0]) > gate:
                # a fix (a relocalization) the track cannot explain: its position was wrong
                # (a wrong fix, an injected displacement), not the speed it learnt
                self._restart(fix, sigma, (state[1], float(np.sqrt(P[1, 1]))))
            else:
                self._filter.update(fix.stamp_ns, fix.position, sigma, (state, P))
                self._updates += 1
        self._last = fix

    def _restart(self, fix: TrackedFix, sigma: float, velocity: tuple[np.ndarray, float] | None) -> None:
        """The filter from ``fix`` alone (the speed unknown up to max_speed_mps: no
        velocity is carried until the next fix), or with ``velocity`` (value, sigma)."""
        if velocity is None:
            self._filter = _ConstantVelocity(fix.stamp_ns, fix.position, sigma, np.zeros(3),
                                             self.params.max_speed_mps / 2.0)
            self._updates = 0
        else:
            self._filter = _ConstantVelocity(fix.stamp_ns, fix.position, sigma, *velocity)
            self._updates = 1

    def reset(self) -> None:
        self._last, self._filter, self._updates = None, None, 0

    def predict(self, stamp_ns: int, attitude: Attitude) -> CarriedPose | None:
        """The pose at ``stamp_ns`` of a camera whose attitude prior is ``attitude``;
        None when there is no fix young enough (a stamp before the last fix, a
        clock jump or a replayed bag, empties the track)."""
        last = self._last
        if last is None:
            return None
        age_s = (stamp_ns - last.stamp_ns) / 1e9
        if age_s < 0:
            self.reset()
            return None
        if age_s > self.params.max_age_s:
            return None
        R_wc = yaw_correction(last.R_wc, camera_to_world(last.attitude_prior)) @ camera_to_world(attitude)
        if self._updates == 0:
            position, sigma, fixes = np.array(last.position, float), last.sigma_m + self.params.max_speed_mps * age_s, 1
        else:
            state, P = self._filter.predicted(stamp_ns, self.params.acceleration_mps2)
            # the search radius and the gates keep at least the linear growth they were tuned with
            position, fixes = state[0], 2
            sigma = max(float(np.sqrt(P[0, 0])), last.sigma_m + self.params.drift_m_per_s * age_s)
        return CarriedPose(position, attitude_from_camera_to_world(R_wc), sigma, age_s, fixes)

    def age_s(self, stamp_ns: int) -> float | None:
        """Seconds from the last fix to ``stamp_ns`` (None: no fix)."""
        return None if self._last is None else (stamp_ns - self._last.stamp_ns) / 1e9

    def displace(self, offset_enu: np.ndarray, yaw_deg: float) -> None:
        """Move the fixes by ``offset_enu`` metres and add ``yaw_deg`` to their heading
        (clockwise from north, as Attitude.yaw): a wrong prediction injected for fault
        tests, which the tracker must lose."""
        a = -np.radians(yaw_deg)
        turn = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        if self._last is None:
            return
        offset = np.asarray(offset_enu, float).reshape(3)
        self._last = replace(self._last, position=self._last.position + offset, R_wc=turn @ self._last.R_wc)
        self._filter.state[0] += offset


def yaw_correction(R_measured: np.ndarray, R_prior: np.ndarray) -> np.ndarray:
    """The rotation about the vertical that best turns ``R_prior`` into ``R_measured``
    (the heading error of the attitude prior; pitch and roll come from gravity)."""
    D = R_measured @ R_prior.T
    angle = np.arctan2(D[1, 0] - D[0, 1], D[0, 0] + D[1, 1])
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
