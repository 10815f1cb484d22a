"""A replay's files as a deco_tools.flight.Flight: the node's outputs (OUTBAG from
`deco replay`) per image stamp of the input bag, with the reference trajectory (the
input's ground truth, else its estimator prior), the effective configuration, the
provenance the replay recorded, and a north-up orthophoto crop under the trajectory.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from deco_core.config import from_dict, load_config
from deco_core.refmap import MapError, ReferenceMap, grid_affine
from deco_core.yaml_input import one_line
from deco_ros import convert
from deco_ros.ground.bag import BagTopics, bag_metadata
from deco_ros.ground.bag_eval import read_outputs
from deco_ros.node_parameters import NODE_NAME, NodeParameters
from deco_ros.ground.replay import ReplayError, ReplayOptions, node_parameters, read_message, status_name
from deco_tools.flight import DROPPED, Flight, FlightFrame, Gates, Pose
from deco_tools.report_figures import MapBackground

PRIOR_MAX_AGE_NS = 2 * 10**9
"""An estimator prior older than this at an image stamp is no reference for it."""


def _pose(p) -> Pose:
    """geometry_msgs/Pose -> Pose."""
    return Pose(np.array([p.position.x, p.position.y, p.position.z]),
                np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]))


def input_bag_of(output_bag: Path) -> Path | None:
    recorded = bag_metadata(output_bag).get("deco.replay.input")
    return Path(recorded) if recorded else None


def _replay_record(output_bag: Path) -> dict:
    meta = bag_metadata(output_bag)
    return {key: json.loads(meta[f"deco.replay.{key}"]) for key in ("parameters", "config", "provenance")
            if f"deco.replay.{key}" in meta}


def _priors(input_bag: Path, topic: str) -> list[tuple[int, Pose]]:
    """The estimator's poses (Odometry or PoseWithCovarianceStamped) in stamp order."""
    out = []
    with Reader(input_bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic
                 and c.msgtype in ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped")]
        for conn, _, raw in reader.messages(connections=conns):
            msg = read_message(conn, raw)
            out.append((convert.stamp_to_ns(msg.header.stamp), _pose(msg.pose.pose)))
    return sorted(out, key=lambda item: item[0])


def _prior_at(priors: list[tuple[int, Pose]], stamp_ns: int) -> Pose | None:
    stamps = [s for s, _ in priors]
    i = int(np.searchsorted(stamps, stamp_ns, side="right")) - 1
    if i < 0 or stamp_ns - stamps[i] > PRIOR_MAX_AGE_NS:
        return None
    return priors[i][1]


def read_flight(output_bag: Path | str, input_bag: Path | str | None = None) -> Flight:
    """The flight of a replay. ``input_bag`` defaults to the one the replay recorded."""
    output_bag = Path(output_bag)
    if not (output_bag / "metadata.yaml").is_file():
        raise ReplayError(f"{output_bag}: not a rosbag2 folder (metadata.yaml is missing)")
    meta = bag_metadata(output_bag)  # metadata.yaml's own errors name it
    try:
        with Reader(output_bag) as reader:
            topics = {c.topic for c in reader.connections}
    except (ReaderError, OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ReplayError(f"{output_bag}: not a readable rosbag2: {one_line(str(exc)) or type(exc).__name__}") \
            from None
    # a replay whose node published nothing still says it is one
    replayed = any(key.startswith("deco.replay.") for key in meta)
    if f"/{NODE_NAME}/status" not in topics and not replayed:
        raise ReplayError(f"{output_bag}: holds no output of {NODE_NAME} (no /{NODE_NAME}/status topic; its topics: "
                          f"{', '.join(sorted(topics)) or 'none'}): pass the output bag of `deco replay` as --replay, "
                          "and the bag it replayed as --bag")
    input_bag = Path(input_bag) if input_bag is not None else input_bag_of(output_bag)
    if input_bag is None or not (input_bag / "metadata.yaml").is_file():
        raise ReplayError(f"{output_bag}: its input bag {input_bag} is not readable; pass --bag INPUTBAG")
    outputs, published = read_outputs(input_bag, output_bag)
    record = _replay_record(output_bag)
    params = replay_parameters(output_bag, input_bag)
    truth = {s: _pose(f.truth.pose) for s, f in outputs.items() if f.truth is not None}
    reference_kind, priors = "ground truth", []
    if not truth:
        topic = params.get("topics.prior") or json.loads(bag_metadata(input_bag).get("deco.topics", "{}")).get(
            "prior", BagTopics().prior)
        # a prior in the autopilot's tangent frame (prior.frame tangent) is no map-frame reference
        priors = _priors(input_bag, topic) if params.get("prior.frame", "map") == "map" else []
        reference_kind = "estimator prior" if priors else "none"
    frames = []
    for stamp, f in sorted(outputs.items()):
        if not f.is_image:
            continue
        reference = truth.get(stamp) if truth else (_prior_at(priors, stamp) if priors else None)
        frames.append(_frame(stamp, f, published, reference))
    config = record.get("config")
    gates_cfg = from_dict(config).gates if config else load_config().gates
    gates = Gates(gates_cfg.min_inliers, gates_cfg.min_inlier_ratio, gates_cfg.max_reprojection_rmse_px,
                  float(params.get("diagnostics.max_latency_ms", NodeParameters().diagnostics.max_latency_ms)))
    sources = {"input bag": str(input_bag), "output bag": str(output_bag)}
    sources.update({k: str(params[k]) for k in ("map.ortho", "map.dsm") if k in params})
    return Flight(tuple(frames), reference_kind, gates, map_frame=str(params.get("frames.map", "map")),
                  config=config, provenance=record.get("provenance", {}), sources=sources)


def _frame(stamp: int, f, published: dict[int, int], reference: Pose | None) -> FlightFrame:
    st = f.status
    if st is None:
        return FlightFrame(stamp, DROPPED, "never processed (replaced in the latest-frame queue)",
                           reference=reference)
    fix = covariance = lla = None
    if f.pose is not None:
        fix = _pose(f.pose.pose)
    if f.pose_cov is not None:
        covariance = np.asarray(f.pose_cov.pose.covariance, float).reshape(6, 6)
    if f.fix is not None:
        lla = np.array([f.fix.latitude, f.fix.longitude, f.fix.altitude])
    if f.fix_log_ns is not None and stamp in published:
        latency = (f.fix_log_ns - published[stamp]) / 1e6
    else:
        latency = float(st.latency_ms)
    return FlightFrame(stamp, status_name(st.status), st.reason, fix=fix, covariance=covariance, lat_lon_alt=lla,
                       num_matches=int(st.num_matches), num_inliers=int(st.num_inliers),
                       inlier_ratio=float(st.inlier_ratio), reprojection_rmse_px=float(st.reprojection_rmse_px),
                       latency_ms=latency, reference=reference)


def map_background(flight: Flight, parameters: dict, margin_m: float = 40.0,
                   max_side_px: int = 1600) -> MapBackground:
    """North-up orthophoto crop around the trajectory (raises MapError when the map is unreadable)."""
    origin = parameters.get("map.origin") or None
    config = from_dict(flight.config) if flight.config else load_config()
    refmap = ReferenceMap(parameters["map.ortho"], parameters["map.dsm"], config.map.memory_budget_mb,
                          config.map.crs_override or None, config.map.geoid_height_m,
                          tuple(origin) if origin else None)
    extent = flight.extent_xy(margin_m)
    if extent is None:
        raise MapError("no position to centre the map crop on")
    lo, hi = extent
    size = hi - lo
    gsd = max(refmap.gsd, float(size.max()) / max_side_px)
    w, h = (int(np.ceil(v / gsd)) for v in size)
    centre = (lo + hi) / 2
    region = refmap.resample_region(grid_affine(centre, 0.0, gsd, w, h), w, h)
    half_w, half_h = w * gsd / 2, h * gsd / 2
    return MapBackground(region.image, (centre[0] - half_w, centre[0] + half_w, centre[1] - half_h,
                                        centre[1] + half_h))


def replay_parameters(output_bag: Path | str, input_bag: Path | str | None = None) -> dict:
    """The node parameters the replay recorded; for a replay that predates the record,
    those the input bag's metadata gives."""
    recorded = _replay_record(Path(output_bag)).get("parameters")
    if recorded is not None:
        return recorded
    input_bag = Path(input_bag) if input_bag is not None else input_bag_of(Path(output_bag))
    return node_parameters(input_bag, ReplayOptions()) if input_bag is not None else {}
