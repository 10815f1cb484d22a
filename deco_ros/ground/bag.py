"""rosbag2 files (mcap or sqlite3, written with `rosbags`) from a scene folder.

Topics (``BagTopics``): camera images at the scene's frame rate (Image rgb8, or
CompressedImage png: lossless, so replay sees the offline pixels), CameraInfo, the
body attitude at the scene's IMU rate (100-200 Hz), the gimbal orientation at the
same rate (the optical frame's as Imu, the gimbal frame's as QuaternionStamped), an
estimator prior and the ground truth (PoseStamped of the body in the map frame,
NavSatFix of the camera centre). The ``flavour`` picks the attitude and prior
messages of a flight stack (``FLAVOURS``: plain ROS, PX4 over uXRCE-DDS, MAVROS).

Orientations are written against true north, as real sensors report them; the scene
and the ground truth are in the map grid (deco_core.north).

The prior simulates an estimator exactly as ``deco localize`` does
(deco_tools.evaluate.frame_from_record with the same PriorNoise): the position is the
truth displaced by ``offset_m`` in a seeded direction, and the yaw error is applied to
all orientation topics around the frame's stamp, so replay and the offline benchmark
see the same inputs. Everything the node needs to run on the bag (map paths, local
origin, camera mount, topic names, the flavour's parameters) is stored in the bag's
metadata ``custom_data`` under ``deco.*``; ``deco replay`` turns it into node parameters.
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np
import yaml
from pyproj import CRS
from geometry_msgs.msg import PoseStamped, QuaternionStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import CompressedImage, Imu
from std_msgs.msg import Header

import cv2

from deco_core.attitude import R_GIMBAL_OPTICAL, matrix_to_quaternion, quaternion_to_matrix, rotation_about_axis
from deco_core.refmap import LocalFrame
from deco_core.tangent import TangentFrame, ned_frd_from_enu_flu
from deco_core.yaml_input import read_yaml
from deco_tools.dataset import FrameRecord, load_scene
from deco_tools.evaluate import PriorNoise, noisy_prior
from deco_ros import convert

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
DEFAULT_START_NS = 1_700_000_000 * 10**9
"""Scene stamps start at 0, which ROS reads as 'time not set': bags start here instead."""
PRIOR_LEAD_NS = 1_000_000
"""The estimator message is logged 1 ms before its image, as a running estimator would be."""


@dataclass(frozen=True)
class BagTopics:
    image: str = "/camera/image_raw"
    compressed: str = "/camera/image_raw/compressed"
    camera_info: str = "/camera/camera_info"
    imu: str = "/imu/data"
    gimbal: str = "/gimbal/camera_orientation"
    """sensor_msgs/Imu: the camera optical frame's orientation."""
    gimbal_attitude: str = "/gimbal/attitude"
    """geometry_msgs/QuaternionStamped: the gimbal frame's (x along the optical axis), as gimbal drivers publish."""
    prior: str = "/estimator/odom"
    truth_pose: str = "/ground_truth/pose"
    truth_fix: str = "/ground_truth/fix"


FLAVOURS = ("ros", "px4", "px4-1.18", "mavros")
"""ros: Imu attitude, Odometry prior in the map frame. px4: the topics of a PX4 v1.16
flight controller over uXRCE-DDS (VehicleAttitude NED/FRD, VehicleGlobalPosition of
EKF2 dead reckoning as prior). mavros: MAVROS's (Imu on /mavros/imu/data, the EKF's
local position as prior: Odometry on /mavros/local_position/odom, ENU at the EKF
origin, frame_id 'map', as mavros 2.12.0 local_position.cpp publishes it).
px4-1.18: a PX4 v1.18 flight, the px4 messages on the same topics (px4_msgs
release/1.18 keeps both layouts and their MESSAGE_VERSION 0), the node told
px4.msgs_version 1.18 (it answers with AuxGlobalPosition)."""
PX4_FLAVOURS = ("px4", "px4-1.18")
PX4_ATTITUDE_TOPIC = "/fmu/out/vehicle_attitude"
PX4_GLOBAL_POSITION_TOPIC = "/fmu/out/vehicle_global_position"
PX4_GEOID_HEIGHT_M = 47.5
"""The geoid height N (about Munich's) under the PX4 flavour's EKF2: its alt is h - N, and
the bag tells the node map.geoid_height_m = N."""
MAVROS_IMU_TOPIC = "/mavros/imu/data"
MAVROS_LOCAL_TOPIC = "/mavros/local_position/odom"
MAVROS_EKF_ORIGIN_M = (-120.0, 80.0, 0.0)
"""The mavros flavour's EKF origin (the take-off point) in the scene's map frame: away
from the map origin, so that a prior read in the wrong frame is 144 m off."""


@dataclass(frozen=True)
class BagOptions:
    storage: str = "mcap"
    compressed: bool = False
    noise: PriorNoise = PriorNoise()
    start_ns: int = DEFAULT_START_NS
    frames: int = 0
    """Use only the first N frames (0: all)."""
    map_frame: str = "map"
    body_frame: str = "base_link"
    camera_frame: str = "camera_optical"
    gimbal_frame: str = "gimbal_link"
    flavour: str = "ros"

    def __post_init__(self) -> None:
        if self.flavour not in FLAVOURS:
            raise ValueError(f"flavour must be one of {list(FLAVOURS)}, got {self.flavour!r}")
        if self.storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {self.storage!r}")
        if self.start_ns <= 0 or self.frames < 0:
            raise ValueError(f"start_ns must be > 0 and frames >= 0, got {self.start_ns!r}, {self.frames!r}")


@dataclass(frozen=True)
class BagSummary:
    path: Path
    frames: int
    imu_samples: int
    duration_s: float


def build_bag(scene_dir: Path | str, out: Path | str, options: BagOptions = BagOptions(),
              force: bool = False) -> BagSummary:
    """Write the scene as a rosbag2 at ``out``. An existing ``out`` is replaced only when
    it is empty, or with ``force`` when it is a bag this function wrote: never a scene
    folder or anything else."""
    out = Path(out)
    _clear_output(out, force)
    scene = load_scene(scene_dir)
    if scene.info.imu_path is None or scene.info.R_body_camera is None:
        raise ValueError(f"{scene.info.root}: the scene has no IMU (imu section of scene.yaml): cannot build a bag")
    records = scene.frames[: options.frames] if options.frames else scene.frames
    imu = scene.load_imu()
    topics = flavour_topics(options.flavour)
    R_bc = np.asarray(scene.info.R_body_camera, float)
    priors = [noisy_prior(r, options.noise) for r in records]
    yaw_errors = np.array([_wrap180(att.yaw - r.attitude.yaw) for (_, att), r in zip(priors, records)])
    t0 = options.start_ns
    frame = scene_frame(scene.info)
    north = frame.north
    typestore = get_typestore(Stores.ROS2_JAZZY)
    if options.flavour in PX4_FLAVOURS:
        register_installed_types(typestore, "px4_msgs")
    writer = Writer(out, version=9, storage_plugin=STORAGES[options.storage])
    writer.open()
    try:
        image_topic = topics.compressed if options.compressed else topics.image
        image_type = "sensor_msgs/msg/CompressedImage" if options.compressed else "sensor_msgs/msg/Image"
        conns = {name: writer.add_connection(topic, msgtype, typestore=typestore) for name, topic, msgtype in (
            ("image", image_topic, image_type),
            ("camera_info", topics.camera_info, "sensor_msgs/msg/CameraInfo"),
            ("imu", topics.imu, ATTITUDE_TYPES[options.flavour]),
            ("gimbal", topics.gimbal, "sensor_msgs/msg/Imu"),
            ("gimbal_attitude", topics.gimbal_attitude, "geometry_msgs/msg/QuaternionStamped"),
            ("prior", topics.prior, PRIOR_TYPES[options.flavour]),
            ("truth_pose", topics.truth_pose, "geometry_msgs/msg/PoseStamped"),
            ("truth_fix", topics.truth_fix, "sensor_msgs/msg/NavSatFix"),
        )}
        # Messages are written in log-time order (stable for equal times), as a recorder
        # would; each is built only when written (images are read then), and an IMU
        # sample's entry holds its index only, so memory does not grow with the flight.
        entries: list[tuple[int, int, tuple[str, ...], Callable[[], tuple]]] = []
        frame_stamps = np.array([r.stamp_ns for r in records], np.int64)
        for rec, (prior, _) in zip(records, priors):
            stamp = t0 + rec.stamp_ns
            entries += [
                (stamp - PRIOR_LEAD_NS, 0, ("prior",), partial(_prior, stamp, prior, options, frame.to_wgs84)),
                (stamp, 1, ("camera_info",), partial(_camera_info, stamp, rec, options)),
                (stamp, 2, ("image",), partial(_frame_image, stamp, rec, options)),
                (stamp, 3, ("truth_pose", "truth_fix"), partial(_truth, stamp, rec, R_bc, options.map_frame)),
            ]

        def attitude_messages(i: int) -> tuple:
            s = int(imu.stamp_ns[i])
            k = int(np.argmin(np.abs(frame_stamps - s)))
            # A real IMU and gimbal measure yaw against true north, the scene against its grid.
            R_wb = north.to_true(rotation_about_axis(np.array([0.0, 0.0, 1.0]), -yaw_errors[k]) @ quaternion_to_matrix(
                imu.quaternion[i]))
            body = _px4_attitude(t0 + s, R_wb) if options.flavour in PX4_FLAVOURS else \
                _imu(t0 + s, matrix_to_quaternion(R_wb), imu.gyro[i], imu.accel[i], options.body_frame)
            return (body, _imu(t0 + s, matrix_to_quaternion(R_wb @ R_bc), None, None, options.camera_frame),
                    _quaternion(t0 + s, matrix_to_quaternion(R_wb @ R_bc @ R_GIMBAL_OPTICAL.T), options.gimbal_frame))

        end = frame_stamps[-1] + int(0.5e9)
        keep = (imu.stamp_ns >= frame_stamps[0] - int(0.5e9)) & (imu.stamp_ns <= end)
        for i in np.flatnonzero(keep):
            entries.append((t0 + int(imu.stamp_ns[i]), 5, ("imu", "gimbal", "gimbal_attitude"),
                            partial(attitude_messages, int(i))))
        entries.sort(key=lambda e: (e[0], e[1]))
        for log_time, _, names, build in entries:
            for name, msg in zip(names, build()):
                writer.write(conns[name], log_time, serialize_message(msg))
        mount_q = matrix_to_quaternion(R_bc)
        meta = {
            "deco.scene": str(scene.info.root),
            "deco.map.ortho": str(scene.ortho_path),
            "deco.map.dsm": str(scene.dsm_path),
            "deco.map.origin": json.dumps([scene.info.origin_easting, scene.info.origin_northing,
                                           scene.info.origin_height]),
            "deco.camera_mount.rotation": json.dumps([float(v) for v in mount_q]),
            "deco.topics": json.dumps(dict(vars(topics), image=image_topic)),
            "deco.compressed": json.dumps(options.compressed),
            "deco.prior": json.dumps(vars(options.noise)),
            "deco.start_ns": str(t0),
            "deco.node_parameters": json.dumps(flavour_parameters(options.flavour, frame)),
            "deco.orientations": "true_north",
        }
        for key, value in meta.items():
            writer.set_custom_data(key, value)
    except BaseException:
        writer.close()
        shutil.rmtree(out, ignore_errors=True)
        raise
    writer.close()
    return BagSummary(out, len(records), int(keep.sum()), float(end - frame_stamps[0]) / 1e9)


def scene_frame(info) -> LocalFrame:
    """The scene's local frame, as the node's map frame has it (map.origin = the scene's
    local origin; scene heights are ellipsoidal)."""
    return LocalFrame(CRS.from_user_input(info.crs), info.origin_easting, info.origin_northing, info.origin_height)


def register_installed_types(store, package: str) -> None:
    """Every message of an installed interface package (its .msg text) in a rosbags store;
    ValueError when the package is not installed."""
    from ament_index_python.packages import get_package_share_directory

    try:
        share = Path(get_package_share_directory(package))
    except Exception:  # noqa: BLE001 - without AMENT_PREFIX_PATH: the venv prefix
        share = Path(sys.prefix) / "share" / package
    files = sorted((share / "msg").glob("*.msg"))
    if not files:
        raise ValueError(f"interface package {package} is not installed (no {share}/msg/*.msg): run make msgs")
    types = {}
    for path in files:
        types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    store.register(types)


def bag_metadata(bag: Path | str) -> dict[str, str]:
    """The ``deco.*`` custom data of a bag written by :func:`build_bag` (empty for others)."""
    path = Path(bag) / "metadata.yaml"
    if not path.is_file():
        raise ValueError(f"{bag}: not a rosbag2 folder (metadata.yaml is missing)")
    data = read_yaml(path, "bag metadata")
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise ValueError(f"{path}: bag metadata has no rosbag2_bagfile_information mapping")
    custom = info.get("custom_data") or {}
    if not isinstance(custom, dict):
        raise ValueError(f"{path}: rosbag2_bagfile_information.custom_data must be a mapping")
    return {k: v for k, v in custom.items() if str(k).startswith("deco.")}


IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


@dataclass(frozen=True)
class BagContents:
    """What a readable bag holds, from its index (no message is decoded)."""

    topics: dict[str, str]
    """Topic -> message type."""
    counts: dict[str, int]
    """Topic -> messages."""
    start_ns: int
    end_ns: int

    @property
    def images(self) -> int:
        return sum(n for t, n in self.counts.items() if self.topics[t] in IMAGE_TYPES)


def read_bag_contents(bag: Path | str) -> BagContents:
    """Open ``bag`` as a replay would and list it; ValueError in one line naming the bag
    when it cannot be read (a truncated mcap, an sqlite3 bag without its .db3, garbage)
    or holds no message."""
    bag = Path(bag)
    bag_metadata(bag)  # a folder without metadata.yaml says so
    try:
        with Reader(bag) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            counts: dict[str, int] = {}
            for c in reader.connections:
                counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
            start_ns, end_ns = reader.start_time, reader.end_time
    except (ReaderError, OSError, ValueError, KeyError, TypeError, AttributeError, yaml.YAMLError) as exc:
        raise ValueError(f"{bag}: not a readable rosbag2: {' '.join(str(exc).split()) or type(exc).__name__}") \
            from None
    if not sum(counts.values()):
        raise ValueError(f"{bag}: the bag holds no message")
    return BagContents(topics, counts, start_ns, end_ns)


def _clear_output(out: Path, force: bool) -> None:
    if not out.exists():
        return
    if out.is_dir() and not any(out.iterdir()):
        out.rmdir()
        return
    if not force:
        raise ValueError(f"{out} exists and is not empty; pass --force to replace a bag that deco bag build wrote")
    if not out.is_dir() or not (out / "metadata.yaml").is_file() or not bag_metadata(out):
        raise ValueError(f"{out} is not a bag written by deco bag build: refusing to replace it, choose another --out")
    shutil.rmtree(out)


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _frame_image(stamp: int, rec: FrameRecord, options: BagOptions) -> tuple:
    return (_image(stamp, rec.load_image(), options),)


def _header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=convert.ns_to_stamp(stamp_ns), frame_id=frame_id)


def _image(stamp: int, rgb: np.ndarray, options: BagOptions):
    header = _header(stamp, options.camera_frame)
    if options.compressed:
        ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
        if not ok:
            raise ValueError("PNG encoding of a frame failed")
        return CompressedImage(header=header, format="png", data=png.tobytes())
    return convert.rgb_image(header, rgb)


def _imu(stamp: int, q_xyzw: np.ndarray, gyro, accel, frame_id: str) -> Imu:
    msg = Imu(header=_header(stamp, frame_id))
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q_xyzw)
    msg.orientation_covariance = np.diag([np.radians(0.1) ** 2] * 3).ravel().tolist()
    if gyro is None:  # a gimbal reports attitude only (REP-145: -1 marks "not provided")
        msg.angular_velocity_covariance[0] = -1.0
        msg.linear_acceleration_covariance[0] = -1.0
    else:
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in gyro)
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (float(v) for v in accel)
    return msg


ATTITUDE_TYPES = {"ros": "sensor_msgs/msg/Imu", "px4": "px4_msgs/msg/VehicleAttitude",
                  "px4-1.18": "px4_msgs/msg/VehicleAttitude", "mavros": "sensor_msgs/msg/Imu"}
PRIOR_TYPES = {"ros": "nav_msgs/msg/Odometry", "px4": "px4_msgs/msg/VehicleGlobalPosition",
               "px4-1.18": "px4_msgs/msg/VehicleGlobalPosition", "mavros": "nav_msgs/msg/Odometry"}
FLAVOUR_PARAMETERS = {
    "ros": {},
    "px4": {"attitude.type": "px4", "prior.type": "px4", "px4.publish_global_position": True,
            "px4.publish_odometry": True, "map.geoid_height_m": PX4_GEOID_HEIGHT_M},
    "mavros": {"prior.type": "odometry", "prior.frame": "tangent", "local.publish": True},
}
FLAVOUR_PARAMETERS["px4-1.18"] = {**FLAVOUR_PARAMETERS["px4"], "px4.msgs_version": "1.18"}
"""What the node needs to run on each flavour (beyond the topics), stored in the bag."""


def flavour_parameters(flavour: str, frame: LocalFrame) -> dict:
    """FLAVOUR_PARAMETERS with the mavros flavour's EKF origin, which both the prior's
    tangent frame and ~/local/pose_cov are in (MAVROS's local frame on both sides)."""
    values = dict(FLAVOUR_PARAMETERS[flavour])
    if flavour == "mavros":
        origin = [float(v) for v in frame.to_wgs84(np.asarray(MAVROS_EKF_ORIGIN_M))[0]]
        values.update({"prior.frame_origin": origin, "local.origin": origin})
    return values


def flavour_topics(flavour: str) -> BagTopics:
    if flavour in PX4_FLAVOURS:
        return BagTopics(imu=PX4_ATTITUDE_TOPIC, prior=PX4_GLOBAL_POSITION_TOPIC)
    if flavour == "mavros":
        return BagTopics(imu=MAVROS_IMU_TOPIC, prior=MAVROS_LOCAL_TOPIC)
    return BagTopics()


def _px4_attitude(stamp: int, R_enu_flu: np.ndarray):
    from px4_msgs.msg import VehicleAttitude

    x, y, z, w = matrix_to_quaternion(ned_frd_from_enu_flu(R_enu_flu))
    return VehicleAttitude(timestamp=stamp // 1000, timestamp_sample=stamp // 1000, q=[w, x, y, z],
                           delta_q_reset=[1.0, 0.0, 0.0, 0.0])


def _quaternion(stamp: int, q_xyzw: np.ndarray, frame_id: str) -> QuaternionStamped:
    msg = QuaternionStamped(header=_header(stamp, frame_id))
    msg.quaternion.x, msg.quaternion.y, msg.quaternion.z, msg.quaternion.w = (float(v) for v in q_xyzw)
    return msg


def _camera_info(stamp: int, rec: FrameRecord, options: BagOptions) -> tuple:
    return (convert.camera_info(_header(stamp, options.camera_frame), rec.intrinsics),)


def _truth(stamp: int, rec: FrameRecord, R_bc: np.ndarray, map_frame: str) -> tuple:
    return (_truth_pose(stamp, rec, R_bc, map_frame),
            convert.nav_sat_fix(_header(stamp, map_frame), rec.position_wgs84, np.diag([1e-4] * 3)))


def _prior(stamp: int, position: np.ndarray, options: BagOptions, local_to_wgs84) -> tuple:
    if options.flavour in PX4_FLAVOURS:
        return (_px4_prior(stamp, local_to_wgs84(position)[0], options.noise.sigma_m),)
    if options.flavour == "mavros":
        return (_mavros_prior(stamp, position, options, local_to_wgs84),)
    msg = Odometry(header=_header(stamp, options.map_frame), child_frame_id=options.body_frame)
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (float(v) for v in position)
    msg.pose.pose.orientation.w = 1.0
    sigma2 = options.noise.sigma_m ** 2
    msg.pose.covariance = np.diag([sigma2, sigma2, sigma2, 1e6, 1e6, 1e6]).ravel().tolist()
    return (msg,)


def _truth_pose(stamp: int, rec: FrameRecord, R_bc: np.ndarray, frame_id: str) -> PoseStamped:
    msg = PoseStamped(header=_header(stamp, frame_id))
    p, q = rec.position_enu, matrix_to_quaternion(rec.R_wc @ R_bc.T)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
    msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = (
        float(v) for v in q)
    return msg


def _px4_prior(stamp: int, llh: np.ndarray, sigma_m: float):
    """EKF2's global position while dead reckoning (no GNSS): what PX4 publishes on
    /fmu/out/vehicle_global_position. alt is AMSL, and alt_ellipsoid equals it: EKF2
    (EKF2.cpp PublishGlobalPosition, altAmslToEllipsoid) adds a geoid offset it learns
    from GPS samples only, which stays 0 without GNSS."""
    from px4_msgs.msg import VehicleGlobalPosition

    amsl = float(llh[2]) - PX4_GEOID_HEIGHT_M
    return VehicleGlobalPosition(timestamp=stamp // 1000, timestamp_sample=stamp // 1000, lat=float(llh[0]),
                                 lon=float(llh[1]), alt=amsl, alt_ellipsoid=amsl,
                                 lat_lon_valid=True, alt_valid=True, eph=float(sigma_m), epv=float(sigma_m),
                                 terrain_alt=float("nan"), dead_reckoning=True)


def _mavros_prior(stamp: int, position: np.ndarray, options: BagOptions, local_to_wgs84) -> Odometry:
    """MAVROS's local_position/odom from LOCAL_POSITION_NED (mavros 2.12.0,
    local_position.cpp handle_local_position_ned): the EKF's position, NED turned ENU, in
    the true-north tangent frame at the EKF origin, header frame_id the plugin's default
    'map', child base_link; the covariance is left zero (only LOCAL_POSITION_NED_COV
    fills its diagonal). The orientation (the IMU's) is not read by the node."""
    origin = TangentFrame(*local_to_wgs84(np.asarray(MAVROS_EKF_ORIGIN_M))[0])
    enu = origin.enu_from_llh(local_to_wgs84(position)[0])[0]
    msg = Odometry(header=_header(stamp, "map"), child_frame_id=options.body_frame)
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (float(v) for v in enu)
    msg.pose.pose.orientation.w = 1.0
    return msg
