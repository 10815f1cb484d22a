"""Paired statistics for two localizers run on the same frames: can a difference be
told from noise?

At 60 frames one frame is 1.7 points of T@1, so two rows of `deco bench` that differ by
a point or two may differ by chance. Because both rows see the same frames, the
comparison is paired:

- per threshold (1 m, 3 m): the frames one localized within it and the other did not
  ("wins" of the second row, "losses"), and the exact two-sided sign test on them
  (binomial, p = 1/2, frames where both agree carry no information);
- a bootstrap over frames (the same resampled frames for both rows) of the
  differences of T@1, T@3 and the inlier ratio as `deco bench` defines them (the
  inlier ratio averaged over the frames each row took to PnP), with the 95 %
  percentile interval. A claimed gain is outside noise when its interval excludes 0.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from deco_tools.metrics import FrameOutcome, horizontal_error

THRESHOLDS_M = (1.0, 3.0)


@dataclass(frozen=True)
class PairedCounts:
    threshold_m: float
    wins: int
    """Frames the second row localized within the threshold and the first did not."""
    losses: int
    """... the first did and the second did not."""
    p_value: float
    """Exact two-sided sign test on wins against losses (1.0 when there are none)."""


@dataclass(frozen=True)
class Interval:
    estimate: float
    low: float
    high: float

    @property
    def excludes_zero(self) -> bool:
        return self.low > 0.0 or self.high < 0.0


@dataclass(frozen=True)
class PairedComparison:
    """The second row against the first, in percentage points."""

    frames: int
    counts: tuple[PairedCounts, ...]
    t1_diff: Interval
    t3_diff: Interval
    inlier_ratio_diff: Interval
    bootstrap: int
    seed: int

    def to_json(self) -> dict:
        return asdict(self)


def sign_test_p(wins: int, losses: int) -> float:
    """Exact two-sided binomial test of ``wins`` against ``losses`` with p = 1/2."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _errors(outcomes: list[FrameOutcome]) -> np.ndarray:
    """Horizontal error per frame; inf for a frame without an estimate."""
    return np.array([horizontal_error(o.estimate_xy, o.truth_xy) if o.success and o.estimate_xy is not None
                     and o.truth_xy is not None else np.inf for o in outcomes])


def _ratios(outcomes: list[FrameOutcome]) -> np.ndarray:
    return np.array([o.inlier_ratio if o.reached_pnp and np.isfinite(o.inlier_ratio) else np.nan for o in outcomes])


def _mean_ratio(ratios: np.ndarray) -> np.ndarray:
    """100 x mean over the non-NaN entries of each row (NaN for a row with none)."""
    counts = np.sum(np.isfinite(ratios), axis=-1)
    sums = np.nansum(ratios, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, 100.0 * sums / np.maximum(counts, 1), np.nan)


def compare(first: list[FrameOutcome], second: list[FrameOutcome], bootstrap: int = 2000,
            seed: int = 0) -> PairedComparison:
    """``second`` against ``first``: both lists hold the same frames in the same order."""
    if len(first) != len(second):
        raise ValueError(f"paired rows need the same frames: {len(first)} against {len(second)}")
    if not first:
        raise ValueError("paired rows need at least one frame")
    if bootstrap < 100:
        raise ValueError(f"bootstrap must be at least 100 resamples, got {bootstrap}")
    e1, e2 = _errors(first), _errors(second)
    r1, r2 = _ratios(first), _ratios(second)
    counts = []
    for t in THRESHOLDS_M:
        hit1, hit2 = e1 <= t, e2 <= t
        wins, losses = int(np.sum(hit2 & ~hit1)), int(np.sum(hit1 & ~hit2))
        counts.append(PairedCounts(t, wins, losses, sign_test_p(wins, losses)))

    n = len(first)
    idx = np.random.default_rng(seed).integers(0, n, size=(bootstrap, n))

    def interval(stat1: np.ndarray, stat2: np.ndarray, observed: float) -> Interval:
        diff = stat2 - stat1
        diff = diff[np.isfinite(diff)]
        if not diff.size or not np.isfinite(observed):
            return Interval(float(observed), float("nan"), float("nan"))
        low, high = np.percentile(diff, [2.5, 97.5])
        return Interval(float(observed), float(low), float(high))

    def rate(e: np.ndarray, t: float, rows=None) -> np.ndarray:
        hits = (e if rows is None else e[rows]) <= t
        return 100.0 * hits.mean(axis=-1)

    t1 = interval(rate(e1, 1.0, idx), rate(e2, 1.0, idx), float(rate(e2, 1.0) - rate(e1, 1.0)))
    t3 = interval(rate(e1, 3.0, idx), rate(e2, 3.0, idx), float(rate(e2, 3.0) - rate(e1, 3.0)))
    ir = interval(_mean_ratio(r1[idx]), _mean_ratio(r2[idx]), float(_mean_ratio(r2) - _mean_ratio(r1)))
    return PairedComparison(n, tuple(counts), t1, t3, ir, bootstrap, seed)


def format_comparison(name: str, c: PairedComparison) -> str:
    """One line: the paired counts, p-values and intervals of ``name`` against the baseline."""
    parts = [f"{name}: {c.frames} frames"]
    for k in c.counts:
        parts.append(f"@{k.threshold_m:g} m +{k.wins}/-{k.losses} (p={k.p_value:.3g})")
    for label, iv in (("dT@1", c.t1_diff), ("dT@3", c.t3_diff), ("dIR", c.inlier_ratio_diff)):
        mark = "*" if iv.excludes_zero else ""
        parts.append(f"{label} {iv.estimate:+.1f} [{iv.low:+.1f}, {iv.high:+.1f}]{mark}")
    return "  ".join(parts)


def comparison_from_json(d: dict) -> PairedComparison:
    """The inverse of ``PairedComparison.to_json`` (None read back as NaN)."""
    def num(v):
        return float("nan") if v is None else float(v)

    def iv(x: dict) -> Interval:
        return Interval(num(x["estimate"]), num(x["low"]), num(x["high"]))

    return PairedComparison(int(d["frames"]), tuple(PairedCounts(num(k["threshold_m"]), int(k["wins"]),
                                                                 int(k["losses"]), num(k["p_value"]))
                                                    for k in d["counts"]),
                            iv(d["t1_diff"]), iv(d["t3_diff"]), iv(d["inlier_ratio_diff"]), int(d["bootstrap"]),
                            int(d["seed"]))
