"""`deco_node`: the ROS 2 wrapper around deco_core.Localizer.

Callbacks convert messages (deco_ros.convert), pair images with attitude samples
(deco_ros.pairing) and put complete frames into a latest-frame slot; one worker
thread localizes and publishes (deco_ros.worker). Health goes to /diagnostics
(deco_ros.diagnostics). The map and the models load once in the constructor: any
problem there raises StartupError and `main` exits 2 with the reason; afterwards every
failure is a published status, never an exception. SIGINT or SIGTERM stops the worker
(the frame queued behind the running one is discarded), and the process exits 0; a
second signal during that is ignored. deco_ros.managed_node is the lifecycle variant.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, QuaternionStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, NavSatFix
from std_msgs.msg import Header

from deco_core.assembly import build_localizer
from deco_core.attitude import attitude_from_imu, matrix_to_quaternion, quaternion_to_matrix
from deco_core.lens import CameraInput
from deco_core.tangent import TangentFrame
from deco_core.config import ConfigError, inert_options, inert_summary, tracking_config, tracking_database_name
from deco_core.yaml_input import one_line
from deco_core.localizer import Frame, LocalizationResult, Status
from deco_core.refmap import MapError, ReferenceMap
from deco_core.prefetch import Prefetcher
from deco_core.debug_image import covis_heatmap
from deco_ros import convert, params, px4, px4_release
from deco_ros.convert import ConversionError, PriorPosition
from deco_ros.node_parameters import NODE_NAME, HookParameters, NodeParameters
from deco_ros.diagnostics import DiagnosticsAggregator, DiagnosticsThresholds, diagnostic_array
from deco_ros.pairing import Added, ImageAttitudePairer, Paired, StampedBuffer
from deco_ros.polled_inputs import PolledGroup
from deco_ros.worker import Worker

PRIOR_NONE, PRIOR_ESTIMATOR, PRIOR_LAST_FIX, PRIOR_INITIAL = 0, 1, 2, 3
OUTPUT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
MAX_HELD = 8
"""Frames held while waiting for the first CameraInfo."""
PX4_GRAPH_CHECK_S = 10.0
"""Seconds between two looks at who subscribes the aux global position topic."""
ATTITUDE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
"""Attitude is drained in batches (deco_ros.polled_inputs): 100 samples are 0.4 s at 250 Hz,
eight times the longest time between two drains (the 20 Hz pairing timer)."""


class StartupError(RuntimeError):
    """The node cannot start (parameters, map or models); the text says why."""


@dataclass(frozen=True)
class Job:
    """A paired frame waiting for the worker."""

    stamp_ns: int
    image: np.ndarray
    orientation: np.ndarray
    camera: CameraInput
    queued_s: float
    """When it entered the latest-frame queue (monotonic seconds): the wait the localizer
    is told of (Frame.waited_s)."""


class DecoNodeBase:
    """Everything of deco_node but the class it runs as: declared parameters, what
    loads once (map, models, buffers) and the I/O that runs (subscriptions,
    publishers, timers, the worker), so the plain node does all three at
    construction and the managed one (deco_ros.managed_node) in its transitions."""

    def _declare(self) -> tuple[NodeParameters, dict]:
        try:
            # Missing, the node would die only after the map and the models have loaded.
            importlib.import_module("deco_msgs.msg")
        except ImportError:
            raise StartupError("the interface package deco_msgs is not installed (build msg_defs/deco_msgs: "
                               "`make msgs`, or colcon as docs/integration.md shows)") from None
        try:
            declared = params.declare(self)
        except InvalidParameterTypeException as exc:
            raise StartupError(params.type_error_message(exc)) from None
        except (InvalidParameterValueException, params.ParameterError, ConfigError) as exc:
            raise StartupError(f"{type(exc).__name__}: {exc}") from None
        self._hook_lock = threading.Lock()  # the parameter callbacks write, the worker reads
        self._displace_pending = declared[0].test.displace_track
        self.add_on_set_parameters_callback(self._check_hook)
        self.add_post_set_parameters_callback(self._set_hook)
        self._guard_clock()
        return declared

    def _load(self, declared: tuple[NodeParameters, dict]) -> None:
        """Map, models and buffers; raises StartupError with the reason."""
        self.parameters, values = declared
        p = self.parameters
        try:
            self.settings = params.settings(p)
            self._check_px4_msgs()
            config = params.localizer_config(values)
            s = self.settings
            self.refmap = ReferenceMap(p.map.ortho, p.map.dsm, config.map.memory_budget_mb,
                                       config.map.crs_override or None, config.map.geoid_height_m,
                                       origin=s.origin, vertical_datum=config.map.vertical_datum)
            if p.prior.type == "px4" or s.px4_global_position_topic:
                px4.check_heights(self.refmap)
            if p.attitude.type == "px4":
                self.get_logger().info(px4.time_sync_line(p.px4.time_sync,
                                                          bool(self.get_parameter("use_sim_time").value)))
            self.localizer = build_localizer(config, self.refmap)
            started = time.perf_counter()
            self.localizer.warm_up()
            self.get_logger().info(f"models warmed up in {(time.perf_counter() - started) * 1e3:.0f} ms "
                                   "(the first frame would pay onnxruntime's first runs)")
            self._initial = self._initial_prior()
            self._prior_to_map = self._tangent_to_map(s.prior_frame_origin) if s.prior_frame_origin else None
            self._local_frame = TangentFrame(*(s.local_origin or self.refmap.local_to_wgs84(np.zeros(3))[0]))
        except (InvalidParameterValueException, InvalidParameterTypeException, params.ParameterError, ConfigError, MapError,
                FileNotFoundError, ValueError) as exc:
            raise StartupError(f"{type(exc).__name__}: {exc}") from None
        self.get_logger().info(f"map {p.map.ortho} ({self.refmap.frame.describe()}; grid north is "
                               f"{-self.refmap.north.convergence_deg:+.3f} deg from true north, applied to the "
                               f"attitude input; DSM heights {self.refmap.vertical_datum}, geoid "
                               f"{self.refmap.geoid_height_m:g} m), models {config.models.detector_name} + "
                               f"{config.models.matcher_name}, mode {config.mode}")
        for warning in self.refmap.warnings:
            self.get_logger().warning(warning)
        if not config.map.features:
            self.get_logger().warning(
                "no map feature database (map.features): every reference tile is detected in flight when a frame "
                "first needs it, seconds per tile on a CPU, and the frame waits (a 1 Hz oblique flight without one "
                "made 6 fixes of 40); build one before the flight with `deco map build --flight`")
        elif (tracked := tracking_config(config)) is not config and not tracked.map.features:
            self.get_logger().warning(
                f"the tracked frames' detector {tracked.models.detector_name} has no database (tracking.features, "
                f"or {config.map.features}/{tracking_database_name(tracked.models.detector_name)}): its tiles are "
                "detected in flight")
        elif tracked is config and (planned := tracking_config(config, planned=True)) is not config:
            name = planned.models.detector_name
            self.get_logger().info(
                f"{config.map.features} has no {tracking_database_name(name)}: the tracked frames run "
                f"{config.models.detector_name} on its tiles (`deco map build` writes the {name} tiles, which track "
                "in about two thirds of the time)")
        inert = inert_options(self.localizer.config)  # as configured for the map (a terrain DEM runs depth.*)
        if inert:
            self.get_logger().info(f"{len(inert)} localizer parameter(s) change nothing under this configuration: "
                                   + "; ".join(inert_summary(inert)))
        what = "the gimbal's" if s.gimbal else "the body's (attitude input composed with camera_mount)"
        self.get_logger().info(f"attitude {p.attitude.type} on {p.topics.attitude}: publishing {what} pose as "
                               f"frame {s.child_frame} in {p.frames.map}; ~/fix frame_id {s.fix_frame}")
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._lock = threading.Lock()  # priors and the last fix: callbacks write, the worker reads
        self._priors = StampedBuffer(200, p.pairing.jump_reset_s, p.pairing.max_future_s)
        self._last_fix: PriorPosition | None = None
        self._camera: CameraInput | None = s.camera
        self._calibration: tuple | None = None
        # Frames paired before the first CameraInfo: a driver may publish it just after
        # the image. Held for pairing.timeout_s; touched by executor callbacks only.
        self._held: deque[tuple[float, Paired[np.ndarray]]] = deque()
        self.pairer: ImageAttitudePairer[np.ndarray] = ImageAttitudePairer(
            p.pairing.max_age_s, p.pairing.timeout_s, jump_reset_s=p.pairing.jump_reset_s, max_future_s=p.pairing.max_future_s)
        self.diag = DiagnosticsAggregator(DiagnosticsThresholds(min_success_rate=p.diagnostics.min_success_rate,
                                                                max_latency_ms=p.diagnostics.max_latency_ms),
                                          needs_camera_info=p.camera.use_camera_info)
        self.prefetcher = Prefetcher(self.localizer) if p.prefetch.enabled else None
        self._diag_lock = threading.Lock()
        self._px4_graph_checked = float("-inf")

    def _open_io(self) -> None:
        """Publishers, subscriptions, timers and a new worker."""
        s = self.settings
        p = self.parameters
        from deco_msgs.msg import LocalizationStatus

        # No QoS event handlers on the outputs: each is a waitable the executor visits on
        # every wake-up (200 Hz here), and a subscriber with incompatible QoS reports it
        # on its own side; the inputs keep theirs (an incompatible sensor is logged here).
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        out = dict(qos_profile=OUTPUT_QOS, qos_overriding_options=QoSOverridingOptions.with_default_policies(),
                   event_callbacks=quiet)
        self.pub_pose = self.create_publisher(PoseStamped, "~/pose", **out)
        self.pub_pose_cov = self.create_publisher(PoseWithCovarianceStamped, "~/pose_cov", **out)
        self.pub_odom = self.create_publisher(Odometry, "~/odometry", **out)
        self.pub_local = self.create_publisher(PoseWithCovarianceStamped, "~/local/pose_cov", **out) \
            if p.local.publish else None
        self.pub_fix = self.create_publisher(NavSatFix, "~/fix", **out)
        self.pub_status = self.create_publisher(LocalizationStatus, "~/status", **out)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", OUTPUT_QOS, event_callbacks=quiet)
        self.pub_covis = self.create_publisher(Image, "~/debug/covis", **out) if p.debug.publish_covis else None
        self.pub_px4_global = self.pub_px4_odom = None
        if s.px4_global_position_topic or s.px4_odometry_topic:
            from px4_msgs.msg import VehicleOdometry

            # PX4's own ROS 2 examples publish to /fmu/in with the default profile (reliable,
            # volatile, depth 10), which its best-effort subscribers accept.
            if s.px4_global_position_topic:
                aux_type = px4_release.message_class(px4_release.RELEASES[p.px4.msgs_version].aux_type)
                self.pub_px4_global = self.create_publisher(aux_type, s.px4_global_position_topic, **out)
            if s.px4_odometry_topic:
                self.pub_px4_odom = self.create_publisher(VehicleOdometry, s.px4_odometry_topic, **out)
        self.worker: Worker[Job] = Worker(self._process, idle=self.prefetcher.step if self.prefetcher else None,
                                          on_error=self._worker_failed)
        self.worker.start()

        sensor = dict(qos_profile=qos_profile_sensor_data,
                      qos_overriding_options=QoSOverridingOptions.with_default_policies())
        image_type = CompressedImage if p.image.compressed else Image
        self._attitude_inputs = PolledGroup()
        self._subscriptions_io = [
            self.create_subscription(image_type, p.topics.image, self._on_image, **sensor),
            self._subscribe(self._attitude_type(), p.topics.attitude, self._on_attitude,
                            "attitude" if p.attitude.type == "px4" else None, polled=self._attitude_inputs,
                            qos_profile=ATTITUDE_QOS,
                            qos_overriding_options=QoSOverridingOptions.with_default_policies())]
        if p.camera.use_camera_info:
            self._subscriptions_io.append(
                self.create_subscription(CameraInfo, p.topics.camera_info, self._on_camera_info, **sensor))
        if p.prior.type != "none":
            self._subscriptions_io.append(
                self._subscribe(self._prior_type(), p.topics.prior, self._on_prior,
                                "prior" if p.prior.type == "px4" else None, **sensor))
        # Wall-clock timers: pairing timeouts and health must advance when sim time stalls.
        self._timers_io = [self.create_timer(0.05, self._poll_pairing, clock=self._steady),
                           self.create_timer(p.diagnostics.period_s, self._publish_diagnostics, clock=self._steady)]

    def _close_io(self) -> bool:
        """Stop the worker (no queued frame starts) and drop subscriptions and timers;
        False when a frame was still running after the worker's grace period."""
        for sub in self._subscriptions_io:
            self.destroy_subscription(sub)
        for timer in self._timers_io:
            self.destroy_timer(timer)
        self._subscriptions_io, self._timers_io = [], []
        discarded, finished = self.worker.stop()
        print(f"{NODE_NAME}: stopping: {discarded} queued frame(s) discarded, "
              + ("no frame running" if finished else "the running frame abandoned"), file=sys.stderr, flush=True)
        return finished


    # -- start-up helpers ------------------------------------------------------

    def _check_px4_msgs(self) -> None:
        s = self.settings
        p = self.parameters
        if "px4" in (p.attitude.type, p.prior.type) or s.px4_global_position_topic or s.px4_odometry_topic:
            try:
                importlib.import_module("px4_msgs.msg")
            except ImportError:
                raise params.ParameterError("PX4 input or output is configured but px4_msgs is not installed "
                                            "(msg_defs/px4_msgs, or PX4's px4_msgs release/1.16)") from None
            release = px4_release.RELEASES[p.px4.msgs_version]
            types = ((["VehicleAttitude"] if p.attitude.type == "px4" else [])
                     + (["VehicleGlobalPosition"] if p.prior.type == "px4" else [])
                     + ([release.aux_type] if s.px4_global_position_topic else [])
                     + (["VehicleOdometry"] if s.px4_odometry_topic else []))
            try:
                px4_release.check_installed(release, types)
            except ConversionError as exc:
                raise params.ParameterError(str(exc)) from None
            self.get_logger().info(f"px4.msgs_version {release.version}: {', '.join(types)} as {release.pinned}, "
                                   "each message from PX4 checked against its size")

    def _check_hook(self, changed: list) -> SetParametersResult:
        """The test-only hook (test.displace_track) is the one parameter set at run time;
        rclpy refuses the read-only others itself."""
        for param in changed:
            if param.name == "test.displace_track" and param.value is not None:
                try:
                    HookParameters(displace_track=tuple(param.value))
                except ConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _set_hook(self, changed: list) -> None:
        for param in changed:
            if param.name == "test.displace_track":
                with self._hook_lock:
                    self._displace_pending = None if param.value is None else tuple(param.value)

    def _subscribe(self, msg_type, topic: str, callback, px4_input: str | None,
                   polled: PolledGroup | None = None, **qos):
        """A subscription; PX4's messages (``px4_input`` attitude or prior) are taken
        serialized and refused, with the reason logged once and in /diagnostics, when their
        size is not the pinned layout's (uXRCE-DDS compares no types: px4_release).
        ``polled``: taken in batches by that group (deco_ros.polled_inputs)."""
        if polled is not None:
            qos["callback_group"] = polled
        if px4_input is None:
            return self.create_subscription(msg_type, topic, polled.then_drain(callback) if polled else callback,
                                            **qos)
        decode = px4_release.RawDecoder(msg_type, px4_release.RELEASES[self.parameters.px4.msgs_version])

        def receive(raw: bytes) -> None:
            try:
                msg = decode(raw)
            except ConversionError as exc:
                self.get_logger().error(str(exc), once=True)
                if px4_input == "attitude":
                    self.pairer.reject_attitude(str(exc))
                with self._diag_lock:
                    (self.diag.imu_rejection if px4_input == "attitude" else self.diag.input_error)(str(exc))
                return
            callback(msg)
        return self.create_subscription(msg_type, topic, polled.then_drain(receive) if polled else receive,
                                        raw=True, **qos)

    def _initial_prior(self) -> PriorPosition | None:
        s = self.settings
        p = self.parameters
        if s.initial_position is None:
            return None
        given = np.asarray(s.initial_position, float)
        local = self.refmap.wgs84_to_local(given)[0] if p.prior.initial_frame == "wgs84" else given
        if not self.refmap.contains(local[:2])[0]:
            raise params.ParameterError(f"prior.initial_position {s.initial_position} ({p.prior.initial_frame}) is "
                                        f"outside the map (local {local[:2].round(1).tolist()})")
        return PriorPosition(0, local, p.prior.initial_sigma_m)

    def _tangent_to_map(self, origin: tuple[float, float, float]):
        """ENU positions of a true-north tangent frame at ``origin`` -> the map frame."""
        frame = TangentFrame(*origin)
        return lambda enu: self.refmap.wgs84_to_local(frame.llh_from_enu(enu))[0]

    # -- callbacks: convert and enqueue ---------------------------------------

    def _now(self) -> float:
        return time.monotonic()

    def _on_image(self, msg) -> None:
        self._attitude_inputs.drain()  # the samples queued since the last callback pair this image
        now = self._now()
        stamp = convert.stamp_to_ns(msg.header.stamp)
        with self._diag_lock:
            self.diag.image(now)
        p = self.parameters
        intr = self._camera.intrinsics if self._camera is not None else None
        expected = (intr.width, intr.height) if intr is not None else None
        try:
            image = (convert.compressed_to_array(msg, p.image.max_pixels, expected) if p.image.compressed
                     else convert.image_to_array(msg, p.image.mono16_max, p.image.max_pixels, expected))
        except ConversionError as exc:
            self._input_failure(stamp, Status.BAD_INPUT, str(exc))
            return
        ready = self.pairer.add_image(stamp, image, now)
        self._report_time_faults()
        self._dispatch(ready)

    def _attitude_type(self):
        if self.parameters.attitude.type == "px4":
            from px4_msgs.msg import VehicleAttitude

            return VehicleAttitude
        return QuaternionStamped if self.parameters.attitude.type == "quaternion" else Imu

    def _prior_type(self):
        if self.parameters.prior.type == "px4":
            from px4_msgs.msg import VehicleGlobalPosition

            return VehicleGlobalPosition
        return {"odometry": Odometry, "pose": PoseWithCovarianceStamped, "navsatfix": NavSatFix}[self.parameters.prior.type]

    def _on_attitude(self, msg) -> None:
        now = self._now()
        try:
            clock_ns = self.get_clock().now().nanoseconds
            # 0: sim time before the first /clock, which nothing can be compared with.
            stamp, q = (px4.attitude_sample(msg, clock_ns or None, self.parameters.px4.time_sync)
                        if self.parameters.attitude.type == "px4" else convert.attitude_sample(msg))
        except ConversionError as exc:
            self.pairer.reject_attitude(str(exc))
            with self._diag_lock:
                self.diag.imu_rejection(str(exc))
            return
        with self._diag_lock:
            self.diag.imu(now)
        ready = self.pairer.add_attitude(stamp, q, now, clock_ns)
        self._report_time_faults()
        self._dispatch(ready)

    def _guard_clock(self) -> None:
        """rclpy's TimeSource raises inside the executor on a /clock it cannot hold (a
        negative time), which ends the node: its subscription is replaced by one that
        drops such a message as an input error (/rosout once, /diagnostics time_faults
        each) and hands every other to it."""
        source = self._time_source
        if source._clock_sub is None:
            return  # wall time: no /clock
        qos = source._clock_sub.qos_profile
        self.destroy_subscription(source._clock_sub)

        def on_clock(msg: ClockMessage) -> None:
            try:
                convert.check_clock(msg.clock)
            except ConversionError as exc:
                fault = f"{exc}: ignored, the clock keeps its last time"
                self.get_logger().warning(fault, once=True)
                if hasattr(self, "diag"):  # the managed node hears /clock before it is configured
                    with self._diag_lock:
                        self.diag.time_fault(fault)
                return
            source.clock_callback(msg)
        source._clock_sub = self.create_subscription(ClockMessage, "/clock", on_clock, qos)

    def _report_time_faults(self) -> None:
        """Clock jumps and far-future stamps: logged (/rosout) and counted in /diagnostics."""
        faults, self.pairer.time_faults = self.pairer.time_faults, []
        for fault in faults:
            self.get_logger().warning(fault)
            with self._diag_lock:
                self.diag.time_fault(fault)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        # Drivers repeat CameraInfo with every image; a fisheye remap is built once per calibration.
        calibration = (msg.width, msg.height, msg.distortion_model, tuple(msg.d), tuple(msg.k), tuple(msg.p))
        try:
            if calibration != self._calibration:
                self._camera = convert.camera_info_to_camera(msg, self.parameters.camera.rectified)
                self._calibration = calibration
        except ConversionError as exc:
            with self._diag_lock:
                self.diag.input_error(str(exc))
            return
        with self._diag_lock:
            self.diag.camera_info()
        held, self._held = [p for _, p in self._held], deque()
        self._dispatch(held)

    def _on_prior(self, msg) -> None:
        s = self.settings
        p = self.parameters
        try:
            if p.prior.type == "px4":
                prior = px4.global_prior(msg, self.refmap.wgs84_to_local, p.prior.default_sigma_m,
                                         self.refmap.geoid_height_m)
            elif isinstance(msg, NavSatFix):
                prior = convert.navsat_prior(msg, self.refmap.wgs84_to_local, p.prior.default_sigma_m)
            else:
                prior = convert.pose_prior(convert.stamp_to_ns(msg.header.stamp), msg.pose.pose.position,
                                           msg.pose.covariance, p.prior.default_sigma_m, msg.header.frame_id,
                                           s.prior_frame_id, self._prior_to_map)
        except ConversionError as exc:
            with self._diag_lock:
                self.diag.input_error(str(exc))
            return
        with self._lock:
            added = self._priors.add(prior.stamp_ns, prior, self.get_clock().now().nanoseconds)
        if added is not Added.KEPT:
            fault = (f"prior stamp {prior.stamp_ns / 1e9:.3f} s " +
                     ("jumped back: prior buffer reset" if added is Added.RESET else "is ahead of the clock: discarded"))
            self.get_logger().warning(fault)
            with self._diag_lock:
                self.diag.time_fault(fault)
            if added is Added.FUTURE:
                return
        with self._diag_lock:
            self.diag.prior()

    def _poll_pairing(self) -> None:
        self._attitude_inputs.drain()
        now = self._now()
        while self._held and now - self._held[0][0] >= self.parameters.pairing.timeout_s:
            self._fail_without_camera_info(self._held.popleft()[1])
        self._dispatch(self.pairer.poll(now))

    def _fail_without_camera_info(self, p: Paired[np.ndarray]) -> None:
        self._input_failure(p.stamp_ns, Status.BAD_INPUT, f"no CameraInfo received on "
                            f"{self.parameters.topics.camera_info} within {self.parameters.pairing.timeout_s:g} s of the image")

    def _dispatch(self, ready: list[Paired[np.ndarray]]) -> None:
        # An image waiting for the sample after its stamp: wake on the next one.
        self._attitude_inputs.armed = self.pairer.pending > 0
        for p in ready:
            self.localizer.note_frame_stamp(p.stamp_ns)  # the camera's period, frames dropped included
            if p.orientation is None:
                self._input_failure(p.stamp_ns, Status.NO_PRIOR, p.reason)
            elif self._camera is None:
                self._held.append((self._now(), p))
                if len(self._held) > MAX_HELD:
                    self._fail_without_camera_info(self._held.popleft()[1])
            elif self.worker.slot.put(Job(p.stamp_ns, p.image, p.orientation, self._camera, self._now())) is not None:
                with self._diag_lock:
                    self.diag.dropped(self._now())

    def _input_failure(self, stamp_ns: int, status: Status, reason: str) -> None:
        """A frame that never reaches the localizer still gets its status."""
        with self._diag_lock:
            self.diag.input_error(reason)
        self._publish(LocalizationResult(False, status, reason, stamp_ns=stamp_ns), PRIOR_NONE)

    # -- worker ----------------------------------------------------------------

    def _process(self, job: Job) -> None:
        s = self.settings
        p = self.parameters
        prior, source = self._prior_for(job.stamp_ns)
        detail = prior.detail if prior is not None else ""
        try:
            attitude = attitude_from_imu(job.orientation, s.R_bc, self.refmap.north)
        except ValueError as exc:
            self._publish(LocalizationResult(False, Status.BAD_INPUT, f"attitude: {exc}", stamp_ns=job.stamp_ns),
                          source, detail)
            return
        if prior is None:
            self._publish(LocalizationResult(False, Status.NO_PRIOR, "no position prior: no estimator message, no "
                                             "recent fix and no prior.initial_position", stamp_ns=job.stamp_ns),
                          source)
            return
        # The body/camera lever arm (centimetres) is negligible against the prior's sigma.
        frame = Frame(job.camera.image(job.image), job.camera.intrinsics, job.stamp_ns, attitude, prior.position,
                      prior.sigma_m, waited_s=max(0.0, self._now() - job.queued_s))
        self._apply_hook()
        result = self.localizer.localize(frame, debug=self.pub_covis is not None)
        self._publish(result, source, detail)
        if self.prefetcher is not None:
            self.prefetcher.observe(frame, result)
        if self.pub_covis is not None and result.debug is not None:
            self.pub_covis.publish(convert.rgb_image(self._header(job.stamp_ns, p.frames.camera),
                                                     covis_heatmap(frame.image if frame.image.ndim == 3 else
                                                                   np.repeat(frame.image[..., None], 3, 2), result)))

    def _apply_hook(self) -> None:
        """test.displace_track, once per value set: the wrong prediction of `deco replay
        --fault wrong-prediction`."""
        with self._hook_lock:
            displace, self._displace_pending = self._displace_pending, None
        if displace is not None:
            self.get_logger().warning(f"test.displace_track: the tracker's prediction moved by {list(displace[:3])} m "
                                      f"and turned by {displace[3]:g} deg (test-only hook)")
            self.localizer.track.displace(np.asarray(displace[:3], float), float(displace[3]))

    def _worker_failed(self, job: Job, exc: Exception) -> None:
        """A bug outside the localizer's own guard: the frame still gets its status,
        /rosout the traceback, /diagnostics an ERROR."""
        reason = f"{type(exc).__name__}: {exc}"
        trace = "".join(traceback.format_exception(exc))
        self.get_logger().error(f"frame {job.stamp_ns}: worker failed: {reason}\n{trace}")
        with self._diag_lock:
            self.diag.worker_error(self._now(), reason)
        self._publish(LocalizationResult(False, Status.INTERNAL_ERROR, f"worker: {reason}", stamp_ns=job.stamp_ns),
                      PRIOR_NONE)

    def _prior_for(self, stamp_ns: int) -> tuple[PriorPosition | None, int]:
        """Estimator prior at or before the image stamp, else the last fix, else the initial position."""
        p = self.parameters
        with self._lock:
            hit = self._priors.latest_at(stamp_ns)
            last = self._last_fix
        if hit is not None and (stamp_ns - hit[0]) / 1e9 <= p.prior.max_age_s:
            return hit[1], PRIOR_ESTIMATOR
        if last is not None and abs(stamp_ns - last.stamp_ns) / 1e9 <= p.prior.last_fix_max_age_s:
            return last, PRIOR_LAST_FIX
        if self._initial is not None:
            return self._initial, PRIOR_INITIAL
        return None, PRIOR_NONE

    def _header(self, stamp_ns: int, frame_id: str) -> Header:
        return Header(stamp=convert.ns_to_stamp(stamp_ns), frame_id=frame_id)

    def _publish(self, result: LocalizationResult, prior_source: int, prior_detail: str = "") -> None:
        s = self.settings
        p = self.parameters
        if not self.context.ok():
            return  # shutting down while the worker finished a frame: nothing to publish to
        header = self._header(result.stamp_ns, p.frames.map)
        if result.success:
            pose = convert.output_pose(result, s.R_bc, s.t_bc)
            llh = self.refmap.local_to_wgs84(pose.position)[0]
            self.pub_pose.publish(convert.pose_stamped(header, pose))
            self.pub_pose_cov.publish(convert.pose_with_covariance(header, pose))
            self.pub_odom.publish(convert.odometry(header, s.child_frame, pose))
            # NavSatFix and the flight stacks take covariances against true north, not the grid.
            cov_true = self.refmap.north.covariance_to_true(pose.covariance)
            self.pub_fix.publish(convert.nav_sat_fix(self._header(result.stamp_ns, s.fix_frame), llh, cov_true))
            self._publish_flight_stack(result, pose, llh, cov_true)
            with self._lock:
                self._last_fix = PriorPosition(result.stamp_ns, result.position_enu, p.prior.last_fix_sigma_m)
        latency_ms = (self.get_clock().now().nanoseconds - result.stamp_ns) / 1e6
        self.pub_status.publish(convert.status_message(header, result, prior_source, latency_ms,
                                                       self.worker.slot.dropped, prior_detail, s.child_frame))
        with self._diag_lock:
            check = result.depth_check
            self.diag.frame(self._now(), result.success, result.status.name, result.reason, latency_ms,
                            None if check is None else check.fired, result.fix_pass == "refined",
                            result.tracking, result.track_lost, result.reference_substitute)

    def _publish_flight_stack(self, result: LocalizationResult, pose: convert.PublishedPose,
                              llh: np.ndarray, cov_true: np.ndarray) -> None:
        """The fix in a flight stack's terms: the true-north tangent frame at local.origin
        (ENU for MAVROS, NED for PX4's odometry) and WGS84 for PX4's aux_global_position."""
        if self.pub_px4_global is None and self.pub_px4_odom is None and self.pub_local is None:
            return
        now = self.get_clock().now().nanoseconds
        R_true = self.refmap.north.to_true(quaternion_to_matrix(pose.quaternion))
        if self.pub_local is not None:
            local = convert.PublishedPose(self._local_frame.enu_from_llh(llh)[0], matrix_to_quaternion(R_true),
                                          cov_true)
            header = self._header(result.stamp_ns, self.parameters.frames.local)
            self.pub_local.publish(convert.pose_with_covariance(header, local))
        if self.pub_px4_global is not None:
            release = px4_release.RELEASES[self.parameters.px4.msgs_version]
            if release.aux_type == "VehicleGlobalPosition":
                aux = px4.global_position(result.stamp_ns, now, llh, cov_true, self.refmap.geoid_height_m)
            else:
                aux = px4.aux_global_position(result.stamp_ns, now, llh, cov_true, self.refmap.geoid_height_m,
                                              self.parameters.px4.global_position_id)
            self.pub_px4_global.publish(aux)
        if self.pub_px4_odom is not None:
            ned = self._local_frame.ned_from_llh(llh)[0]
            self.pub_px4_odom.publish(px4.vehicle_odometry(result.stamp_ns, now, ned, R_true, cov_true,
                                                           round(100 * result.inlier_ratio)))

    def _check_px4_listener(self) -> None:
        """The graph shows whom the agent listens to: a v1.16 PX4 never reads the v1.18
        topic. Graph queries cost tens of milliseconds: asked on the diagnostics timer,
        every PX4_GRAPH_CHECK_S, never per fix."""
        now = self._now()
        if self.pub_px4_global is None or now - self._px4_graph_checked < PX4_GRAPH_CHECK_S:
            return
        self._px4_graph_checked = now
        release = px4_release.RELEASES[self.parameters.px4.msgs_version]
        mismatch = px4_release.listener_mismatch(
            release, self.pub_px4_global.topic_name,
            lambda topic: [info.topic_type for info in self.get_subscriptions_info_by_topic(topic)])
        if mismatch:
            self.get_logger().error(mismatch, once=True)
            with self._diag_lock:
                self.diag.input_error(mismatch)

    def _publish_diagnostics(self) -> None:
        self._check_px4_listener()
        with self._diag_lock:
            entries = self.diag.entries(self._now())
        header = Header(stamp=self.get_clock().now().to_msg())
        self.pub_diag.publish(diagnostic_array(header, self.get_name(), entries))



class DecoNode(DecoNodeBase, Node):
    """The plain node: parameters, map and models at construction, then running."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self._load(self._declare())
        self._open_io()

    def close(self) -> bool:
        """Stop I/O and destroy the node; False when a frame was still running."""
        finished = self._close_io()
        self.destroy_node()
        return finished


def ignore_further_signals() -> None:
    """Once shutdown has begun, a second SIGINT or SIGTERM must not interrupt the
    clean-up with a traceback (launch escalates; users press Ctrl-C twice)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def _init_rclpy(argv: list[str]) -> str | None:
    """rclpy.init after the parameter files are checked; the one-line reason the node
    cannot start, None when it can."""
    try:
        for warning in params.check_parameter_files(argv):
            print(f"{NODE_NAME}: warning: {warning}", file=sys.stderr)
        rclpy.init(args=argv)
    except params.ParameterError as exc:
        return str(exc)
    except RCLError as exc:
        # what the file check cannot see (rcl's own YAML rules, bad --ros-args); rcl
        # appends its source locations
        return one_line(str(exc).split(", at ")[0])
    return None


def run(make_node, argv: list[str] | None = None) -> int:
    """Start, spin and stop a deco node: 2 with the reason when it cannot start, else 0
    (after SIGINT, SIGTERM or a shutdown request)."""
    try:
        reason = _init_rclpy(sys.argv if argv is None else argv)
        if reason:
            print(f"{NODE_NAME}: cannot start: {reason}", file=sys.stderr)
            return 2
        node = make_node()
    except StartupError as exc:
        print(f"{NODE_NAME}: cannot start: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except (KeyboardInterrupt, Exception) as exc:
        # a signal's shutdown makes the next rcl call of the start-up (a publisher, a
        # parameter) fail with RCLError: that is an interruption, not a fault
        signalled = isinstance(exc, (KeyboardInterrupt, ExternalShutdownException)) or not rclpy.ok()
        if not signalled:
            raise
        ignore_further_signals()
        print(f"{NODE_NAME}: interrupted during start-up", file=sys.stderr)
        rclpy.try_shutdown()
        return 0
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    finished = True
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # a signal's shutdown can land between the executor's context check and its
        # wait set, which then fails (RCLError): that is a shutdown, not a fault
        if rclpy.ok():
            raise
    finally:
        ignore_further_signals()
        finished = node.close()
        rclpy.try_shutdown()
    if not finished:
        # A frame is still inside onnxruntime on the worker thread: tearing the
        # interpreter down under it aborts the process, so leave without teardown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(DecoNode, argv)


if __name__ == "__main__":
    sys.exit(main())
