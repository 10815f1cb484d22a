"""The last fixes carried to a later frame: the pose the DSM is rendered from when it
is tighter than the frame's own prior (issue 13, "tracking").

A DSM render is only as good as the pose it is rendered from: from a prior 10 m and
5 degrees off it lowers the inlier ratio, from a pose within 2 m and 1 degree it is
close to oracle depth. Once the localizer has fixed a frame, the next frame's pose is
known far better than any input prior: constant velocity from the last two fixes
carries the position, and the attitude prior, turned by the yaw error the last fix
measured in it, carries the orientation. The same prediction seeds frame-to-map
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
    """1: the last fix alone (no plausible velocity), 2: the velocity of the last two."""


class PoseTrack:
    """The last two fixes; ``predict`` carries them to a frame time."""

    def __init__(self, params: TrackingConfig = TrackingConfig()):
        self.params = params
        self._fixes: list[TrackedFix] = []

    def add(self, fix: TrackedFix) -> None:
        if self._fixes and fix.stamp_ns <= self._fixes[-1].stamp_ns:
            self._fixes.clear()
        self._fixes = self._fixes[-1:] + [fix]

    def reset(self) -> None:
        self._fixes.clear()

    def predict(self, stamp_ns: int, attitude: Attitude) -> CarriedPose | None:
        """The pose at ``stamp_ns`` of a camera whose attitude prior is ``attitude``;
        None when there is no fix young enough (a stamp before the last fix, a
        clock jump or a replayed bag, empties the track)."""
        if not self._fixes:
            return None
        last = self._fixes[-1]
        age_s = (stamp_ns - last.stamp_ns) / 1e9
        if age_s < 0:
            self.reset()
            return None
        if age_s > self.params.max_age_s:
            return None
        position = np.array(last.position, float)
        growth, fixes = self.params.max_speed_mps, 1
        if len(self._fixes) == 2:
            prev = self._fixes[0]
            dt = (last.stamp_ns - prev.stamp_ns) / 1e9
            if 0 < dt <= self.params.max_age_s:
                velocity = (last.position - prev.position) / dt
                # faster than the vehicle flies: one of the two fixes is wrong
                if np.hypot(*velocity[:2]) <= self.params.max_speed_mps:
                    position = position + velocity * age_s
                    growth, fixes = self.params.drift_m_per_s, 2
        R_wc = yaw_correction(last.R_wc, camera_to_world(last.attitude_prior)) @ camera_to_world(attitude)
        return CarriedPose(position, attitude_from_camera_to_world(R_wc), last.sigma_m + growth * age_s, age_s,
                           fixes)

    def age_s(self, stamp_ns: int) -> float | None:
        """Seconds from the last fix to ``stamp_ns`` (None: no fix)."""
        return None if not self._fixes else (stamp_ns - self._fixes[-1].stamp_ns) / 1e9

    def displace(self, offset_enu: np.ndarray, yaw_deg: float) -> None:
        """Move the fixes by ``offset_enu`` metres and add ``yaw_deg`` to their heading
        (clockwise from north, as Attitude.yaw): a wrong prediction injected for fault
        tests, which the tracker must lose."""
        a = -np.radians(yaw_deg)
        turn = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        offset = np.asarray(offset_enu, float).reshape(3)
        self._fixes = [replace(f, position=f.position + offset, R_wc=turn @ f.R_wc) for f in self._fixes]


def yaw_correction(R_measured: np.ndarray, R_prior: np.ndarray) -> np.ndarray:
    """The rotation about the vertical that best turns ``R_prior`` into ``R_measured``
    (the heading error of the attitude prior; pitch and roll come from gravity)."""
    D = R_measured @ R_prior.T
    angle = np.arctan2(D[1, 0] - D[0, 1], D[0, 0] + D[1, 1])
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
