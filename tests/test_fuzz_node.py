"""deco_node under generated bad message streams (tests/fuzz/streams.py): wrong
encodings and sizes, short data and huge claimed dimensions, NaN / infinite / zero
quaternions, bad CameraInfo, negative, zero, far-future and malformed stamps, all
published back to back with duplicates and out of order, among a flood of good IMU
samples in any order. The node must stay up, answer every bad image with a status
stamped like it, count every rejected message in /diagnostics, and fix again within
3 frames once good data returns.

FUZZ_SEED and FUZZ_NODE_BURSTS (docs/testing.md) run other or more bursts."""

import os
import random
import time
from collections import Counter

import pytest

from deco_core.attitude import camera_to_world, matrix_to_quaternion
from deco_ros import convert
from deco_ros.ground.bag import scene_frame
from deco_tools.evaluate import frame_from_record
from fuzz import streams
from test_ros_node import NOISE, Feeder, LiveNode

pytestmark = [pytest.mark.ros, pytest.mark.models]

SEED = int(os.environ.get("FUZZ_SEED", "32"))
BURSTS = int(os.environ.get("FUZZ_NODE_BURSTS", "4"))
BURST_SIZE = 60
"""Bad messages a burst; with duplicates and the IMU flood under the subscriptions' depth of 200."""
FLOOD_SIZE = 100


class RecordingNode(LiveNode):
    """A LiveNode that keeps every status in arrival order (duplicated stamps included)."""

    def __init__(self, scene):
        self.arrived: list = []
        super().__init__(scene)

    def _on_status(self, msg):
        super()._on_status(msg)
        with self.lock:
            self.arrived.append(msg)

    def statuses_since(self, start: int, expected: Counter, timeout_s: float = 60.0) -> tuple[Counter, list]:
        """Statuses per stamp that arrived after the ``start``-th, once ``expected`` are
        all in (or at the timeout), and the fixes among them."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self.lock:
                got = Counter(convert.stamp_to_ns(m.header.stamp) for m in self.arrived[start:])
                fixes = [m for m in self.arrived[start:] if m.success]
            if all(got[s] >= n for s, n in expected.items()) or time.monotonic() > deadline:
                return got, fixes
            time.sleep(0.05)

    def diagnostic_count(self, key: str, at_least: int, timeout_s: float = 20.0) -> int:
        """The newest published value of ``key`` once it reaches ``at_least`` (or the newest at the timeout)."""
        deadline = time.monotonic() + timeout_s
        newest = -1
        while time.monotonic() < deadline:
            with self.lock:
                values = [int(kv.value) for a in self.diagnostics for s in a.status for kv in s.values if kv.key == key]
            newest = values[-1] if values else -1
            if newest >= at_least:
                break
            time.sleep(0.05)
        return newest


@pytest.fixture(scope="module")
def live(scene):
    node = RecordingNode(scene)
    yield node
    node.close()


def _counters(live, at_least: dict[str, int] | None = None, timeout_s: float = 30.0) -> dict[str, int]:
    """The node's rejection counters, once each reaches ``at_least`` (or at the timeout)."""
    deadline = time.monotonic() + timeout_s
    while True:
        with live.node._diag_lock:
            d = live.node.diag
            now = {"input_errors": d.input_errors, "imu_rejected": d.imu_rejected, "time_faults": d.time_faults}
        if at_least is None or all(now[k] >= v for k, v in at_least.items()) or time.monotonic() > deadline:
            return now
        time.sleep(0.05)


def _good_index(live, feeder, scene) -> int:
    """The first scene frame the node fixes, each tried once."""
    reasons = []
    for index in range(len(scene.frames)):
        status = live.status(feeder.frame(index=index))
        if status.success:
            return index
        reasons.append(status.reason)
    pytest.fail(f"no frame of the scene localizes: {reasons}")


def test_the_node_survives_generated_bad_streams_reports_each_message_and_fixes_again(scene, live):
    rng = random.Random(SEED)
    feeder = Feeder(live, scene, [])
    feeder.camera_info()
    good = _good_index(live, feeder, scene)
    intr = scene.frames[good].intrinsics
    camera = (intr.width, intr.height)
    noisy = frame_from_record(scene.frames[good], NOISE)
    q_good = matrix_to_quaternion(scene_frame(scene.info).north.to_true(camera_to_world(noisy.attitude)))
    good_image = convert.rgb_image(feeder.header(0), noisy.image)
    kinds = Counter()
    for b in range(BURSTS):
        base = feeder.next_stamp()
        messages = streams.burst(rng, base, camera, good_image, BURST_SIZE) + streams.imu_flood(
            rng, base, q_good, FLOOD_SIZE)
        rng.shuffle(messages)
        kinds.update(m.kind for m in messages)
        before = _counters(live)
        start = len(live.arrived)
        _, imus, images, _ = live.received()
        for m in messages:
            live.pubs[m.topic].publish(m.msg)
        n_images = sum(m.topic == "image" for m in messages)
        n_imu = sum(m.topic == "imu" for m in messages)
        live.wait_received(lambda r: r[1] >= imus + n_imu and r[2] >= images + n_images, timeout_s=60)
        assert live.thread.is_alive(), f"burst {b}: the node's executor died"

        # every image, bad or badly stamped, gets a status stamped as the node read it, none a fix
        expected = Counter(convert.stamp_to_ns(m.msg.header.stamp) for m in messages if m.topic == "image")
        got, fixes = live.statuses_since(start, expected)
        missing = {s: n - got[s] for s, n in expected.items() if got[s] < n}
        assert not missing, f"burst {b}: images without a status: {missing}"
        assert not fixes, f"burst {b}: a bad message gave a fix: {[(f.status, f.reason) for f in fixes]}"

        # each rejected message is counted, and the counts reach /diagnostics
        # (an image that never reaches the localizer is an input error, whatever its fault)
        counted = Counter("input_errors" if m.topic != "imu" else
                          {"imu_rejected": "imu_rejected", "time_fault": "time_faults"}.get(m.expect) for m in messages)
        want = {key: before[key] + counted[key] for key in before}
        now = _counters(live, want)
        short = {k: (now[k], want[k]) for k in want if now[k] < want[k]}
        assert not short, f"burst {b}: messages not counted (have, want): {short}"
        for key in want:
            assert live.diagnostic_count(key, want[key]) >= want[key], f"burst {b}: /diagnostics {key}"

        # good data again: the camera, then the frame that fixed, up to 3 times
        feeder.camera_info()
        reasons = []
        for _ in range(3):
            status = live.status(feeder.frame(index=good))
            if status.success:
                break
            reasons.append(f"{status.status}: {status.reason}")
        else:
            pytest.fail(f"burst {b}: no fix within 3 good frames: {reasons}")
        assert live.thread.is_alive()
    print(f"node fuzz: seed {SEED}, {BURSTS} bursts, {sum(kinds.values())} generated messages: "
          f"{dict(sorted(kinds.items()))}")
