"""Test-session isolation for ROS: every rclpy context and every node subprocess of
this session runs on a ROS domain of its own, discovered on this host only, so a
replay or a node running beside the tests cannot talk to them (and the reverse)."""

import os

os.environ["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
