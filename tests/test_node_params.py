"""The node's parameter file: keyed /** (any node name and namespace), and every
parameter of the node documented in it (set, or commented out where unset)."""

import re
from pathlib import Path

import yaml

from deco_core.config import options
from deco_ros.params import SPECS

NODE_YAML = Path(__file__).resolve().parents[1] / "config" / "deco_node.yaml"


def test_the_parameter_file_is_keyed_for_any_node_name_and_namespace():
    data = yaml.safe_load(NODE_YAML.read_text())
    assert list(data) == ["/**"] and "ros__parameters" in data["/**"]


def test_every_node_parameter_is_in_the_parameter_file():
    text = NODE_YAML.read_text()
    named = set(re.findall(r"^\s*#?\s*([a-z_0-9]+(?:\.[a-z_0-9]+)+|config_file):", text, re.M))
    missing = [name for name in SPECS if name not in named]
    assert not missing, f"add to config/deco_node.yaml: {missing}"
    set_values = yaml.safe_load(text)["/**"]["ros__parameters"]
    unknown = [k for k in set_values if k not in SPECS and k != "use_sim_time" and k not in {o.key for o in options()}]
    assert not unknown, unknown
