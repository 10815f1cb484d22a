"""deco_ros.polled_inputs: a disarmed group's messages wait in the middleware and are
taken in a batch, in order; an armed one wakes the executor and brings the queue behind
it. Real rclpy and Fast DDS, no mocks."""

import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header

from deco_ros.polled_inputs import PolledGroup

pytestmark = pytest.mark.ros

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def wired():
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("deco_polled_probe", context=context)
    group = PolledGroup()
    received: list[int] = []
    sub = node.create_subscription(Header, "/deco_polled_probe", group.then_drain(
        lambda msg: received.append(msg.stamp.sec)), QOS, callback_group=group)
    pub = node.create_publisher(Header, "/deco_polled_probe", QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    try:
        yield group, pub, executor, received, sub
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def _publish(pub, first: int, count: int) -> None:
    for sec in range(first, first + count):
        msg = Header()
        msg.stamp.sec = sec
        pub.publish(msg)


def _drain_until(group, received, count: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(received) < count and time.monotonic() < deadline:
        group.drain()
        time.sleep(0.02)


def test_a_disarmed_group_is_not_woken_and_drain_takes_the_queue_in_order(wired):
    group, pub, executor, received, _ = wired
    _publish(pub, 0, 40)
    time.sleep(0.3)
    for _ in range(5):
        executor.spin_once(timeout_sec=0.05)
    assert received == []  # the executor never waited on the subscription
    _drain_until(group, received, 40)
    assert received == list(range(40))
    assert group.drain() == 0


def test_an_armed_group_wakes_the_executor_and_brings_the_messages_behind(wired):
    group, pub, executor, received, _ = wired
    group.armed = True
    _publish(pub, 100, 10)
    time.sleep(0.3)
    deadline = time.monotonic() + 10.0
    while len(received) < 10 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    assert received == list(range(100, 110))


def test_drain_inside_a_callback_takes_nothing_twice(wired):
    group, pub, _, received, sub = wired
    nested = []
    original = sub.callback
    sub.callback = lambda msg: (original(msg), nested.append(group.drain()))
    _publish(pub, 200, 5)
    time.sleep(0.3)
    _drain_until(group, received, 5)
    assert received == list(range(200, 205))
    assert nested == [0] * 5
