"""The live deco_node: bags replayed through real rclpy topics (mcap and sqlite3, Image
and CompressedImage, IMU and gimbal attitude), bad input on a running node, and
parameter validation at start-up. No mocks: the node, the executor and the bags are
the real ones."""

import itertools
import os
import subprocess
import sys
import re
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, Imu, NavSatFix, NavSatStatus
from std_msgs.msg import Header

import rclpy
from deco_core.attitude import angle_between_deg, camera_to_world, matrix_to_quaternion, quaternion_to_matrix
from deco_core.config import load_config
from deco_core.localizer import Status
from deco_ros import convert
from deco_ros.ground.bag import DEFAULT_START_NS, BagOptions, BagTopics, build_bag, scene_frame
from deco_ros.ground.bag_eval import evaluate, read_outputs
from deco_ros.managed_node import ManagedDecoNode
from deco_ros.node import DecoNode, StartupError
from deco_ros.ground.replay import ReplayOptions, replay
from deco_tools.evaluate import PriorNoise, frame_from_record, summarize_results

pytestmark = [pytest.mark.ros, pytest.mark.models]

NOISE = PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0)
RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


@pytest.fixture(scope="module")
def offline(scene, localizers):
    """`deco localize` on the same frames with the same prior noise and the node's defaults."""
    localizer = localizers(load_config())
    return [localizer.localize(frame_from_record(r, NOISE)) for r in scene.frames]


def _replay(scene, tmp_path, bag_options: BagOptions, **replay_kwargs):
    bag = tmp_path / "in"
    build_bag(scene.info.root, bag, bag_options)
    run = replay(bag, tmp_path / "out", ReplayOptions(lockstep=True, **replay_kwargs))
    return bag, run


def _check_outputs(bag, out, refmap, frames: int, min_fixes: int, pose_frame: str = "base_link"):
    outputs, _ = read_outputs(bag, out)
    image_stamps = {s for s, f in outputs.items() if f.truth_xy is not None}
    assert len(image_stamps) == frames
    # Every output is stamped with its image: nothing keyed by another stamp.
    assert set(outputs) == image_stamps
    statuses = [f.status for f in outputs.values() if f.status is not None]
    assert len(statuses) == frames, "one LocalizationStatus per frame"
    fixes = [f for f in outputs.values() if f.fix is not None]
    assert len(fixes) >= min_fixes, [(s.status, s.reason) for s in statuses if not s.success]
    for f in fixes:
        assert f.pose is not None and f.pose_cov is not None and f.status.success
        cov = np.asarray(f.pose_cov.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(cov, cov.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        fix = f.fix
        assert fix.status.status == NavSatStatus.STATUS_FIX and fix.status.service == NavSatStatus.SERVICE_GPS
        assert fix.position_covariance_type == NavSatFix.COVARIANCE_TYPE_KNOWN
        local = refmap.wgs84_to_local(np.array([fix.latitude, fix.longitude, fix.altitude]))[0]
        p = f.pose.pose.position
        np.testing.assert_allclose(local, [p.x, p.y, p.z], atol=0.01)
        # Poses are in the map frame; the fix, the odometry's child and the status name the posed frame.
        assert f.pose.header.frame_id == f.odometry.header.frame_id == "map"
        assert f.fix.header.frame_id == f.odometry.child_frame_id == f.status.pose_frame == pose_frame
        o = f.odometry.pose.pose
        assert (o.position.x, o.position.y, o.position.z) == (p.x, p.y, p.z)
        assert list(f.odometry.twist.covariance)[::7] == [-1.0] * 6
    return outputs


def test_replayed_mcap_bag_matches_offline_localization(scene, refmap, offline, tmp_path):
    bag, run = _replay(scene, tmp_path, BagOptions(storage="mcap", noise=NOISE))
    n = len(scene.frames)
    assert run.images == n and run.node_returncode in (0, -2)
    fixed_offline = sum(r.success for r in offline)
    assert fixed_offline >= 0.75 * n, [r.reason for r in offline if not r.success]
    # lockstep: the node sees every frame with the offline inputs but the attitude, which
    # is the IMU sample paired with the image (the scene's own offline): a frame at the
    # gates' edge (11 inliers against 12) may go either way, no more than one
    _check_outputs(bag, run.out, refmap, n, min_fixes=fixed_offline - 1)
    report = evaluate(bag, run.out)
    assert report.frames == n and report.dropped == 0
    offline_t3 = summarize_results(offline, scene).t3
    assert abs(report.t3 - offline_t3) <= 100.0 / n + 1e-9, (report, offline_t3)  # that one frame at most
    assert report.latency_ms.median > 0


def test_real_rate_replay_stamps_every_output_with_its_image_and_counts_drops(scene, tmp_path):
    bag = tmp_path / "in"
    build_bag(scene.info.root, bag, BagOptions(noise=NOISE, frames=5))
    run = replay(bag, tmp_path / "out", ReplayOptions(rate=1.0, lockstep=False))
    outputs, published = read_outputs(bag, run.out)
    images = {s for s, f in outputs.items() if f.truth_xy is not None}
    assert len(images) == 5 and set(published) == images
    assert set(outputs) == images, "an output stamped with something other than an image stamp"
    statuses = [f.status for f in outputs.values() if f.status is not None]
    report = evaluate(bag, run.out)
    # every frame is either reported or counted as dropped by the latest-frame queue
    assert len(statuses) + report.dropped == 5, (len(statuses), report.dropped)
    assert report.dropped == max(int(st.frames_dropped) for st in statuses)
    for stamp in images:
        st = outputs[stamp].status
        if st is not None:
            assert convert.stamp_to_ns(st.header.stamp) == stamp and st.latency_ms > 0
    # latency = the localizer's own time + what the node and transport add around it
    if report.fixes:
        assert 0 < report.localizer_ms.median < report.latency_ms.median, report
        assert report.around_localizer_ms.median > 0, report
    # the node did the work of the run, in its own process, over about the bag's length
    assert run.cpu["process"]["node"]["cpu_s"] > 0 and run.cpu["wall_s"] >= 4.0, run.cpu
    # no map.features: one warning at start-up says so and what it costs
    assert run.log.read_text().count("no map feature database (map.features)") == 1


def test_sqlite3_bag_with_compressed_images(scene, refmap, tmp_path):
    bag, run = _replay(scene, tmp_path, BagOptions(storage="sqlite3", compressed=True, noise=NOISE, frames=3),
                       storage="sqlite3")
    assert (bag / "in.db3").exists() or any(bag.glob("*.db3"))
    _check_outputs(bag, run.out, refmap, 3, min_fixes=2)


def test_gimbal_mode_uses_the_camera_orientation_topic(scene, refmap, tmp_path):
    bag, run = _replay(scene, tmp_path, BagOptions(noise=NOISE, frames=3), overrides={"attitude.mode": "gimbal"})
    outputs = _check_outputs(bag, run.out, refmap, 3, min_fixes=2, pose_frame="camera_optical")
    params = (tmp_path / "out.params.yaml").read_text()
    assert "/gimbal/camera_orientation" in params
    # In gimbal mode the published orientation is the camera's own (no mount applied).
    truth = {DEFAULT_START_NS + r.stamp_ns: r for r in scene.frames}
    for stamp, f in outputs.items():
        if f.pose is not None:
            q = f.pose.pose.orientation
            dot = abs(np.dot([q.x, q.y, q.z, q.w], matrix_to_quaternion(truth[stamp].R_wc)))
            assert np.degrees(2 * np.arccos(min(dot, 1.0))) < 1.0


def test_gimbal_mode_takes_a_gimbal_frame_quaternion_stamped(scene, refmap, tmp_path):
    """What gimbal drivers publish: the gimbal frame (x along the optical axis, y left,
    z up) as QuaternionStamped. The pose published is the gimbal frame's, and says so."""
    bag, run = _replay(scene, tmp_path, BagOptions(noise=NOISE, frames=3), overrides={
        "attitude.mode": "gimbal", "attitude.type": "quaternion", "attitude.gimbal_frame": "gimbal",
        "topics.attitude": BagTopics().gimbal_attitude})
    outputs = _check_outputs(bag, run.out, refmap, 3, min_fixes=2, pose_frame="gimbal_link")
    truth = {DEFAULT_START_NS + r.stamp_ns: r for r in scene.frames}
    for stamp, f in outputs.items():
        if f.pose is not None:
            q = f.pose.pose.orientation
            R_w_gimbal = quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))
            # The gimbal's x axis is the optical axis (the camera's z).
            assert angle_between_deg(R_w_gimbal @ [1.0, 0, 0], truth[stamp].R_wc @ [0, 0, 1.0]) < 1.0
            assert angle_between_deg(R_w_gimbal @ [0, 0, 1.0], truth[stamp].R_wc @ [0, -1.0, 0]) < 1.0


# -- a live node fed message by message ------------------------------------------------


_live_domains = itertools.count()


def _private_domain() -> int:
    """A ROS domain of one LiveNode's own (200-232; the session's other ROS traffic is
    on 100-199, conftest.py): a replayed bag or another LiveNode never reaches it."""
    return 200 + (os.getpid() * 7 + next(_live_domains)) % 33


class LiveNode:
    """deco_node in this process beside a tester node, both on one executor thread, on
    a ROS domain of their own."""

    def __init__(self, scene, params_file=None, namespace="", node_class=DecoNode, **parameters):
        info = scene.info
        values = {
            "map.ortho": str(scene.ortho_path), "map.dsm": str(scene.dsm_path),
            "map.origin": [info.origin_easting, info.origin_northing, info.origin_height],
            "attitude.mode": "gimbal", "pairing.timeout_s": 0.5, "diagnostics.period_s": 0.2, "prior.frame": "map",
        }
        values.update(parameters)
        for topic in ("/camera/image_raw", "/camera/camera_info", "/imu/data", "/estimator/odom"):
            values[f"qos_overrides.{topic}.subscription.reliability"] = "reliable"
            values[f"qos_overrides.{topic}.subscription.depth"] = 200
        self.stamp = 1_700_000_000 * 10**9
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=_private_domain(),
                   args=["--ros-args", "--params-file", str(params_file)] if params_file else [])
        try:
            self.node = node_class(context=self.context, namespace=namespace,
                                   parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        except BaseException:
            rclpy.shutdown(context=self.context)
            raise
        from deco_msgs.msg import LocalizationStatus

        self.tester = rclpy.create_node("deco_tester", context=self.context)
        self.pubs = {name: self.tester.create_publisher(cls, topic, RELIABLE) for name, cls, topic in (
            ("image", Image, "/camera/image_raw"), ("info", CameraInfo, "/camera/camera_info"),
            ("imu", Imu, "/imu/data"), ("prior", Odometry, "/estimator/odom"))}
        self.lock = threading.Lock()
        self.statuses: dict[int, object] = {}
        self.diagnostics: list[DiagnosticArray] = []
        self.fixes: dict[int, NavSatFix] = {}
        self.tester.create_subscription(LocalizationStatus, "/deco_node/status", self._on_status, RELIABLE)
        self.tester.create_subscription(NavSatFix, "/deco_node/fix", self._on_fix, RELIABLE)
        self.tester.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, RELIABLE)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.tester)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        if node_class is DecoNode:  # a managed node subscribes once activated
            self.wait_subscribed()

    def wait_subscribed(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        expected = [p for name, p in self.pubs.items() if name != "info" or self.node.parameters.camera.use_camera_info]
        while not all(p.get_subscription_count() for p in expected):
            assert time.monotonic() < deadline, "deco_node did not subscribe"
            time.sleep(0.05)

    def _on_status(self, msg):
        with self.lock:
            self.statuses[convert.stamp_to_ns(msg.header.stamp)] = msg

    def _on_fix(self, msg):
        with self.lock:
            self.fixes[convert.stamp_to_ns(msg.header.stamp)] = msg

    def _on_diag(self, msg):
        with self.lock:
            self.diagnostics.append(msg)

    def status(self, stamp_ns: int, timeout_s: float = 120.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if stamp_ns in self.statuses:
                    return self.statuses[stamp_ns]
            time.sleep(0.02)
        raise AssertionError(f"no status for stamp {stamp_ns}")

    def received(self) -> tuple[int, int, int, bool]:
        """(priors, IMU accepted + rejected, images, CameraInfo seen) as the node counted them."""
        with self.node._diag_lock:
            d = self.node.diag
            return d.received["priors"], d.received["imu"] + d.imu_rejected, d.received["images"], d.camera_info_seen

    def wait_received(self, done, timeout_s: float = 30.0) -> None:
        """Wait until ``done(received())`` holds: inputs are delivered before what depends on them."""
        deadline = time.monotonic() + timeout_s
        while not done(self.received()):
            assert time.monotonic() < deadline, f"deco_node did not receive the inputs: {self.received()}"
            time.sleep(0.01)

    def diagnostic_value(self, key: str, contains: str, timeout_s: float = 10.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                for array in reversed(self.diagnostics):
                    for status in array.status:
                        for kv in status.values:
                            if kv.key == key and contains in kv.value:
                                return kv.value
            time.sleep(0.05)
        raise AssertionError(f"no /diagnostics value {key} containing {contains!r}")

    def close(self):
        self.node.close()
        self.executor.shutdown()
        self.thread.join(timeout=10)
        self.tester.destroy_node()
        rclpy.shutdown(context=self.context)


class Feeder:
    """Publishes scene frames (gimbal attitude and estimator prior with the NOISE errors)
    with stamps one second apart. Good frames are those the offline localizer fixes."""

    def __init__(self, live: LiveNode, scene, good_ids: list[int]):
        self.live, self.scene = live, scene
        self.k = 0
        self.good_ids = good_ids
        self.g = 0

    @property
    def stamp(self) -> int:
        return self.live.stamp

    def next_stamp(self) -> int:
        """Stamps one second apart, never reused on this node (feeders come and go)."""
        self.live.stamp += 10**9
        return self.live.stamp

    def header(self, stamp: int, frame_id: str = "camera_optical") -> Header:
        return Header(stamp=convert.ns_to_stamp(stamp), frame_id=frame_id)

    def camera_info(self):
        rec = self.scene.frames[0]
        self.live.pubs["info"].publish(convert.camera_info(self.header(self.stamp), rec.intrinsics))
        self.live.wait_received(lambda r: r[3])

    def imu(self, stamp: int, q_xyzw):
        msg = Imu(header=self.header(stamp))
        msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q_xyzw)
        self.live.pubs["imu"].publish(msg)

    def prior(self, stamp: int, position):
        msg = Odometry(header=self.header(stamp - 10**6, "map"))
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (float(v) for v in position)
        msg.pose.covariance = np.diag([100.0, 100.0, 100.0, 1e6, 1e6, 1e6]).ravel().tolist()
        self.live.pubs["prior"].publish(msg)

    def frame(self, image_msg=None, imu=True, quaternion=None, prior=None, index=None) -> int:
        """One frame: prior, attitude, then the image; returns its stamp."""
        rec = self.scene.frames[self.k % len(self.scene.frames) if index is None else index]
        self.k += 1
        stamp = self.next_stamp()
        noisy = frame_from_record(rec, NOISE)
        priors, imus, _, _ = self.live.received()
        self.prior(stamp, noisy.prior_position if prior is None else prior)
        if imu:
            # A gimbal reports against true north; the scene's attitude is against its grid.
            q = matrix_to_quaternion(scene_frame(self.scene.info).north.to_true(camera_to_world(noisy.attitude))) \
                if quaternion is None else quaternion
            self.imu(stamp, q)
        self.live.wait_received(lambda r: r[0] > priors and r[1] >= imus + int(imu))
        msg = convert.rgb_image(self.header(stamp), noisy.image) if image_msg is None else image_msg
        msg.header = self.header(stamp)
        self.live.pubs["image"].publish(msg)
        return stamp

    def good(self) -> None:
        index = self.good_ids[self.g % len(self.good_ids)]
        self.g += 1
        status = self.live.status(self.frame(index=index))
        assert status.success, (status.status, status.reason)


@pytest.fixture(scope="module")
def live(scene):
    node = LiveNode(scene)
    yield node
    node.close()


@pytest.fixture(scope="module")
def good_ids(offline):
    good = [i for i, r in enumerate(offline) if r.success]
    assert good, [r.reason for r in offline]
    return good


@pytest.fixture
def feeder(live, scene, good_ids):
    """A feeder on the shared node, after its CameraInfo: each test starts from a node
    that has one, whatever ran before."""
    feeder = Feeder(live, scene, good_ids)
    feeder.camera_info()
    return feeder


def test_at_a_high_convergence_site_the_attitude_reaches_the_localizer_in_the_map_grid(tmp_path, monkeypatch):
    """UTM 32N at 69.8 N, 19.4 E: grid north is 9.8 degrees east of true north. The
    gimbal reports yaw 30 degrees from true north; the localizer must get 30 + 9.8 - as
    a bearing clockwise from grid north - or every reference patch is rotated."""
    from types import SimpleNamespace

    from geotiffs import ortho_pattern, write_raster
    from pyproj import CRS, Transformer
    from rasterio.transform import from_origin

    from deco_core.attitude import Attitude
    from deco_core.localizer import LocalizationResult
    from deco_core.north import NorthAlignment, convergence_deg

    e0, n0 = 900_000.0, 7_780_000.0
    ortho = write_raster(tmp_path / "ortho.tif", ortho_pattern(200, 200), from_origin(e0 - 50, n0 + 50, 0.5, 0.5),
                         "EPSG:32632")
    dsm = write_raster(tmp_path / "dsm.tif", np.full((1, 60, 60), 30.0, np.float32),
                       from_origin(e0 - 60, n0 + 60, 2.0, 2.0), "EPSG:32632")
    lon, lat = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(e0, n0)
    convergence = convergence_deg(CRS.from_epsg(32632), lat, lon)
    assert convergence == pytest.approx(-9.81, abs=0.01)
    site = SimpleNamespace(ortho_path=ortho, dsm_path=dsm,
                           info=SimpleNamespace(origin_easting=e0, origin_northing=n0, origin_height=0.0))
    live = LiveNode(site, **{"camera.use_camera_info": False, "camera.intrinsics": [60.0, 60.0, 31.5, 23.5],
                             "camera.width": 64, "camera.height": 48})
    seen = []

    def capture(frame, debug=False):
        seen.append(frame.attitude)
        return LocalizationResult(False, Status.TOO_FEW_MATCHES, "captured by the test", stamp_ns=frame.stamp_ns)

    try:
        assert live.node.refmap.north.convergence_deg == pytest.approx(convergence, abs=1e-6)
        monkeypatch.setattr(live.node.localizer, "localize", capture)
        grid = Attitude(yaw=30.0 - convergence, pitch=45.0, roll=2.0)  # bearing 30 deg from true north
        true_north = NorthAlignment(convergence).to_true(camera_to_world(grid))
        feeder = Feeder(live, None, [])
        stamp = feeder.next_stamp()
        feeder.prior(stamp, [0.0, 0.0, 100.0])
        feeder.imu(stamp, matrix_to_quaternion(true_north))
        live.wait_received(lambda r: r[0] >= 1 and r[1] >= 1)
        live.pubs["image"].publish(convert.rgb_image(feeder.header(stamp), np.zeros((48, 64, 3), np.uint8)))
        assert live.status(stamp).reason == "captured by the test"
    finally:
        live.close()
    (attitude,) = seen
    assert attitude.yaw == pytest.approx(grid.yaw, abs=1e-6)
    assert (attitude.pitch, attitude.roll) == pytest.approx((45.0, 2.0), abs=1e-6)


def test_no_camera_info_yet_is_reported_then_frames_localize(scene, good_ids):
    fresh = LiveNode(scene)
    try:
        feeder = Feeder(fresh, scene, good_ids)
        status = fresh.status(feeder.frame())
        assert not status.success and status.status == Status.BAD_INPUT and "CameraInfo" in status.reason
        fresh.diagnostic_value("last_input_error", "CameraInfo")
        feeder.camera_info()
        feeder.good()
    finally:
        fresh.close()


BAD_IMAGES = {
    "wrong encoding": (lambda: Image(height=2, width=2, encoding="yuv444", step=6, data=bytes(12)), "yuv444"),
    "data length": (lambda: Image(height=4, width=5, encoding="rgb8", step=15, data=bytes(53)), "53 bytes"),
    "zero size": (lambda: Image(height=0, width=0, encoding="rgb8", step=0), "empty"),
}


@pytest.mark.parametrize("case", sorted(BAD_IMAGES))
def test_bad_image_is_reported_and_the_next_frame_localizes(live, feeder, case):
    make, needle = BAD_IMAGES[case]
    status = live.status(feeder.frame(image_msg=make()))
    assert not status.success and status.status == Status.BAD_INPUT and needle in status.reason, status.reason
    live.diagnostic_value("last_input_error", needle)
    feeder.good()


def test_an_oversized_image_is_refused_before_buffering_while_the_imu_keeps_arriving(live, feeder):
    from deco_ros.ground.replay import rss_mb

    rss0 = rss_mb(os.getpid())
    stamps = []
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:  # 200 Hz IMU, and an image claiming 20000x20000 every 0.25 s
        stamp = feeder.next_stamp()
        for k in range(50):
            feeder.imu(stamp - 10**9 + k * 5 * 10**6, [0.0, 0.0, 0.0, 1.0])
            time.sleep(0.005)
        huge = Image(height=20000, width=20000, encoding="rgb8", step=60000, data=bytes(16))
        huge.header = feeder.header(stamp)
        live.pubs["image"].publish(huge)
        stamps.append(stamp)
    for stamp in stamps:
        status = live.status(stamp)
        assert status.status == Status.BAD_INPUT and "image.max_pixels" in status.reason, status.reason
    assert rss_mb(os.getpid()) - rss0 < 100.0
    feeder.good()


def test_nan_quaternion_is_rejected_with_reason(live, feeder):
    status = live.status(feeder.frame(quaternion=[np.nan, 0.0, 0.0, 1.0]))
    assert not status.success and status.status == Status.NO_PRIOR
    assert "not finite" in status.reason, status.reason
    live.diagnostic_value("last_imu_rejection", "not finite")
    feeder.good()


def test_missing_imu_times_out_with_reason(live, feeder):
    status = live.status(feeder.frame(imu=False))
    assert not status.success and status.status == Status.NO_PRIOR and "IMU missing or stale" in status.reason
    live.diagnostic_value("last_failure", "IMU missing or stale")
    feeder.good()


def test_a_worker_failure_is_a_status_a_log_line_and_a_diagnostics_error(live, feeder, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("injected bug")

    monkeypatch.setattr(live.node.localizer, "localize", broken)
    status = live.status(feeder.frame())
    assert status.status == Status.INTERNAL_ERROR and "worker: RuntimeError: injected bug" in status.reason
    assert live.diagnostic_value("last_worker_error", "injected bug")
    with live.node._diag_lock:
        assert live.node.diag.worker_errors >= 1
    monkeypatch.undo()
    feeder.good()  # and the next frame is localized


def test_frame_outside_the_tile_is_reported(live, feeder):
    status = live.status(feeder.frame(prior=[50_000.0, -40_000.0, 100.0]))
    assert not status.success and status.status == Status.OUTSIDE_MAP, (status.status, status.reason)
    live.diagnostic_value("last_failure", "OUTSIDE_MAP")
    feeder.good()


def test_fix_stamps_are_image_stamps_and_status_counts_every_frame(live, feeder):
    # one at a time: a frame sent while another runs would wait and relocalize at the
    # cheaper budget (tracking.catch_up_wait_periods)
    stamps, statuses = [], []
    for send in (lambda: feeder.frame(index=feeder.good_ids[0]), lambda: feeder.frame(imu=False),
                 lambda: feeder.frame(index=feeder.good_ids[-1])):
        stamps.append(send())
        statuses.append(live.status(stamps[-1]))
    assert [s.success for s in statuses] == [True, False, True], [(s.status, s.reason) for s in statuses]
    deadline = time.monotonic() + 30
    while True:
        with live.lock:
            fixes = {s for s in stamps if s in live.fixes}
        if fixes == {stamps[0], stamps[2]} or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert fixes == {stamps[0], stamps[2]}, "a fix for each localized frame, stamped with its image, none other"
    with live.lock:
        for s in stamps:
            assert convert.stamp_to_ns(live.statuses[s].header.stamp) == s
        assert set(live.fixes) <= set(live.statuses)
        assert all(live.statuses[s].success for s in live.fixes)


def test_a_frame_queued_behind_a_running_one_reports_its_wait(live, feeder):
    """The second of two frames sent together waits in the latest-frame queue while the
    first runs: its status carries the wait (stage "wait", which the localizer's total
    leaves out and the latency includes; tracking.catch_up_wait_periods)."""
    stamps = [feeder.frame(index=feeder.good_ids[0]), feeder.frame(index=feeder.good_ids[-1])]
    statuses = [live.status(s) for s in stamps]
    stages = [dict(zip(st.stage_names, st.stage_ms)) for st in statuses]
    assert stages[1].get("wait", 0.0) > 1.0, stages[1]
    assert stages[1]["wait"] + stages[1]["total"] <= statuses[1].latency_ms + 1.0, (stages[1], statuses[1].latency_ms)


# -- parameters --------------------------------------------------------------------------


@pytest.mark.parametrize("name, value, needle", [
    ("covis.top_k", 5000, "covis.top_k"),
    ("gates.min_inlier_ratio", 1.5, "gates.min_inlier_ratio"),
    ("mode", "fast", "mode must be one of"),
    ("camera_mount.rotation", [0.0, 0.0, 0.0, 2.0], "unit quaternion"),
    ("prior.frame", "unset", "prior.type odometry needs prior.frame: map"),
])
def test_out_of_range_parameters_are_rejected_with_the_reason(scene, name, value, needle):
    with pytest.raises(StartupError, match=needle.replace(".", r"\.")):
        LiveNode(scene, **{name: value})


@pytest.mark.parametrize("name, value, needle", [
    ("map.featurs", "db", "unknown parameter map.featurs (did you mean map.features?)"),
    ("topics.imagee", "/cam", "unknown parameter topics.imagee (did you mean topics.image?)"),
    ("depth_gate.enabled", False, "depth_gate.enabled was renamed to depth_check.enabled"),
    ("prior.accept_no_fix", True, "prior.accept_no_fix was removed: MAVROS's global_position/global"),
])
def test_a_parameter_the_node_does_not_have_is_a_startup_error_naming_it(scene, name, value, needle):
    with pytest.raises(StartupError, match=re.escape(needle)):
        LiveNode(scene, **{name: value})


USER_CONFIG = "mode: baseline\nmodels:\n  pipeline: sift+mnn\ncovis:\n  top_k: 512\ngates:\n  min_inliers: 30\n"


def test_the_config_file_configures_the_running_node(scene, tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text(USER_CONFIG)
    live = LiveNode(scene, config_file=str(user))
    try:
        loc = live.node.localizer
        assert loc.config.mode == "baseline" and loc.config.covis.top_k == 512 and loc.config.gates.min_inliers == 30
        assert loc.detector.name == "sift" and loc.matcher.name == "mnn"
        assert loc.detector.num_features == 512 * loc.config.covis.candidate_multiplier   # the file's K
        # a parameter left alone reports what runs: the file's value
        assert live.node.get_parameter("covis.top_k").value == 512
        assert live.node.get_parameter("gates.min_inliers").value == 30
    finally:
        live.close()


def test_a_parameter_the_user_sets_overrides_the_config_file_from_a_namespaced_params_file(scene, tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text(USER_CONFIG)
    params = tmp_path / "node.yaml"
    params.write_text(f"/**:\n  ros__parameters:\n    config_file: {user}\n    covis.top_k: 256\n")
    live = LiveNode(scene, params_file=params, namespace="uav1")
    try:
        assert live.node.get_fully_qualified_name() == "/uav1/deco_node"
        cfg = live.node.localizer.config
        assert cfg.covis.top_k == 256 and cfg.mode == "baseline" and cfg.gates.min_inliers == 30
        assert live.node.get_parameter("covis.top_k").value == 256
    finally:
        live.close()


def test_a_bad_config_file_value_is_a_one_line_startup_error(scene, tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text("models:\n  detector: disk\n")
    with pytest.raises(StartupError, match="matcher 'lightglue-aliked' was trained for 'aliked-n16' features"):
        LiveNode(scene, config_file=str(user))


def test_the_managed_node_loads_at_configure_and_localizes_only_while_active(scene, good_ids):
    from rclpy.lifecycle import TransitionCallbackReturn

    live = LiveNode(scene, node_class=ManagedDecoNode)
    try:
        node = live.node
        assert not hasattr(node, "localizer"), "nothing loads before configure"
        assert live.pubs["image"].get_subscription_count() == 0
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.localizer is not None and live.pubs["image"].get_subscription_count() == 0
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        live.wait_subscribed()
        feeder = Feeder(live, scene, good_ids)
        feeder.camera_info()
        feeder.good()
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        deadline = time.monotonic() + 10
        while live.pubs["image"].get_subscription_count():
            assert time.monotonic() < deadline, "the deactivated node still subscribes"
            time.sleep(0.05)
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS and node.localizer is None
    finally:
        live.close()


def test_the_managed_node_refuses_to_configure_without_a_map(tmp_path):
    from rclpy.lifecycle import TransitionCallbackReturn

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=_private_domain())
    try:
        missing = tmp_path / "nope.tif"
        node = ManagedDecoNode(context=context, parameter_overrides=[
            Parameter("map.ortho", value=str(missing)), Parameter("map.dsm", value=str(missing))])
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert node._state_machine.current_state[1] == "unconfigured"
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_missing_map_file_exits_non_zero_with_a_clear_error(tmp_path):
    missing = tmp_path / "nope.tif"
    proc = subprocess.run([sys.executable, "-m", "deco_ros.node", "--ros-args", "-p", f"map.ortho:={missing}",
                           "-p", f"map.dsm:={missing}", "-p", "prior.frame:=map"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "cannot start" in proc.stderr and str(missing) in proc.stderr
    assert "Traceback" not in proc.stderr


# -- the start-up prior and the test-only hook --------------------------------------------


def _capturing_node(scene, monkeypatch, **parameters):
    """A LiveNode (intrinsics from parameters) whose localizer records the frames it is
    given in ``events`` and fails them."""
    from deco_core.localizer import LocalizationResult

    live = LiveNode(scene, **{"camera.use_camera_info": False, "camera.intrinsics": [60.0, 60.0, 31.5, 23.5],
                              "camera.width": 64, "camera.height": 48, **parameters})
    events = []

    def capture(frame, debug=False):
        events.append(("localize", frame))
        return LocalizationResult(False, Status.TOO_FEW_MATCHES, "captured by the test", stamp_ns=frame.stamp_ns)

    monkeypatch.setattr(live.node.localizer, "localize", capture)
    return live, events


def _frame_without_prior(live, feeder) -> int:
    """Attitude and image of a new stamp, no prior message; returns the stamp."""
    from deco_core.attitude import Attitude

    stamp = feeder.next_stamp()
    _, imus, _, _ = live.received()
    feeder.imu(stamp, matrix_to_quaternion(camera_to_world(Attitude(yaw=0.0, pitch=45.0, roll=0.0))))
    live.wait_received(lambda r: r[1] > imus)
    live.pubs["image"].publish(convert.rgb_image(feeder.header(stamp), np.zeros((48, 64, 3), np.uint8)))
    return stamp


@pytest.mark.parametrize("frame", ["local", "wgs84"])
def test_a_node_started_with_an_initial_position_takes_its_first_prior_from_it(scene, refmap, monkeypatch, frame):
    local = np.array([12.0, -8.0, 150.0])
    given = local if frame == "local" else refmap.local_to_wgs84(local)[0]
    live, events = _capturing_node(scene, monkeypatch, **{"prior.initial_position": [float(v) for v in given],
                                                          "prior.initial_frame": frame, "prior.initial_sigma_m": 40.0})
    try:
        status = live.status(_frame_without_prior(live, Feeder(live, None, [])))
    finally:
        live.close()
    assert status.reason == "captured by the test" and status.prior_source == status.PRIOR_INITIAL
    ((_, first),) = events
    np.testing.assert_allclose(first.prior_position, local, atol=1e-3)
    assert first.prior_sigma_m == 40.0


def test_the_displace_track_hook_moves_the_prediction_once_before_the_next_frame(scene, monkeypatch):
    live, events = _capturing_node(scene, monkeypatch, **{"prior.initial_position": [0.0, 0.0, 150.0],
                                                          "prior.initial_frame": "local"})
    try:
        node = live.node
        monkeypatch.setattr(node.localizer.track, "displace",
                            lambda offset, yaw: events.append(("displace", list(offset), yaw)))
        (bad,) = node.set_parameters([Parameter("test.displace_track", value=[1.0, 2.0])])
        assert not bad.successful and "4 finite numbers" in bad.reason
        (read_only,) = node.set_parameters([Parameter("covis.top_k", value=64)])
        assert not read_only.successful, "every other parameter is read-only"
        (ok,) = node.set_parameters([Parameter("test.displace_track", value=[20.0, 0.0, 0.0, 10.0])])
        assert ok.successful, ok.reason
        feeder = Feeder(live, None, [])
        for _ in range(2):
            live.status(_frame_without_prior(live, feeder))
    finally:
        live.close()
    assert [e[0] for e in events] == ["displace", "localize", "localize"]
    assert events[0][1:] == ([20.0, 0.0, 0.0], 10.0)
