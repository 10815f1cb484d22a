"""The ROS environment is real: rclpy with Fast DDS from the wheels exchanges a
message between a publisher and a subscriber in the test venv."""

import threading
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

pytestmark = pytest.mark.ros


def test_rclpy_publisher_and_subscriber_exchange_a_message():
    context = rclpy.context.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("deco_env_probe", context=context)
        assert node.get_fully_qualified_name() == "/deco_env_probe"
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        received: list[str] = []
        got = threading.Event()

        def on_message(msg: String) -> None:
            received.append(msg.data)
            got.set()

        node.create_subscription(String, "/deco_env_probe", on_message, qos)
        pub = node.create_publisher(String, "/deco_env_probe", qos)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        spin = threading.Thread(target=executor.spin, daemon=True)
        spin.start()
        deadline = time.monotonic() + 20.0
        while not got.is_set() and time.monotonic() < deadline:
            pub.publish(String(data="hello deco"))
            got.wait(0.2)
        executor.shutdown()
        spin.join(timeout=5.0)
        node.destroy_node()
        assert received and received[0] == "hello deco"
    finally:
        rclpy.shutdown(context=context)
