"""Launch deco_node with its parameter file (needs a full ROS 2 install: launch_ros).

    ros2 launch deco_ros deco_node.launch.py params_file:=/path/to/deco_node.yaml

Remap the inputs to your topics on the command line or below.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("deco_ros"), "config", "deco_node.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="deco_node parameters (map paths, topics, camera mount, ...)"),
        DeclareLaunchArgument("use_sim_time", default_value="false"),
        DeclareLaunchArgument("namespace", default_value=""),
        Node(
            package="deco_ros",
            executable="deco_node",
            name="deco_node",
            namespace=LaunchConfiguration("namespace"),
            output="screen",
            emulate_tty=True,
            parameters=[LaunchConfiguration("params_file"), {"use_sim_time": LaunchConfiguration("use_sim_time")}],
        ),
    ])
