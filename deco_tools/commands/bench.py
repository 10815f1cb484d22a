"""`deco bench`: baseline and DECO on the same frames in one run, side by side
(the harness is deco_tools.bench), here or fanned out over Dask (--workers,
--scheduler); `deco bench --sweep SPEC` runs the speed/accuracy sweep of
deco_tools.sweep instead."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from deco_tools.bench import BenchRun, format_table, pooled_rows, run_scenes
from deco_tools.commands.common import (add_config_arguments, config_from_args, prior_noise_from_args, run_guarded,
                                        setup_logging)
from deco_tools.distributed import add_cluster_arguments, cluster_from_args


def bench_run(args: argparse.Namespace) -> BenchRun:
    """The typed run the bench options describe."""
    return BenchRun(config_from_args(args), tuple(args.depth or ()), prior_noise_from_args(args), args.frames,
                    args.sequence)


def _sweep(args: argparse.Namespace) -> int:
    from deco_core.config import load_config
    from deco_tools import sweep

    spec = sweep.load_spec(args.sweep, load_config(args.config))
    summaries = sweep.run_sweep(spec, rerun=args.rerun)
    if args.plot:
        sweep.plot_frontier(summaries, Path(args.plot))
    if args.json:
        print(json.dumps({"sweep": str(spec.path), "configurations": summaries}))
    else:
        print(sweep.format_markdown(summaries) if args.markdown else sweep.format_table(summaries))
    return 0


def _main(args: argparse.Namespace) -> int:
    setup_logging(args)
    if args.sweep:
        if args.sequence:
            raise ValueError("--sequence runs --scene folders; a sweep's configurations say their own tracking")
        if args.workers or args.scheduler:
            raise ValueError("--workers and --scheduler fan --scene folders out; a sweep runs here")
        return _sweep(args)
    if not args.scene:
        raise ValueError("give --scene FOLDER (repeatable), or --sweep SPEC.yaml")
    run = bench_run(args)
    cluster = cluster_from_args(args) if args.workers or args.scheduler else None
    rows = run_scenes(args.scene, run, cluster)
    rows += pooled_rows(rows)
    print(json.dumps({"runs": rows}) if args.json else format_table(rows))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="baseline vs DECO on scene folders, side by side; or a sweep")
    p.add_argument("--scene", action="append", help="scene folder (repeatable)")
    p.add_argument("--sweep", metavar="SPEC", help="speed/accuracy sweep over the configurations of a spec "
                   "(config/sweeps/realtime.yaml); scenes and priors come from the spec, results are cached")
    p.add_argument("--plot", metavar="PNG", help="with --sweep: write the end-to-end time vs T@3 plot here")
    p.add_argument("--rerun", action="store_true", help="with --sweep: recompute rows already cached")
    p.add_argument("--markdown", action="store_true", help="with --sweep: print the table as Markdown")
    p.add_argument("--sequence", action="store_true", help="run the frames in order with frame-to-map tracking "
                   "(tracking.guided) in every row, each tracked from its own last fixes, and report frames tracked, "
                   "relocalized and full; without it each frame is localized from its own prior (tracking.guided off)")
    add_cluster_arguments(p, "fan the frames out", "the rows are the serial run's, their stage times share the "
                          "CPUs; default: run here, in order")
    p.add_argument("--json", action="store_true", help="print one JSON object {\"runs\": [...]}")
    add_config_arguments(p, bench_rows=True)
    p.set_defaults(func=lambda a: run_guarded(_main, a))
