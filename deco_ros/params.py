"""The node's parameters declared to rclpy: the node's own (deco_ros.node_parameters)
and one per localizer option (deco_core.config), each with its description and
range, read back into typed objects.

Precedence: built-in defaults < ``config_file`` < parameters the user set. The
localizer parameters are declared with the ``config_file`` value as their default, so
one the user left alone reports, and runs with, what the file says.

Every parameter but the test-only hook (``RUNTIME_PARAMETERS``) is read-only: the map,
the models and the reference cache are built once at start-up from them. Out-of-range values are rejected by rclpy with the range
in the reason; a name the node does not know (a typo, an old name), a value rclpy
cannot check (choices, array lengths) raise ParameterError naming the parameter.
"""

from __future__ import annotations

import re
import typing
from dataclasses import dataclass

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from deco_core.attitude import R_GIMBAL_OPTICAL
from deco_core.lens import CameraInput
from deco_core.config import ConfigError, LocalizerConfig, Option, from_dict, load_config, nested, options
from deco_ros.convert import ConversionError, camera_from_parameters, mount_rotation
from deco_ros.node_parameters import (NODE_NAME, POSE_PRIOR_TYPES, RUNTIME_PARAMETERS, NodeParameters, entry_matches,
                                     no_entry_message, node_parameters, parameter_file_entries, prior_frame_problem,
                                     unknown_parameter_message)
from deco_ros.px4_release import RELEASES


class ParameterError(ValueError):
    """A parameter value the node cannot run with."""


def _descriptor(o: Option) -> ParameterDescriptor:
    d = ParameterDescriptor(name=o.key, description=o.meta.help, read_only=o.key not in RUNTIME_PARAMETERS)
    if o.meta.choices:
        d.additional_constraints = "one of: " + ", ".join(c or '""' for c in o.meta.choices)
    if o.meta.range is not None:
        lo, hi = o.meta.range
        if o.type is int:
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        elif o.type is float:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        else:
            raise TypeError(f"range on non-numeric parameter {o.key}")
    return d


def _declared(node: Node, o: Option) -> object:
    """Declare one option; an optional array without a value is declared by type."""
    if o.default is None:
        (inner,) = set(typing.get_args(o.type)) - {type(None)}
        if typing.get_origin(inner) is not tuple:
            raise TypeError(f"optional parameter {o.key} must be an array")
        value = node.declare_parameter(o.key, Parameter.Type.DOUBLE_ARRAY, _descriptor(o)).value
    else:
        default = list(o.default) if isinstance(o.default, tuple) else o.default
        value = node.declare_parameter(o.key, default, _descriptor(o)).value
    return None if value is None else (value if isinstance(value, (str, bool, int, float)) else list(value))


def declare(node: Node) -> tuple[NodeParameters, dict[str, object]]:
    """Declare every parameter: the node's own, read into NodeParameters, and the
    localizer's, returned as dotted key -> value. rclpy raises
    InvalidParameterValueException on an out-of-range override."""
    message = unknown_parameter_message(node._parameter_overrides)
    if message:
        raise ParameterError(message)
    own = {o.key: _declared(node, o) for o in options(NodeParameters)}
    try:
        parameters = node_parameters(own)
    except ConfigError as exc:
        raise ParameterError(str(exc)) from None
    try:
        from_file = load_config(parameters.config_file or None)
    except ConfigError as exc:
        raise ParameterError(f"config_file: {exc}") from None
    localizer = {o.key: _declared(node, o) for o in options(instance=from_file)}
    return parameters, localizer


_REMAP = re.compile(rf"(?:{NODE_NAME}:)?(?P<what>__node|__name|__ns):=(?P<value>.+)")


def check_parameter_files(argv: list[str]) -> list[str]:
    """Before rclpy parses them (its error is a traceback): every ``--params-file`` of
    ``argv`` must be a readable parameter file (ParameterError naming the file and the
    line); returns a warning for each file with no entry for this node, which rclpy
    would silently ignore."""
    files, name, namespace, ros = [], NODE_NAME, "", False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            ros = True
        elif arg == "--":
            ros = False
        elif ros and i + 1 < len(argv) and arg == "--params-file":
            files.append(argv[i + 1])
        elif ros and i + 1 < len(argv) and arg in ("-r", "--remap"):
            m = _REMAP.fullmatch(argv[i + 1])
            if m and m["what"] == "__ns":
                namespace = m["value"].rstrip("/")
            elif m:
                name = m["value"]
    node = f"{namespace if namespace.startswith('/') or not namespace else '/' + namespace}/{name}"
    warnings = []
    for path in files:
        try:
            entries = parameter_file_entries(path)
        except ConfigError as exc:
            raise ParameterError(str(exc)) from None
        if not any(entry_matches(entry, node) for entry in entries):
            warnings.append(no_entry_message(path, entries, node))
    return warnings


_TYPE_ERROR = re.compile(r"parameter '(?P<name>[^']+)' to '(?P<value>.*)' of type '(?P<got>\w+)', expecting type '(?:Type\.)?(?P<want>\w+)'")


def type_error_message(exc: InvalidParameterTypeException) -> str:
    """One line for a parameter of the wrong type, with the fix for the usual slip
    (YAML reads [0, 0, 0] as integers, and ROS 2 does not convert them to doubles)."""
    m = _TYPE_ERROR.search(str(exc))
    if m is None:
        return f"a parameter has the wrong type: {exc}"
    hint = " (YAML reads 0 as an integer: write 0.0)" if m["got"].startswith("INTEGER") and \
        m["want"].startswith("DOUBLE") else ""
    if m["got"] in ("DOUBLE", "INTEGER") and m["want"] == "STRING":
        hint = f" (YAML reads {m['value']} as a number: quote it, \"{m['value']}\")"
    return f"parameter {m['name']} is {m['got']} {m['value']}, expected {m['want']}{hint}"


@dataclass(frozen=True)
class NodeSettings:
    """What the node derives from its parameters at start-up (checked once)."""

    parameters: NodeParameters
    camera: CameraInput | None
    """From parameters when camera.use_camera_info is false, else None (from CameraInfo)."""
    gimbal: bool
    R_bc: np.ndarray
    """Camera optical -> the frame of the attitude input: the body (the mount), in gimbal
    mode the gimbal frame or the optical frame itself."""
    t_bc: np.ndarray
    child_frame: str
    """The frame whose pose is published (the frame of the attitude input)."""
    fix_frame: str
    prior_frame_id: str
    origin: tuple[float, float, float] | None
    initial_position: tuple[float, float, float] | None
    prior_frame_origin: tuple[float, float, float] | None
    local_origin: tuple[float, float, float] | None
    px4_global_position_topic: str | None
    px4_odometry_topic: str | None


def _triple(name: str, v: tuple[float, ...] | None) -> tuple[float, float, float] | None:
    if v is None:
        return None
    if len(v) != 3 or not all(np.isfinite(v)):
        raise ParameterError(f"parameter {name} must be 3 finite numbers, got {list(v)}")
    return tuple(float(x) for x in v)


def _wgs84_triple(name: str, v: tuple[float, ...] | None) -> tuple[float, float, float] | None:
    v = _triple(name, v)
    if v is not None and not (-90.0 < v[0] < 90.0 and -180.0 <= v[1] <= 180.0):
        raise ParameterError(f"parameter {name} must be [lat, lon, h_ellipsoid] in degrees and metres, got {list(v)}")
    return v


def _prior_frame_origin(p: NodeParameters) -> tuple[float, float, float] | None:
    """The tangent frame's origin of an odometry / pose prior (None: the map frame)."""
    problem = prior_frame_problem(p)
    if problem:
        raise ParameterError(problem)
    if p.prior.type not in POSE_PRIOR_TYPES:
        return None
    return _wgs84_triple("prior.frame_origin", p.prior.frame_origin)


def settings(p: NodeParameters) -> NodeSettings:
    for name, path in (("map.ortho", p.map.ortho), ("map.dsm", p.map.dsm)):
        if not path:
            raise ParameterError(f"parameter {name} is required (path of a GeoTIFF)")
    gimbal = p.attitude.mode == "gimbal"
    if gimbal and p.attitude.type == "px4":
        raise ParameterError("attitude.type px4 (VehicleAttitude, the vehicle body) needs attitude.mode imu")
    gimbal_frame = p.attitude.gimbal_frame == "gimbal"
    try:
        # The mount is checked in gimbal mode too: a bad value is an error wherever it is unused.
        mount = mount_rotation(list(p.camera_mount.rotation))
        R_bc = (R_GIMBAL_OPTICAL if gimbal_frame else np.eye(3)) if gimbal else mount
        camera = None
        if not p.camera.use_camera_info:
            if p.camera.intrinsics is None:
                raise ParameterError("camera.use_camera_info is false: camera.intrinsics [fx, fy, cx, cy] is required")
            camera = camera_from_parameters(list(p.camera.intrinsics), p.camera.width, p.camera.height,
                                            p.camera.distortion_model, list(p.camera.distortion or ()))
    except ConversionError as exc:
        raise ParameterError(str(exc)) from None
    t_bc = np.zeros(3) if gimbal else np.asarray(_triple("camera_mount.translation", p.camera_mount.translation),
                                                 float)
    f = p.frames
    child = (f.gimbal if gimbal_frame else f.camera) if gimbal else f.body
    return NodeSettings(
        parameters=p, camera=camera, gimbal=gimbal, R_bc=R_bc, t_bc=t_bc, child_frame=child,
        fix_frame=f.fix or child, prior_frame_id=p.prior.frame_id or f.map,
        origin=_triple("map.origin", p.map.origin),
        initial_position=_triple("prior.initial_position", p.prior.initial_position),
        prior_frame_origin=_prior_frame_origin(p),
        local_origin=_wgs84_triple("local.origin", p.local.origin),
        px4_global_position_topic=(p.px4.global_position_topic or RELEASES[p.px4.msgs_version].aux_topic)
        if p.px4.publish_global_position else None,
        px4_odometry_topic=p.px4.odometry_topic if p.px4.publish_odometry else None,
    )


def localizer_config(values: dict) -> LocalizerConfig:
    """The localizer configuration of the declared values (each already the user's
    parameter, else the config_file's value, else the default); raises ConfigError."""
    config = from_dict(nested({o.key: values[o.key] for o in options()}))
    if config.depth.source == "oracle":
        raise ConfigError("depth.source 'oracle' reads ground-truth depth, which only benchmark scenes carry; "
                          "use onnx or dsm_render in the node")
    return config
