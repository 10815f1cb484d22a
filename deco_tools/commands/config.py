"""`deco config show [--config F] [--params NODE.yaml] [--json]`: the effective
localizer configuration the node would run with, as YAML."""

from __future__ import annotations

import argparse
import json
import sys


def _show(args: argparse.Namespace) -> int:
    import yaml

    from deco_core.config import ConfigError, effective_config, node_parameter_overrides, to_dict

    try:
        config_file, overrides = args.config, {}
        if args.params:
            file_from_params, overrides = node_parameter_overrides(args.params)
            config_file = config_file or file_from_params
        config = effective_config(config_file or None, overrides)
    except ConfigError as exc:
        print(f"deco config show: {exc}", file=sys.stderr)
        return 2
    data = to_dict(config)
    print(json.dumps(data, indent=2) if args.json else yaml.safe_dump(data, sort_keys=False), end="" if not args.json else "\n")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("config", help="the localizer configuration: show the effective one")
    sub = parser.add_subparsers(dest="config_command", required=True)
    p = sub.add_parser("show", help="print the configuration the node would run with (defaults < --config < --params)")
    p.add_argument("--config", help="localizer YAML (config/deco.yaml format); default: the params file's config_file")
    p.add_argument("--params", help="deco_node parameter file (ros__parameters); its localizer keys override --config")
    p.add_argument("--json", action="store_true", help="JSON instead of YAML")
    p.set_defaults(func=_show)
