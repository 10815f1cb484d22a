"""config/flight_stacks/robot_localization.yaml against robot_localization 3.6.0 (tag
3.6.0, commit 3521ef6ded934a4c05c69512bfb3995e5b804be9): every name is one RosFilter<T>::loadParams
declares (src/ros_filter.cpp; rclcpp ignores an undeclared name without a word), the
update vectors and covariances have the lengths it reads, and the set-up follows
params/dual_ekf_navsat_example.yaml: each filter fuses the raw sensors itself."""

import re
from pathlib import Path

import pytest
import yaml

from deco_ros.node_parameters import NodeParameters

ROOT = Path(__file__).resolve().parents[1]
FRAGMENT = ROOT / "config" / "flight_stacks" / "robot_localization.yaml"
STATE_SIZE = 15
"""x y z, roll pitch yaw, vx vy vz, vroll vpitch vyaw, ax ay az (ros_filter.cpp loadUpdateConfig)."""

FILTER_PARAMETERS = {
    "frequency", "sensor_timeout", "two_d_mode", "transform_time_offset", "transform_timeout", "print_diagnostics",
    "debug", "debug_out_file", "gravitational_acceleration", "map_frame", "odom_frame", "base_link_frame",
    "base_link_frame_output", "world_frame", "tf_prefix", "publish_tf", "publish_acceleration",
    "permit_corrected_publication", "predict_to_current_time", "smooth_lagged_data", "history_length",
    "reset_on_time_jump", "use_control", "control_timeout", "control_config", "acceleration_limits",
    "acceleration_gains", "deceleration_limits", "deceleration_gains", "dynamic_process_noise_covariance",
    "initial_state", "disabled_at_startup", "process_noise_covariance", "initial_estimate_covariance",
}
"""loadParams' filter-wide parameters."""
SENSOR_SUFFIXES = {
    "odom": {"", "_config", "_differential", "_relative", "_pose_use_child_frame", "_pose_rejection_threshold",
             "_twist_rejection_threshold", "_queue_size"},
    "pose": {"", "_config", "_differential", "_relative", "_rejection_threshold", "_queue_size"},
    "twist": {"", "_config", "_rejection_threshold", "_queue_size"},
    "imu": {"", "_config", "_differential", "_relative", "_pose_rejection_threshold", "_twist_rejection_threshold",
            "_linear_acceleration_rejection_threshold", "_remove_gravitational_acceleration", "_queue_size"},
}
"""loadParams' per-sensor parameters: odomN, poseN, twistN, imuN followed by these."""
FILTER_OUTPUTS = ("odometry/filtered", "odometry/local", "odometry/global")
"""What the filters publish (upstream's launch remaps odometry/filtered to the other two)."""
SENSOR = re.compile(r"^(odom|pose|twist|imu)(\d+)(.*)$")


def _filters() -> dict[str, dict]:
    data = yaml.safe_load(FRAGMENT.read_text())
    return {name: node["ros__parameters"] for name, node in data.items()}


def _sensors(params: dict) -> dict[str, str]:
    """sensor name (imu0, pose0, ...) -> its topic."""
    return {k: v for k, v in params.items() if SENSOR.match(k) and SENSOR.match(k).group(3) == ""}


def test_the_fragment_has_the_two_filters_of_upstreams_dual_ekf_example():
    filters = _filters()
    assert set(filters) == {"ekf_filter_node_odom", "ekf_filter_node_map"}
    odom, map_ = filters["ekf_filter_node_odom"], filters["ekf_filter_node_map"]
    assert odom["world_frame"] == odom["odom_frame"] and map_["world_frame"] == map_["map_frame"]
    for params in filters.values():
        frames = [params.get(k) for k in ("map_frame", "odom_frame", "base_link_frame")]
        assert len(set(frames)) == 3, frames  # loadParams refuses equal frames


@pytest.mark.parametrize("name", ["ekf_filter_node_odom", "ekf_filter_node_map"])
def test_every_name_is_one_robot_localization_declares_and_every_vector_has_its_length(name):
    params = _filters()[name]
    for key, value in params.items():
        m = SENSOR.match(key)
        if m:
            kind, index, suffix = m.groups()
            assert suffix in SENSOR_SUFFIXES[kind], f"{name}: {key} is not a robot_localization parameter"
            assert int(index) < len([k for k in _sensors(params) if k.startswith(kind)]), \
                f"{name}: {key}: sensors are numbered from 0 without gaps"
        else:
            assert key in FILTER_PARAMETERS, f"{name}: {key} is not a robot_localization parameter"
        if key.endswith("_config"):
            assert len(value) == STATE_SIZE and all(isinstance(v, bool) for v in value), (key, value)
        if key.endswith("_covariance"):
            assert len(value) in (STATE_SIZE, STATE_SIZE ** 2), (key, len(value))
            # a DOUBLE_ARRAY: written with a dot, since YAML 1.1 (PyYAML) reads 1e-3 as a string
            assert all(isinstance(v, float) for v in value), (key, value)


@pytest.mark.parametrize("name", ["ekf_filter_node_odom", "ekf_filter_node_map"])
def test_an_imu_whose_acceleration_is_fused_has_gravity_removed(name):
    params = _filters()[name]
    for sensor in (k for k in _sensors(params) if k.startswith("imu")):
        if any(params[f"{sensor}_config"][12:15]):
            assert params.get(f"{sensor}_remove_gravitational_acceleration") is True, sensor


def test_the_map_filter_takes_the_raw_sensors_not_the_odom_filters_output():
    filters = _filters()
    odom, map_ = (_sensors(filters[n]) for n in ("ekf_filter_node_odom", "ekf_filter_node_map"))
    assert not [t for t in map_.values() if t.lstrip("/") in FILTER_OUTPUTS], map_
    # the IMU and the velocity source go into both filters, as upstream's example does
    assert set(odom.values()) <= set(map_.values())


def test_the_map_filter_is_in_the_true_north_frame_of_the_local_fixes():
    """One north: the IMU's yaw and the fixes are both against true north."""
    params = _filters()["ekf_filter_node_map"]
    poses = [k for k in _sensors(params) if k.startswith("pose")]
    assert [params[k] for k in poses] == ["/deco_node/local/pose_cov"]
    assert params["map_frame"] == NodeParameters().frames.local
    assert params["pose0_config"] == [True] * 3 + [False] * 12  # positions only: the attitude is the IMU's
    yaw = [k for k in _sensors(params) if k.startswith("imu") and params[f"{k}_config"][5]]
    assert yaw, "the map filter's yaw comes from the IMU"


def test_the_integration_page_points_at_the_checked_fragment():
    page = (ROOT / "docs" / "integration.md").read_text()
    section = page[page.index("## robot_localization"):]
    section = section[:section.index("\n## ", 1)]
    assert "config/flight_stacks/robot_localization.yaml" in section
    assert "imu0_config" not in section, "the set-up lives in the config file only"
