"""Shutdown of a deco_node process mid-frame: SIGINT or SIGTERM (and a second signal
on top) exits 0 within 5 s with no traceback, and the frame queued behind the running
one is discarded, not started."""

import os
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import Reader

from deco_ros.ground.bag import BagOptions, build_bag
from deco_ros.ground.replay import IMAGE_TYPES, RELIABLE, ReplayOptions, msg_class, node_parameters, write_params_file
from deco_tools.evaluate import PriorNoise

pytestmark = [pytest.mark.ros, pytest.mark.models]


@pytest.fixture(scope="module")
def bag(scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("shutdown") / "in"
    build_bag(scene.info.root, path, BagOptions(noise=PriorNoise(offset_m=5.0, sigma_m=10.0), frames=3))
    return path


class NodeProcess:
    """deco_node in its own process on a private ROS domain, fed from a bag by a tester node."""

    def __init__(self, bag, tmp_path, domain: int):
        values = node_parameters(bag, ReplayOptions())
        values["use_sim_time"] = False  # stamps from 2023 are past on the wall clock: nothing is 'future'
        params = write_params_file(values, tmp_path / "node.yaml")
        self.log = tmp_path / "node.log"
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen([sys.executable, "-m", "deco_ros.node", "--ros-args", "--params-file",
                                          str(params)], stdout=log, stderr=subprocess.STDOUT, env=env)
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain, args=[])
        self.node = rclpy.create_node("shutdown_tester", context=self.context)
        self.statuses = []
        self.node.create_subscription(msg_class("deco_msgs/msg/LocalizationStatus"), "/deco_node/status",
                                      lambda m: self.statuses.append(m), RELIABLE)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        with Reader(bag) as reader:
            self.pubs = {c.topic: self.node.create_publisher(msg_class(c.msgtype), c.topic, RELIABLE)
                         for c in reader.connections}
            self.image_topics = {c.topic for c in reader.connections if c.msgtype in IMAGE_TYPES}
            self.messages = [(c.topic, bytes(raw)) for c, _, raw in reader.messages()]
        inputs = [values[k] for k in ("topics.image", "topics.camera_info", "topics.attitude", "topics.prior")]
        self._spin_until(lambda: all(self.pubs[t].get_subscription_count() for t in inputs if t in self.pubs), 180)
        time.sleep(1.0)

    def _spin_until(self, done, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            assert self.proc.poll() is None, self.log.read_text()[-3000:]
            assert time.monotonic() < deadline, self.log.read_text()[-3000:]
            self.executor.spin_once(timeout_sec=0.05)

    def publish_frame(self) -> None:
        """Publish the bag's next image and every message up to the image after it (the
        attitude samples that bracket it, so the node pairs it at once)."""
        seen = 0
        while self.messages and not (seen and self.messages[0][0] in self.image_topics):
            topic, raw = self.messages.pop(0)
            self.pubs[topic].publish(raw)
            seen += topic in self.image_topics

    def wait_statuses(self, n: int, timeout_s: float = 120.0) -> None:
        self._spin_until(lambda: len(self.statuses) >= n, timeout_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.mark.parametrize("signals", [(signal.SIGINT,), (signal.SIGTERM,), (signal.SIGTERM, signal.SIGINT)],
                         ids=["sigint", "sigterm", "sigterm-then-sigint"])
def test_a_signal_mid_frame_exits_0_within_5_s_and_starts_no_queued_frame(bag, tmp_path, signals):
    # domains 90-99: clear of the session's (100-199) and LiveNode's (200-232)
    node = NodeProcess(bag, tmp_path, domain=90 + (os.getpid() + len(signals) + int(signals[0])) % 10)
    try:
        node.publish_frame()
        node.wait_statuses(1)                 # the node works
        node.publish_frame()                  # frame 2 starts ...
        node.executor.spin_once(timeout_sec=0.1)
        node.publish_frame()                  # ... and frame 3 waits behind it
        time.sleep(0.25)
        t0 = time.monotonic()
        for i, sig in enumerate(signals):
            if i:
                time.sleep(0.1)
            node.proc.send_signal(sig)
        code = node.proc.wait(timeout=10)
        elapsed = time.monotonic() - t0
        log = node.log.read_text()
        assert code == 0, log[-3000:]
        assert elapsed < 5.0, elapsed
        assert "Traceback" not in log, log[-3000:]
        # Whether frame 3 was already paired and queued when the signal came depends on
        # DDS delivery under load; when it was, it is discarded, never started (the
        # mechanism itself: test_ros_convert.py::test_stop_starts_no_queued_frame...).
        stopping = [line for line in log.splitlines() if "stopping:" in line]
        assert len(stopping) == 1, log[-2000:]
        assert "0 queued frame(s)" in stopping[0] or "1 queued frame(s) discarded" in stopping[0]
        node.executor.spin_once(timeout_sec=0.5)
        assert len(node.statuses) <= 2, "the queued frame was processed after the signal"
    finally:
        node.close()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["sigint", "sigterm"])
def test_a_signal_during_start_up_exits_cleanly(bag, tmp_path, sig):
    """While the map and the models load: exit 0 and no traceback (rclpy shut down)."""
    values = node_parameters(bag, ReplayOptions())
    values["use_sim_time"] = False
    params = write_params_file(values, tmp_path / "node.yaml")
    log = tmp_path / "node.log"
    env = dict(os.environ, ROS_DOMAIN_ID=str(80 + (os.getpid() + int(sig)) % 10), PYTHONUNBUFFERED="1")
    with open(log, "w") as handle:
        proc = subprocess.Popen([sys.executable, "-m", "deco_ros.node", "--ros-args", "--params-file", str(params)],
                                stdout=handle, stderr=subprocess.STDOUT, env=env)
    try:
        time.sleep(2.0)  # imports done, rclpy initialised, the map and models loading
        assert proc.poll() is None, log.read_text()[-2000:]
        proc.send_signal(sig)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:  # a failed test leaves no node running
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert code == 0, text[-3000:]
    assert "Traceback" not in text, text[-3000:]


def test_a_start_up_cut_short_by_a_signal_s_shutdown_is_an_interruption_and_other_faults_are_not(capsys):
    """A signal shuts rclpy down wherever the start-up is: the next rcl call (a publisher
    declared after the models warmed up) fails with RCLError, which is an interruption
    (exit 0, no traceback); the same error with rclpy still up is a fault and propagates."""
    from rclpy._rclpy_pybind11 import RCLError

    from deco_ros.node import run

    def shut_down_then_publish():
        rclpy.shutdown()  # what rclpy's SIGINT / SIGTERM handler does
        raise RCLError("Failed to publish: publisher's context is invalid")

    assert run(shut_down_then_publish, ["deco_node"]) == 0
    assert "interrupted during start-up" in capsys.readouterr().err

    def fault():
        raise RCLError("something else")

    with pytest.raises(RCLError, match="something else"):
        run(fault, ["deco_node"])
    rclpy.try_shutdown()
