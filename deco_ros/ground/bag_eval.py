"""Evaluation of a replay from the files alone: the node's outputs (OUTBAG) against the
ground-truth topics of the input bag, with the metrics of deco_tools.metrics.

Latency is the wall time from the image's publication by the player (OUTBAG metadata
``deco.replay.image_wall_ns``) to the fix's reception (its log time in OUTBAG): the
image stamp is the publication instant in the replayed time line.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from deco_tools.metrics import FrameOutcome, summarize
from deco_ros import convert
from deco_ros.ground.bag import BagTopics
from deco_ros.node import NODE_NAME
from deco_ros.ground.replay import IMAGE_TYPES, read_message


WRONG_TRACKED_M = 3.0
"""A tracked fix farther than this from the truth (horizontally) is a wrong fix the
tracker accepted: the fault replays must show none."""


@dataclass(frozen=True)
class Latency:
    median: float
    p95: float


@dataclass(frozen=True)
class ReplayReport:
    frames: int
    fixes: int
    t1: float
    t3: float
    inlier_ratio: float
    median_error_m: float
    latency_ms: Latency
    dropped: int
    px4_sample_age_ms: Latency | None = None
    """``timestamp - timestamp_sample`` of the PX4 fixes the node published (what EKF2
    compares with EKF2_DELAY_MAX), when it published any."""
    localizer_ms: Latency | None = None
    """The localizer's own time per fix (the status's ``total`` stage)."""
    around_localizer_ms: Latency | None = None
    """Latency minus the localizer's time, per fix: transport, the wait in the
    latest-frame queue, conversion and publishing (what the node adds)."""
    tracking: dict[str, int] | None = None
    """Frames per the tracking their status reports (tracked, relocalized, full);
    None when the statuses predate the field."""
    tracked_max_error_m: float | None = None
    """The largest horizontal error of a tracked fix (None: no tracked fix)."""
    tracked_wrong: int = 0
    """Tracked fixes farther than WRONG_TRACKED_M from the truth."""

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class FrameOutputs:
    """Everything recorded for one image stamp."""

    truth_xy: tuple[float, float] | None = None
    truth: object = None
    """The ground-truth PoseStamped, when the input bag has one."""
    is_image: bool = False
    pose: object = None
    pose_cov: object = None
    fix: object = None
    odometry: object = None
    status: object = None
    fix_log_ns: int | None = None


def read_outputs(input_bag: Path | str, output_bag: Path | str) -> tuple[dict[int, FrameOutputs], dict[int, int]]:
    """Per image stamp: ground truth and node outputs; and the image publication wall times."""
    frames: dict[int, FrameOutputs] = {}
    truth_topic = BagTopics().truth_pose
    with Reader(input_bag) as reader:
        for conn, _, raw in reader.messages():
            if conn.msgtype in IMAGE_TYPES or conn.topic == truth_topic:
                msg = read_message(conn, raw)
                f = frames.setdefault(convert.stamp_to_ns(msg.header.stamp), FrameOutputs())
                if conn.topic == truth_topic:
                    f.truth_xy = (msg.pose.position.x, msg.pose.position.y)
                    f.truth = msg
                else:
                    f.is_image = True
    names = {f"/{NODE_NAME}/pose": "pose", f"/{NODE_NAME}/pose_cov": "pose_cov", f"/{NODE_NAME}/fix": "fix",
             f"/{NODE_NAME}/odometry": "odometry", f"/{NODE_NAME}/status": "status"}
    with Reader(output_bag) as reader:
        for conn, log_ns, raw in reader.messages():
            if conn.topic not in names:
                continue
            msg = read_message(conn, raw)
            f = frames.setdefault(convert.stamp_to_ns(msg.header.stamp), FrameOutputs())
            setattr(f, names[conn.topic], msg)
            if names[conn.topic] == "fix":
                f.fix_log_ns = log_ns
    meta = yaml.safe_load((Path(output_bag) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    published = json.loads((meta.get("custom_data") or {}).get("deco.replay.image_wall_ns", "{}"))
    return frames, {int(k): int(v) for k, v in published.items()}


def evaluate(input_bag: Path | str, output_bag: Path | str) -> ReplayReport:
    frames, published = read_outputs(input_bag, output_bag)
    images = {s: f for s, f in frames.items() if f.truth_xy is not None}
    outcomes, latencies, totals, around, dropped = [], [], [], [], 0
    tracking: dict[str, int] | None = None
    tracked_errors = []
    for stamp, f in sorted(images.items()):
        st = f.status
        est = (f.pose.pose.position.x, f.pose.pose.position.y) if f.pose is not None else None
        if st is not None and hasattr(st, "tracking"):
            tracking = tracking if tracking is not None else {"tracked": 0, "relocalized": 0, "full": 0}
            tracking[st.tracking] = tracking.get(st.tracking, 0) + 1
            if st.tracking == "tracked" and est is not None:
                tracked_errors.append(float(np.hypot(est[0] - f.truth_xy[0], est[1] - f.truth_xy[1])))
        cov = None if f.pose_cov is None else np.asarray(f.pose_cov.pose.covariance).reshape(6, 6)[:2, :2]
        outcomes.append(FrameOutcome(success=est is not None, estimate_xy=est, truth_xy=f.truth_xy,
                                     reached_pnp=bool(st is not None and np.isfinite(st.inlier_ratio)),
                                     inlier_ratio=float(st.inlier_ratio) if st is not None else float("nan"),
                                     covariance_xy=cov))
        if f.fix_log_ns is not None and stamp in published:
            latencies.append((f.fix_log_ns - published[stamp]) / 1e6)
            total = _stage_ms(st, "total")
            if total is not None:
                totals.append(total)
                around.append(latencies[-1] - total)
        if st is not None:
            dropped = max(dropped, int(st.frames_dropped))
    s = summarize(outcomes)
    ages = px4_sample_ages_ms(output_bag)
    return ReplayReport(
        frames=len(images), fixes=sum(o.success for o in outcomes), t1=s.t1, t3=s.t3,
        inlier_ratio=s.inlier_ratio, median_error_m=s.median_error_m, latency_ms=_latency(latencies),
        dropped=dropped, px4_sample_age_ms=_latency(ages) if ages else None,
        localizer_ms=_latency(totals) if totals else None, around_localizer_ms=_latency(around) if around else None,
        tracking=tracking, tracked_max_error_m=max(tracked_errors) if tracked_errors else None,
        tracked_wrong=sum(e > WRONG_TRACKED_M for e in tracked_errors))


def _stage_ms(status, name: str) -> float | None:
    if status is None or name not in status.stage_names:
        return None
    return float(status.stage_ms[list(status.stage_names).index(name)])


def _latency(values: list[float]) -> Latency:
    v = np.asarray(values, float)
    return Latency(float(np.median(v)) if v.size else float("nan"), float(np.percentile(v, 95)) if v.size else
                   float("nan"))


def px4_sample_ages_ms(output_bag: Path | str) -> list[float]:
    """Publish time minus sample time of every PX4 message the node sent (node clock)."""
    ages = []
    with Reader(output_bag) as reader:
        px4 = sorted((c for c in reader.connections if c.msgtype.startswith("px4_msgs/")), key=lambda c: c.topic)
        if not px4:
            return ages  # (an empty connection list would read every topic)
        # Every PX4 topic carries each fix once, stamped alike: one topic counts them.
        for conn, _, raw in reader.messages(connections=px4[:1]):
            msg = read_message(conn, raw)
            ages.append((int(msg.timestamp) - int(msg.timestamp_sample)) / 1000.0)
    return ages


def format_report(r: ReplayReport) -> str:
    rows = [("frames", f"{r.frames}"), ("fixes", f"{r.fixes}"), ("T@1 m", f"{r.t1:.1f} %"),
            ("T@3 m", f"{r.t3:.1f} %"), ("inlier ratio", f"{r.inlier_ratio:.1f} %"),
            ("median error", f"{r.median_error_m:.2f} m"),
            ("latency median / p95", f"{r.latency_ms.median:.0f} / {r.latency_ms.p95:.0f} ms"),
            ("frames dropped", f"{r.dropped}")]
    if r.localizer_ms is not None and r.around_localizer_ms is not None:
        rows.append(("of which localizer / around it", f"{r.localizer_ms.median:.0f} / "
                                                      f"{r.around_localizer_ms.median:.0f} ms (medians)"))
    if r.tracking is not None:
        t = r.tracking
        worst = "" if r.tracked_max_error_m is None else f", worst tracked fix {r.tracked_max_error_m:.2f} m"
        rows.append(("tracked / relocalized / full", f"{t['tracked']} / {t['relocalized']} / {t['full']}{worst}"))
        if r.tracked_wrong:
            rows.append((f"tracked fixes > {WRONG_TRACKED_M:g} m", f"{r.tracked_wrong} (WRONG FIXES ACCEPTED)"))
    if r.px4_sample_age_ms is not None:
        rows.append(("PX4 sample age median / p95", f"{r.px4_sample_age_ms.median:.0f} / "
                                                   f"{r.px4_sample_age_ms.p95:.0f} ms"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
