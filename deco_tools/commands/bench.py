"""`deco bench`: baseline and DECO on the same frames in one run, side by side
(the harness is deco_tools.bench), here or fanned out over Dask (--workers,
--scheduler); `deco bench --sweep SPEC` runs the speed/accuracy sweep of
deco_tools.sweep instead; `deco bench --dataset KIND PATH` converts a public dataset's
own layout (deco_tools.adapters) and benches its scenes."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from deco_tools.adapters import ANYVISLOC_MODES, KINDS, DatasetOptions, PreparedDataset, prepare_dataset
from deco_tools.bench import BenchRun, format_table, pooled_rows, run_scenes
from deco_tools.commands.common import (add_config_arguments, config_from_args, prior_noise_from_args, run_guarded,
                                        setup_logging)
from deco_tools.distributed import add_cluster_arguments, cluster_from_args
from deco_tools.evaluate import PRIOR_SOURCES


def bench_run(args: argparse.Namespace) -> BenchRun:
    """The typed run the bench options describe."""
    noise = replace(prior_noise_from_args(args), source=args.prior_source)
    return BenchRun(config_from_args(args), tuple(args.depth or ()), noise, args.frames, args.sequence)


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


NOTES_SHOWN = 5


def _dataset(args: argparse.Namespace) -> PreparedDataset | None:
    """The --dataset conversion (done once, then found in the cache or --scene-out)."""
    dataset_only = {"--scene-out": args.scene_out, "--map-mode": args.map_mode, "--hfov": args.hfov,
                    "--ground-height": args.ground_height, "--dem": args.dem}
    if not args.dataset:
        given = [flag for flag, value in dataset_only.items() if value is not None]
        if given:
            raise ValueError(f"{given[0]} applies to --dataset KIND PATH only")
        return None
    kind, path = args.dataset
    options = DatasetOptions(map_mode=args.map_mode, hfov_deg=args.hfov, ground_height_m=args.ground_height,
                             dem=Path(args.dem) if args.dem else None)
    return prepare_dataset(kind, path, options, args.scene_out)


def _dataset_lines(d: PreparedDataset) -> list[str]:
    lines = [f"dataset {d.kind} {d.source}: {len(d.scenes)} scene(s) in {d.root}"
             f"{' (converted before)' if d.reused else ''}"]
    lines += [f"  {note}" for note in d.notes[:NOTES_SHOWN]]
    if len(d.notes) > NOTES_SHOWN:
        lines.append(f"  ... {len(d.notes) - NOTES_SHOWN} more, in each scene's scene.yaml")
    return lines


def _main(args: argparse.Namespace) -> int:
    setup_logging(args)
    if args.sweep:
        if args.sequence:
            raise ValueError("--sequence runs --scene folders; a sweep's configurations say their own tracking")
        if args.workers or args.scheduler:
            raise ValueError("--workers and --scheduler fan --scene folders out; a sweep runs here")
        if args.dataset:
            raise ValueError("--dataset benches a dataset's scenes; a sweep's spec names its own")
        if args.prior_source != "truth":
            raise ValueError("--prior-source applies to --scene folders; a sweep's spec says its own priors")
        return _sweep(args)
    dataset = _dataset(args)
    scenes = list(args.scene or []) + [str(s) for s in (dataset.scenes if dataset else ())]
    if not scenes:
        raise ValueError("give --scene FOLDER (repeatable), --dataset KIND PATH, or --sweep SPEC.yaml")
    run = bench_run(args)
    cluster = cluster_from_args(args) if args.workers or args.scheduler else None
    rows = run_scenes(scenes, run, cluster)
    rows += pooled_rows(rows)
    if args.json:
        out = {"runs": rows}
        if dataset:
            out["dataset"] = {"kind": dataset.kind, "path": str(dataset.source), "root": str(dataset.root),
                              "scenes": [str(s) for s in dataset.scenes], "notes": list(dataset.notes)}
        print(json.dumps(out))
    else:
        print("\n".join((_dataset_lines(dataset) + [""] if dataset else []) + [format_table(rows)]))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="baseline vs DECO on scene folders, side by side; or a sweep")
    p.add_argument("--scene", action="append", help="scene folder (repeatable)")
    p.add_argument("--dataset", nargs=2, metavar=("KIND", "PATH"),
                   help=f"a public dataset in its own layout, KIND one of {', '.join(KINDS)} (docs/benchmark.md, "
                        "Datasets): converted once into the cache (or --scene-out), then benched scene by scene")
    p.add_argument("--scene-out", metavar="DIR", help="with --dataset: convert into DIR (new or empty) instead of "
                   "the cache")
    p.add_argument("--map-mode", choices=ANYVISLOC_MODES, help="with --dataset anyvisloc: the reference map "
                   "(default aerial)")
    p.add_argument("--hfov", type=float, metavar="DEG", help="with --dataset uav-visloc (required): the camera's "
                   "horizontal field of view, which the dataset does not publish")
    p.add_argument("--ground-height", type=float, metavar="M", help="with --dataset uav-visloc: height of the flat "
                   "DSM in the CSV's height datum (default 0: heights are above ground)")
    p.add_argument("--dem", metavar="FILE", help="with --dataset uav-visloc: a terrain DEM (any CRS) as the DSM "
                   "instead of the flat ground")
    p.add_argument("--sweep", metavar="SPEC", help="speed/accuracy sweep over the configurations of a spec "
                   "(config/sweeps/realtime.yaml); scenes and priors come from the spec, results are cached")
    p.add_argument("--plot", metavar="PNG", help="with --sweep: write the end-to-end time vs T@3 plot here")
    p.add_argument("--rerun", action="store_true", help="with --sweep: recompute rows already cached")
    p.add_argument("--markdown", action="store_true", help="with --sweep: print the table as Markdown")
    p.add_argument("--sequence", action="store_true", help="run the frames in order with frame-to-map tracking "
                   "(tracking.guided) in every row, each tracked from its own last fixes, and report frames tracked, "
                   "relocalized and full; without it each frame is localized from its own prior (tracking.guided off)")
    p.add_argument("--prior-source", choices=PRIOR_SOURCES, default="truth",
                   help="truth: each frame's position prior is the truth moved by --prior-offset-m, claiming "
                        "--prior-sigma-m; scene: the position and sigma the frame recorded (frames.jsonl 'prior', e.g. "
                        "the photos' GNSS from `deco map import-odm --gnss-prior`), which every frame must have, "
                        "--prior-sigma-m unused; the yaw options apply either way (default %(default)s)")
    add_cluster_arguments(p, "fan the frames out", "the rows are the serial run's, their stage times share the "
                          "CPUs; default: run here, in order")
    p.add_argument("--json", action="store_true", help="print one JSON object {\"runs\": [...]}")
    add_config_arguments(p, bench_rows=True)
    p.set_defaults(func=lambda a: run_guarded(_main, a))
