"""Evaluation metrics of the paper (Sec. 4.1.2) and error statistics.

T@T = share of *all* frames whose horizontal error is <= T (failed frames count in
the denominator); the inlier ratio is averaged over frames that reached PnP only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FrameOutcome:
    """What one localization attempt produced, for evaluation."""

    success: bool
    estimate_xy: tuple[float, float] | None = None
    truth_xy: tuple[float, float] | None = None
    reached_pnp: bool = False
    inlier_ratio: float = float("nan")
    covariance_xy: np.ndarray | None = None
    """2x2 horizontal covariance of the estimate (m^2), if any."""


@dataclass(frozen=True)
class Summary:
    frames: int
    localized: int
    t1: float
    """Percent of frames within 1 m."""
    t3: float
    """Percent of frames within 3 m."""
    inlier_ratio: float
    """Percent, mean over frames that reached PnP (NaN when none did)."""
    median_error_m: float
    """Over localized frames (NaN when none)."""
    percentiles_m: dict[int, float] = field(default_factory=dict)
    within_1sigma: float = float("nan")
    """Share of localized frames with a covariance whose error lies inside the
    1-sigma ellipse (a 2D Gaussian gives 39.3%)."""
    within_2sigma: float = float("nan")
    """... inside the 2-sigma ellipse (86.5% for a 2D Gaussian)."""


def horizontal_error(estimate_xy, truth_xy) -> float:
    e = np.asarray(estimate_xy, dtype=float).reshape(-1)[:2]
    g = np.asarray(truth_xy, dtype=float).reshape(-1)[:2]
    return float(np.hypot(*(e - g)))


def success_rate(errors: np.ndarray, threshold_m: float, total: int) -> float:
    """SR(T) in percent over ``total`` frames (eq. 12); errors are of localized frames."""
    if total <= 0:
        return float("nan")
    return 100.0 * float(np.sum(np.asarray(errors) <= threshold_m)) / total


def mahalanobis_sq(error_xy: np.ndarray, cov_xy: np.ndarray) -> float:
    e = np.asarray(error_xy, dtype=float).reshape(2)
    return float(e @ np.linalg.solve(np.asarray(cov_xy, dtype=float).reshape(2, 2), e))


def summarize(outcomes: list[FrameOutcome], percentiles: tuple[int, ...] = (50, 75, 90, 95)) -> Summary:
    n = len(outcomes)
    localized = [o for o in outcomes if o.success and o.estimate_xy is not None and o.truth_xy is not None]
    errors = np.array([horizontal_error(o.estimate_xy, o.truth_xy) for o in localized])
    ratios = np.array([o.inlier_ratio for o in outcomes if o.reached_pnp and np.isfinite(o.inlier_ratio)])

    d2 = []
    for o in localized:
        if o.covariance_xy is not None:
            err = np.subtract(o.estimate_xy, o.truth_xy)
            try:
                d2.append(mahalanobis_sq(err, o.covariance_xy))
            except np.linalg.LinAlgError:
                continue
    d2 = np.array(d2)
    # Mahalanobis radius r: inside the k-sigma ellipse when d^2 <= k^2.
    within1 = 100.0 * float(np.mean(d2 <= 1.0)) if len(d2) else float("nan")
    within2 = 100.0 * float(np.mean(d2 <= 4.0)) if len(d2) else float("nan")

    return Summary(
        frames=n,
        localized=len(localized),
        t1=success_rate(errors, 1.0, n),
        t3=success_rate(errors, 3.0, n),
        inlier_ratio=100.0 * float(np.mean(ratios)) if len(ratios) else float("nan"),
        median_error_m=float(np.median(errors)) if len(errors) else float("nan"),
        percentiles_m={p: float(np.percentile(errors, p)) for p in percentiles} if len(errors) else {},
        within_1sigma=within1,
        within_2sigma=within2,
    )
