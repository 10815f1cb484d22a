"""`deco bench`: baseline and DECO on the same frames in one run, side by side
(the harness is deco_tools.bench)."""

from __future__ import annotations

import argparse
import json

from deco_tools.bench import BenchRun, format_table, run_scene
from deco_tools.commands.common import (add_config_arguments, config_from_args, prior_noise_from_args, run_guarded,
                                        setup_logging)


def bench_run(args: argparse.Namespace) -> BenchRun:
    """The typed run the bench options describe."""
    return BenchRun(config_from_args(args), tuple(args.depth or ()), prior_noise_from_args(args), args.frames)


def _main(args: argparse.Namespace) -> int:
    setup_logging(args)
    run = bench_run(args)
    rows = [row for scene in args.scene for row in run_scene(scene, run)]
    print(json.dumps({"runs": rows}) if args.json else format_table(rows))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="baseline vs DECO on scene folders, side by side")
    p.add_argument("--scene", action="append", required=True, help="scene folder (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object {\"runs\": [...]}")
    add_config_arguments(p, repeatable_depth=True)
    p.set_defaults(func=lambda a: run_guarded(_main, a))
