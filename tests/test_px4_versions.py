"""PX4 releases (px4.msgs_version): v1.16, whose aux global position is a
VehicleGlobalPosition on /fmu/in/aux_global_position, and v1.18, whose is an
AuxGlobalPosition on /fmu/in/aux_global_position_v1; and the checks that stand in for
the type hash uXRCE-DDS does not compare.

Pinned upstream (read with git from the mirrors of the repositories):
- PX4/px4_msgs tag v1.16.0, commit 392e831c1f659429ca83902e66820d7094591410: the 1.16 types.
- PX4/px4_msgs branch release/1.18, commit 598c7aad7b2386f9406ebd2a2f841619fddc3c78
  ("Update to PX4 993f542f4d97"): msg/AuxGlobalPosition.msg (MESSAGE_VERSION 1, id,
  source with SOURCE_VISION = 2, lat, lon, alt AMSL, eph, epv, lat_lon_reset_counter);
  VehicleAttitude, VehicleGlobalPosition and VehicleOdometry with the fields of v1.16.
- PX4/px4_msgs branch release/1.15, commit a1045ec4feb6d709bdecaf3895f1d5b43a5dabb8:
  VehicleGlobalPosition without lat_lon_valid, alt_valid, delta_terrain and
  terrain_reset_counter, the layout of another release that DDS would let through.
- PX4-Autopilot src/modules/uxrce_dds_client/dds_topics.h.em: the client passes each
  type's MESSAGE_VERSION to create_data_reader, which names the topic
  <topic>_v<version> for a version other than 0 (PX4's "message translation node"
  guide, v1.18); dds_topics.yaml subscribes /fmu/in/aux_global_position as
  AuxGlobalPosition, routed by its id field to up to 4 instances.
- PX4-Autopilot src/modules/ekf2/EKF/aid_sources/aux_global_position/: EKF2 maps an id
  to the first EKF2_AGPn_ID slot that matches or is 0 (mapSensorIdToSlot) and takes
  max(eph, EKF2_AGPn_NOISE) for north and east alike.
"""

import struct

import numpy as np
import pytest
from px4_msgs.msg import AuxGlobalPosition, VehicleAttitude, VehicleGlobalPosition, VehicleOdometry
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader

from deco_ros import px4, px4_release
from deco_ros.convert import ConversionError
from deco_ros.ground.bag import BagOptions, build_bag
from deco_ros.ground.bag_eval import evaluate, read_outputs
from deco_ros.ground.replay import ReplayOptions, msg_class, node_parameters, output_topics, replay
from deco_ros.node_parameters import PX4_MSGS_VERSIONS
from deco_ros.node_parameters import node_parameters as typed_parameters
from deco_ros.params import settings
from deco_ros.px4_release import RELEASES, RawDecoder, check_installed, listener_mismatch
from deco_tools.evaluate import PriorNoise

_CDR = {"uint64": "Q", "double": "d", "float": "f", "uint8": "B", "int8": "b", "boolean": "?"}

# px4_msgs release/1.15 (a1045ec4) msg/VehicleGlobalPosition.msg, in file order.
V115_GLOBAL_POSITION = [
    ("timestamp", "uint64"), ("timestamp_sample", "uint64"), ("lat", "double"), ("lon", "double"),
    ("alt", "float"), ("alt_ellipsoid", "float"), ("delta_alt", "float"), ("lat_lon_reset_counter", "uint8"),
    ("alt_reset_counter", "uint8"), ("eph", "float"), ("epv", "float"), ("terrain_alt", "float"),
    ("terrain_alt_valid", "boolean"), ("dead_reckoning", "boolean")]


def cdr(fields: list[tuple[str, object]]) -> bytes:
    """Little-endian CDR of scalar fields as PX4's uXRCE-DDS client writes them: each
    aligned to its size from the start of the data, behind the encapsulation header."""
    out = bytearray()
    for kind, value in fields:
        fmt = _CDR[kind]
        out += b"\0" * (-len(out) % struct.calcsize(fmt))
        out += struct.pack("<" + fmt, value)
    return b"\x00\x01\x00\x00" + bytes(out) + b"\0" * (-len(out) % 4)


def test_both_releases_are_built_and_the_installed_types_are_their_pinned_definitions():
    # Old: px4_msgs had no AuxGlobalPosition, and nothing compared the installed layouts.
    assert tuple(RELEASES) == PX4_MSGS_VERSIONS
    for release in RELEASES.values():
        check_installed(release, release.fields)
    assert AuxGlobalPosition.MESSAGE_VERSION == 1 and AuxGlobalPosition.SOURCE_VISION == 2
    # v1.18 keeps the v1.16 layouts of the types both releases share.
    for name in ("VehicleAttitude", "VehicleGlobalPosition", "VehicleOdometry"):
        assert RELEASES["1.18"].fields[name] == RELEASES["1.16"].fields[name]
    assert "AuxGlobalPosition" not in RELEASES["1.16"].fields


def test_each_release_names_the_topic_and_type_its_uxrce_dds_client_subscribes():
    # Old: one topic and type, /fmu/in/aux_global_position as VehicleGlobalPosition.
    assert RELEASES["1.16"].aux_topic == "/fmu/in/aux_global_position"
    assert RELEASES["1.16"].aux_type == "VehicleGlobalPosition"
    assert RELEASES["1.18"].aux_topic == "/fmu/in/aux_global_position_v1"
    assert RELEASES["1.18"].aux_type == "AuxGlobalPosition"
    base = {"map.ortho": "o.tif", "map.dsm": "d.tif", "prior.type": "none", "px4.publish_global_position": True}
    for version, topic in (("1.16", "/fmu/in/aux_global_position"), ("1.18", "/fmu/in/aux_global_position_v1")):
        values = {**base, "px4.msgs_version": version}
        assert settings(typed_parameters(values)).px4_global_position_topic == topic
        assert output_topics(values)[topic] == f"px4_msgs/msg/{RELEASES[version].aux_type}"
    values = {**base, "px4.msgs_version": "1.18", "px4.global_position_topic": "/uav1/fmu/in/aux_global_position_v1"}
    assert settings(typed_parameters(values)).px4_global_position_topic == "/uav1/fmu/in/aux_global_position_v1"


def test_aux_global_position_is_a_vision_source_with_the_major_axis_as_eph():
    # Old: no AuxGlobalPosition: a PX4 v1.18 EKF2 (whose aux_global_position is no longer a
    # VehicleGlobalPosition) received nothing it could read.
    cov = np.diag([4.0, 4.0, 9.0])
    cov[0, 1] = cov[1, 0] = 3.0  # a tilted ellipse: major axis sqrt(7) = 2.65 m
    msg = px4.aux_global_position(1_700_000_000_123_456_789, 1_700_000_001_000_000_000,
                                  np.array([48.1, 11.5, 647.5]), cov, 47.5, 7)
    assert isinstance(msg, AuxGlobalPosition)
    assert msg.source == AuxGlobalPosition.SOURCE_VISION and msg.id == 7
    assert msg.timestamp_sample == 1_700_000_000_123_456 and msg.timestamp == 1_700_000_001_000_000
    assert (msg.lat, msg.lon) == (48.1, 11.5) and msg.alt == pytest.approx(600.0)  # AMSL: h - N
    assert msg.eph == pytest.approx(np.sqrt(7.0), rel=1e-6) and msg.epv == pytest.approx(3.0)
    assert msg.lat_lon_reset_counter == 0


def test_an_installed_px4_msgs_of_another_release_is_refused_at_startup(monkeypatch):
    # Old: the node started with any px4_msgs and read (and wrote) PX4's bytes with its fields.
    class V115GlobalPosition:
        @staticmethod
        def get_fields_and_field_types():
            return dict(V115_GLOBAL_POSITION)

    real = px4_release.message_class
    monkeypatch.setattr(px4_release, "message_class",
                        lambda name: V115GlobalPosition if name == "VehicleGlobalPosition" else real(name))
    with pytest.raises(ConversionError) as refused:
        check_installed(RELEASES["1.16"], ["VehicleAttitude", "VehicleGlobalPosition"])
    line = str(refused.value)
    assert "\n" not in line and "px4_msgs/VehicleGlobalPosition" in line and "px4_msgs v1.16.0" in line
    assert "lat_lon_valid" in line and "delta_terrain" in line
    monkeypatch.setattr(px4_release, "message_class", lambda name: None if name == "AuxGlobalPosition" else real(name))
    with pytest.raises(ConversionError, match="px4.msgs_version 1.18 needs px4_msgs/AuxGlobalPosition"):
        check_installed(RELEASES["1.18"], ["AuxGlobalPosition"])


def test_a_message_in_another_releases_layout_is_refused_by_its_size():
    release = RELEASES["1.16"]
    msg = VehicleGlobalPosition(timestamp=5, timestamp_sample=4, lat=48.1, lon=11.5, alt=500.0, alt_ellipsoid=547.5,
                                lat_lon_valid=True, alt_valid=True, eph=2.0, epv=3.0)
    # The packer writes what rmw serializes for the pinned layout (the same size and values;
    # Fast CDR leaves its padding bytes unset, so they are not compared) ...
    ours = cdr([(kind, getattr(msg, name)) for name, kind in msg.get_fields_and_field_types().items()])
    assert len(ours) == len(serialize_message(msg)) and deserialize_message(ours, VehicleGlobalPosition) == msg
    decode = RawDecoder(VehicleGlobalPosition, release)
    assert decode(ours).lat == 48.1
    # ... and a PX4 v1.15 flight controller's VehicleGlobalPosition is 8 bytes shorter.
    v115 = cdr([(kind, {"lat": 48.1, "lon": 11.5, "alt": 500.0, "eph": 2.0}.get(name, 0))
                for name, kind in V115_GLOBAL_POSITION])
    with pytest.raises(Exception):
        deserialize_message(v115, VehicleGlobalPosition)  # old: rmw failed on it without naming the cause
    with pytest.raises(ConversionError) as refused:
        decode(v115)
    line = str(refused.value)
    assert "\n" not in line and "68 bytes" in line and "defines 76" in line and "px4.msgs_version 1.16" in line
    for cls in (VehicleAttitude, VehicleOdometry, AuxGlobalPosition):
        assert RawDecoder(cls, RELEASES["1.18"])(serialize_message(cls())) == cls()


def test_a_flight_controller_of_the_other_release_is_named_from_the_graph():
    # Old: a v1.16 node beside a v1.18 PX4 (or the reverse) published where nothing listened, silently.
    v116, v118 = RELEASES["1.16"], RELEASES["1.18"]
    v116_agent = {"/fmu/in/aux_global_position": ["px4_msgs/msg/VehicleGlobalPosition"]}
    v118_agent = {"/fmu/in/aux_global_position_v1": ["px4_msgs/msg/AuxGlobalPosition"]}

    def graph(agent: dict):
        return lambda topic: agent.get(topic, [])

    assert listener_mismatch(v116, v116.aux_topic, graph(v116_agent)) is None
    assert listener_mismatch(v118, v118.aux_topic, graph(v118_agent)) is None
    assert listener_mismatch(v118, v118.aux_topic, graph({})) is None  # no agent yet: nothing to say
    line = listener_mismatch(v118, v118.aux_topic, graph(v116_agent))
    assert line == ('nothing subscribes /fmu/in/aux_global_position_v1, but /fmu/in/aux_global_position is subscribed '
                    'as px4_msgs/msg/VehicleGlobalPosition: the flight controller runs PX4 1.16, set '
                    'px4.msgs_version "1.16"')
    assert 'set px4.msgs_version "1.18"' in listener_mismatch(v116, v116.aux_topic, graph(v118_agent))
    # A topic set by hand that PX4 reads as another type:
    line = listener_mismatch(v118, "/fmu/in/aux_global_position", graph(v116_agent))
    assert "subscribed as px4_msgs/msg/VehicleGlobalPosition but the node publishes px4_msgs/msg/AuxGlobalPosition" \
        in line


@pytest.mark.ros
@pytest.mark.models
def test_a_px4_1_18_bag_gives_aux_global_positions_that_match_the_fixes(scene, tmp_path):
    # Old: no px4-1.18 flavour, and the node published VehicleGlobalPosition on
    # /fmu/in/aux_global_position, which a PX4 v1.18 uXRCE-DDS client does not subscribe.
    bag = tmp_path / "px4-1.18"
    build_bag(scene.info.root, bag, BagOptions(noise=PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0), frames=5,
                                               flavour="px4-1.18"))
    values = node_parameters(bag, ReplayOptions())
    assert values["px4.msgs_version"] == "1.18" and values["prior.type"] == values["attitude.type"] == "px4"
    with Reader(bag) as reader:  # a v1.18 flight writes the v1.16 messages on the v1.16 topics
        topics = {c.topic: c.msgtype for c in reader.connections}
    assert topics["/fmu/out/vehicle_attitude"] == "px4_msgs/msg/VehicleAttitude"
    assert topics["/fmu/out/vehicle_global_position"] == "px4_msgs/msg/VehicleGlobalPosition"
    run = replay(bag, tmp_path / "out", ReplayOptions(lockstep=True))
    log = run.log.read_text()
    assert ("px4.msgs_version 1.18: VehicleAttitude, VehicleGlobalPosition, AuxGlobalPosition, VehicleOdometry as "
            "px4_msgs release/1.18 (598c7aa)") in log
    assert "nothing subscribes" not in log and "from PX4 is" not in log  # the recorder reads the v1.18 topic
    outputs, _ = read_outputs(bag, run.out)
    fixes = {s: f for s, f in outputs.items() if f.fix is not None}
    assert len(fixes) >= 4, [(f.status.status, f.status.reason) for f in outputs.values() if f.status is not None]
    with Reader(run.out) as reader:
        conns = [c for c in reader.connections if c.topic == "/fmu/in/aux_global_position_v1"]
        assert [c.msgtype for c in conns] == ["px4_msgs/msg/AuxGlobalPosition"]
        aux = {m.timestamp_sample: m for m in (deserialize_message(bytes(raw), msg_class(c.msgtype))
                                               for c, _, raw in reader.messages(connections=conns))}
    assert len(aux) == len(fixes)
    report = evaluate(bag, run.out)
    assert report.px4_sample_age_ms is not None and 0 < report.px4_sample_age_ms.median < 60_000
    geoid = values.get("map.geoid_height_m", 0.0)
    for stamp, f in fixes.items():
        a = aux[stamp // 1000]
        assert a.source == a.SOURCE_VISION and a.id == 1 and a.timestamp >= a.timestamp_sample
        north_m = np.radians(a.lat - f.fix.latitude) * 6.371e6
        east_m = np.radians(a.lon - f.fix.longitude) * 6.371e6 * np.cos(np.radians(f.fix.latitude))
        assert np.hypot(north_m, east_m) < 0.01
        assert a.alt == pytest.approx(f.fix.altitude - geoid, abs=0.01)
        cov = np.asarray(f.fix.position_covariance).reshape(3, 3)
        assert a.eph == pytest.approx(np.sqrt(np.linalg.eigvalsh(cov[:2, :2])[-1]), rel=0.01)
        assert a.epv == pytest.approx(np.sqrt(cov[2, 2]), rel=0.01)
