"""`deco replay --fault`: each fault kind alters a synthetic message stream as it says,
specs are checked in one line, the per-fault account counts frames and recovery, and
replays of a short bag with faults show the node refusing the bad frames and fixing
again within three frames."""

import json
import subprocess
import sys

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, Imu
from std_msgs.msg import Header

from deco_core.camera import Intrinsics
from deco_ros import convert
from deco_ros.ground.faults import Emit, FaultInjector, FaultSpecError, fault_outcomes, parse_fault

S = 10**9
T0 = 1_700_000_000 * S
TOPICS = {"/img": ("image", Image), "/info": ("camera_info", CameraInfo), "/imu": ("attitude", Imu),
          "/prior": ("prior", Odometry)}


def _stream(seconds: int = 10):
    """(topic, log_ns, raw): CameraInfo + image + prior at 1 Hz, IMU at 100 Hz."""
    out = []
    intr = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
    for k in range(seconds * 100):
        t = T0 + k * S // 100
        out.append(("/imu", t, serialize_message(Imu(header=Header(stamp=convert.ns_to_stamp(t))))))
        if k % 100 == 50:
            header = Header(stamp=convert.ns_to_stamp(t))
            out.append(("/prior", t, serialize_message(Odometry(header=header))))
            out.append(("/info", t, serialize_message(convert.camera_info(header, intr))))
            rgb = np.full((48, 64, 3), 100, np.uint8)
            out.append(("/img", t, serialize_message(convert.rgb_image(header, rgb))))
    return out


def _inject(*specs) -> tuple[FaultInjector, list[Emit]]:
    inj = FaultInjector([parse_fault(s) for s in specs], {t: r for t, (r, _) in TOPICS.items()},
                        {t: c for t, (_, c) in TOPICS.items()}, T0)
    emits = [e for topic, log_ns, raw in _stream() for e in inj.apply(topic, log_ns, raw)] + inj.flush()
    return inj, emits


def _msgs(emits, topic):
    return [(e, deserialize_message(e.raw, TOPICS[topic][1])) for e in emits if e.topic == topic]


def _in(e, a, b):
    return T0 + int(a * S) <= e.sched_ns < T0 + int(b * S)


@pytest.mark.parametrize("spec, needle", [
    ("warp-drive@3", "unknown kind 'warp-drive'"),
    ("imu-dropout", "give the start time"),
    ("imu-dropout@x", "'x' is not a number"),
    ("imu-dropout@3:length=2", "'length=2' is not one of ['duration']"),
    ("imu-dropout@3:duration=-1", "duration must be in (0, 3600], got -1"),
    ("blank-image@3:count=1.5", "count must be a whole number"),
])
def test_a_bad_fault_spec_is_one_line_naming_it(spec, needle):
    with pytest.raises(FaultSpecError) as err:
        parse_fault(spec)
    assert needle in str(err.value) and repr(spec) in str(err.value)


def test_imu_dropout_and_burst():
    _, emits = _inject("imu-dropout@2:duration=1", "imu-burst@5:duration=1,factor=5")
    imu = _msgs(emits, "/imu")
    assert not [e for e, _ in imu if _in(e, 2, 3)]
    burst = [convert.stamp_to_ns(m.header.stamp) for e, m in imu if _in(e, 5, 6)]
    assert len(burst) == 500 and np.all(np.diff(burst) > 0), "5 samples per 10 ms, stamps increasing"
    assert len([e for e, _ in imu if _in(e, 7, 8)]) == 100


def test_camera_info_change_scales_intrinsics_and_images_together():
    _, emits = _inject("camera-info-change@2:duration=2,scale=0.5")
    for e, m in _msgs(emits, "/info"):
        expected = (32, 24) if _in(e, 2, 4) else (64, 48)
        assert (m.width, m.height) == expected and m.k[0] == (50.0 if _in(e, 2, 4) else 100.0)
    for e, m in _msgs(emits, "/img"):
        assert (m.width, m.height) == ((32, 24) if _in(e, 2, 4) else (64, 48))
        assert len(m.data) == m.step * m.height


def test_clock_jump_moves_every_later_stamp_and_the_clock_but_not_the_pacing():
    _, emits = _inject("clock-jump@5:by=-100")
    for e in emits:
        cls = TOPICS[e.topic][1]
        stamp = convert.stamp_to_ns(deserialize_message(e.raw, cls).header.stamp)
        shift = -100 * S if e.sched_ns >= T0 + 5 * S else 0
        assert stamp == e.sched_ns + shift and e.clock_ns == e.sched_ns + shift


def test_duplicated_and_out_of_order_stamps():
    _, emits = _inject("duplicate-stamps@2:duration=1", "out-of-order@6:duration=1")
    images = [convert.stamp_to_ns(m.header.stamp) for e, m in _msgs(emits, "/img") if _in(e, 2, 3)]
    assert len(images) == 2 and images[0] == images[1]
    imu = [convert.stamp_to_ns(m.header.stamp) for e, m in _msgs(emits, "/imu") if _in(e, 2, 3)]
    assert len(imu) == 200
    swapped = [convert.stamp_to_ns(m.header.stamp) for e, m in _msgs(emits, "/imu") if _in(e, 6, 7)]
    assert len(swapped) == 100 and sorted(swapped) != swapped and sorted(swapped) == list(
        range(T0 + 6 * S, T0 + 7 * S, S // 100))


@pytest.mark.parametrize("kind, check", [
    ("blank-image", lambda m: set(bytes(m.data)) == {0}),
    ("overexposed-image", lambda m: set(bytes(m.data)) == {255}),
    ("truncated-image", lambda m: len(m.data) == 64 * 48 * 3 // 2),
    ("image-size", lambda m: (m.width, m.height) == (48, 36) and len(m.data) == 48 * 36 * 3),
])
def test_damaged_images_hit_exactly_count_images(kind, check):
    inj, emits = _inject(f"{kind}@3:count=2")
    images = _msgs(emits, "/img")
    hit = [m for e, m in images if e.sched_ns >= T0 + 3 * S][:2]
    assert all(check(m) for m in hit)
    rest = [m for e, m in images if e.sched_ns < T0 + 3 * S] + [m for e, m in images if e.sched_ns >= T0 + 3 * S][2:]
    assert rest and not any(check(m) for m in rest)
    start, end = inj.window_ns(inj.faults[0])
    assert start == T0 + 3 * S and end == T0 + 4 * S + S // 2 + 1, "ends after its second image"


def test_prior_jump_and_outside():
    _, emits = _inject("prior-jump@2:duration=2,metres=50", "prior-outside@6:duration=1")
    for e, m in _msgs(emits, "/prior"):
        x = m.pose.pose.position.x
        assert x == (50.0 if _in(e, 2, 4) else 5000.0 if _in(e, 6, 7) else 0.0)


def test_image_burst_repeats_images_at_the_rate_with_their_own_stamps():
    _, emits = _inject("image-burst@2:duration=2,rate=10")
    # the images at 2.5 and 3.5 s each become 10, up to the next image's time
    stamps = [convert.stamp_to_ns(m.header.stamp) for e, m in _msgs(emits, "/img") if _in(e, 2, 4.5)]
    assert len(stamps) == 20 and len(set(stamps)) == 20
    assert np.allclose(np.diff(stamps), S // 10)


def test_yaw_jump_turns_every_later_attitude_about_the_vertical():
    from deco_core.attitude import quaternion_to_matrix

    _, emits = _inject("yaw-jump@4:degrees=30")
    imu = _msgs(emits, "/imu")
    assert len(imu) == 1000, "no attitude message added or lost"
    for e, m in imu[::50]:
        q = m.orientation
        R = quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))
        heading = np.degrees(np.arctan2(R[1, 0], R[0, 0]))  # body x against east, counter-clockwise
        assert heading == pytest.approx(30.0 if e.sched_ns >= T0 + 4 * S else 0.0, abs=1e-6)
        assert R[2, 2] == pytest.approx(1.0), "pitch and roll untouched"


def test_yaw_jump_of_a_px4_attitude_turns_it_the_same_way_in_ned():
    from px4_msgs.msg import VehicleAttitude

    from deco_core.attitude import quaternion_to_matrix
    from deco_ros.ground.faults import _yawed

    msg = VehicleAttitude(q=np.array([1.0, 0.0, 0.0, 0.0], np.float32))  # FRD nose north
    _yawed(msg, 30.0)
    w, x, y, z = msg.q
    R = quaternion_to_matrix(np.array([x, y, z, w]))
    # counter-clockwise seen from above: the nose turns from north towards west
    assert np.degrees(np.arctan2(R[1, 0], R[0, 0])) == pytest.approx(-30.0, abs=1e-4)


def test_wrong_prediction_hands_out_its_node_parameter_once_at_its_start():
    inj = FaultInjector([parse_fault("wrong-prediction@3:metres=15,yaw=-5")], {t: r for t, (r, _) in TOPICS.items()},
                        {t: c for t, (_, c) in TOPICS.items()}, T0)
    handed = []
    for topic, log_ns, raw in _stream():
        assert len(inj.apply(topic, log_ns, raw)) == 1, "no message altered, added or lost"
        handed += [(log_ns, p) for p in inj.take_parameters()]
    assert handed == [(T0 + 3 * S, ("test.displace_track", [15.0, 0.0, 0.0, -5.0]))]
    assert inj.window_ns(inj.faults[0]) == (T0 + 3 * S, T0 + 3 * S)


def test_fault_outcomes_count_the_frames_to_the_relocalization():
    inj = FaultInjector([parse_fault("yaw-jump@2"), parse_fault("blank-image@5:count=1")], {}, {}, T0)
    inj.state["blank-image@5:count=1"].end_ns = T0 + 5 * S + 1
    published = [(T0 + k * S, T0 + k * S) for k in range(8)]
    statuses = {T0 + k * S: (True, "OK") for k in range(8)}
    tracking = {T0 + k * S: "tracked" for k in range(8)}
    tracking[T0 + 3 * S] = "relocalized"  # the yaw jump at 2 s loses the track on the second frame after it
    yaw, blank = fault_outcomes(inj, published, statuses, tracking)
    assert yaw.frames_to_relocalization == 2 and yaw.frames_during == 0
    assert blank.frames_to_relocalization is None, "no relocalization from its start on"


def test_fault_outcomes_count_frames_and_recovery():
    inj = FaultInjector([parse_fault("imu-dropout@2:duration=2")], {}, {}, T0)
    published = [(T0 + k * S, T0 + k * S) for k in range(8)]
    statuses = {T0 + k * S: (k not in (2, 3, 4, 5), "OK" if k not in (2, 3, 4, 5) else "NO_PRIOR") for k in range(8)}
    (o,) = fault_outcomes(inj, published, statuses)
    assert (o.frames_during, o.statuses_during, o.fixes_during) == (2, {"NO_PRIOR": 2}, 0)
    assert o.frames_to_fix_after == 3 and o.recovered  # frames 4 and 5 still fail, 6 fixes
    statuses[T0 + 6 * S] = (False, "NO_PRIOR")
    (o,) = fault_outcomes(inj, published, statuses)
    assert o.frames_to_fix_after == 4 and not o.recovered


# -- replays through the live node ---------------------------------------------------


@pytest.fixture(scope="module")
def bag(scene, tmp_path_factory):
    from deco_ros.ground.bag import BagOptions, build_bag

    path = tmp_path_factory.mktemp("faults") / "in"
    build_bag(scene.info.root, path, BagOptions())
    return path


def _replay_with_faults(bag, out, *specs):
    args = [sys.executable, "-m", "deco_tools.cli", "replay", "--bag", str(bag), "--out", str(out), "--lockstep",
            "--json"]
    for spec in specs:
        args += ["--fault", spec]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {f["fault"]: f for f in json.loads(proc.stdout)["faults"]}


@pytest.mark.ros
@pytest.mark.models
def test_replay_with_bad_images_and_an_imu_dropout_refuses_them_and_recovers(bag, tmp_path):
    faults = _replay_with_faults(bag, tmp_path / "out", "blank-image@1:count=1", "truncated-image@2.5:count=1",
                                 "imu-dropout@3.8:duration=1", "image-size@5.5:count=1")
    assert faults["truncated-image@2.5:count=1"]["statuses_during"] == {"BAD_INPUT": 1}
    assert faults["image-size@5.5:count=1"]["statuses_during"] == {"BAD_INPUT": 1}
    assert faults["imu-dropout@3.8:duration=1"]["statuses_during"] == {"NO_PRIOR": 1}
    assert faults["blank-image@1:count=1"]["fixes_during"] == 0
    for spec in ("blank-image@1:count=1", "truncated-image@2.5:count=1", "imu-dropout@3.8:duration=1"):
        assert faults[spec]["recovered"], faults[spec]


@pytest.mark.ros
@pytest.mark.models
def test_replay_with_a_clock_jump_duplicates_and_a_prior_off_the_map_recovers(bag, tmp_path):
    faults = _replay_with_faults(bag, tmp_path / "out", "duplicate-stamps@0.8:duration=1",
                                 "prior-outside@2.2:duration=1", "clock-jump@4.2:by=-50")
    assert faults["prior-outside@2.2:duration=1"]["statuses_during"] == {"OUTSIDE_MAP": 1}
    for f in faults.values():
        assert f["recovered"], f


def test_the_replay_recorder_writes_as_messages_arrive(tmp_path):
    """Outputs go to the output bag while the replay runs (1 MiB chunks), not into a
    list kept until the end: a long soak does not grow the player's memory. Written by
    the sink's own thread, so sqlite3 storage works from the executor's thread too."""
    import threading
    import time

    from geometry_msgs.msg import PoseStamped
    from rosbags.rosbag2 import Reader

    from deco_ros.node import NODE_NAME
    from deco_ros.ground.replay import OUTPUTS, BagSink, _Recorder, deco_typestore

    for storage, suffix in (("mcap", "*.mcap"), ("sqlite3", "*.db3")):
        out = tmp_path / storage
        recorder = _Recorder(BagSink(out, storage, deco_typestore(), OUTPUTS))
        on_pose = recorder.callback(f"/{NODE_NAME}/pose")
        raw = serialize_message(PoseStamped(header=Header(frame_id="map" * 100)))
        feeder = threading.Thread(target=lambda: [on_pose(raw) for _ in range(12000)])  # as the spin thread does
        feeder.start()
        feeder.join()
        deadline = time.monotonic() + 30
        while recorder.sink.pending():
            assert time.monotonic() < deadline
            time.sleep(0.01)
        if storage == "mcap":
            assert next(out.glob(suffix)).stat().st_size > 3 * 2**20, "nothing reached the file before the end"
        assert not any(isinstance(v, list) and len(v) > 100 for v in vars(recorder).values())
        recorder.sink.close({"deco.replay.input": "x"})
        with Reader(out) as reader:
            assert reader.message_count == 12000


@pytest.mark.ros
@pytest.mark.models
def test_replay_with_the_other_fault_kinds_recovers_after_each(bag, tmp_path):
    specs = ["imu-burst@0.8:duration=1", "camera-info-change@1.8:duration=1,scale=0.75", "out-of-order@2.8:duration=1",
             "overexposed-image@3.8:count=1", "prior-jump@4.8:duration=1,metres=20",
             "image-burst@5.8:duration=0.5,rate=4"]
    faults = _replay_with_faults(bag, tmp_path / "out", *specs)
    assert set(faults) == set(specs)
    assert faults["image-burst@5.8:duration=0.5,rate=4"]["frames_during"] == 2, "the burst added a frame"
    for f in faults.values():
        assert f["recovered"], f
