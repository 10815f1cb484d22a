"""Flight-stack paths replayed through the live node: a PX4 v1.16 bag (VehicleAttitude
NED/FRD in, VehicleGlobalPosition on aux_global_position and VehicleOdometry out) and
a MAVROS bag (Imu, and as prior the EKF's local position: local_position/odom as
mavros 2.12.0, commit f8f462dd742056bfba96ddda33b129a75dc6de46,
mavros/src/plugins/local_position.cpp publishes it from LOCAL_POSITION_NED: ENU at the
EKF origin, frame_id 'map', zero covariance)."""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from deco_core.attitude import angle_between_deg, quaternion_to_matrix
from deco_core.tangent import TangentFrame
from deco_ros import convert, px4
from deco_ros.ground import bag as bag_module
from deco_ros.ground.bag import DEFAULT_START_NS, BagOptions, build_bag, flavour_topics
from deco_ros.ground.bag_eval import evaluate, read_outputs
from deco_ros.ground.commands import bag as bag_command
from deco_ros.ground.replay import ReplayOptions, msg_class, node_parameters, replay
from deco_tools.cli import main as deco
from deco_tools.evaluate import PriorNoise

NOISE = PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0)


def _messages(bag, topic: str) -> list:
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            return []  # (an empty connection list would read every topic)
        return [deserialize_message(bytes(raw), msg_class(c.msgtype)) for c, _, raw in reader.messages(connections=conns)]


def _orientation(q) -> np.ndarray:
    return quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))


FLAVOURS = {
    # flavour: (attitude topic and type, prior topic and type, the node's prior.type)
    "ros": (("/imu/data", "sensor_msgs/msg/Imu"), ("/estimator/odom", "nav_msgs/msg/Odometry"), "odometry"),
    "px4": (("/fmu/out/vehicle_attitude", "px4_msgs/msg/VehicleAttitude"),
            ("/fmu/out/vehicle_global_position", "px4_msgs/msg/VehicleGlobalPosition"), "px4"),
    # PX4 v1.18 sends the same messages on the same topics (tests/test_px4_versions.py)
    "px4-1.18": (("/fmu/out/vehicle_attitude", "px4_msgs/msg/VehicleAttitude"),
                 ("/fmu/out/vehicle_global_position", "px4_msgs/msg/VehicleGlobalPosition"), "px4"),
    "mavros": (("/mavros/imu/data", "sensor_msgs/msg/Imu"),
               ("/mavros/local_position/odom", "nav_msgs/msg/Odometry"), "odometry"),
}


def test_each_flavour_the_command_offers_builds_that_flight_stacks_bag(scene, tmp_path):
    assert set(bag_command.FLAVOURS) == set(bag_module.FLAVOURS) == set(FLAVOURS)
    for flavour, ((attitude, attitude_type), (prior, prior_type), node_prior_type) in FLAVOURS.items():
        out = tmp_path / flavour
        assert deco(["bag", "build", "--scene", str(scene.info.root), "--out", str(out), "--flavour", flavour,
                     "--frames", "1"]) == 0
        with Reader(out) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics[attitude] == attitude_type and topics[prior] == prior_type, topics
        # what the replayed node is told to subscribe to and how to read the prior
        values = node_parameters(out, ReplayOptions())
        assert (values["topics.attitude"], values["topics.prior"], values["prior.type"]) == \
            (attitude, prior, node_prior_type)
        assert values.get("attitude.type") == ("px4" if flavour.startswith("px4") else None)
        assert values.get("px4.msgs_version") == ("1.18" if flavour == "px4-1.18" else None)
    with pytest.raises(SystemExit) as refused:
        deco(["bag", "build", "--scene", str(scene.info.root), "--out", str(tmp_path / "dji"), "--flavour", "dji"])
    assert refused.value.code == 2 and not (tmp_path / "dji").exists()


@pytest.mark.ros
@pytest.mark.models
def test_a_px4_bag_gives_aux_global_positions_and_odometry_that_match_the_fixes(scene, refmap, tmp_path):
    bag = tmp_path / "px4"
    build_bag(scene.info.root, bag, BagOptions(noise=NOISE, frames=5, flavour="px4"))
    with Reader(bag) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
    assert topics["/fmu/out/vehicle_attitude"] == "px4_msgs/msg/VehicleAttitude"
    assert "/imu/data" not in topics
    run = replay(bag, tmp_path / "out", ReplayOptions(lockstep=True))
    outputs, _ = read_outputs(bag, run.out)
    fixes = {s: f for s, f in outputs.items() if f.fix is not None}
    report = evaluate(bag, run.out)
    assert report.px4_sample_age_ms is not None and 0 < report.px4_sample_age_ms.median < 60_000
    assert len(fixes) >= 4, [(f.status.status, f.status.reason) for f in outputs.values() if f.status is not None]
    aux = {m.timestamp_sample: m for m in _messages(run.out, "/fmu/in/aux_global_position")}
    odom = {m.timestamp_sample: m for m in _messages(run.out, "/fmu/in/vehicle_visual_odometry")}
    assert len(aux) == len(odom) == len(fixes)
    origin = TangentFrame(*refmap.local_to_wgs84(np.zeros(3))[0])
    for stamp, f in fixes.items():
        # Sample time: the image's, in microseconds of the synchronised clock.
        a, o = aux[stamp // 1000], odom[stamp // 1000]
        assert a.timestamp >= a.timestamp_sample and a.lat_lon_valid and a.alt_valid
        lat0 = np.radians(f.fix.latitude)
        north_m = np.radians(a.lat - f.fix.latitude) * 6.371e6
        east_m = np.radians(a.lon - f.fix.longitude) * 6.371e6 * np.cos(lat0)
        assert np.hypot(north_m, east_m) < 0.01
        # Heights: the bag's EKF2 writes alt = h - N and alt_ellipsoid = alt (no GNSS), the node is
        # told N (map.geoid_height_m); the scene's DSM is ellipsoidal, so N must not shift ~/fix.
        fix_local = refmap.wgs84_to_local([f.fix.latitude, f.fix.longitude, f.fix.altitude])[0]
        assert fix_local[2] == pytest.approx(f.pose.pose.position.z, abs=0.01)   # old: 47.5 m high
        assert a.alt_ellipsoid == pytest.approx(f.fix.altitude, abs=0.01)
        assert a.alt == pytest.approx(f.fix.altitude - bag_module.PX4_GEOID_HEIGHT_M, abs=0.01)
        # ~/fix's covariance is ENU against true north, the grid pose's rotated (old: the grid's);
        # eph is its horizontal major axis (old: the larger diagonal term).
        cov = np.asarray(f.fix.position_covariance).reshape(3, 3)
        grid = np.asarray(f.pose_cov.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(cov, refmap.north.covariance_to_true(grid)[:3, :3], rtol=1e-6, atol=1e-12)
        assert a.eph == pytest.approx(np.sqrt(np.linalg.eigvalsh(cov[:2, :2])[-1]), rel=1e-4)
        # The odometry, NED in the tangent frame at the map origin, back in the map frame:
        assert o.pose_frame == o.POSE_FRAME_NED
        enu, R_enu_flu = px4.enu_from_vehicle_odometry(o)
        local = refmap.wgs84_to_local(origin.llh_from_enu(enu))[0]
        p = f.pose.pose.position
        np.testing.assert_allclose(local, [p.x, p.y, p.z], atol=0.01)
        truth = f.truth.pose.position
        assert np.hypot(local[0] - truth.x, local[1] - truth.y) < 3.0
        # ... and its true-north attitude, rotated into the grid, is the published body pose.
        R_grid = refmap.north.to_grid(R_enu_flu)
        assert angle_between_deg(R_grid @ [1.0, 0, 0], _orientation(f.pose.pose.orientation) @ [1.0, 0, 0]) < 0.01
        assert angle_between_deg(R_grid @ [1.0, 0, 0], _orientation(f.truth.pose.orientation) @ [1.0, 0, 0]) < 2.0
        assert np.all(np.asarray(o.position_variance) > 0) and 1 <= o.quality <= 100


@pytest.mark.ros
@pytest.mark.models
def test_a_mavros_bag_localizes_from_the_ekf_local_position_of_gnss_denied_flight(scene, refmap, tmp_path):
    bag = tmp_path / "mavros"
    build_bag(scene.info.root, bag, BagOptions(noise=NOISE, frames=4, flavour="mavros"))
    topics = flavour_topics("mavros")
    priors = _messages(bag, topics.prior)
    # What local_position/odom carries: frame_id 'map' (frames.map too), no covariance.
    assert priors and all(m.header.frame_id == "map" and not any(m.pose.covariance) for m in priors)
    values = node_parameters(bag, ReplayOptions())
    assert values["prior.frame"] == "tangent" and values["prior.frame_origin"] == values["local.origin"]
    run = replay(bag, tmp_path / "out", ReplayOptions(lockstep=True))
    outputs, _ = read_outputs(bag, run.out)
    statuses = [f.status for f in outputs.values() if f.status is not None]
    assert len(statuses) == 4
    assert evaluate(bag, run.out).px4_sample_age_ms is None  # nothing went to PX4
    assert sum(st.success for st in statuses) >= 3, [(st.status, st.reason) for st in statuses]
    assert all(st.prior_source == st.PRIOR_ESTIMATOR and "tangent frame at prior.frame_origin" in st.prior_detail
               for st in statuses)
    truth = {DEFAULT_START_NS + r.stamp_ns: r for r in scene.frames}
    # What MAVROS's vision_pose/pose_cov takes: ENU with true north at the EKF origin
    # (the bag's, 144 m from the map origin), so the autopilot's local frame, not the map grid.
    local = {convert.stamp_to_ns(m.header.stamp): m for m in _messages(run.out, "/deco_node/local/pose_cov")}
    origin = TangentFrame(*values["local.origin"])
    assert len(local) == sum(f.fix is not None for f in outputs.values())
    for stamp, f in outputs.items():
        if f.fix is not None:
            assert np.hypot(*(np.array([f.pose.pose.position.x, f.pose.pose.position.y])
                              - truth[stamp].position_enu[:2])) < 3.0
            assert convert.stamp_to_ns(f.fix.header.stamp) == stamp
            m = local[stamp]
            assert m.header.frame_id == "local_enu"
            p = m.pose.pose.position
            lat, lon, h = origin.llh_from_enu([p.x, p.y, p.z])[0]
            north_m = np.radians(lat - f.fix.latitude) * 6.371e6
            east_m = np.radians(lon - f.fix.longitude) * 6.371e6 * np.cos(np.radians(lat))
            assert np.hypot(north_m, east_m) < 0.01 and h == pytest.approx(f.fix.altitude, abs=0.01)
            R_grid = refmap.north.to_grid(_orientation(m.pose.pose.orientation))
            assert angle_between_deg(R_grid @ [1.0, 0, 0], _orientation(f.pose.pose.orientation) @ [1.0, 0, 0]) < 0.01
