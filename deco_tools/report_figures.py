"""The flight report's figures (matplotlib, Agg): the trajectory over the orthophoto,
error / latency / inliers over time with the gates, and covariance consistency."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from deco_tools.flight import CHI2_2DOF, DROPPED, Flight  # noqa: E402

FUSION_WINDOWS_MS = {"ArduPilot (250 ms)": 250.0, "PX4 external vision (300 ms)": 300.0,
                     "PX4 aux global position (1000 ms)": 1000.0}
"""The oldest fix each estimator still fuses (docs/integration.md)."""
CHI2_2DOF_95 = (0.1026, 7.378)
"""Two-sided 95% interval of a chi-square with 2 degrees of freedom."""
FAILED_STYLE = {"marker": "x", "s": 36, "linewidths": 1.5}
_STATUS_COLOURS = ("#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")


@dataclass(frozen=True)
class MapBackground:
    """A north-up orthophoto crop and its extent in the map frame."""

    image: np.ndarray
    extent: tuple[float, float, float, float]
    """(x_min, x_max, y_min, y_max), metres."""


def _status_colours(flight: Flight) -> dict[str, str]:
    failed = sorted({f.status for f in flight.frames if not f.success})
    return {s: _STATUS_COLOURS[i % len(_STATUS_COLOURS)] for i, s in enumerate(failed)}


def _ellipse(centre, cov2: np.ndarray, k: float, **style) -> Ellipse:
    vals, vecs = np.linalg.eigh(0.5 * (cov2 + cov2.T))
    vals = np.clip(vals, 0.0, None)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(centre, 2 * k * np.sqrt(vals[1]), 2 * k * np.sqrt(vals[0]), angle=angle, fill=False, **style)


def trajectory_figure(flight: Flight, path: Path, background: MapBackground | None = None,
                      max_ellipses: int = 25) -> Path:
    fig, ax = plt.subplots(figsize=(9, 8), dpi=100)
    if background is not None:
        ax.imshow(background.image, extent=background.extent, origin="upper", interpolation="bilinear")
    ref = np.array([f.reference.position[:2] for f in flight.frames if f.reference is not None]).reshape(-1, 2)
    if len(ref):
        ax.plot(ref[:, 0], ref[:, 1], "-", color="white", lw=3, alpha=0.8, zorder=2)
        ax.plot(ref[:, 0], ref[:, 1], "-", color="black", lw=1.2, label=flight.reference_kind, zorder=3)
    fixes = flight.fixes
    if fixes:
        xy = np.array([f.fix.position[:2] for f in fixes])
        err = np.array([np.nan if f.error_m is None else f.error_m for f in fixes])
        finite = np.isfinite(err)
        vmax = max(3.0, float(np.percentile(err[finite], 95))) if finite.any() else 3.0
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.where(finite, err, 0.0), cmap="RdYlGn_r", vmin=0.0, vmax=vmax,
                        s=22, edgecolors="black", linewidths=0.4, zorder=5, label="fix (colour: error)")
        if finite.any():
            fig.colorbar(sc, ax=ax, shrink=0.7, label="horizontal error (m)")
        step = max(1, int(np.ceil(len(fixes) / max_ellipses)))
        for i, f in enumerate(fixes[::step]):
            if f.covariance is not None:
                ax.add_patch(_ellipse(f.fix.position[:2], f.covariance[:2, :2], 2.0, color="#1f77b4", lw=1.0,
                                      zorder=4, label="2-sigma covariance" if i == 0 else None))
    for status, colour in _status_colours(flight).items():
        pts = np.array([f.reference.position[:2] for f in flight.frames
                        if f.status == status and f.reference is not None]).reshape(-1, 2)
        if len(pts):
            count = sum(f.status == status for f in flight.frames)
            ax.scatter(pts[:, 0], pts[:, 1], color=colour, zorder=6, label=f"{status} ({count})", **FAILED_STYLE)
    ax.set_aspect("equal")
    ax.set_xlabel(f"east (m, {flight.map_frame} frame)")
    ax.set_ylabel(f"north (m, {flight.map_frame} frame)")
    ax.set_title("Trajectory: fixes against the " + flight.reference_kind)
    _frame_to_data(ax, flight, background)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def _frame_to_data(ax, flight: Flight, background: MapBackground | None, margin_m: float = 30.0) -> None:
    extent = flight.extent_xy(margin_m)
    if extent is None:
        return
    lo, hi = extent
    if background is not None:
        x0, x1, y0, y1 = background.extent
        lo, hi = np.maximum(lo, [x0, y0]), np.minimum(hi, [x1, y1])
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def timeline_figure(flight: Flight, path: Path) -> Path:
    t = flight.times_s()
    ok = np.array([f.success for f in flight.frames], bool)
    err = np.array([np.nan if f.error_m is None else f.error_m for f in flight.frames])
    lat = np.array([f.latency_ms if f.success else np.nan for f in flight.frames])
    ratio = np.array([f.inlier_ratio for f in flight.frames])
    inliers = np.array([f.num_inliers if f.status != DROPPED else np.nan for f in flight.frames], float)
    g = flight.gates
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.5), dpi=100, sharex=True)
    ax = axes[0]
    ax.plot(t[ok], err[ok], ".-", color="#1f77b4", ms=5, lw=0.8, label="horizontal error")
    for thr, style in ((1.0, ":"), (3.0, "--")):
        ax.axhline(thr, color="gray", ls=style, lw=1, label=f"{thr:g} m")
    colours = _status_colours(flight)
    for status, colour in colours.items():
        sel = np.array([f.status == status for f in flight.frames])
        ax.scatter(t[sel], np.zeros(sel.sum()), color=colour, label=status, zorder=5, **FAILED_STYLE)
    ax.set_ylabel("error (m)")
    ax.set_ylim(bottom=-0.05 * max(3.0, np.nanmax(err) if np.isfinite(err).any() else 3.0))
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax.set_title("Per frame: error, latency and inliers (x: failed frames, by status)")

    ax = axes[1]
    ax.plot(t[ok], lat[ok], ".-", color="#2ca02c", ms=5, lw=0.8, label="latency (image to fix)")
    same = [name for name, ms in FUSION_WINDOWS_MS.items() if ms == g.max_latency_ms]
    ax.axhline(g.max_latency_ms, color="#d62728", lw=1.2,
               label=f"diagnostics gate {g.max_latency_ms:g} ms" + (f" = {same[0].split(' (')[0]}" if same else ""))
    for (name, ms), style in zip(FUSION_WINDOWS_MS.items(), (":", "--", "-.")):
        if name not in same:
            ax.axhline(ms, color="gray", ls=style, lw=1, label=name)
    ax.set_ylabel("latency (ms)")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right", fontsize=7, ncol=2)

    ax = axes[2]
    ax.plot(t, 100 * ratio, ".-", color="#9467bd", ms=5, lw=0.8, label="inlier ratio")
    ax.axhline(100 * g.min_inlier_ratio, color="#9467bd", ls="--", lw=1,
               label=f"min inlier ratio {100 * g.min_inlier_ratio:g} %")
    ax.set_ylabel("inlier ratio (%)")
    ax.set_ylim(0, 100)
    twin = ax.twinx()
    twin.plot(t, inliers, ".", color="#ff7f0e", ms=4, label="inliers")
    twin.axhline(g.min_inliers, color="#ff7f0e", ls=":", lw=1, label=f"min inliers {g.min_inliers}")
    twin.set_ylabel("inliers")
    twin.set_ylim(bottom=0)
    handles = ax.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    ax.legend(handles[0] + more[0], handles[1] + more[1], loc="upper right", fontsize=7, ncol=2)
    ax.set_xlabel("time since the first frame (s)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def consistency_figure(flight: Flight, path: Path) -> Path:
    """Left: errors whitened by each fix's covariance (an honest one scatters them like
    a unit Gaussian: 39% inside the 1-sigma circle, 86% inside 2 sigma). Right: NEES
    per frame with the chi-square 95% band."""
    rows = [f for f in flight.fixes if f.nees is not None]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.8), dpi=100)
    white = []
    for f in rows:
        try:
            L = np.linalg.cholesky(f.covariance[:2, :2])
        except np.linalg.LinAlgError:
            continue
        white.append(np.linalg.solve(L, f.error_xy))
    white = np.array(white).reshape(-1, 2)
    left.scatter(white[:, 0], white[:, 1], s=14, color="#1f77b4")
    for k in (1, 2, 3):
        left.add_patch(plt.Circle((0, 0), k, fill=False, color="gray", ls="--" if k > 1 else "-"))
    lim = max(3.5, float(np.abs(white).max()) * 1.1) if len(white) else 3.5
    left.set_xlim(-lim, lim)
    left.set_ylim(-lim, lim)
    left.set_aspect("equal")
    left.set_title("Errors in covariance units (circles: 1, 2, 3 sigma)")
    left.set_xlabel("whitened error, first axis")
    left.set_ylabel("whitened error, second axis")

    t0 = flight.t0_ns
    ts = np.array([(f.stamp_ns - t0) / 1e9 for f in rows])
    nees = np.array([f.nees for f in rows])
    right.semilogy(ts, np.clip(nees, 1e-4, None), ".", color="#1f77b4", ms=6, label="NEES (2D)")
    right.axhspan(*CHI2_2DOF_95, color="#2ca02c", alpha=0.15, label="chi-square(2) 95% band")
    right.axhline(2.0, color="#2ca02c", lw=1, label="expected mean (2)")
    right.axhline(CHI2_2DOF[2], color="gray", ls="--", lw=1, label="2-sigma ellipse")
    if len(nees):
        right.axhline(float(np.mean(nees)), color="#d62728", lw=1, label=f"mean {np.mean(nees):.2f}")
    right.set_xlabel("time since the first frame (s)")
    right.set_ylabel("squared Mahalanobis distance")
    right.set_title("Covariance consistency over time")
    right.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
