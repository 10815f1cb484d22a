"""`deco localize --scene DIR --mode deco|baseline --out results.jsonl`"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tqdm import tqdm

from deco_tools.commands.common import (Interrupted, add_config_arguments, check_outputs, config_from_args,
                                        prior_noise_from_args, run_guarded, setup_logging)
from deco_tools.dataset import load_scene
from deco_tools.evaluate import frame_from_record, horizontal_error, scene_reference_map, summarize_results
from deco_core.assembly import build_localizer
from deco_core.localizer import LocalizationResult, Localizer, Status


def _main(args: argparse.Namespace) -> int:
    setup_logging(args)
    config = config_from_args(args).with_mode(args.mode)
    scene = load_scene(args.scene)
    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; name the results file (JSON lines)")
    records = scene.frames[: args.frames] if args.frames else scene.frames
    localizer = build_localizer(config, scene_reference_map(scene, config))
    partial = out.with_name(out.name + ".partial")
    check_outputs([out, partial], args.force)  # a results file, or the frames an interrupted run kept
    noise = prior_noise_from_args(args)
    oracle = config.depth.source == "oracle"
    results = []
    # Written beside the target and renamed at the end: an interrupted run leaves
    # ``<out>.partial`` with the frames done so far, never a results file that looks whole.
    with open(partial, "w") as handle:
        try:
            for record in tqdm(records, desc=f"localize {args.mode}", unit="frame"):
                result = _localize_record(localizer, record, noise, oracle)
                results.append(result)
                row = result.to_json()
                row["frame_id"] = record.id
                row["error_m"] = horizontal_error(result, record)
                handle.write(json.dumps(row) + "\n")
                handle.flush()
        except KeyboardInterrupt:
            raise Interrupted(f"interrupted after {len(results)} of {len(records)} frames; those are in "
                              f"{partial}") from None
    partial.replace(out)
    s = summarize_results(results, scene)
    print(f"{args.mode}: {s.localized}/{s.frames} localized, T@1 {s.t1:.1f}%, T@3 {s.t3:.1f}%, "
          f"inlier ratio {s.inlier_ratio:.1f}%, median error {s.median_error_m:.2f} m -> {args.out}")
    return 0


def _localize_record(localizer: Localizer, record, noise, oracle: bool) -> LocalizationResult:
    """A frame whose files cannot be read is a failed frame (BAD_INPUT), not a failed run."""
    try:
        frame = frame_from_record(record, noise, with_depth=oracle)
    except ValueError as exc:
        return LocalizationResult(False, Status.BAD_INPUT, str(exc), stamp_ns=int(record.stamp_ns))
    return localizer.localize(frame)


def register(subparsers) -> None:
    p = subparsers.add_parser("localize", help="localize every frame of a scene folder, write JSON lines")
    p.add_argument("--scene", required=True, help="scene folder (docs/synthetic-scenes.md format)")
    p.add_argument("--mode", choices=("deco", "baseline"), default="deco")
    p.add_argument("--out", required=True, help="results file (JSON lines, one per frame; it and OUT.partial must "
                   "not exist, unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing results file and OUT.partial")
    add_config_arguments(p)
    p.set_defaults(func=lambda a: run_guarded(_main, a))
