"""One replayed (or recorded) flight as typed per-frame records: what the node published
for every camera frame, beside the reference trajectory it is judged against.

Read from bags by deco_ros.ground.flight_record; drawn by deco_tools.report_figures, written
out by deco_tools.trajectory_io. Positions are in the map frame (ENU metres, the
node's local origin); covariances are the node's 6x6 over (x, y, z, rx, ry, rz).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

DROPPED = "DROPPED"
"""Status of a frame the node never reported (replaced in its latest-frame queue)."""

CHI2_2DOF = {1: 1.0, 2: 4.0}
"""A 2D error lies inside the k-sigma ellipse when its squared Mahalanobis distance is <= k^2."""
GAUSSIAN_INSIDE_2D = {1: 39.35, 2: 86.47}
"""Percent of a 2D Gaussian inside the 1- and 2-sigma ellipses: what an honest covariance gives."""


@dataclass(frozen=True)
class Pose:
    position: np.ndarray
    """(3,) map frame, metres."""
    quaternion: np.ndarray
    """(4,) x, y, z, w: the body (or camera) orientation in the map frame."""


@dataclass(frozen=True)
class FlightFrame:
    stamp_ns: int
    """The image stamp: every output of the frame carries it."""
    status: str
    """deco_core.localizer.Status name, or DROPPED."""
    reason: str = ""
    fix: Pose | None = None
    covariance: np.ndarray | None = None
    """(6, 6) of the fix."""
    lat_lon_alt: np.ndarray | None = None
    """The NavSatFix of the fix: degrees, degrees, metres above the ellipsoid."""
    num_matches: int = 0
    num_inliers: int = 0
    inlier_ratio: float = float("nan")
    reprojection_rmse_px: float = float("nan")
    latency_ms: float = float("nan")
    """Image publication to fix reception (wall clock) in a replay; else the node's own
    figure (image stamp to status, node clock)."""
    reference: Pose | None = None
    """Ground truth, or the estimator's prior when the flight has no truth."""

    @property
    def success(self) -> bool:
        return self.fix is not None

    @property
    def error_xy(self) -> np.ndarray | None:
        if self.fix is None or self.reference is None:
            return None
        return self.fix.position[:2] - self.reference.position[:2]

    @property
    def error_m(self) -> float | None:
        e = self.error_xy
        return None if e is None else float(np.hypot(*e))

    @property
    def nees(self) -> float | None:
        """Squared Mahalanobis distance of the horizontal error under the fix's covariance."""
        e = self.error_xy
        if e is None or self.covariance is None:
            return None
        try:
            return float(e @ np.linalg.solve(self.covariance[:2, :2], e))
        except np.linalg.LinAlgError:
            return None


@dataclass(frozen=True)
class Gates:
    """The thresholds a frame is judged by (the effective configuration's, or defaults)."""

    min_inliers: int
    min_inlier_ratio: float
    max_reprojection_rmse_px: float
    max_latency_ms: float


@dataclass(frozen=True)
class Flight:
    frames: tuple[FlightFrame, ...]
    reference_kind: str
    """'ground truth', 'estimator prior' or 'none'."""
    gates: Gates
    map_frame: str = "map"
    config: dict | None = None
    """The effective localizer configuration (`deco config show`), when recorded."""
    provenance: dict = field(default_factory=dict)
    """Commit, machine, models, date and load of the run, when recorded."""
    sources: dict = field(default_factory=dict)
    """Input and output bag paths, map files."""

    @property
    def t0_ns(self) -> int:
        return self.frames[0].stamp_ns if self.frames else 0

    def times_s(self) -> np.ndarray:
        return np.array([(f.stamp_ns - self.t0_ns) / 1e9 for f in self.frames])

    @property
    def fixes(self) -> list[FlightFrame]:
        return [f for f in self.frames if f.success]

    def extent_xy(self, margin_m: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(lower, upper) corners around every fix and reference position, or None."""
        pts = [f.fix.position[:2] for f in self.fixes] + [f.reference.position[:2] for f in self.frames
                                                            if f.reference is not None]
        if not pts:
            return None
        pts = np.asarray(pts)
        return pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m


@dataclass(frozen=True)
class Consistency:
    """How honest the published covariance was: shares of errors inside its ellipses
    and the mean NEES (2 for an honest 2D covariance)."""

    frames: int
    within_1sigma: float
    within_2sigma: float
    mean_nees: float


def consistency(flight: Flight) -> Consistency:
    d2 = np.array([n for f in flight.frames if (n := f.nees) is not None])
    if not d2.size:
        return Consistency(0, float("nan"), float("nan"), float("nan"))
    return Consistency(int(d2.size), 100.0 * float(np.mean(d2 <= CHI2_2DOF[1])),
                       100.0 * float(np.mean(d2 <= CHI2_2DOF[2])), float(np.mean(d2)))


@dataclass(frozen=True)
class StatusCount:
    status: str
    count: int
    reasons: tuple[str, ...]
    """Up to a few distinct reasons, the most frequent first."""


def status_table(flight: Flight, reasons_per_status: int = 3) -> list[StatusCount]:
    """Status -> frames, most frequent first."""
    by_status: dict[str, Counter] = {}
    for f in flight.frames:
        by_status.setdefault(f.status, Counter())[f.reason] += 1
    rows = [StatusCount(s, sum(c.values()), tuple(r for r, _ in c.most_common(reasons_per_status) if r))
            for s, c in by_status.items()]
    return sorted(rows, key=lambda r: (-r.count, r.status))


@dataclass(frozen=True)
class FlightSummary:
    frames: int
    fixes: int
    dropped: int
    t1: float
    t3: float
    median_error_m: float
    latency_median_ms: float
    latency_p95_ms: float


def summarize_flight(flight: Flight) -> FlightSummary:
    n = len(flight.frames)
    errors = np.array([e for f in flight.frames if (e := f.error_m) is not None])
    lat = np.array([f.latency_ms for f in flight.fixes if np.isfinite(f.latency_ms)])
    pct = (lambda thr: 100.0 * float(np.sum(errors <= thr)) / n) if n else (lambda thr: float("nan"))
    return FlightSummary(
        frames=n, fixes=len(flight.fixes), dropped=sum(f.status == DROPPED for f in flight.frames),
        t1=pct(1.0), t3=pct(3.0), median_error_m=float(np.median(errors)) if errors.size else float("nan"),
        latency_median_ms=float(np.median(lat)) if lat.size else float("nan"),
        latency_p95_ms=float(np.percentile(lat, 95)) if lat.size else float("nan"))
