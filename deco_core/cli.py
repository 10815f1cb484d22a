"""The `deco` command: one entry point, one module per subcommand.

Each module listed in COMMAND_MODULES exposes ``register(subparsers)``, which adds
its parser and sets ``func`` (called with the parsed namespace, returns an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES: tuple[str, ...] = (
    "deco_core.commands.bench_covis",
    "deco_core.commands.localize",
    "deco_core.commands.bench",
    "deco_core.commands.viz",
    "deco_core.synth.command",
    "deco_core.models.command",
    "deco_core.mde.command",
    "deco_ros.bag_command",
    "deco_ros.replay_command",
    "deco_ros.demo_command",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="deco", description="DECO-ROS visual localization tools")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
