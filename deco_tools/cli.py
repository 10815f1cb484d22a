"""The `deco` command: one entry point whose subcommands are found through the
``deco.commands`` entry-point group, so that each package registers its own
(deco_tools the offline tools, deco_ros its bag, replay and demo commands).

An entry point names a module exposing ``register(subparsers)``, which adds its
parser and sets ``func`` (called with the parsed namespace, returns an exit code).
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

ENTRY_POINT_GROUP = "deco.commands"


def command_modules() -> dict[str, object]:
    """Subcommand name -> its loaded module, from the installed entry points."""
    found = sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda ep: ep.name)
    return {ep.name: ep.load() for ep in found}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="deco", description="DECO-ROS visual localization tools")
    subparsers = parser.add_subparsers(dest="command", required=True)
    modules = command_modules()
    if not modules:
        parser.error(f"no subcommands are installed (entry-point group {ENTRY_POINT_GROUP!r}): "
                     "reinstall the package with `pip install -e .[tools]`")
    for module in modules.values():
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
