"""`deco config show [--config F] [--params NODE.yaml] [--json]`: the effective
localizer configuration the node would run with, as YAML, options that change nothing
under it marked ``# inert: why``.

A parameter file is checked against deco_node's own declaration (the
``deco.node_parameters`` entry point of the ROS layer), so a name the node does not
have is refused here as it is by the node."""

from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import entry_points

NODE_PARAMETERS_GROUP = "deco.node_parameters"


def parameter_file_checker():
    """The ROS layer's ``check_parameter_file`` (registered by entry point, so the
    tools never import the ROS layer)."""
    found = entry_points(group=NODE_PARAMETERS_GROUP)
    if not found:
        raise RuntimeError(f"no {NODE_PARAMETERS_GROUP} entry point: is deco_ros installed (pip install -e .)?")
    return next(iter(found)).load()


def _show(args: argparse.Namespace) -> int:
    from deco_core.config import ConfigError, config_yaml, effective_config, inert_options, to_dict

    try:
        config_file, overrides = args.config, {}
        if args.params:
            node, _, overrides = parameter_file_checker()(args.params)
            config_file = config_file or node.config_file
        config = effective_config(config_file or None, overrides)
    except ConfigError as exc:
        print(f"deco config show: {exc}", file=sys.stderr)
        return 2
    inert = inert_options(config)
    if args.json:
        print(json.dumps({"config": to_dict(config), "inert": inert}, indent=2))
    else:
        sys.stdout.write(config_yaml(config, lambda o: f"inert: {inert[o.key]}" if o.key in inert else ""))
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("config", help="the localizer configuration: show the effective one")
    sub = parser.add_subparsers(dest="config_command", required=True)
    p = sub.add_parser("show", help="print the configuration the node would run with (defaults < --config < --params), "
                                    "inert options marked")
    p.add_argument("--config", help="localizer YAML (config/deco.yaml format); default: the params file's config_file")
    p.add_argument("--params", help="deco_node parameter file (ros__parameters): its node parameters are checked, its "
                                    "localizer keys override --config")
    p.add_argument("--json", action="store_true", help="JSON {config, inert: {key: why}} instead of YAML")
    p.set_defaults(func=_show)
