"""The node's own parameters (topics, camera, pairing, priors, frames, outputs),
declared once: each is a field with its default, description, range and choices,
in sections named as the parameters are (``topics.image`` is ``topics.image``).

This module imports no ROS package, so the ground tools check a parameter file
against the same declaration the node runs (``deco config show --params``, through
the ``deco.node_parameters`` entry point) without a ROS installation. The
localizer's options are the other half of the node's parameters and are declared in
``deco_core.config``; the two sets of names are disjoint (a test keeps them so).

Optional arrays are ``None`` when unset (the node declares them without a value).
"""

from __future__ import annotations

import difflib
import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import yaml

from deco_core.config import (ConfigError, LocalizerConfig, effective_config, from_dict, nested, option_keys, options,
                              retired_key_message)
from deco_core.lens import LENS_MODELS
from deco_core.options import check_options, option
from deco_core.yaml_input import key_line, read_yaml

NODE_NAME = "deco_node"

ATTITUDE_MODES = ("imu", "gimbal")
ATTITUDE_TYPES = ("imu", "quaternion", "px4")
PX4_TIME_SYNC = ("hardware", "sitl")
GIMBAL_FRAMES = ("optical", "gimbal")
PRIOR_TYPES = ("none", "odometry", "pose", "navsatfix", "px4")
PX4_MSGS_VERSIONS = ("1.16", "1.18")
"""The PX4 releases whose messages the node speaks (deco_ros.px4_release.RELEASES)."""
INITIAL_FRAMES = ("wgs84", "local")
PRIOR_FRAMES = ("unset", "map", "tangent")
POSE_PRIOR_TYPES = ("odometry", "pose")
"""The prior types whose frame prior.frame names (a frame_id cannot: MAVROS stamps its local frame 'map')."""

# Nadir camera on a FLU body: optical z = body -z (down), optical x = body -y (right),
# optical y = body -x (image bottom towards the tail).
NADIR_MOUNT_XYZW = (0.7071067811865476, -0.7071067811865476, 0.0, 0.0)

RUNTIME_PARAMETERS = ("test.displace_track",)
"""Node parameters that may be set while the node runs (every other one is read-only:
the map, the models and the caches are built once from them)."""

ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")
"""Parameters rclpy declares on every node itself."""
ROS_OWN_PREFIXES = ("qos_overrides.",)
"""... and the ones QoSOverridingOptions declares per topic."""

RENAMED: dict[str, str] = {}
"""Old node parameter name -> its new name: an old name is refused with the new one."""
REMOVED: dict[str, str] = {
    "prior.accept_no_fix": "MAVROS's global_position/global carries the GPS receiver's status and covariance, not "
                           "the EKF's; without GNSS use prior.type odometry on /mavros/local_position/odom with "
                           "prior.frame tangent",
}
"""Node parameters that no longer exist -> why."""


class _Checked:
    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class TopicsParameters(_Checked):
    image: str = option("/camera/image_raw", "camera image (sensor_msgs/Image, or CompressedImage with "
                                             "image.compressed)")
    camera_info: str = option("/camera/camera_info", "sensor_msgs/CameraInfo (unless camera.use_camera_info is "
                                                     "false)")
    attitude: str = option("/imu/data", "orientation against true north (see attitude.type): the body FLU in ENU "
                                        "(REP-145), or in gimbal mode the gimbal's own (attitude.gimbal_frame)")
    prior: str = option("/estimator/odom", "optional position prior from an estimator (see prior.type)")


@dataclass(frozen=True)
class ImageParameters(_Checked):
    compressed: bool = option(False, "subscribe sensor_msgs/CompressedImage instead of Image")
    mono16_max: float = option(65535.0, "mono16 value mapped to 255 when scaling to 8 bit", range=(1.0, 65535.0))
    max_pixels: int = option(40_000_000, "images with more pixels are refused before they are decoded or buffered "
                                         "(and any image whose size differs from CameraInfo's)",
                             range=(1, 1_000_000_000))


@dataclass(frozen=True)
class MapFilesParameters(_Checked):
    ortho: str = option("", "orthophoto GeoTIFF (required)")
    dsm: str = option("", "DSM GeoTIFF (required)")
    origin: tuple[float, ...] | None = option(None, "local map frame origin [E0, N0, h0] in the map CRS; unset: the "
                                                    "orthophoto centre at height 0")


@dataclass(frozen=True)
class CameraParameters(_Checked):
    use_camera_info: bool = option(True, "intrinsics from the camera_info topic; false: from camera.intrinsics")
    intrinsics: tuple[float, ...] | None = option(None, "[fx, fy, cx, cy] in pixels (camera.use_camera_info "
                                                        "false)")
    width: int = option(0, "image width for camera.intrinsics", range=(0, 100000))
    height: int = option(0, "image height for camera.intrinsics", range=(0, 100000))
    distortion: tuple[float, ...] | None = option(None, "distortion coefficients for camera.intrinsics, in the "
                                                        "order of camera.distortion_model")
    distortion_model: str = option("plumb_bob", "lens model of camera.distortion: plumb_bob (k1 k2 p1 p2 [k3]), "
                                                "rational_polynomial (k1 k2 p1 p2 k3 k4 k5 k6) or equidistant "
                                                "(fisheye k1..k4)", choices=LENS_MODELS)
    rectified: bool = option(False, "the image stream is rectified (image_proc's image_rect): the camera matrix is "
                                    "CameraInfo's P and no distortion is applied")


@dataclass(frozen=True)
class CameraMountParameters(_Checked):
    rotation: tuple[float, ...] = option(NADIR_MOUNT_XYZW, "body -> camera_optical rotation as quaternion "
                                                           "[x, y, z, w] (tf2 is not available: the mount is a "
                                                           "parameter); default: nadir")
    translation: tuple[float, ...] = option((0.0, 0.0, 0.0), "camera_optical origin in the body frame, metres")


@dataclass(frozen=True)
class AttitudeParameters(_Checked):
    type: str = option("imu", "message type of topics.attitude: imu (sensor_msgs/Imu), quaternion "
                              "(geometry_msgs/QuaternionStamped) or px4 (px4_msgs/VehicleAttitude v1.16: FRD body "
                              "in NED, w first, timestamp_sample in microseconds of the time base "
                              "px4.time_sync names)", choices=ATTITUDE_TYPES)
    mode: str = option("imu", "imu: topics.attitude is the body IMU, composed with the mount; gimbal: it is the "
                              "camera's own orientation", choices=ATTITUDE_MODES)
    gimbal_frame: str = option("optical", "gimbal mode: the frame whose orientation topics.attitude carries: "
                                          "optical (z along the optical axis, x right, y down) or gimbal (x along "
                                          "the optical axis, y left, z up: REP-103 camera_link, what gimbal drivers "
                                          "publish)", choices=GIMBAL_FRAMES)


@dataclass(frozen=True)
class PairingParameters(_Checked):
    max_age_s: float = option(0.05, "largest |IMU stamp - image stamp| accepted", range=(0.001, 5.0))
    timeout_s: float = option(0.5, "how long an image waits for an IMU sample after its stamp", range=(0.0, 10.0))
    jump_reset_s: float = option(1.0, "an IMU or prior stamp this far behind the newest is a clock jump (looped "
                                      "bag, sim-time reset): the buffers are reset and pairing goes on",
                                 range=(0.01, 3600.0))
    max_future_s: float = option(10.0, "IMU and prior stamps this far ahead of the node's clock are discarded",
                                 range=(0.01, 86400.0))


@dataclass(frozen=True)
class PriorParameters(_Checked):
    type: str = option("odometry", "message type of topics.prior: none | odometry | pose "
                                   "(PoseWithCovarianceStamped) | navsatfix | px4 (px4_msgs/VehicleGlobalPosition, "
                                   "e.g. /fmu/out/vehicle_global_position)", choices=PRIOR_TYPES)
    max_age_s: float = option(2.0, "an estimator prior older than this (vs the image stamp) is not used",
                              range=(0.0, 3600.0))
    default_sigma_m: float = option(10.0, "prior sigma when the prior message has no covariance",
                                    range=(0.1, 1000.0))
    last_fix_sigma_m: float = option(10.0, "sigma of the last accepted fix used as prior", range=(0.1, 1000.0))
    last_fix_max_age_s: float = option(30.0, "the last fix is not used as prior after this long",
                                       range=(0.0, 3600.0))
    initial_position: tuple[float, ...] | None = option(None, "first prior before any fix: [lat, lon, h_ellipsoid] "
                                                              "(prior.initial_frame wgs84) or [x, y, z] local")
    initial_frame: str = option("wgs84", "frame of prior.initial_position: wgs84 | local", choices=INITIAL_FRAMES)
    initial_sigma_m: float = option(50.0, "sigma of the initial position", range=(0.1, 10000.0))
    frame: str = option("unset", "frame of odometry / pose priors, required for those types: map (frames.map, the "
                                 "map grid) or tangent (true-north ENU at prior.frame_origin: MAVROS "
                                 "local_position/odom, whose frame_id is also 'map')", choices=PRIOR_FRAMES)
    frame_id: str = option("", "frame_id an odometry / pose prior must have; empty: frames.map. A prior in another "
                               "frame is refused with the reason in ~/status and /diagnostics")
    frame_origin: tuple[float, ...] | None = option(None, "[lat, lon, h_ellipsoid] of the tangent frame of "
                                                          "prior.frame tangent: the autopilot's EKF origin (what "
                                                          "MAVROS set_gp_origin was given); priors are converted "
                                                          "to the map frame")


@dataclass(frozen=True)
class FramesParameters(_Checked):
    map: str = option("map", "frame id of poses and fixes (REP-105)")
    body: str = option("base_link", "child frame of the published pose (imu mode)")
    camera: str = option("camera_optical", "child frame of the published pose in gimbal mode with "
                                           "attitude.gimbal_frame optical, and of debug images")
    gimbal: str = option("gimbal_link", "child frame of the published pose in gimbal mode with "
                                        "attitude.gimbal_frame gimbal")
    fix: str = option("", "frame_id of ~/fix (navsat_transform looks the antenna offset up from it); empty: the "
                          "frame whose pose is published")
    local: str = option("local_enu", "frame_id of ~/local/pose_cov")


@dataclass(frozen=True)
class Px4Parameters(_Checked):
    msgs_version: str = option("1.16", "the PX4 release of the flight controller, whose px4_msgs layouts the node "
                                       "checks and speaks: 1.16 (the aux global position is a VehicleGlobalPosition) "
                                       "or 1.18 (an AuxGlobalPosition with source vision)", choices=PX4_MSGS_VERSIONS)
    publish_global_position: bool = option(False, "publish each fix as PX4's aux global position on "
                                                  "px4.global_position_topic (EKF2_AGP_* in 1.16, EKF2_AGP0_* in "
                                                  "1.18)")
    global_position_topic: str = option("", "topic of px4.publish_global_position; empty: the one the uXRCE-DDS "
                                            "client of px4.msgs_version subscribes (/fmu/in/aux_global_position, "
                                            "with 1.18 /fmu/in/aux_global_position_v1)")
    global_position_id: int = option(1, "AuxGlobalPosition id with px4.msgs_version 1.18: EKF2 gives each id a "
                                        "slot of EKF2_AGPn_* parameters (a new id takes the first slot whose "
                                        "EKF2_AGPn_ID is 0 and is written there)", range=(1, 255))
    publish_odometry: bool = option(False, "publish each fix as px4_msgs/VehicleOdometry (NED position and FRD "
                                           "attitude in the tangent frame at local.origin, variances) on "
                                           "px4.odometry_topic (EKF2 external vision)")
    odometry_topic: str = option("/fmu/in/vehicle_visual_odometry", "topic of px4.publish_odometry")
    time_sync: str = option("hardware", "time base of PX4's timestamps: hardware (UXRCE_DDS_SYNCT = 1, PX4's "
                                        "default: the uXRCE-DDS agent shifts them into this computer's clock) or "
                                        "sitl (UXRCE_DDS_SYNCT = 0 with use_sim_time and the simulator's /clock: "
                                        "they are sim-time microseconds); logged at start-up",
                            choices=PX4_TIME_SYNC)


@dataclass(frozen=True)
class LocalOutputParameters(_Checked):
    origin: tuple[float, ...] | None = option(None, "[lat, lon, h_ellipsoid] of the flight stack's local frame "
                                                    "(the EKF origin; true-north ENU, or NED for PX4) for "
                                                    "local.publish and px4.publish_odometry; unset: the map "
                                                    "frame's origin")
    publish: bool = option(False, "publish each fix as ~/local/pose_cov (PoseWithCovarianceStamped) in the "
                                  "true-north ENU frame at local.origin: what MAVROS's vision_pose/pose_cov takes "
                                  "for PX4 and ArduPilot")


@dataclass(frozen=True)
class DebugParameters(_Checked):
    publish_covis: bool = option(False, "publish ~/debug/covis (co-visibility heatmap, kept keypoints green, "
                                        "dropped ones red)")


@dataclass(frozen=True)
class DiagnosticsParameters(_Checked):
    period_s: float = option(1.0, "period of /diagnostics", range=(0.1, 60.0))
    min_success_rate: float = option(0.5, "success rate below this: WARN", range=(0.0, 1.0))
    max_latency_ms: float = option(1000.0, "median latency (image stamp to publish) above this: WARN; 1000 ms is "
                                           "the most PX4's AuxGlobalPosition fusion accepts", range=(1.0, 600000.0))


@dataclass(frozen=True)
class PrefetchParameters(_Checked):
    enabled: bool = option(True, "between frames, detect the reference tiles the next frame is expected to need "
                                 "(no effect where map.features covers them)")


@dataclass(frozen=True)
class HookParameters(_Checked):
    displace_track: tuple[float, ...] | None = option(None, "test-only hook, never set in flight (deco replay "
                                                            "--fault wrong-prediction sets it while the node runs): "
                                                            "[east, north, up, yaw_deg] moves the tracker's "
                                                            "prediction by that many metres and turns it by yaw_deg, "
                                                            "once, before the next frame localized")

    def __post_init__(self) -> None:
        super().__post_init__()
        v = self.displace_track
        if v is not None and (len(v) != 4 or not all(math.isfinite(x) for x in v)):
            raise ConfigError(f"test.displace_track must be 4 finite numbers [east, north, up, yaw_deg], got {list(v)}")


@dataclass(frozen=True)
class NodeParameters(_Checked):
    """Every parameter of deco_node that is not a localizer option."""

    config_file: str = option("", "optional deco localizer YAML (config/deco.yaml format); localizer parameters "
                                  "the user sets override it")
    topics: TopicsParameters = field(default_factory=TopicsParameters)
    image: ImageParameters = field(default_factory=ImageParameters)
    map: MapFilesParameters = field(default_factory=MapFilesParameters)
    camera: CameraParameters = field(default_factory=CameraParameters)
    camera_mount: CameraMountParameters = field(default_factory=CameraMountParameters)
    attitude: AttitudeParameters = field(default_factory=AttitudeParameters)
    pairing: PairingParameters = field(default_factory=PairingParameters)
    prior: PriorParameters = field(default_factory=PriorParameters)
    frames: FramesParameters = field(default_factory=FramesParameters)
    px4: Px4Parameters = field(default_factory=Px4Parameters)
    local: LocalOutputParameters = field(default_factory=LocalOutputParameters)
    debug: DebugParameters = field(default_factory=DebugParameters)
    diagnostics: DiagnosticsParameters = field(default_factory=DiagnosticsParameters)
    prefetch: PrefetchParameters = field(default_factory=PrefetchParameters)
    test: HookParameters = field(default_factory=HookParameters)


@functools.cache
def parameter_names() -> frozenset[str]:
    """The dotted names of the node's own parameters."""
    return frozenset(o.key for o in options(NodeParameters))


def is_ros_own(name: str) -> bool:
    return name in ROS_OWN_PARAMETERS or name.startswith(ROS_OWN_PREFIXES)


def node_parameters(values: dict[str, object]) -> NodeParameters:
    """The typed node parameters of dotted ``values`` (any subset; the rest default);
    raises ConfigError naming the parameter and the value."""
    unknown = sorted(k for k in values if k not in parameter_names())
    if unknown:
        raise ConfigError(f"unknown node parameter(s) {unknown}")
    return from_dict(nested(values), NodeParameters, renamed=RENAMED)


def unknown_parameter_message(names: Iterable[str]) -> str | None:
    """One line naming the parameters deco_node does not have (typos get the nearest
    name, old names the new one), None when it has them all."""
    known = parameter_names() | option_keys()
    lines = []
    for name in sorted(set(names)):
        if name in known or is_ros_own(name):
            continue
        retired = retired_key_message(name) or retired_key_message(name, RENAMED) or \
            (f"{name} was removed: {REMOVED[name]}" if name in REMOVED else None)
        if retired:
            lines.append(retired)
            continue
        near = difflib.get_close_matches(name, known, n=1, cutoff=0.8)
        lines.append(f"unknown parameter {name}" + (f" (did you mean {near[0]}?)" if near else ""))
    return "; ".join(lines) or None


def read_parameter_file(path: str | Path, node: str | None = None) -> dict[str, object]:
    """The ``ros__parameters`` that a parameter file gives the node ``node`` (fully
    qualified; default /deco_node): every entry whose name matches it as rcl matches
    (``/**``, ``deco_node``, ``/ns/*``), later entries over earlier ones, nested
    sections flattened to dotted names as rclpy flattens them. A file with no entry
    for the node is an error: the node would ignore it."""
    node = node or f"/{NODE_NAME}"
    entries = parameter_file_entries(path)
    matching = [name for name in entries if entry_matches(name, node)]
    if not matching:
        raise ConfigError(no_entry_message(path, entries, node))
    out: dict[str, object] = {}
    for name in matching:
        out.update(_flattened(entries[name]))
    return out


def parameter_file_entries(path: str | Path) -> dict[str, dict]:
    """Node name (as written, namespaces joined by /) -> its ``ros__parameters``, of the
    ROS 2 parameter file ``path``; ConfigError names the file and what is wrong."""
    data = read_yaml(path, "parameter file", ConfigError)
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{path}: parameter file must map node names to ros__parameters, got "
                          f"{type(data).__name__} {str(data)[:60]!r}")
    entries: dict[str, dict] = {}

    def walk(mapping: dict, keys: tuple[str, ...]) -> None:
        for key, value in mapping.items():
            name = "/".join(keys + (str(key),))
            line = key_line(path, keys + (str(key),))
            where = f"{path}:{line}" if line else str(path)
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: {name}: a node entry must be a mapping with ros__parameters, got "
                                  f"{type(value).__name__} {str(value)[:60]!r}")
            if "ros__parameters" in value:
                if not isinstance(value["ros__parameters"], dict):
                    raise ConfigError(f"{where}: {name}.ros__parameters must be a mapping of parameters")
                entries[name] = value["ros__parameters"]
                for key_, v in _flattened(entries[name]).items():
                    problem = _rcl_value_problem(v)
                    if problem:
                        raise ConfigError(f"{_where(path, key_)}: {key_}: {problem}", key_)
            else:
                walk(value, keys + (str(key),))

    walk(data, ())
    return entries


def _rcl_value_problem(value: object) -> str | None:
    """Why rcl's parameter file parser refuses ``value`` (a traceback in rclpy.init)."""
    if not isinstance(value, list):
        return None
    kinds = {type(v).__name__ for v in value}
    if kinds & {"list", "dict"}:
        return f"an array of arrays or mappings is not a ROS parameter: {str(value)[:60]}"
    if len(kinds) > 1:
        return (f"an array's items must share one type (write 1.0, not 1, among numbers), got "
                f"{', '.join(sorted(kinds))}: {str(value)[:60]}")
    return None


def entry_matches(entry: str, node: str) -> bool:
    """rcl's rule for a parameter file's node name against the node's fully qualified
    name: a leading / is implied, ``*`` matches within one name token, ``**`` any
    number of tokens."""
    tokens = [t for t in entry.strip("/").split("/") if t]
    pattern = ""
    for token in tokens:
        pattern += "(/[^/]+)*" if token == "**" else "/" + re.escape(token).replace(r"\*", "[^/]*")
    return re.fullmatch(pattern, node) is not None


def no_entry_message(path: str | Path, entries: Iterable[str], node: str) -> str:
    return (f"{path}: parameter file has no entry for {node} (it has {', '.join(sorted(entries))}): the node "
            f"ignores its parameters; name the entry {node.rsplit('/', 1)[-1]} or /**")


def _flattened(mapping: dict, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flattened(value, name + "."))
        else:
            out[name] = value
    return out


def prior_frame_problem(p: NodeParameters) -> str | None:
    """Why the prior's frame parameters cannot be used together, None when they can. The
    frame of an odometry / pose prior is said, never guessed: MAVROS stamps its local
    ENU frame 'map', like frames.map."""
    prior = p.prior
    if prior.type not in POSE_PRIOR_TYPES:
        return None
    if prior.frame == "unset":
        return (f"prior.type {prior.type} needs prior.frame: map (the prior is in frames.map, the map grid) or "
                "tangent (true-north ENU at prior.frame_origin, e.g. MAVROS local_position/odom)")
    if prior.frame == "tangent" and prior.frame_origin is None:
        return "prior.frame tangent needs prior.frame_origin [lat, lon, h_ellipsoid] (the EKF origin)"
    if prior.frame == "map" and prior.frame_origin is not None:
        return "prior.frame map with prior.frame_origin set is ambiguous: set prior.frame tangent, or unset prior.frame_origin"
    return None


def check_parameter_file(path: str | Path) -> tuple[NodeParameters, LocalizerConfig, dict[str, object]]:
    """What deco_node would run with from the parameter file ``path``: its node
    parameters, the localizer configuration (defaults < its config_file < the options
    it sets) and the options it sets; ConfigError names the file, the line and the
    parameter."""
    params = read_parameter_file(path)
    message = unknown_parameter_message(params)
    if message:
        first = sorted(k for k in params if k not in parameter_names() | option_keys() and not is_ros_own(k))[0]
        raise ConfigError(f"{_where(path, first)}: {message}", first)
    own = {k: v for k, v in params.items() if k in parameter_names()}
    localizer = {k: v for k, v in params.items() if k in option_keys()}
    try:
        node = node_parameters(own)
        config = effective_config(node.config_file or None, localizer)
    except ConfigError as exc:
        # the parameter the file sets, else its config_file (whose own errors name that file)
        key = exc.key if exc.key in params or "config_file" not in params else "config_file"
        raise ConfigError(f"{_where(path, key)}: {exc}", exc.key) from None
    problem = prior_frame_problem(node)
    if problem:
        raise ConfigError(f"{_where(path, 'prior.frame' if 'prior.frame' in params else 'prior.type')}: {problem}")
    return node, config, localizer


def _where(path: str | Path, key: str | None) -> str:
    """``path:line`` of the parameter ``key`` (nested sections or a dotted name) in a
    parameter file, ``path`` when it is not written there."""
    if key is None:
        return str(path)
    try:
        root = yaml.compose(Path(path).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError):
        return str(path)

    def find(node, rest: str) -> int | None:
        if not isinstance(node, yaml.MappingNode):
            return None
        for k, v in node.value:
            name = str(k.value)
            if name == rest:
                return k.start_mark.line + 1
            # a section of the dotted name, or a node name / ros__parameters above it
            found = (find(v, rest[len(name) + 1:]) if rest.startswith(name + ".") else None) or find(v, rest)
            if found:
                return found
        return None

    line = find(root, key)
    return f"{path}:{line}" if line else str(path)
