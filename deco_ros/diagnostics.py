"""Aggregation of the node's health into diagnostic_msgs entries (published at 1 Hz).

Two entries: ``inputs`` (image / IMU / camera_info rates and rejections) and
``localization`` (success rate, latency, drops, last failure reason, tracked and
relocalized frames, why the last track was lost). Times are
monotonic seconds passed in by the caller, so the aggregation is testable offline.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


@dataclass(frozen=True)
class DiagnosticsThresholds:
    window_s: float = 10.0
    """Rates and success rate are computed over this window."""
    stale_s: float = 5.0
    """No image (or IMU) for this long: the input is stale."""
    min_success_rate: float = 0.5
    """Below this share of successful frames in the window: WARN."""
    error_after_failures: int = 5
    """This many consecutive failed frames: ERROR."""
    max_latency_ms: float = 1000.0
    """Median latency above this: WARN (PX4 fuses an absolute fix up to 1000 ms old)."""


@dataclass(frozen=True)
class Entry:
    name: str
    level: bytes
    message: str
    values: dict[str, str]


@dataclass
class DiagnosticsAggregator:
    thresholds: DiagnosticsThresholds = field(default_factory=DiagnosticsThresholds)
    needs_camera_info: bool = True
    images: deque = field(default_factory=deque)
    imus: deque = field(default_factory=deque)
    frames: deque = field(default_factory=deque)
    """(time, success, latency_ms)."""
    camera_info_seen: bool = False
    frames_total: int = 0
    fixes_total: int = 0
    dropped_total: int = 0
    drops: deque = field(default_factory=deque)
    consecutive_failures: int = 0
    last_failure: str = ""
    received: dict = field(default_factory=lambda: {"images": 0, "imu": 0, "priors": 0})
    """Messages accepted per input since start-up."""
    imu_rejected: int = 0
    last_imu_rejection: str = ""
    input_errors: int = 0
    last_input_error: str = ""
    time_faults: int = 0
    last_time_fault: str = ""
    """Clock jumps (buffers reset) and far-future stamps (discarded)."""
    depth_check_runs: int = 0
    depth_check_fired: int = 0
    """Frames whose learned co-visibility map the do-no-harm depth check tested / replaced by the baseline ranking."""
    refined_fixes: int = 0
    """Fixes that came from the refined (second) pass."""
    tracked_frames: int = 0
    relocalized_frames: int = 0
    """Frames localized by frame-to-map tracking / whose track was lost (the full pipeline ran)."""
    last_track_lost: str = ""
    reference_substitutes: int = 0
    """Frames whose reference patch came from another yaw bin or level than their own (the
    map feature database lacked those tiles: LocalizationResult.reference_substitute)."""
    last_reference_substitute: str = ""
    worker_errors: int = 0
    last_worker_error: str = ""
    worker_error_times: deque = field(default_factory=deque)

    def worker_error(self, now: float, reason: str) -> None:
        """An exception in the frame worker (a bug): ERROR while within the window."""
        self.worker_errors += 1
        self.last_worker_error = reason
        self.worker_error_times.append(now)

    def input_error(self, reason: str) -> None:
        self.input_errors += 1
        self.last_input_error = reason

    def image(self, now: float) -> None:
        self.images.append(now)
        self.received["images"] += 1

    def imu(self, now: float) -> None:
        self.imus.append(now)
        self.received["imu"] += 1

    def prior(self) -> None:
        self.received["priors"] += 1

    def time_fault(self, reason: str) -> None:
        self.time_faults += 1
        self.last_time_fault = reason

    def imu_rejection(self, reason: str) -> None:
        self.imu_rejected += 1
        self.last_imu_rejection = reason

    def camera_info(self) -> None:
        self.camera_info_seen = True

    def dropped(self, now: float) -> None:
        self.dropped_total += 1
        self.drops.append(now)

    def frame(self, now: float, success: bool, status_name: str, reason: str, latency_ms: float,
              check_fired: bool | None = None, refined: bool = False, tracking: str = "",
              track_lost: str = "", reference_substitute: str = "") -> None:
        """``check_fired``: the depth check's verdict (None: not run); ``refined``: the
        result came from the refined pass; ``tracking``: tracked | relocalized | full
        (the localizer's), with ``track_lost`` the reason of a relocalization;
        ``reference_substitute``: what answered for tiles the database lacks."""
        self.frames_total += 1
        if reference_substitute:
            self.reference_substitutes += 1
            self.last_reference_substitute = reference_substitute
        self.tracked_frames += int(tracking == "tracked")
        if tracking == "relocalized":
            self.relocalized_frames += 1
            self.last_track_lost = track_lost
        if check_fired is not None:
            self.depth_check_runs += 1
            self.depth_check_fired += int(check_fired)
        self.refined_fixes += int(success and refined)
        self.frames.append((now, success, latency_ms))
        if success:
            self.fixes_total += 1
            self.consecutive_failures = 0
        else:
            self.consecutive_failures += 1
            self.last_failure = f"{status_name}: {reason}"

    def _trim(self, now: float) -> None:
        start = now - self.thresholds.window_s
        for q in (self.images, self.imus, self.drops, self.worker_error_times):
            while q and q[0] < start:
                q.popleft()
        while self.frames and self.frames[0][0] < start:
            self.frames.popleft()

    def entries(self, now: float) -> list[Entry]:
        self._trim(now)
        return [self._inputs(now), self._localization()]

    def _inputs(self, now: float) -> Entry:
        t = self.thresholds
        image_hz = len(self.images) / t.window_s
        imu_hz = len(self.imus) / t.window_s
        values = {"image_rate_hz": f"{image_hz:.2f}", "imu_rate_hz": f"{imu_hz:.1f}",
                  "camera_info_received": str(self.camera_info_seen), "imu_rejected": str(self.imu_rejected),
                  "last_imu_rejection": self.last_imu_rejection, "input_errors": str(self.input_errors),
                  "last_input_error": self.last_input_error, "time_faults": str(self.time_faults),
                  "last_time_fault": self.last_time_fault,
                  **{f"{k}_received": str(v) for k, v in self.received.items()}}
        if not self.images or now - self.images[-1] > t.stale_s:
            return Entry("inputs", WARN if self.frames_total == 0 else ERROR,
                         f"no image for {t.stale_s:g} s", values)
        if self.needs_camera_info and not self.camera_info_seen:
            return Entry("inputs", WARN, "no camera_info received", values)
        if not self.imus or now - self.imus[-1] > t.stale_s:
            msg = "no usable IMU orientation"
            return Entry("inputs", WARN, msg + (f" ({self.last_imu_rejection})" if self.last_imu_rejection else ""),
                         values)
        return Entry("inputs", OK, f"images {image_hz:.2f} Hz, IMU {imu_hz:.0f} Hz", values)

    def _localization(self) -> Entry:
        t = self.thresholds
        n = len(self.frames)
        ok = sum(1 for _, s, _ in self.frames if s)
        lat = np.array([l for _, _, l in self.frames if np.isfinite(l)])
        med = float(np.median(lat)) if lat.size else float("nan")
        p95 = float(np.percentile(lat, 95)) if lat.size else float("nan")
        rate = ok / n if n else float("nan")
        values = {"frames": str(self.frames_total), "fixes": str(self.fixes_total),
                  "success_rate": f"{rate:.2f}", "latency_median_ms": f"{med:.0f}", "latency_p95_ms": f"{p95:.0f}",
                  "dropped_total": str(self.dropped_total), "dropped_in_window": str(len(self.drops)),
                  "last_failure": self.last_failure, "worker_errors": str(self.worker_errors),
                  "depth_checks": str(self.depth_check_runs), "depth_check_fired": str(self.depth_check_fired),
                  "refined_fixes": str(self.refined_fixes), "tracked_frames": str(self.tracked_frames),
                  "relocalized_frames": str(self.relocalized_frames), "last_track_lost": self.last_track_lost,
                  "reference_substitutes": str(self.reference_substitutes),
                  "last_reference_substitute": self.last_reference_substitute,
                  "last_worker_error": self.last_worker_error}
        if self.worker_error_times:
            return Entry("localization", ERROR, f"{len(self.worker_error_times)} worker errors in {t.window_s:g} s: "
                                                f"{self.last_worker_error}", values)
        if self.consecutive_failures >= t.error_after_failures:
            return Entry("localization", ERROR, f"{self.consecutive_failures} frames failed in a row: "
                                                f"{self.last_failure}", values)
        if n and rate < t.min_success_rate:
            return Entry("localization", WARN, f"success rate {rate:.0%} < {t.min_success_rate:.0%}: "
                                               f"{self.last_failure}", values)
        if self.drops:
            return Entry("localization", WARN, f"{len(self.drops)} frames dropped in {t.window_s:g} s "
                                               "(processing slower than the camera)", values)
        if np.isfinite(med) and med > t.max_latency_ms:
            return Entry("localization", WARN, f"median latency {med:.0f} ms > {t.max_latency_ms:g} ms", values)
        if n == 0:
            return Entry("localization", OK, "waiting for frames", values)
        return Entry("localization", OK, f"{ok}/{n} frames localized, median latency {med:.0f} ms", values)


def diagnostic_array(header, node_name: str, entries: list[Entry]) -> DiagnosticArray:
    msg = DiagnosticArray(header=header)
    for e in entries:
        msg.status.append(DiagnosticStatus(
            level=e.level, name=f"{node_name}: {e.name}", message=e.message, hardware_id=node_name,
            values=[KeyValue(key=k, value=v) for k, v in e.values.items()]))
    return msg
