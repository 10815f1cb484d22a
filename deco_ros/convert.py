"""Conversions between ROS messages and deco_core types: every piece of arithmetic
the node needs lives here (the node itself only wires callbacks to these).

Frames: the map frame is the reference map's local ENU frame (REP-103/105); IMU
orientations are body FLU in ENU (REP-145); the camera frame is the OpenCV optical
frame. ``R_bc`` maps camera optical vectors into the body frame (the rotation of the
tf transform body -> camera_optical).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, PoseWithCovarianceStamped, Quaternion, QuaternionStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, NavSatFix, NavSatStatus
from nav_msgs.msg import Odometry
from std_msgs.msg import Header

from deco_core.attitude import matrix_to_quaternion, quaternion_to_matrix
from deco_core.camera import Intrinsics
from deco_core.lens import CameraInput, LensError, camera_input
from deco_core.localizer import LocalizationResult

@dataclass(frozen=True)
class Encoding:
    """How a sensor_msgs/Image encoding is laid out and turned into RGB or gray."""

    bytes_per_pixel: int
    sixteen_bit: bool = False
    cv_code: int | None = None
    """cv2.cvtColor code to RGB (None: the channels are taken as they are)."""
    channels: tuple[int, ...] | None = None
    """Channels to keep, in RGB order (None: all, or the single gray channel)."""


# The encodings cv_bridge converts. ROS names a Bayer pattern by its first row, OpenCV
# by the second row's second and third pixels: bayer_rggb8 is OpenCV's BayerBG.
# ROS yuv422 is UYVY byte order; yuv422_yuy2 is YUYV.
ENCODINGS: dict[str, Encoding] = {
    "rgb8": Encoding(3), "bgr8": Encoding(3, channels=(2, 1, 0)),
    "rgba8": Encoding(4, channels=(0, 1, 2)), "bgra8": Encoding(4, channels=(2, 1, 0)),
    "mono8": Encoding(1), "8uc1": Encoding(1),
    "mono16": Encoding(2, True), "16uc1": Encoding(2, True),
    "yuv422": Encoding(2, cv_code=cv2.COLOR_YUV2RGB_UYVY), "uyvy": Encoding(2, cv_code=cv2.COLOR_YUV2RGB_UYVY),
    "yuv422_yuy2": Encoding(2, cv_code=cv2.COLOR_YUV2RGB_YUY2), "yuyv": Encoding(2, cv_code=cv2.COLOR_YUV2RGB_YUY2),
    **{f"bayer_{pattern}{bits}": Encoding(bits // 8, bits == 16, code)
       for pattern, code in (("rggb", cv2.COLOR_BayerBG2RGB), ("bggr", cv2.COLOR_BayerRG2RGB),
                             ("gbrg", cv2.COLOR_BayerGR2RGB), ("grbg", cv2.COLOR_BayerGB2RGB))
       for bits in (8, 16)},
}


class ConversionError(ValueError):
    """A message that cannot be turned into a localizer input; the text names the value."""


# -- time --------------------------------------------------------------------


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def check_stamp(stamp: Time, what: str) -> None:
    """A nanosec field of a second or more is no time: read as it is, the stamp would
    name another instant than the sender's (and the status another frame)."""
    if not 0 <= int(stamp.nanosec) < 1_000_000_000:
        raise ConversionError(f"{what} stamp nanosec {int(stamp.nanosec)} is not below 1e9 (sec {int(stamp.sec)})")


def check_clock(stamp: Time) -> None:
    """A /clock time rclpy can hold: its TimeSource raises on negative seconds inside
    the executor (a time past int32 seconds arrives wrapped to a negative one)."""
    check_stamp(stamp, "/clock")
    if int(stamp.sec) < 0:
        raise ConversionError(f"/clock stamp {int(stamp.sec)}.{int(stamp.nanosec):09d} s is negative")


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


# -- inputs ------------------------------------------------------------------


def image_to_array(msg: Image, mono16_max: float = 65535.0, max_pixels: int = 1 << 30,
                   expected: tuple[int, int] | None = None) -> np.ndarray:
    """sensor_msgs/Image (any encoding of ``ENCODINGS``) -> RGB (H, W, 3) or gray (H, W) uint8.

    16-bit data (mono16, 16UC1, bayer_*16) is scaled linearly so that ``mono16_max``
    maps to 255 (clipped), before demosaicing."""
    check_stamp(msg.header.stamp, "image")
    name = msg.encoding.lower()
    enc = ENCODINGS.get(name)
    if enc is None:
        raise ConversionError(f"unsupported image encoding {msg.encoding!r}; expected one of {sorted(ENCODINGS)}")
    h, w = int(msg.height), int(msg.width)
    if h <= 0 or w <= 0:
        raise ConversionError(f"image is empty: {w}x{h}")
    check_image_size(w, h, max_pixels, None)
    if enc.cv_code is not None and enc.bytes_per_pixel == 2 and not enc.sixteen_bit and w % 2:
        raise ConversionError(f"{name} image width {w} is odd: YUV 4:2:2 pairs pixels")
    row = w * enc.bytes_per_pixel
    step = int(msg.step) or row
    if step < row:
        raise ConversionError(f"image step {step} is shorter than a row of {w} {name} pixels ({row} bytes)")
    if len(msg.data) != step * h:
        raise ConversionError(f"image data is {len(msg.data)} bytes, expected step {step} x height {h} = {step * h} "
                              f"for {w}x{h} {name}")
    check_image_size(w, h, max_pixels, expected)
    rows = np.frombuffer(bytes(msg.data), np.uint8).reshape(h, step)[:, :row]
    if enc.sixteen_bit:
        order = ">u2" if msg.is_bigendian else "<u2"
        gray16 = np.ascontiguousarray(rows).view(order).reshape(h, w).astype(np.float32)
        plane = np.clip(gray16 * (255.0 / mono16_max), 0, 255).astype(np.uint8)
        return cv2.cvtColor(plane, enc.cv_code) if enc.cv_code is not None else plane
    if enc.cv_code is not None:
        packed = np.ascontiguousarray(rows).reshape(h, w, 2) if enc.bytes_per_pixel == 2 else np.ascontiguousarray(rows)
        return cv2.cvtColor(packed, enc.cv_code)
    if enc.bytes_per_pixel == 1:
        return np.ascontiguousarray(rows)
    pixels = rows.reshape(h, w, enc.bytes_per_pixel)
    return np.ascontiguousarray(pixels if enc.channels is None else pixels[..., list(enc.channels)])


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def compressed_image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header without decoding; None for other formats."""
    if data[:8] == PNG_SIGNATURE and len(data) >= 24 and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in JPEG_SOF:
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    return None


def check_image_size(width: int, height: int, max_pixels: int, expected: tuple[int, int] | None) -> None:
    """Refuse an image before it is decoded or buffered: more than ``max_pixels``, or a
    size other than the camera's (``expected`` (width, height) from CameraInfo)."""
    if width * height > max_pixels:
        raise ConversionError(f"image is {width}x{height} = {width * height / 1e6:.1f} MP, more than "
                              f"image.max_pixels {max_pixels / 1e6:g} MP: refused before decoding")
    if expected is not None and (width, height) != tuple(expected):
        raise ConversionError(f"image is {width}x{height}, CameraInfo says {expected[0]}x{expected[1]}")


def compressed_to_array(msg: CompressedImage, max_pixels: int = 1 << 30,
                        expected: tuple[int, int] | None = None) -> np.ndarray:
    """sensor_msgs/CompressedImage (jpeg, png, ...) -> RGB or gray uint8."""
    check_stamp(msg.header.stamp, "compressed image")
    raw = bytes(msg.data)
    if not raw:
        raise ConversionError(f"compressed image ({msg.format!r}) has no data")
    size = compressed_image_size(raw)
    if size is not None:
        check_image_size(*size, max_pixels, expected)
    data = np.frombuffer(raw, np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ConversionError(f"cannot decode the {data.size}-byte compressed image (format {msg.format!r})")
    if size is None:
        check_image_size(img.shape[1], img.shape[0], max_pixels, expected)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    return np.ascontiguousarray(img[..., ::-1]) if img.ndim == 3 else img


def camera_info_to_camera(msg: CameraInfo, rectified: bool = False) -> CameraInput:
    """CameraInfo -> the localizer's camera: ``distortion_model`` picks the lens model
    (deco_core.lens); ``rectified`` streams use P and no distortion."""
    K = np.asarray(msg.k, float).reshape(3, 3)
    if not rectified and (K[0, 0] <= 0 or K[1, 1] <= 0):
        raise ConversionError(f"CameraInfo K has no focal length (fx={K[0, 0]}, fy={K[1, 1]}): uncalibrated camera")
    try:
        camera = camera_input(K, int(msg.width), int(msg.height), msg.distortion_model, msg.d,
                              np.asarray(msg.p, float), rectified)
    except LensError as exc:
        raise ConversionError(f"CameraInfo: {exc}") from None
    check_plausible(camera.intrinsics, "CameraInfo")
    return camera


MAX_FOCAL_PER_PIXEL = 1000.0
"""A focal length over this many times the image's longer side is a field of view
under 0.06 degrees: no camera that sees a map tile, a unit or parsing error."""


def check_plausible(intr: Intrinsics, what: str) -> None:
    """Finite and positive is not enough: fx = 1e308 or a principal point a kilometre
    of pixels off the image passes every other check and localizes nothing."""
    longest = max(intr.width, intr.height)
    if max(intr.fx, intr.fy) > MAX_FOCAL_PER_PIXEL * longest:
        raise ConversionError(f"{what}: focal length fx={intr.fx:g}, fy={intr.fy:g} is more than "
                              f"{MAX_FOCAL_PER_PIXEL:g} x the {longest}-pixel image side: not a camera's")
    if not (0.0 <= intr.cx <= intr.width and 0.0 <= intr.cy <= intr.height):
        raise ConversionError(f"{what}: principal point ({intr.cx:g}, {intr.cy:g}) is outside the "
                              f"{intr.width}x{intr.height} image")


def camera_from_parameters(values: list[float], width: int, height: int, model: str, dist: list[float]) -> CameraInput:
    """``camera.intrinsics`` = [fx, fy, cx, cy] with ``camera.width`` / ``camera.height``,
    ``camera.distortion_model`` and ``camera.distortion``."""
    if len(values) != 4:
        raise ConversionError(f"camera.intrinsics must be [fx, fy, cx, cy], got {list(values)}")
    fx, fy, cx, cy = values
    try:
        camera = camera_input(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], float), width, height, model, dist)
    except LensError as exc:
        raise ConversionError(f"camera.intrinsics / camera.distortion: {exc}") from None
    check_plausible(camera.intrinsics, "camera.intrinsics")
    return camera


def unit_quaternion(v, what: str = "orientation quaternion") -> np.ndarray:
    """Four components, checked finite and of usable length, renormalized (any order).
    Scalar maths: it runs for every attitude message (200 Hz), where numpy's per-call
    overhead on four numbers was most of the callback."""
    c = [float(x) for x in np.ravel(v)]
    if len(c) != 4 or not all(math.isfinite(x) for x in c):
        raise ConversionError(f"{what} is not finite: {c}")
    n = math.hypot(*c)
    if not 0.5 < n < 1.5:
        raise ConversionError(f"{what} has norm {n:.3f}, expected 1: {c}")
    return np.array([x / n for x in c])


def quaternion_from_msg(q: Quaternion) -> np.ndarray:
    """(x, y, z, w), checked finite and of usable length (renormalized)."""
    return unit_quaternion([q.x, q.y, q.z, q.w])


def attitude_sample(msg) -> tuple[int, np.ndarray]:
    """(stamp ns, orientation x, y, z, w) of an Imu or QuaternionStamped; PX4's
    VehicleAttitude goes through deco_ros.px4."""
    if isinstance(msg, Imu):
        check_stamp(msg.header.stamp, "attitude")
        return stamp_to_ns(msg.header.stamp), imu_orientation(msg)
    if isinstance(msg, QuaternionStamped):
        check_stamp(msg.header.stamp, "attitude")
        return stamp_to_ns(msg.header.stamp), quaternion_from_msg(msg.quaternion)
    raise ConversionError(f"attitude message of type {type(msg).__name__} is not supported")


def imu_orientation(msg: Imu) -> np.ndarray:
    """Orientation of an Imu message; REP-145 marks 'no orientation' with covariance[0] = -1."""
    if msg.orientation_covariance[0] == -1.0:
        raise ConversionError("Imu message has no orientation (orientation_covariance[0] == -1)")
    return quaternion_from_msg(msg.orientation)


def mount_rotation(q_body_camera: list[float]) -> np.ndarray:
    """``camera_mount.rotation`` (x, y, z, w of body -> camera_optical) -> R_bc."""
    if len(q_body_camera) != 4:
        raise ConversionError(f"camera_mount.rotation must be a quaternion [x, y, z, w], got {list(q_body_camera)}")
    q = np.asarray(q_body_camera, float)
    if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ConversionError(f"camera_mount.rotation must be a unit quaternion, got {q.tolist()} "
                              f"(norm {np.linalg.norm(q):.4f})")
    return quaternion_to_matrix(q / np.linalg.norm(q))


@dataclass(frozen=True)
class PriorPosition:
    stamp_ns: int
    position: np.ndarray
    """(3,) local ENU."""
    sigma_m: float
    """1-sigma horizontal uncertainty."""
    detail: str = ""
    """How it was read, when the status should say (converted from the tangent frame)."""


def _sigma_from_cov(cov: np.ndarray, default_sigma_m: float) -> float:
    """The prior's horizontal 1-sigma, its ellipse's major axis (as the fixes report
    theirs, horizontal_sigma_m); ``default_sigma_m`` without a usable covariance."""
    block = np.asarray(cov, float)[:2, :2]
    if not np.all(np.isfinite(block)) or block[0, 0] <= 0 or block[1, 1] <= 0:
        return default_sigma_m
    return horizontal_sigma_m(block)


MAX_PRIOR_DISTANCE_M = 100_000.0
"""A prior farther than this from the map origin is no estimate of a flight over the map."""


def check_local(p: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(p)):
        raise ConversionError(f"{what} is not finite: {p.tolist()}")
    if float(np.hypot(p[0], p[1])) > MAX_PRIOR_DISTANCE_M:
        raise ConversionError(f"{what} {np.round(p, 1).tolist()} is {np.hypot(p[0], p[1]) / 1000:.0f} km from the "
                              f"map origin (more than {MAX_PRIOR_DISTANCE_M / 1000:g} km): not in this map's frame")
    return p


def pose_prior(stamp_ns: int, position: Point, covariance, default_sigma_m: float, frame_id: str = "",
               expected_frame: str = "", to_map=None) -> PriorPosition:
    """Odometry / PoseWithCovariance position as a map-frame prior. ``frame_id`` of the
    message, when set, must be ``expected_frame``; ``to_map`` converts positions of
    the tangent ENU frame of prior.frame tangent into the map frame (None: prior.frame
    map). A zero covariance (MAVROS's Odometry from LOCAL_POSITION_NED) gets
    ``default_sigma_m``."""
    if frame_id and expected_frame and frame_id.lstrip("/") != expected_frame.lstrip("/"):
        raise ConversionError(f"prior is in frame {frame_id!r}, expected {expected_frame!r} (prior.frame_id)")
    p = np.array([position.x, position.y, position.z], float)
    p = check_local(p if to_map is None else np.asarray(to_map(p), float).reshape(3), "prior position")
    cov = np.asarray(covariance, float).reshape(6, 6)
    sigma = _sigma_from_cov(cov, default_sigma_m)
    detail = "" if to_map is None else f"ENU in the tangent frame at prior.frame_origin, sigma {sigma:.1f} m"
    return PriorPosition(stamp_ns, p, sigma, detail)


def navsat_prior(msg: NavSatFix, wgs84_to_local, default_sigma_m: float) -> PriorPosition:
    """A NavSatFix with a GNSS fix as prior. NO_FIX is refused: MAVROS's
    global_position/global copies status and covariance from GPS_RAW_INT (the receiver's,
    not the EKF's; unknown without a GPS), so it is no dead-reckoning estimate."""
    if msg.status.status < NavSatStatus.STATUS_FIX:
        raise ConversionError(f"prior NavSatFix has no fix (status {msg.status.status}): its status and covariance "
                              "are the GPS receiver's; without GNSS use the EKF's local position (prior.type "
                              "odometry, prior.frame tangent)")
    llh = np.array([msg.latitude, msg.longitude, msg.altitude], float)
    if not np.all(np.isfinite(llh)):
        raise ConversionError(f"prior NavSatFix is not finite: {llh.tolist()}")
    if not (-90.0 <= llh[0] <= 90.0 and -180.0 <= llh[1] <= 180.0):
        raise ConversionError(f"prior NavSatFix latitude {llh[0]:g} / longitude {llh[1]:g} is out of range "
                              "([-90, 90] / [-180, 180] degrees)")
    cov = np.asarray(msg.position_covariance, float).reshape(3, 3)
    sigma = default_sigma_m if msg.position_covariance_type == NavSatFix.COVARIANCE_TYPE_UNKNOWN else \
        _sigma_from_cov(cov, default_sigma_m)
    local = check_local(np.asarray(wgs84_to_local(llh)[0], float), "prior NavSatFix in the map frame")
    return PriorPosition(stamp_to_ns(msg.header.stamp), local, sigma)


# -- outputs -----------------------------------------------------------------


@dataclass(frozen=True)
class PublishedPose:
    """The pose the node publishes: the body (or, in gimbal mode, camera) frame in the map."""

    position: np.ndarray
    quaternion: np.ndarray
    covariance: np.ndarray
    """6x6 over (x, y, z, rotation about x, y, z) in the map frame."""


def output_pose(result: LocalizationResult, R_bc: np.ndarray, t_bc: np.ndarray) -> PublishedPose:
    """Body pose from the camera pose: R_wb = R_wc R_bc^T, p = c - R_wb t_bc.

    The rotation covariance is in world axes, so it carries over unchanged; the lever
    arm adds rotation uncertainty to the position (first order: dp = dc + [a]x dtheta
    with a = R_wb t_bc)."""
    R_wb = result.R_wc @ R_bc.T
    a = R_wb @ np.asarray(t_bc, float)
    J = np.eye(6)
    J[:3, 3:] = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    cov = J @ np.asarray(result.covariance, float) @ J.T
    return PublishedPose(result.position_enu - a, matrix_to_quaternion(R_wb), 0.5 * (cov + cov.T))


def _pose_msg(pose: PublishedPose) -> Pose:
    p, q = pose.position, pose.quaternion
    out = Pose()
    out.position.x, out.position.y, out.position.z = (float(v) for v in p)
    out.orientation.x, out.orientation.y, out.orientation.z, out.orientation.w = (float(v) for v in q)
    return out


def pose_stamped(header: Header, pose: PublishedPose) -> PoseStamped:
    return PoseStamped(header=header, pose=_pose_msg(pose))


def pose_with_covariance(header: Header, pose: PublishedPose) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped(header=header)
    msg.pose.pose = _pose_msg(pose)
    msg.pose.covariance = [float(v) for v in pose.covariance.ravel()]
    return msg


def odometry(header: Header, child_frame: str, pose: PublishedPose) -> Odometry:
    """The pose as nav_msgs/Odometry: child_frame_id names the frame whose pose it is;
    the twist is unknown (its covariance diagonal is -1, as robot_localization skips)."""
    msg = Odometry(header=header, child_frame_id=child_frame)
    msg.pose.pose = _pose_msg(pose)
    msg.pose.covariance = [float(v) for v in pose.covariance.ravel()]
    msg.twist.covariance = np.diag([-1.0] * 6).ravel().tolist()
    return msg


def horizontal_sigma_m(covariance: np.ndarray) -> float:
    """1-sigma of the horizontal ellipse's major axis (the largest eigenvalue of the
    east/north block): a single sigma a consumer applies to both axes must not be
    smaller than the fix's worst direction, which the larger diagonal term can be."""
    return float(np.sqrt(max(np.linalg.eigvalsh(np.asarray(covariance, float)[:2, :2])[-1], 0.0)))


def nav_sat_fix(header: Header, lat_lon_h: np.ndarray, covariance_enu: np.ndarray) -> NavSatFix:
    """A GNSS-like fix; status and service are set explicitly (the Jazzy default status
    is STATUS_UNKNOWN, which consumers reject). Altitude: metres above the ellipsoid.
    ``covariance_enu`` is against true north, as NavSatFix defines it (the node rotates
    the map grid's covariance with deco_core.north)."""
    msg = NavSatFix(header=header)
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = NavSatStatus.SERVICE_GPS
    msg.latitude, msg.longitude, msg.altitude = (float(v) for v in lat_lon_h)
    msg.position_covariance = [float(v) for v in np.asarray(covariance_enu, float)[:3, :3].ravel()]
    msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_KNOWN
    return msg


def camera_info(header: Header, intr: Intrinsics) -> CameraInfo:
    """Intrinsics -> CameraInfo (plumb_bob, or rational_polynomial for 8 coefficients)."""
    dist = list(intr.dist)
    model = "rational_polynomial" if len(dist) == 8 else "plumb_bob"
    if model == "plumb_bob":
        dist = (dist + [0.0] * 5)[:5]
    P = np.hstack([intr.K, np.zeros((3, 1))])
    return CameraInfo(header=header, width=intr.width, height=intr.height, distortion_model=model, d=dist,
                      k=intr.K.ravel().tolist(), r=np.eye(3).ravel().tolist(), p=P.ravel().tolist())


def rgb_image(header: Header, rgb: np.ndarray) -> Image:
    rgb = np.ascontiguousarray(rgb, np.uint8)
    h, w = rgb.shape[:2]
    return Image(header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w, data=rgb.tobytes())


def status_message(header: Header, result: LocalizationResult, prior_source: int, latency_ms: float,
                   frames_dropped: int, prior_detail: str = "", pose_frame: str = ""):
    """deco_msgs/LocalizationStatus of one frame (successful or not)."""
    from deco_msgs.msg import LocalizationStatus

    t = result.timings_ms
    check = result.depth_check
    return LocalizationStatus(
        header=header, success=bool(result.success), status=int(result.status), reason=result.reason,
        num_candidates=result.num_candidates, num_selected=result.num_selected,
        num_reference=result.num_reference, num_matches=result.num_matches, num_inliers=result.num_inliers,
        inlier_ratio=float(result.inlier_ratio), reprojection_rmse_px=float(result.reprojection_rmse_px),
        mean_covis_selected=float(result.mean_covis_selected), mean_covis_all=float(result.mean_covis_all),
        stage_names=list(t), stage_ms=[float(v) for v in t.values()], latency_ms=float(latency_ms),
        prior_source=int(prior_source), gravity_source=result.gravity_source, frames_dropped=int(frames_dropped),
        prior_detail=prior_detail, pose_frame=pose_frame,
        depth_check_fired=bool(check is not None and check.fired),
        depth_check_invented_walls=float("nan") if check is None else float(check.invented_walls),
        fix_pass=result.fix_pass, refine_detail=result.refine_detail, render_from=result.render_from,
        tracking=result.tracking, track_lost=result.track_lost,
    )
