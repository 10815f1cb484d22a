"""The node's parameters are declared once (deco_ros.node_parameters, beside the
localizer's options in deco_core.config): the shipped parameter files, the one the
launch file loads and every name the node checks come from that declaration."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from deco_core.config import ConfigError, option_keys
from deco_ros.node_parameters import (NodeParameters, check_parameter_file, node_parameters, parameter_names,
                                      unknown_parameter_message)

ROOT = Path(__file__).resolve().parents[1]
NODE_YAML = ROOT / "config" / "deco_node.yaml"
LAUNCH_FILE = ROOT / "deco_ros" / "launch" / "deco_node.launch.py"


def _deco(*args):
    return subprocess.run([sys.executable, "-m", "deco_tools.cli", *args], capture_output=True, text=True, timeout=120)


def _launch_params_file() -> Path:
    """The parameter file the launch file loads by default: share/deco_ros/<dir>/<file>,
    read from its os.path.join(get_package_share_directory("deco_ros"), ...) call."""
    for node in ast.walk(ast.parse(LAUNCH_FILE.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "join" and node.args and \
                isinstance(node.args[0], ast.Call) and getattr(node.args[0].func, "id", "") == \
                "get_package_share_directory":
            return ROOT.joinpath(*(a.value for a in node.args[1:]))
    raise AssertionError("the launch file names no default parameter file")


def test_the_parameter_file_is_keyed_for_any_node_name_and_namespace():
    data = yaml.safe_load(NODE_YAML.read_text())
    assert list(data) == ["/**"] and "ros__parameters" in data["/**"]


def test_every_node_parameter_is_in_the_parameter_file():
    text = NODE_YAML.read_text()
    named = set(re.findall(r"^\s*#?\s*([a-z_0-9]+(?:\.[a-z_0-9]+)+|config_file):", text, re.M))
    missing = sorted(parameter_names() - named)
    assert not missing, f"add to config/deco_node.yaml: {missing}"


def test_node_and_localizer_parameter_names_are_disjoint():
    assert not parameter_names() & option_keys()
    assert "topics.image" in parameter_names() and "map.ortho" in parameter_names()
    assert "map.features" in option_keys() and "map.features" not in parameter_names()


def test_the_launch_file_loads_the_shipped_parameter_file():
    assert _launch_params_file() == NODE_YAML


SHIPPED = sorted(p for p in (ROOT / "config").glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED + [_launch_params_file()], ids=lambda p: p.name)
def test_deco_config_show_accepts_every_shipped_file(path):
    kind = "--params" if "ros__parameters" in path.read_text() else "--config"
    run = _deco("config", "show", kind, str(path))
    assert run.returncode == 0, run.stderr
    assert yaml.safe_load(run.stdout)["mode"] in ("deco", "baseline")


def _params_file(tmp_path, params: dict) -> Path:
    f = tmp_path / "node.yaml"
    f.write_text(yaml.safe_dump({"deco_node": {"ros__parameters": params}}))
    return f


@pytest.mark.parametrize("name, needle", [
    ("map.featurs", "unknown parameter map.featurs (did you mean map.features?)"),
    ("topics.imagee", "unknown parameter topics.imagee (did you mean topics.image?)"),
    ("depth_gate.enabled", "depth_gate.enabled was renamed to depth_check.enabled"),
    ("covis.min_covis", "covis.min_covis was removed"),
])
def test_a_name_the_node_does_not_have_is_refused_by_config_show_with_one_line(tmp_path, name, needle):
    f = _params_file(tmp_path, {name: True if "enabled" in name else "x"})
    run = _deco("config", "show", "--params", str(f))
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and needle in run.stderr and str(f) in run.stderr
    assert "Traceback" not in run.stderr


@pytest.mark.parametrize("params, needle", [
    ({"prior.type": "odometry"}, "prior.type odometry needs prior.frame: map"),
    ({"prior.type": "pose", "prior.frame": "tangent"}, "prior.frame tangent needs prior.frame_origin"),
    ({"prior.type": "odometry", "prior.frame": "map", "prior.frame_origin": [48.0, 11.0, 500.0]},
     "prior.frame map with prior.frame_origin set is ambiguous"),
])
def test_config_show_refuses_a_prior_frame_the_node_would_refuse(tmp_path, params, needle):
    f = _params_file(tmp_path, params)
    run = _deco("config", "show", "--params", str(f))
    assert run.returncode == 2, run.stdout
    assert run.stderr.strip().count("\n") == 0 and needle in run.stderr and str(f) in run.stderr


def test_the_checker_and_the_node_share_one_declaration():
    assert unknown_parameter_message(["use_sim_time", "qos_overrides./fmu/in/x.publisher.depth", "mode",
                                      "topics.image", "config_file"]) is None
    assert unknown_parameter_message(["frames.mapp"]) == "unknown parameter frames.mapp (did you mean frames.map?)"


def test_a_parameter_file_is_read_into_typed_node_parameters_and_the_localizer_configuration(tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text("mode: baseline\n")
    f = tmp_path / "node.yaml"
    # rclpy flattens nested sections; the checker reads both spellings alike
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "config_file": str(user), "topics": {"image": "/cam"}, "map.ortho": "o.tif", "covis.top_k": 256,
        "camera_mount.translation": [0.1, 0.0, -0.2], "map": {"geoid_height_m": 47.0}, "prior.frame": "map"}}}))
    node, config, localizer = check_parameter_file(f)
    assert node.topics.image == "/cam" and node.map.ortho == "o.tif" and node.config_file == str(user)
    assert node.camera_mount.translation == (0.1, 0.0, -0.2) and node.map.origin is None
    assert localizer == {"covis.top_k": 256, "map.geoid_height_m": 47.0}
    assert config.mode == "baseline" and config.covis.top_k == 256 and config.map.geoid_height_m == 47.0


@pytest.mark.parametrize("values, needle", [
    ({"prior.type": "gps"}, "prior.type must be one of"),
    ({"diagnostics.period_s": 0.0}, "diagnostics.period_s must be in [0.1, 60]"),
    ({"camera.intrinsics": "fx"}, "camera.intrinsics: expected a list"),
])
def test_a_bad_node_parameter_value_names_the_parameter(values, needle):
    with pytest.raises(ConfigError, match=re.escape(needle)):
        node_parameters(values)


def test_node_parameters_default_as_declared():
    p = NodeParameters()
    assert p.topics.image == "/camera/image_raw" and p.prior.type == "odometry" and p.camera.intrinsics is None
    assert node_parameters({}) == p
