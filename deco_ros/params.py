"""The node's parameters: declared with descriptions and ranges, read into one typed
settings object, and the localizer configuration built from them.

Two kinds: the node's own (topics, camera, pairing, priors, frames; SPECS below) and
one parameter per localizer option, generated from the schema in deco_core.config.
Precedence: built-in defaults < ``config_file`` < parameters the user set. The
localizer parameters are declared with the ``config_file`` value as their default, so
one the user left alone reports, and runs with, what the file says.

Every parameter is read-only: the map, the models and the reference cache are built
once at start-up from them. Out-of-range values are rejected by rclpy with the range
in the reason; values that rclpy cannot range-check (choices, array lengths) are
checked here and raise ParameterError naming the parameter and the value.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from deco_core.attitude import R_GIMBAL_OPTICAL
from deco_core.lens import LENS_MODELS, CameraInput
from deco_core.config import ConfigError, LocalizerConfig, Option, from_dict, load_config, nested, options
from deco_ros.convert import ConversionError, camera_from_parameters, mount_rotation


class ParameterError(ValueError):
    """A parameter value the node cannot run with."""


ATTITUDE_MODES = ("imu", "gimbal")
ATTITUDE_TYPES = ("imu", "quaternion", "px4")
GIMBAL_FRAMES = ("optical", "gimbal")
PRIOR_TYPES = ("none", "odometry", "pose", "navsatfix", "px4")
INITIAL_FRAMES = ("wgs84", "local")

# Nadir camera on a FLU body: optical z = body -z (down), optical x = body -y (right),
# optical y = body -x (image bottom towards the tail).
NADIR_MOUNT_XYZW = [0.7071067811865476, -0.7071067811865476, 0.0, 0.0]


@dataclass(frozen=True)
class Spec:
    default: object
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None


SPECS: dict[str, Spec] = {
    # topics
    "topics.image": Spec("/camera/image_raw", "camera image (sensor_msgs/Image, or CompressedImage with "
                         "image.compressed)"),
    "topics.camera_info": Spec("/camera/camera_info", "sensor_msgs/CameraInfo (unless camera.use_camera_info is false)"),
    "topics.attitude": Spec("/imu/data", "orientation against true north (see attitude.type): the body FLU in "
                            "ENU (REP-145), or in gimbal mode the gimbal's own (attitude.gimbal_frame)"),
    "attitude.type": Spec("imu", "message type of topics.attitude: imu (sensor_msgs/Imu), quaternion "
                          "(geometry_msgs/QuaternionStamped) or px4 (px4_msgs/VehicleAttitude v1.16: FRD body in "
                          "NED, w first, timestamp_sample in microseconds of the clock uXRCE-DDS synchronises to "
                          "this computer's)", choices=ATTITUDE_TYPES),
    "attitude.gimbal_frame": Spec("optical", "gimbal mode: the frame whose orientation topics.attitude carries: "
                                  "optical (z along the optical axis, x right, y down) or gimbal (x along the optical "
                                  "axis, y left, z up: REP-103 camera_link, what gimbal drivers publish)",
                                  choices=GIMBAL_FRAMES),
    "topics.prior": Spec("/estimator/odom", "optional position prior from an estimator (see prior.type)"),
    "image.compressed": Spec(False, "subscribe sensor_msgs/CompressedImage instead of Image"),
    "image.mono16_max": Spec(65535.0, "mono16 value mapped to 255 when scaling to 8 bit", (1.0, 65535.0)),
    "image.max_pixels": Spec(40_000_000, "images with more pixels are refused before they are decoded or buffered "
                             "(and any image whose size differs from CameraInfo's)", (1, 1_000_000_000)),
    # map
    "map.ortho": Spec("", "orthophoto GeoTIFF (required)"),
    "map.dsm": Spec("", "DSM GeoTIFF (required)"),
    "map.origin": Spec(Parameter.Type.DOUBLE_ARRAY, "local map frame origin [E0, N0, h0] in the map CRS; "
                       "unset: the orthophoto centre at height 0"),
    # localizer: one parameter per option of deco_core.config (declared in declare())
    "config_file": Spec("", "optional deco localizer YAML (config/deco.yaml format); localizer parameters the "
                        "user sets override it"),
    # camera
    "camera.use_camera_info": Spec(True, "intrinsics from the camera_info topic; false: from camera.intrinsics"),
    "camera.intrinsics": Spec(Parameter.Type.DOUBLE_ARRAY, "[fx, fy, cx, cy] in pixels (camera.use_camera_info false)"),
    "camera.width": Spec(0, "image width for camera.intrinsics", (0, 100000)),
    "camera.height": Spec(0, "image height for camera.intrinsics", (0, 100000)),
    "camera.distortion": Spec(Parameter.Type.DOUBLE_ARRAY, "distortion coefficients for camera.intrinsics, in "
                              "the order of camera.distortion_model"),
    "camera.distortion_model": Spec("plumb_bob", "lens model of camera.distortion: plumb_bob (k1 k2 p1 p2 [k3]), "
                                    "rational_polynomial (k1 k2 p1 p2 k3 k4 k5 k6) or equidistant (fisheye k1..k4)",
                                    choices=LENS_MODELS),
    "camera.rectified": Spec(False, "the image stream is rectified (image_proc's image_rect): the camera matrix is "
                             "CameraInfo's P and no distortion is applied"),
    "camera_mount.rotation": Spec(NADIR_MOUNT_XYZW, "body -> camera_optical rotation as quaternion [x, y, z, w] "
                                  "(tf2 is not available: the mount is a parameter); default: nadir"),
    "camera_mount.translation": Spec([0.0, 0.0, 0.0], "camera_optical origin in the body frame, metres"),
    "attitude.mode": Spec("imu", "imu: topics.attitude is the body IMU, composed with the mount; gimbal: it is "
                          "the camera's own orientation", choices=ATTITUDE_MODES),
    # pairing
    "pairing.max_age_s": Spec(0.05, "largest |IMU stamp - image stamp| accepted", (0.001, 5.0)),
    "pairing.timeout_s": Spec(0.5, "how long an image waits for an IMU sample after its stamp", (0.0, 10.0)),
    "pairing.jump_reset_s": Spec(1.0, "an IMU or prior stamp this far behind the newest is a clock jump (looped bag, "
                                 "sim-time reset): the buffers are reset and pairing goes on", (0.01, 3600.0)),
    "pairing.max_future_s": Spec(10.0, "IMU and prior stamps this far ahead of the node's clock are discarded",
                                 (0.01, 86400.0)),
    # prior
    "prior.type": Spec("odometry", "message type of topics.prior: none | odometry | pose (PoseWithCovarianceStamped) "
                       "| navsatfix | px4 (px4_msgs/VehicleGlobalPosition, e.g. /fmu/out/vehicle_global_position)",
                       choices=PRIOR_TYPES),
    "prior.max_age_s": Spec(2.0, "an estimator prior older than this (vs the image stamp) is not used", (0.0, 3600.0)),
    "prior.default_sigma_m": Spec(10.0, "prior sigma when the prior message has no covariance", (0.1, 1000.0)),
    "prior.last_fix_sigma_m": Spec(10.0, "sigma of the last accepted fix used as prior", (0.1, 1000.0)),
    "prior.last_fix_max_age_s": Spec(30.0, "the last fix is not used as prior after this long", (0.0, 3600.0)),
    "prior.initial_position": Spec(Parameter.Type.DOUBLE_ARRAY, "first prior before any fix: [lat, lon, h_ellipsoid] "
                                   "(prior.initial_frame wgs84) or [x, y, z] local"),
    "prior.initial_frame": Spec("wgs84", "wgs84 | local", choices=INITIAL_FRAMES),
    "prior.accept_no_fix": Spec(False, "accept a NavSatFix prior whose status is NO_FIX when its covariance is known "
                                "and finite: in GNSS-denied flight MAVROS's global_position/global carries the "
                                "autopilot's dead-reckoned estimate with NO_FIX"),
    "prior.frame_id": Spec("", "frame_id an odometry / pose prior must have; empty: frames.map. A prior in another "
                           "frame is refused with the reason in ~/status and /diagnostics"),
    "prior.frame_origin": Spec(Parameter.Type.DOUBLE_ARRAY, "[lat, lon, h_ellipsoid] when odometry / pose priors are "
                               "in a true-north ENU tangent frame at that origin (MAVROS local_position, the "
                               "autopilot's EKF origin) rather than the map frame; they are converted"),
    "prior.initial_sigma_m": Spec(50.0, "sigma of the initial position", (0.1, 10000.0)),
    # frames and outputs
    "frames.map": Spec("map", "frame id of poses and fixes (REP-105)"),
    "frames.body": Spec("base_link", "child frame of the published pose (imu mode)"),
    "frames.camera": Spec("camera_optical", "child frame of the published pose in gimbal mode with "
                          "attitude.gimbal_frame optical, and of debug images"),
    "frames.gimbal": Spec("gimbal_link", "child frame of the published pose in gimbal mode with "
                          "attitude.gimbal_frame gimbal"),
    "frames.fix": Spec("", "frame_id of ~/fix (navsat_transform looks the antenna offset up from it); empty: the "
                       "frame whose pose is published"),
    "px4.publish_global_position": Spec(False, "publish each fix as px4_msgs/VehicleGlobalPosition on "
                                        "px4.global_position_topic (PX4 v1.16 aux global position, EKF2_AGP_*)"),
    "px4.global_position_topic": Spec("/fmu/in/aux_global_position", "topic of px4.publish_global_position"),
    "px4.publish_odometry": Spec(False, "publish each fix as px4_msgs/VehicleOdometry (NED position and FRD "
                                 "attitude in the tangent frame at local.origin, variances) on px4.odometry_topic "
                                 "(EKF2 external vision)"),
    "px4.odometry_topic": Spec("/fmu/in/vehicle_visual_odometry", "topic of px4.publish_odometry"),
    "local.origin": Spec(Parameter.Type.DOUBLE_ARRAY, "[lat, lon, h_ellipsoid] of the flight stack's local frame "
                         "(the EKF origin; true-north ENU, or NED for PX4) for local.publish and "
                         "px4.publish_odometry; unset: the map frame's origin"),
    "local.publish": Spec(False, "publish each fix as ~/local/pose_cov (PoseWithCovarianceStamped) in the true-north "
                          "ENU frame at local.origin: what MAVROS's vision_pose/pose_cov takes for PX4 and ArduPilot"),
    "frames.local": Spec("local_enu", "frame_id of ~/local/pose_cov"),
    "debug.publish_covis": Spec(False, "publish ~/debug/covis (heatmap, kept green / filtered red keypoints)"),
    "diagnostics.period_s": Spec(1.0, "period of /diagnostics", (0.1, 60.0)),
    "diagnostics.min_success_rate": Spec(0.5, "success rate below this: WARN", (0.0, 1.0)),
    "diagnostics.max_latency_ms": Spec(1000.0, "median latency (image stamp to publish) above this: WARN; 1000 ms "
                                       "is the most PX4's AuxGlobalPosition fusion accepts", (1.0, 600000.0)),
    "prefetch.enabled": Spec(True, "between frames, detect the reference tiles the next frame is expected to need "
                             "(no effect where map.features covers them)"),
}


def _descriptor(name: str, description: str, default: object, range: tuple[float, float] | None,
                choices: tuple[str, ...] | None) -> ParameterDescriptor:
    d = ParameterDescriptor(name=name, description=description, read_only=True)
    if choices:
        d.additional_constraints = "one of: " + ", ".join(c or '""' for c in choices)
    if range is not None:
        lo, hi = range
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"range on non-numeric parameter {name}")
        if isinstance(default, int):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def _ros_value(value: object) -> object:
    return list(value) if isinstance(value, tuple) else value


def declare(node: Node) -> dict[str, object]:
    """Declare every parameter; rclpy raises InvalidParameterValueException on an
    out-of-range override. Returns name -> value (None for unset optional arrays)."""
    values = {}
    for name, spec in SPECS.items():
        descriptor = _descriptor(name, spec.description, spec.default, spec.range, spec.choices)
        values[name] = node.declare_parameter(name, spec.default, descriptor).value
        if spec.choices and values[name] not in spec.choices:
            raise ParameterError(f"parameter {name} must be one of {list(spec.choices)}, got {values[name]!r}")
    try:
        from_file = load_config(values["config_file"] or None)
    except ConfigError as exc:
        raise ParameterError(f"config_file: {exc}") from None
    for o in options(instance=from_file):
        values[o.key] = node.declare_parameter(o.key, _ros_value(o.default), _option_descriptor(o)).value
    return values


_TYPE_ERROR = re.compile(r"parameter '(?P<name>[^']+)' to '(?P<value>.*)' of type '(?P<got>\w+)', expecting type '(?:Type\.)?(?P<want>\w+)'")


def type_error_message(exc: InvalidParameterTypeException) -> str:
    """One line for a parameter of the wrong type, with the fix for the usual slip
    (YAML reads [0, 0, 0] as integers, and ROS 2 does not convert them to doubles)."""
    m = _TYPE_ERROR.search(str(exc))
    if m is None:
        return f"a parameter has the wrong type: {exc}"
    hint = " (YAML reads 0 as an integer: write 0.0)" if m["got"].startswith("INTEGER") and \
        m["want"].startswith("DOUBLE") else ""
    return f"parameter {m['name']} is {m['got']} {m['value']}, expected {m['want']}{hint}"


def _option_descriptor(o: Option) -> ParameterDescriptor:
    return _descriptor(o.key, o.meta.help, o.default, o.meta.range, o.meta.choices)


@dataclass(frozen=True)
class NodeSettings:
    image_topic: str
    compressed: bool
    mono16_max: float
    max_pixels: int
    camera_info_topic: str
    attitude_topic: str
    attitude_type: str
    prior_topic: str
    prior_type: str
    ortho: str
    dsm: str
    origin: tuple[float, float, float] | None
    use_camera_info: bool
    camera: CameraInput | None
    """From parameters when camera.use_camera_info is false, else None (from CameraInfo)."""
    rectified: bool
    gimbal: bool
    R_bc: np.ndarray
    """Camera optical -> the frame of the attitude input: the body (the mount), in gimbal
    mode the gimbal frame or the optical frame itself."""
    t_bc: np.ndarray
    max_age_s: float
    timeout_s: float
    jump_reset_s: float
    max_future_s: float
    prior_max_age_s: float
    prior_default_sigma_m: float
    last_fix_sigma_m: float
    last_fix_max_age_s: float
    initial_position: tuple[float, ...] | None
    initial_frame: str
    initial_sigma_m: float
    accept_no_fix: bool
    prior_frame_id: str
    prior_frame_origin: tuple[float, float, float] | None
    map_frame: str
    child_frame: str
    """The frame whose pose is published (the frame of the attitude input)."""
    fix_frame: str
    px4_global_position_topic: str | None
    px4_odometry_topic: str | None
    local_origin: tuple[float, float, float] | None
    publish_local: bool
    local_frame: str
    camera_frame: str
    publish_covis: bool
    diagnostics_period_s: float
    min_success_rate: float
    max_latency_ms: float
    prefetch: bool


def _triple(values: dict, name: str) -> tuple[float, float, float] | None:
    v = values[name]
    if v is None:
        return None
    if len(v) != 3 or not all(np.isfinite(v)):
        raise ParameterError(f"parameter {name} must be 3 finite numbers, got {list(v)}")
    return tuple(float(x) for x in v)


def _wgs84_triple(values: dict, name: str) -> tuple[float, float, float] | None:
    v = _triple(values, name)
    if v is not None and not (-90.0 < v[0] < 90.0 and -180.0 <= v[1] <= 180.0):
        raise ParameterError(f"parameter {name} must be [lat, lon, h_ellipsoid] in degrees and metres, got {list(v)}")
    return v


def settings(values: dict) -> NodeSettings:
    for name in ("map.ortho", "map.dsm"):
        if not values[name]:
            raise ParameterError(f"parameter {name} is required (path of a GeoTIFF)")
    gimbal = values["attitude.mode"] == "gimbal"
    if gimbal and values["attitude.type"] == "px4":
        raise ParameterError("attitude.type px4 (VehicleAttitude, the vehicle body) needs attitude.mode imu")
    gimbal_frame = values["attitude.gimbal_frame"] == "gimbal"
    try:
        # The mount is checked in gimbal mode too: a bad value is an error wherever it is unused.
        mount = mount_rotation(values["camera_mount.rotation"])
        R_bc = (R_GIMBAL_OPTICAL if gimbal_frame else np.eye(3)) if gimbal else mount
        camera = None
        if not values["camera.use_camera_info"]:
            if values["camera.intrinsics"] is None:
                raise ParameterError("camera.use_camera_info is false: camera.intrinsics [fx, fy, cx, cy] is required")
            camera = camera_from_parameters(values["camera.intrinsics"], values["camera.width"],
                                            values["camera.height"], values["camera.distortion_model"],
                                            values["camera.distortion"] or [])
    except ConversionError as exc:
        raise ParameterError(str(exc)) from None
    t_bc = np.zeros(3) if gimbal else np.asarray(_triple(values, "camera_mount.translation"), float)
    child = (values["frames.gimbal"] if gimbal_frame else values["frames.camera"]) if gimbal else values["frames.body"]
    return NodeSettings(
        image_topic=values["topics.image"], compressed=values["image.compressed"],
        mono16_max=values["image.mono16_max"], max_pixels=values["image.max_pixels"], camera_info_topic=values["topics.camera_info"],
        attitude_topic=values["topics.attitude"], attitude_type=values["attitude.type"], prior_topic=values["topics.prior"], prior_type=values["prior.type"],
        ortho=values["map.ortho"], dsm=values["map.dsm"], origin=_triple(values, "map.origin"),
        use_camera_info=values["camera.use_camera_info"], camera=camera,
        rectified=values["camera.rectified"], gimbal=gimbal, R_bc=R_bc, t_bc=t_bc,
        max_age_s=values["pairing.max_age_s"], timeout_s=values["pairing.timeout_s"],
        jump_reset_s=values["pairing.jump_reset_s"], max_future_s=values["pairing.max_future_s"],
        prior_max_age_s=values["prior.max_age_s"], prior_default_sigma_m=values["prior.default_sigma_m"],
        last_fix_sigma_m=values["prior.last_fix_sigma_m"], last_fix_max_age_s=values["prior.last_fix_max_age_s"],
        initial_position=_triple(values, "prior.initial_position"), initial_frame=values["prior.initial_frame"],
        initial_sigma_m=values["prior.initial_sigma_m"], accept_no_fix=values["prior.accept_no_fix"],
        prior_frame_id=values["prior.frame_id"] or values["frames.map"],
        prior_frame_origin=_wgs84_triple(values, "prior.frame_origin"), map_frame=values["frames.map"],
        child_frame=child, fix_frame=values["frames.fix"] or child, camera_frame=values["frames.camera"],
        px4_global_position_topic=values["px4.global_position_topic"] if values["px4.publish_global_position"]
        else None,
        px4_odometry_topic=values["px4.odometry_topic"] if values["px4.publish_odometry"] else None,
        local_origin=_wgs84_triple(values, "local.origin"), publish_local=values["local.publish"],
        local_frame=values["frames.local"],
        publish_covis=values["debug.publish_covis"], diagnostics_period_s=values["diagnostics.period_s"],
        min_success_rate=values["diagnostics.min_success_rate"], max_latency_ms=values["diagnostics.max_latency_ms"],
        prefetch=values["prefetch.enabled"],
    )


def localizer_config(values: dict) -> LocalizerConfig:
    """The localizer configuration of the declared values (each already the user's
    parameter, else the config_file's value, else the default); raises ConfigError."""
    config = from_dict(nested({o.key: values[o.key] for o in options()}))
    if config.depth.source == "oracle":
        raise ConfigError("depth.source 'oracle' reads ground-truth depth, which only benchmark scenes carry; "
                          "use onnx or dsm_render in the node")
    return config
