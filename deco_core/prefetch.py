"""Reference tiles detected ahead of the flight while the localizer is idle.

Without a map feature database a frame whose patch reaches uncached tiles waits
seconds for their detection (with one, a frame never detects: a nearby yaw bin or
level of the database answers, and only tiles that none of those holds are left here).
Between frames the node has idle time; this module
spends it on the tiles of the patch the next frame is expected to need: the last fix
carried forward at the velocity of the last two fixes to the next frame time (the
last frame interval ahead), seen with the last frame's attitude. One tile per step,
so a frame arriving meanwhile waits at most one tile's detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core.localizer import Frame, LocalizationResult, Localizer


@dataclass(frozen=True)
class PrefetchParams:
    max_speed_mps: float = 40.0
    """A velocity above this (a bad fix) is not extrapolated: the last fix is used."""
    max_interval_s: float = 5.0
    """Fixes or frames farther apart than this say nothing about the next frame."""
    lookahead_frames: int = 1
    """Predict this many frame intervals ahead (the node skips frames when slow)."""


class Prefetcher:
    def __init__(self, localizer: Localizer, params: PrefetchParams = PrefetchParams()):
        self.localizer = localizer
        self.params = params
        self._fixes: list[tuple[int, np.ndarray]] = []
        self._last_frame: Frame | None = None
        self._interval_s: float | None = None
        self._done_for: int | None = None
        self.tiles_detected = 0

    def observe(self, frame: Frame, result: LocalizationResult) -> None:
        """Record a processed frame and its result (a fix moves the track)."""
        last = self._last_frame
        if last is not None and 0 < frame.stamp_ns - last.stamp_ns <= self.params.max_interval_s * 1e9:
            self._interval_s = (frame.stamp_ns - last.stamp_ns) / 1e9
        self._last_frame = frame
        if result.success and result.position_enu is not None:
            self._fixes = (self._fixes + [(int(result.stamp_ns), np.asarray(result.position_enu, float))])[-2:]
        self._done_for = None

    def predicted_position(self) -> np.ndarray | None:
        """Where the camera should be at the next expected frame, or None without a fix."""
        if not self._fixes or self._last_frame is None:
            return None
        stamp, position = self._fixes[-1]
        p = self.params
        target_s = (self._last_frame.stamp_ns - stamp) / 1e9 + (self._interval_s or 0.0) * p.lookahead_frames
        if len(self._fixes) == 2:
            (s0, x0), (s1, x1) = self._fixes
            dt = (s1 - s0) / 1e9
            if 0 < dt <= p.max_interval_s:
                velocity = (x1 - x0) / dt
                velocity[2] = 0.0
                if np.hypot(*velocity[:2]) <= p.max_speed_mps and 0 <= target_s <= p.max_interval_s:
                    return position + velocity * target_s
        return position

    def step(self) -> bool:
        """Detect one missing tile of the predicted patch; False when there is none
        (or nothing to predict from), so the caller can stop until the next frame."""
        frame = self._last_frame
        if frame is None or frame.attitude is None or self._done_for == frame.stamp_ns:
            return False
        position = self.predicted_position()
        if position is None:
            return False
        sigma = frame.prior_sigma_m
        detected = self.localizer.prefetch(position, frame.attitude, frame.intrinsics, sigma, max_tiles=1)
        self.tiles_detected += detected
        if not detected:
            self._done_for = frame.stamp_ns
        return detected > 0
