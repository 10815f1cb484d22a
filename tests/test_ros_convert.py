"""deco_ros building blocks without a running node: message conversions, image/IMU
pairing, the latest-frame queue and the diagnostics aggregation."""

import threading
import time

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, NavSatFix, NavSatStatus
from std_msgs.msg import Header

from deco_core.attitude import Attitude, attitude_from_imu, camera_to_world, matrix_to_quaternion, quaternion_to_matrix
from deco_core.camera import Intrinsics
from deco_core.depth_check import DepthCheck
from deco_core.localizer import LocalizationResult, Status
from deco_ros import convert
from deco_ros.convert import ConversionError
from deco_ros.diagnostics import ERROR, OK, WARN, DiagnosticsAggregator, DiagnosticsThresholds, diagnostic_array
from deco_ros.pairing import Added, ImageAttitudePairer, StampedBuffer
from deco_ros.node_parameters import NADIR_MOUNT_XYZW
from deco_ros.worker import LatestSlot, Worker

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, (4, 5, 3), dtype=np.uint8)


def image_msg(array: np.ndarray, encoding: str, step_pad: int = 0, bigendian: bool = False) -> Image:
    h, w = array.shape[:2]
    rows = array.reshape(h, -1).view(np.uint8) if array.dtype != np.uint8 else array.reshape(h, -1)
    rows = np.hstack([rows, np.zeros((h, step_pad), np.uint8)])
    return Image(height=h, width=w, encoding=encoding, is_bigendian=int(bigendian), step=rows.shape[1],
                 data=rows.tobytes())


# -- images --------------------------------------------------------------------


def test_rgb8_bgr8_mono8_convert_to_rgb_or_gray():
    assert np.array_equal(convert.image_to_array(image_msg(RGB, "rgb8")), RGB)
    assert np.array_equal(convert.image_to_array(image_msg(RGB[..., ::-1].copy(), "bgr8")), RGB)
    gray = RGB[..., 0].copy()
    assert np.array_equal(convert.image_to_array(image_msg(gray, "mono8")), gray)


def test_row_padding_in_step_is_skipped():
    assert np.array_equal(convert.image_to_array(image_msg(RGB, "rgb8", step_pad=3)), RGB)


@pytest.mark.parametrize("bigendian", [False, True])
def test_mono16_is_scaled_to_8_bit(bigendian):
    values = np.array([[0, 1000, 4095]], np.uint16)
    data = values.astype(">u2" if bigendian else "<u2")
    out = convert.image_to_array(image_msg(data, "mono16", bigendian=bigendian), mono16_max=4095.0)
    assert out.dtype == np.uint8 and out.tolist() == [[0, 62, 255]]


def test_wrong_encoding_names_the_encoding():
    with pytest.raises(ConversionError, match="'yuv444'"):
        convert.image_to_array(image_msg(RGB, "yuv444"))


# A smooth analytic image: red grows to the right, blue downwards, green is constant, so
# a swapped Bayer pattern or a swapped R/B order is tens of levels off.
_V, _U = np.mgrid[0:24, 0:32]
SMOOTH = np.stack([40 + 5 * _U, np.full_like(_U, 120), 30 + 6 * _V], -1).astype(np.uint8)
BAYER_SITES = {"rggb": "RGGB", "bggr": "BGGR", "gbrg": "GBRG", "grbg": "GRBG"}


def bayer_mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    out = np.zeros(rgb.shape[:2], rgb.dtype)
    for (dy, dx), colour in zip([(0, 0), (0, 1), (1, 0), (1, 1)], BAYER_SITES[pattern]):
        out[dy::2, dx::2] = rgb[dy::2, dx::2, "RGB".index(colour)]
    return out


def uyvy(rgb: np.ndarray, order: str) -> np.ndarray:
    """RGB -> packed 4:2:2 (order 'uyvy' or 'yuyv'), BT.601 video range as cameras send
    it, chroma averaged over each pixel pair."""
    r, g, b = (rgb[..., i].astype(np.float32) for i in range(3))
    y = 16 + 0.257 * r + 0.504 * g + 0.098 * b
    u = 128 - 0.148 * r - 0.291 * g + 0.439 * b
    v = 128 + 0.439 * r - 0.368 * g - 0.071 * b
    u2, v2 = (u[:, 0::2] + u[:, 1::2]) / 2, (v[:, 0::2] + v[:, 1::2]) / 2
    planes = {"u": u2, "v": v2, "y0": y[:, 0::2], "y1": y[:, 1::2]}
    names = ["u", "y0", "v", "y1"] if order == "uyvy" else ["y0", "u", "y1", "v"]
    packed = np.stack([planes[n] for n in names], -1).reshape(rgb.shape[0], -1)
    return np.round(packed).astype(np.uint8)


def test_four_channel_encodings_drop_alpha_and_keep_the_colour_order():
    alpha = np.full(SMOOTH.shape[:2] + (1,), 7, np.uint8)
    assert np.array_equal(convert.image_to_array(image_msg(np.concatenate([SMOOTH, alpha], -1), "rgba8")), SMOOTH)
    bgra = np.concatenate([SMOOTH[..., ::-1], alpha], -1)
    assert np.array_equal(convert.image_to_array(image_msg(bgra, "bgra8", step_pad=4)), SMOOTH)


@pytest.mark.parametrize("encoding, order", [("yuv422", "uyvy"), ("yuv422_yuy2", "yuyv")])
def test_yuv422_byte_orders_decode_to_the_analytic_image(encoding, order):
    def msg(enc: str) -> Image:
        packed = uyvy(SMOOTH, order)
        return Image(height=packed.shape[0], width=SMOOTH.shape[1], encoding=enc, step=packed.shape[1],
                     data=packed.tobytes())

    out = convert.image_to_array(msg(encoding))
    assert out.shape == SMOOTH.shape
    assert np.abs(out.astype(int) - SMOOTH).max() <= 6
    other = "yuv422_yuy2" if encoding == "yuv422" else "yuv422"
    assert np.abs(convert.image_to_array(msg(other)).astype(int) - SMOOTH).max() > 30


def test_yuv422_with_an_odd_width_is_refused():
    with pytest.raises(ConversionError, match="width 3 is odd"):
        convert.image_to_array(Image(height=2, width=3, encoding="yuv422", step=6, data=bytes(12)))


@pytest.mark.parametrize("pattern", sorted(BAYER_SITES))
def test_bayer_patterns_demosaic_to_the_analytic_image(pattern):
    inner = (slice(2, -2), slice(2, -2))
    out = convert.image_to_array(image_msg(bayer_mosaic(SMOOTH, pattern), f"bayer_{pattern}8"))
    assert out.shape == SMOOTH.shape
    assert np.abs(out[inner].astype(int) - SMOOTH[inner]).max() <= 3
    wrong = {"rggb": "bggr", "bggr": "rggb", "gbrg": "grbg", "grbg": "gbrg"}[pattern]
    swapped = convert.image_to_array(image_msg(bayer_mosaic(SMOOTH, pattern), f"bayer_{wrong}8"))
    assert np.abs(swapped[inner].astype(int) - SMOOTH[inner]).max() > 30


def test_sixteen_bit_bayer_and_16uc1_are_scaled_like_mono16():
    mosaic16 = bayer_mosaic(SMOOTH, "rggb").astype(np.uint16) * 16
    out = convert.image_to_array(image_msg(mosaic16, "bayer_rggb16"), mono16_max=255.0 * 16)
    inner = (slice(2, -2), slice(2, -2))
    assert np.abs(out[inner].astype(int) - SMOOTH[inner]).max() <= 3
    gray = np.array([[0, 1000, 4095]], np.uint16)
    assert convert.image_to_array(image_msg(gray, "16UC1"), mono16_max=4095.0).tolist() == [[0, 62, 255]]


def test_data_length_mismatch_names_both_sizes():
    msg = image_msg(RGB, "rgb8")
    msg.data = msg.data[:-7]
    with pytest.raises(ConversionError, match=r"53 bytes, expected step 15 x height 4 = 60"):
        convert.image_to_array(msg)


def test_zero_size_image_is_rejected():
    with pytest.raises(ConversionError, match="empty: 0x0"):
        convert.image_to_array(Image(height=0, width=0, encoding="rgb8", step=0))


def test_compressed_png_round_trips_and_garbage_is_rejected():
    ok, png = cv2.imencode(".png", RGB[..., ::-1].copy())
    assert ok
    assert np.array_equal(convert.compressed_to_array(CompressedImage(format="png", data=png.tobytes())), RGB)
    with pytest.raises(ConversionError, match="cannot decode"):
        convert.compressed_to_array(CompressedImage(format="jpeg", data=b"not an image"))
    with pytest.raises(ConversionError, match="no data"):
        convert.compressed_to_array(CompressedImage(format="jpeg"))


# -- camera and attitude ---------------------------------------------------------


def test_camera_info_round_trip_and_uncalibrated_camera():
    intr = Intrinsics(768.0, 770.0, 319.5, 239.5, 640, 480, (0.1, -0.02, 0.001, 0.0, 0.003))
    back = convert.camera_info_to_camera(convert.camera_info(Header(), intr))
    assert back.intrinsics == intr and back.rectifier is None
    rational = Intrinsics(768.0, 770.0, 319.5, 239.5, 640, 480, (0.1, -0.02, 0.001, 0.0, 0.003, 0.01, 0.0, 0.002))
    info = convert.camera_info(Header(), rational)
    assert info.distortion_model == "rational_polynomial"
    assert convert.camera_info_to_camera(info).intrinsics == rational
    plain = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    assert convert.camera_info_to_camera(convert.camera_info(Header(), plain)).intrinsics.dist == ()
    with pytest.raises(ConversionError, match="uncalibrated"):
        convert.camera_info_to_camera(convert.camera_info(Header(), plain).__class__())


def camera_info_msg(model: str, d: list[float], K=(300.0, 300.0, 159.5, 119.5), P=None, size=(320, 240)):
    fx, fy, cx, cy = K
    k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    p = P if P is not None else [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return CameraInfo(width=size[0], height=size[1], distortion_model=model, d=d, k=k, p=p)


@pytest.mark.parametrize("model, d, match", [
    ("plumb_bob", [0.1, 0.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0], "plumb_bob takes 4 or 5 coefficients, got 8"),
    ("equidistant", [0.1, 0.0, 0.0], "equidistant takes 4 coefficients"),
    ("fov", [0.9], "distortion_model 'fov' is not supported"),
])
def test_a_lens_description_that_does_not_fit_its_model_names_the_model(model, d, match):
    with pytest.raises(ConversionError, match=match):
        convert.camera_info_to_camera(camera_info_msg(model, d))


def pattern(xn: np.ndarray, yn: np.ndarray) -> np.ndarray:
    """A smooth analytic scene as a function of the normalized pinhole coordinates."""
    return (127.5 + 100.0 * np.sin(5.0 * xn) * np.cos(4.0 * yn)).astype(np.float32)


def test_an_equidistant_image_is_remapped_to_the_pinhole_image_of_its_K():
    D = [0.08, -0.03, 0.01, -0.002]
    info = camera_info_msg("equidistant", D, K=(150.0, 150.0, 159.5, 119.5))
    K = np.asarray(info.k).reshape(3, 3)
    v, u = np.mgrid[0:240, 0:320].astype(np.float64)
    # The raw fisheye image: each pixel shows the scene where its undistorted ray points.
    raw_pixels = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
    normal = cv2.fisheye.undistortPoints(raw_pixels, K, np.asarray(D)).reshape(240, 320, 2)
    raw = np.clip(pattern(normal[..., 0], normal[..., 1]), 0, 255).astype(np.uint8)

    camera = convert.camera_info_to_camera(info)
    assert camera.rectifier is not None and camera.intrinsics.dist == ()
    pinhole = camera.image(raw).astype(np.float32)
    expected = pattern((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1])
    inner = (slice(30, -30), slice(40, -40))
    assert np.abs(pinhole[inner] - expected[inner]).mean() < 2.0
    # Read as plumb_bob (what the node did before), the same image is far off.
    assert np.abs(raw[inner].astype(np.float32) - expected[inner]).mean() > 10.0


def test_a_rectified_stream_uses_P_and_no_distortion():
    P = [280.0, 0.0, 150.0, 0.0, 0.0, 281.0, 118.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    info = camera_info_msg("plumb_bob", [0.2, -0.1, 0.0, 0.0, 0.0], P=P)
    raw = convert.camera_info_to_camera(info)
    assert raw.intrinsics.dist == (0.2, -0.1, 0.0, 0.0, 0.0) and raw.intrinsics.fx == 300.0
    rect = convert.camera_info_to_camera(info, rectified=True)
    assert rect.rectifier is None and rect.intrinsics.dist == ()
    assert (rect.intrinsics.fx, rect.intrinsics.fy, rect.intrinsics.cx, rect.intrinsics.cy) == (280.0, 281.0, 150.0, 118.0)
    info.p = [0.0] * 12
    with pytest.raises(ConversionError, match="P has no focal length"):
        convert.camera_info_to_camera(info, rectified=True)


def test_imu_orientation_checks():
    imu = Imu()
    imu.orientation.w = 1.0
    assert convert.imu_orientation(imu).tolist() == [0.0, 0.0, 0.0, 1.0]
    imu.orientation_covariance[0] = -1.0
    with pytest.raises(ConversionError, match="no orientation"):
        convert.imu_orientation(imu)
    imu = Imu()
    imu.orientation.x = float("nan")
    with pytest.raises(ConversionError, match="not finite"):
        convert.imu_orientation(imu)
    imu = Imu()
    imu.orientation.w = 0.0
    with pytest.raises(ConversionError, match="norm 0.000"):
        convert.imu_orientation(imu)


def test_nadir_mount_points_the_camera_down_and_composes_with_the_imu():
    R_bc = convert.mount_rotation(NADIR_MOUNT_XYZW)
    level_north = matrix_to_quaternion(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float))  # body x = North
    att = attitude_from_imu(level_north, R_bc)
    assert att.pitch == pytest.approx(90.0)
    # Gimbal mode: the orientation is the camera's own, the mount is identity.
    truth = Attitude(30.0, 45.0, 2.0)
    back = attitude_from_imu(matrix_to_quaternion(camera_to_world(truth)), np.eye(3))
    assert back.as_tuple() == pytest.approx(truth.as_tuple())
    with pytest.raises(ConversionError, match="unit quaternion"):
        convert.mount_rotation([0.0, 0.0, 0.0, 2.0])


def test_priors_from_pose_and_navsatfix():
    from geometry_msgs.msg import Point

    cov = np.diag([4.0, 9.0, 1.0, 0, 0, 0]).ravel()
    p = convert.pose_prior(5, Point(x=1.0, y=2.0, z=3.0), cov, default_sigma_m=10.0)
    assert p.position.tolist() == [1.0, 2.0, 3.0] and p.sigma_m == 3.0
    assert convert.pose_prior(5, Point(), np.zeros(36), 7.0).sigma_m == 7.0
    # a tilted ellipse: its major axis, sqrt(7) = 2.65 m, not the larger diagonal term (2.0 m)
    tilted = np.zeros((6, 6))
    tilted[:2, :2] = [[4.0, 3.0], [3.0, 4.0]]
    assert convert.pose_prior(5, Point(), tilted.ravel(), 10.0).sigma_m == pytest.approx(np.sqrt(7.0))
    fix = NavSatFix(latitude=48.0, longitude=11.0, altitude=600.0)
    fix.status.status = NavSatStatus.STATUS_FIX
    prior = convert.navsat_prior(fix, lambda llh: np.asarray(llh).reshape(1, 3) * 2, default_sigma_m=12.0)
    assert prior.position.tolist() == [96.0, 22.0, 1200.0] and prior.sigma_m == 12.0
    fix.status.status = NavSatStatus.STATUS_NO_FIX
    with pytest.raises(ConversionError, match="no fix"):
        convert.navsat_prior(fix, lambda llh: llh, 1.0)


# -- outputs ---------------------------------------------------------------------


def _result(R_wc: np.ndarray, cov: np.ndarray) -> LocalizationResult:
    return LocalizationResult(True, Status.OK, "", 7, position_enu=np.array([10.0, 20.0, 100.0]), R_wc=R_wc,
                              covariance=cov)


def test_output_pose_applies_mount_and_lever_arm_with_covariance():
    R_bc = convert.mount_rotation(NADIR_MOUNT_XYZW)
    R_wb = quaternion_to_matrix(matrix_to_quaternion(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)))
    cov = np.diag([0.04, 0.04, 0.09, 1e-4, 1e-4, 4e-4])
    t_bc = np.array([0.5, 0.0, -0.1])
    pose = convert.output_pose(_result(R_wb @ R_bc, cov), R_bc, t_bc)
    assert np.allclose(quaternion_to_matrix(pose.quaternion), R_wb)
    assert np.allclose(pose.position, np.array([10.0, 20.0, 100.0]) - R_wb @ t_bc)
    assert np.all(np.linalg.eigvalsh(pose.covariance) > 0)
    # A yaw uncertainty moves a forward lever arm sideways: the position variance grows.
    assert pose.covariance[0, 0] > cov[0, 0]
    assert np.allclose(convert.output_pose(_result(R_wb @ R_bc, cov), R_bc, np.zeros(3)).covariance, cov)


def test_navsatfix_sets_status_service_and_enu_covariance():
    cov = np.diag([0.04, 0.09, 0.25, 0, 0, 0])
    fix = convert.nav_sat_fix(Header(frame_id="map"), np.array([48.1, 11.5, 660.0]), cov)
    assert fix.status.status == NavSatStatus.STATUS_FIX and fix.status.service == NavSatStatus.SERVICE_GPS
    assert fix.position_covariance_type == NavSatFix.COVARIANCE_TYPE_KNOWN
    assert list(fix.position_covariance) == pytest.approx([0.04, 0, 0, 0, 0.09, 0, 0, 0, 0.25])
    assert (fix.latitude, fix.longitude, fix.altitude) == (48.1, 11.5, 660.0)


def test_stamps_round_trip():
    ns = 1_700_000_123_456_789_012
    assert convert.stamp_to_ns(convert.ns_to_stamp(ns)) == ns
    assert convert.stamp_to_ns(Time(sec=3, nanosec=5)) == 3_000_000_005


def test_status_message_carries_counts_timings_and_reason():
    r = LocalizationResult(False, Status.REJECTED_INLIERS, "6 inliers < 12", 9, num_candidates=4096,
                           num_selected=1024, num_matches=80, num_inliers=6, inlier_ratio=0.075,
                           timings_ms={"detect": 700.0, "total": 2000.0})
    msg = convert.status_message(Header(), r, 1, 2500.0, 3)
    assert (msg.status, msg.reason, msg.success) == (msg.REJECTED_INLIERS, "6 inliers < 12", False)
    assert (msg.num_candidates, msg.num_selected, msg.num_matches, msg.num_inliers) == (4096, 1024, 80, 6)
    assert list(msg.stage_names) == ["detect", "total"] and list(msg.stage_ms) == [700.0, 2000.0]
    assert msg.frames_dropped == 3 and msg.prior_source == msg.PRIOR_ESTIMATOR and np.isnan(msg.mean_covis_all)
    assert not msg.depth_check_fired and np.isnan(msg.depth_check_invented_walls) and msg.fix_pass == "first"


def test_status_message_says_what_the_gate_and_the_refined_pass_did():
    r = LocalizationResult(True, Status.OK, "", 9, depth_check=DepthCheck(0.62, 0.3, True), fix_pass="refined",
                           render_from="track")
    msg = convert.status_message(Header(), r, 2, 800.0, 0)
    assert msg.depth_check_fired and msg.depth_check_invented_walls == pytest.approx(0.62)
    assert (msg.fix_pass, msg.refine_detail, msg.render_from) == ("refined", "", "track")


def test_status_message_says_whether_the_frame_was_tracked_and_why_a_track_was_lost():
    r = LocalizationResult(True, Status.OK, "", 9, tracking="relocalized", track_lost="rejected_inliers: 6 < 25")
    msg = convert.status_message(Header(), r, 2, 80.0, 0)
    assert (msg.tracking, msg.track_lost) == ("relocalized", "rejected_inliers: 6 < 25")
    failed = convert.status_message(Header(), LocalizationResult(False, Status.BAD_INPUT, "x", 9), 0, 1.0, 0)
    assert (failed.tracking, failed.track_lost) == ("full", "")


def test_status_constants_mirror_the_core_status():
    from deco_msgs.msg import LocalizationStatus

    for s in Status:
        assert getattr(LocalizationStatus, s.name) == s.value


# -- pairing ---------------------------------------------------------------------

Q = np.array([0.0, 0.0, 0.0, 1.0])
S = 1_000_000_000


def test_image_before_imu_waits_for_the_bracketing_sample():
    p = ImageAttitudePairer(max_age_s=0.05, timeout_s=0.5)
    assert p.add_attitude(S - 5_000_000, Q, now_s=0.0) == []
    assert p.add_image(S, "img", now_s=0.0) == []  # the sample after the stamp may be nearer
    ready = p.add_attitude(S + 2_000_000, Q * 2, now_s=0.01)
    assert len(ready) == 1 and ready[0].image == "img" and ready[0].attitude_dt_s == pytest.approx(0.002)


def test_imu_before_image_pairs_at_once():
    p = ImageAttitudePairer(max_age_s=0.05, timeout_s=0.5)
    for k in range(-3, 4):
        p.add_attitude(S + k * 5_000_000, Q, now_s=0.0)
    (ready,) = p.add_image(S + 1_000_000, "img", now_s=0.0)
    assert ready.orientation is not None and ready.attitude_dt_s == pytest.approx(-0.001)


def test_stale_or_missing_imu_is_released_with_a_reason_after_the_timeout():
    p = ImageAttitudePairer(max_age_s=0.05, timeout_s=0.5)
    assert p.add_image(S, "a", now_s=0.0) == []
    (missing,) = p.poll(now_s=0.6)
    assert missing.orientation is None and "no attitude" in missing.reason
    p.add_attitude(S - 2 * S, Q, now_s=1.0)
    p.reject_attitude("orientation quaternion is not finite: [nan, 0.0, 0.0, 1.0]")
    p.add_image(S, "b", now_s=1.0)
    (stale,) = p.poll(now_s=1.6)
    assert stale.orientation is None and "-2.000 s" in stale.reason and "not finite" in stale.reason


def test_stamped_buffer_keeps_stamp_order_and_evicts_the_oldest_arrival():
    b = StampedBuffer(capacity=3)
    for s in (30, 10, 20, 40):
        b.add(s, s)
    assert b.stamps == [10, 20, 40]  # 30 arrived first, so it went first
    assert b.latest_at(35) == (20, 20) and b.latest_at(5) is None and b.nearest(36) == (40, 40)


def _imu_then_images(p, imu_stamps_ns, image_stamps_ns, clock_ns=0):
    """Feed IMU samples and images in stamp order, as a player would; returns the released frames."""
    events = sorted([(t, 0) for t in imu_stamps_ns] + [(t, 1) for t in image_stamps_ns])
    released, now = [], 0.0
    for t, kind in events:
        now += 0.001
        if kind == 0:
            released += p.add_attitude(t, Q, now, clock_ns or t)
        else:
            released += p.add_image(t, "img", now)
    return released + p.poll(now + 10.0)


def test_pairing_recovers_at_once_after_a_backwards_clock_jump():
    """2000 IMU samples at 100-110 s, then the clock restarts at 10 s for 20 s."""
    p = ImageAttitudePairer(max_age_s=0.05, timeout_s=0.5)
    first = [100 * S + k * S // 200 for k in range(2000)]
    _imu_then_images(p, first, [])
    second = [10 * S + k * S // 100 for k in range(2000)]
    images = [10 * S + k * S + S // 2 for k in range(20)]
    released = _imu_then_images(p, second, images)
    assert len(released) == 20 and sum(r.orientation is not None for r in released) >= 19
    assert any("jumped back" in f for f in p.time_faults)


def test_a_far_future_stamp_is_discarded_and_pairing_goes_on():
    p = ImageAttitudePairer(max_age_s=0.05, timeout_s=0.5)
    p.add_attitude(10_000 * S, Q, now_s=0.0, clock_ns=10 * S)   # one sample 2.8 hours ahead
    assert p.time_faults and "ahead of the clock" in p.time_faults[0]
    imu = [10 * S + k * S // 100 for k in range(2000)]
    released = _imu_then_images(p, imu, [10 * S + k * S + S // 2 for k in range(19)])
    assert len(released) == 19 and all(r.orientation is not None for r in released)
    assert all(abs(r.attitude_dt_s) <= 0.01 for r in released)


def test_images_from_before_a_jump_are_released_with_a_reason():
    p = ImageAttitudePairer(max_age_s=0.05, timeout_s=0.5)
    _imu_then_images(p, [100 * S + k * S // 200 for k in range(400)], [])
    assert p.add_image(103 * S, "late", now_s=0.0) == []           # waits for its bracket
    (late,) = p.add_attitude(10 * S, Q, now_s=0.01, clock_ns=10 * S)   # the clock restarts: released at once
    assert late.image == "late" and late.orientation is None and "IMU missing or stale" in late.reason


def test_prior_buffer_resets_on_a_jump_and_refuses_far_future_stamps():
    b = StampedBuffer(capacity=200, jump_reset_s=1.0, max_future_s=10.0)
    assert all(b.add(100 * S + k * S, k, clock_ns=100 * S + k * S) is Added.KEPT for k in range(5))
    assert b.add(10 * S, "after", clock_ns=10 * S) is Added.RESET and b.stamps == [10 * S]
    assert b.add(10 * S + 3600 * S, "far", clock_ns=10 * S) is Added.FUTURE and b.stamps == [10 * S]
    assert b.add(10 * S + 3600 * S, "far", clock_ns=0) is Added.KEPT  # no clock yet (sim time): kept


# -- worker ----------------------------------------------------------------------


def test_latest_slot_replaces_and_counts_drops():
    slot = LatestSlot()
    assert slot.put(1) is None
    assert slot.put(2) == 1 and slot.put(3) == 2
    assert slot.take() == 3 and slot.dropped == 2
    slot.close()
    assert slot.take() is None


def test_worker_survives_a_failing_handler():
    seen, done = [], threading.Event()

    def handle(item):
        if item == "boom":
            raise RuntimeError("bug")
        seen.append(item)
        done.set()

    w = Worker(handle)
    w.start()
    w.slot.put("boom")
    while w.slot._item is not None:  # wait until the failing item was taken
        threading.Event().wait(0.01)
    w.slot.put("ok")
    assert done.wait(5.0)
    w.stop()
    assert seen == ["ok"]


def test_stop_starts_no_queued_frame_and_does_not_wait_for_a_long_one():
    started, release = [], threading.Event()

    def handle(item):
        started.append(item)
        release.wait(10.0)

    w = Worker(handle)
    w.start()
    w.slot.put("running")
    while not started:
        threading.Event().wait(0.01)
    w.slot.put("queued")
    t0 = time.monotonic()
    discarded, finished = w.stop(timeout_s=0.3)
    assert time.monotonic() - t0 < 2.0
    assert (discarded, finished) == (1, False)
    release.set()
    w._thread.join(5.0)
    assert started == ["running"], "a frame queued before stop() was started after it"


# -- diagnostics -----------------------------------------------------------------


def test_diagnostics_levels():
    agg = DiagnosticsAggregator(DiagnosticsThresholds(window_s=10.0, error_after_failures=3))
    inputs, loc = agg.entries(0.0)
    assert inputs.level == WARN and loc.level == OK  # nothing received yet
    for t in range(5):
        agg.image(float(t))
        agg.imu(float(t))
    agg.camera_info()
    agg.frame(4.0, True, "OK", "", 800.0)
    inputs, loc = agg.entries(4.5)
    assert inputs.level == OK and loc.level == OK and loc.values["latency_median_ms"] == "800"
    agg.dropped(4.6)
    assert agg.entries(4.7)[1].level == WARN
    for _ in range(3):
        agg.frame(5.0, False, "OUTSIDE_MAP", "prior outside the map", 100.0)
    inputs, loc = agg.entries(5.0)
    assert loc.level == ERROR and "OUTSIDE_MAP: prior outside the map" in loc.message
    assert agg.entries(30.0)[0].level == ERROR  # images stopped after frames came
    msg = diagnostic_array(Header(), "deco_node", agg.entries(30.0))
    assert [s.name for s in msg.status] == ["deco_node: inputs", "deco_node: localization"]
    assert msg.status[1].level == ERROR


def test_diagnostics_warn_on_late_fixes_and_error_on_worker_failures():
    agg = DiagnosticsAggregator()  # the node's defaults: 1000 ms, the most PX4 AuxGlobalPosition takes
    agg.frame(1.0, True, "OK", "", 1200.0)
    loc = agg.entries(1.5)[1]
    assert loc.level == WARN and "median latency 1200 ms > 1000 ms" in loc.message
    agg.worker_error(2.0, "RuntimeError: bug")
    loc = agg.entries(2.5)[1]
    assert loc.level == ERROR and "RuntimeError: bug" in loc.message and loc.values["worker_errors"] == "1"
    assert agg.entries(20.0)[1].level != ERROR  # out of the window: the count stays, the level recovers


def test_diagnostics_count_the_depth_gate_and_the_refined_fixes():
    agg = DiagnosticsAggregator()
    agg.frame(1.0, True, "OK", "", 500.0, check_fired=True, refined=True)
    agg.frame(2.0, True, "OK", "", 500.0, check_fired=False, refined=False)
    agg.frame(3.0, False, "PNP_FAILED", "x", 500.0, check_fired=None, refined=True)
    values = agg.entries(3.5)[1].values
    assert (values["depth_checks"], values["depth_check_fired"], values["refined_fixes"]) == ("2", "1", "1")


def test_diagnostics_count_tracked_and_relocalized_frames_and_the_last_track_lost():
    agg = DiagnosticsAggregator()
    agg.frame(1.0, True, "OK", "", 90.0, tracking="full")
    agg.frame(1.2, True, "OK", "", 90.0, tracking="tracked")
    agg.frame(1.4, True, "OK", "", 90.0, tracking="relocalized", track_lost="rejected_innovation: 9 m")
    agg.frame(1.6, False, "PNP_FAILED", "x", 90.0, tracking="relocalized", track_lost="pnp_failed: y")
    agg.frame(1.8, True, "OK", "", 90.0, tracking="tracked")
    values = agg.entries(2.0)[1].values
    assert (values["tracked_frames"], values["relocalized_frames"]) == ("2", "2")
    assert values["last_track_lost"] == "pnp_failed: y"


def test_diagnostics_count_frames_answered_by_another_bin_or_level():
    agg = DiagnosticsAggregator()
    agg.frame(1.0, True, "OK", "", 90.0, tracking="tracked")
    agg.frame(1.2, True, "OK", "", 90.0, tracking="tracked", reference_substitute="yaw bin 3 answered for bin 4")
    agg.frame(1.4, True, "OK", "", 90.0, tracking="tracked")
    values = agg.entries(2.0)[1].values
    assert values["reference_substitutes"] == "1"
    assert values["last_reference_substitute"] == "yaw bin 3 answered for bin 4"


# -- image size limits -----------------------------------------------------------


def test_compressed_image_size_is_read_from_png_and_jpeg_headers():
    import cv2

    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".png", ".jpg"):
        ok, data = cv2.imencode(ext, img)
        assert ok and convert.compressed_image_size(data.tobytes()) == (53, 37), ext
    assert convert.compressed_image_size(b"GIF89a....") is None


def test_an_oversized_png_is_refused_before_decoding():
    """A 20000x20000 PNG of a few hundred KiB: refused from its header, not decoded."""
    import cv2
    import tracemalloc

    ok, data = cv2.imencode(".png", np.zeros((20000, 20000), np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok and data.nbytes < 2_000_000
    msg = CompressedImage(format="png", data=data.tobytes())
    tracemalloc.start()
    with pytest.raises(convert.ConversionError, match="20000x20000 = 400.0 MP, more than image.max_pixels 40 MP"):
        convert.compressed_to_array(msg, max_pixels=40_000_000)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20_000_000, peak
    with pytest.raises(convert.ConversionError, match="CameraInfo says 640x480"):
        ok, small = cv2.imencode(".png", np.zeros((48, 64, 3), np.uint8))
        convert.compressed_to_array(CompressedImage(format="png", data=small.tobytes()), expected=(640, 480))


def test_a_raw_image_of_another_size_than_camera_info_is_refused():
    with pytest.raises(convert.ConversionError, match="image is 5x4, CameraInfo says 640x480"):
        convert.image_to_array(image_msg(RGB, "rgb8"), expected=(640, 480))
    with pytest.raises(convert.ConversionError, match="more than image.max_pixels"):
        convert.image_to_array(image_msg(RGB, "rgb8"), max_pixels=7)


# -- flight stacks: priors in other frames, PX4 messages ---------------------------


def test_a_prior_in_the_autopilots_tangent_frame_is_converted_to_the_map_frame():
    from geometry_msgs.msg import Point

    from deco_core.tangent import TangentFrame

    frame = TangentFrame(48.1375, 11.5708, 600.0)
    shift = np.array([30.0, -20.0, 5.0])  # the tangent origin in a stand-in map frame
    to_map = lambda enu: np.asarray(enu) + shift  # noqa: E731
    cov = np.eye(6).ravel()
    prior = convert.pose_prior(1, Point(x=1.0, y=2.0, z=3.0), cov, 10.0, "odom_ned_origin", "odom_ned_origin", to_map)
    np.testing.assert_allclose(prior.position, [31.0, -18.0, 8.0])
    with pytest.raises(ConversionError, match=r"expected 'map' \(prior\.frame_id\)"):
        convert.pose_prior(1, Point(x=1.0, y=2.0, z=3.0), cov, 10.0, "odom", "map")
    assert frame.enu_from_llh(frame.llh_from_enu([1.0, 2.0, 3.0]))[0] == pytest.approx([1.0, 2.0, 3.0], abs=1e-6)


def test_quaternion_stamped_and_imu_attitude_samples():
    from geometry_msgs.msg import QuaternionStamped

    msg = QuaternionStamped(header=Header(stamp=Time(sec=5, nanosec=7)))
    msg.quaternion.z, msg.quaternion.w = np.sin(0.3), np.cos(0.3)
    stamp, q = convert.attitude_sample(msg)
    assert stamp == 5_000_000_007 and q == pytest.approx([0.0, 0.0, np.sin(0.3), np.cos(0.3)])
    with pytest.raises(ConversionError, match="not supported"):
        convert.attitude_sample(NavSatFix())


def test_px4_vehicle_attitude_is_frd_in_ned_with_w_first():
    from px4_msgs.msg import VehicleAttitude

    from deco_ros import px4

    # Yaw 90 degrees in NED: nose east. q = (w, x, y, z) = (cos 45, 0, 0, sin 45).
    msg = VehicleAttitude(timestamp=2_000_000, timestamp_sample=1_999_000,
                          q=[np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    stamp, q = px4.attitude_sample(msg)
    assert stamp == 1_999_000_000
    R = quaternion_to_matrix(q)
    np.testing.assert_allclose(R @ [1.0, 0, 0], [1.0, 0, 0], atol=1e-6)   # body forward: east
    np.testing.assert_allclose(R @ [0, 1.0, 0], [0, 1.0, 0], atol=1e-6)   # body left: north
    np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-6)   # body up: up
    with pytest.raises(ConversionError, match="norm"):
        px4.attitude_sample(VehicleAttitude(timestamp=1, q=[0.1, 0.0, 0.0, 0.0]))
    with pytest.raises(ConversionError, match="no timestamp"):
        px4.attitude_sample(VehicleAttitude(q=[1.0, 0.0, 0.0, 0.0]))
    # PX4 boot time (seconds since power-on) against a synchronised clock (2023 here).
    boot = VehicleAttitude(timestamp=95_000_000, timestamp_sample=95_000_000, q=[1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ConversionError, match="UXRCE_DDS_SYNCT"):
        px4.attitude_sample(boot, now_ns=1_700_000_000 * 10**9)
    assert px4.attitude_sample(msg, now_ns=1_999_000_000 + 10**9)[0] == 1_999_000_000


def test_px4_time_sync_modes_hardware_and_sitl():
    """What PX4 stamps in each mode. The uXRCE-DDS client adds its time offset to every
    outgoing timestamp and timestamp_sample (PX4-Autopilot Tools/msg/templates/ucdr/msg.h.em);
    the offset is the agent synchronisation only while UXRCE_DDS_SYNCT > 0
    (src/modules/uxrce_dds_client/uxrce_dds_client.cpp, _synchronize_timestamps, commit
    7ce71a1015787c9e5c8c7187f8e2626e97fe3cf4), and in Gazebo SITL PX4's clock is the
    simulation's (src/modules/simulation/gz_bridge/GZBridge.cpp clockCallback ->
    px4_clock_settime, commit b850f770eb26f73920fc067702dfb9d004454cf4). PX4's ROS 2 guide
    (docs/en/ros2/user_guide.md, "ROS, Gazebo and PX4 time synchronization", commit
    b5b3389343d5f9a7dd458daef39b61eb4912d9f6): nodes on Gazebo's /clock with
    use_sim_time, UXRCE_DDS_SYNCT = 0."""
    from px4_msgs.msg import VehicleAttitude

    from deco_ros import px4
    from deco_ros.node_parameters import PX4_TIME_SYNC

    assert set(PX4_TIME_SYNC) == set(px4.TIME_SYNC_EXPECTS) == set(px4.TIME_SYNC_FIX)
    q = [1.0, 0.0, 0.0, 0.0]
    unix_ns = 1_700_000_000 * 10**9
    sim_ns = 125 * 10**9   # 125 s into the simulation
    # hardware: SYNCT 1, PX4 stamps in this computer's (Unix) clock.
    synced = VehicleAttitude(timestamp=unix_ns // 1000 + 5, timestamp_sample=unix_ns // 1000, q=q)
    assert px4.attitude_sample(synced, unix_ns + 10**7, "hardware")[0] == unix_ns
    # sitl: SYNCT 0, PX4 stamps sim-time microseconds, the node on /clock.
    sitl = VehicleAttitude(timestamp=sim_ns // 1000 + 5, timestamp_sample=sim_ns // 1000, q=q)
    assert px4.attitude_sample(sitl, sim_ns + 10**7, "sitl")[0] == sim_ns
    # The documented SITL mistake, SYNCT 1 with the node on sim time: OS-clock stamps against
    # sim time. The advice names SYNCT 0 (old: "set UXRCE_DDS_SYNCT = 1", which it already was).
    with pytest.raises(ConversionError, match="UXRCE_DDS_SYNCT = 0"):
        px4.attitude_sample(synced, sim_ns, "sitl")
    with pytest.raises(ConversionError, match="UXRCE_DDS_SYNCT = 1"):
        px4.attitude_sample(sitl, unix_ns, "hardware")
    # The start-up line says the mode and what it expects; sitl off sim time cannot pair.
    line = px4.time_sync_line("sitl", True)
    assert "px4.time_sync sitl" in line and "UXRCE_DDS_SYNCT = 0" in line and "sim time" in line
    assert "UXRCE_DDS_SYNCT = 1" in px4.time_sync_line("hardware", False)
    with pytest.raises(ValueError, match="use_sim_time"):
        px4.time_sync_line("sitl", False)


def test_px4_outputs_carry_the_fix_in_px4_units_and_frames():
    from deco_ros import px4

    cov = np.diag([4.0, 9.0, 16.0, 1e-4, 4e-4, 9e-4])
    g = px4.global_position(1_700_000_000_123_456_789, 1_700_000_000_500_000_000, np.array([48.1, 11.5, 650.0]),
                            cov, 47.5)
    assert (g.timestamp_sample, g.timestamp) == (1_700_000_000_123_456, 1_700_000_000_500_000)
    assert (g.lat, g.lon) == (48.1, 11.5) and g.alt == pytest.approx(602.5) and g.alt_ellipsoid == pytest.approx(650.0)
    assert g.eph == pytest.approx(3.0) and g.epv == pytest.approx(4.0) and g.lat_lon_valid and g.alt_valid
    R = quaternion_to_matrix(np.array([0.1, -0.05, 0.3, 0.95]) / np.linalg.norm([0.1, -0.05, 0.3, 0.95]))
    o = px4.vehicle_odometry(1_000_000, 2_000_000, np.array([10.0, 20.0, -30.0]), R, cov, 73)
    assert o.pose_frame == o.POSE_FRAME_NED and o.quality == 73
    np.testing.assert_allclose(o.position_variance, [9.0, 4.0, 16.0])      # N, E, D
    np.testing.assert_allclose(o.orientation_variance, [4e-4, 1e-4, 9e-4])
    enu, R_back = px4.enu_from_vehicle_odometry(o)
    np.testing.assert_allclose(enu, [20.0, 10.0, 30.0], atol=1e-5)
    np.testing.assert_allclose(R_back, R, atol=1e-6)
    assert np.isnan(o.velocity[0])
