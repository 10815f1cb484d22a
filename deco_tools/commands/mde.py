"""`deco mde data | train | eval`: render the training set, train and export DECO-MDE
(in the export environment), evaluate depth sources on held-out scenes."""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

from deco_core.models.depth import SHIPPED_MODEL

DEFAULT_SCENES = 40
DEFAULT_STEPS = 2800
DEFAULT_SEED = 0


def _progress_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)


def _data(args: argparse.Namespace) -> int:
    from deco_tools.mde import trainset

    _progress_logging()

    print(trainset.build_set("train", trainset.training_specs(args.scenes), workers=args.workers))
    return 0


def _train(args: argparse.Namespace) -> int:
    from deco_tools.mde import trainset
    from deco_tools import model_export as exporting

    _progress_logging()
    t0 = time.perf_counter()
    folder = trainset.build_set("train", trainset.training_specs(args.scenes), workers=args.workers)
    t_data = time.perf_counter() - t0
    print(f"training set: {folder} ({t_data / 60:.1f} min)", flush=True)
    python = exporting.export_python(Path(args.venv))
    cmd = [str(python), "-m", "deco_tools.mde.training", "--data", str(folder), "--out", str(args.out),
           "--steps", str(args.steps), "--seed", str(args.seed), "--threads", str(args.threads)]
    env = {**os.environ, "PYTHONPATH": str(exporting.PACKAGE_ROOT)}
    rc = subprocess.run(cmd, env=env, cwd=str(exporting.PACKAGE_ROOT)).returncode
    if rc == 0:
        print(f"deco mde train: data {t_data / 60:.1f} min, total {(time.perf_counter() - t0) / 60:.1f} min")
    return rc


def _eval(args: argparse.Namespace) -> int:
    from deco_tools.commands.common import config_from_args, prior_noise_from_args
    from deco_tools.dataset import load_scene
    from deco_tools.evaluate import scene_reference_map
    from deco_core.assembly import session_config
    from deco_core.models.depth_factory import create_depth_source
    from deco_tools.mde import evaluate, trainset

    scenes = [(name, trainset.held_out_scene(name)) for name in args.set or []]
    scenes += [(Path(s).name, Path(s)) for s in args.scene or []]
    if not scenes:
        scenes = [(name, trainset.held_out_scene(name)) for name in trainset.HELD_OUT]
    noise = prior_noise_from_args(args)
    rows = []
    depths = args.depth or ["onnx", "dsm_render", "oracle"]
    for label, folder in scenes:
        scene = load_scene(folder)
        records = scene.frames[: args.frames] if args.frames else scene.frames
        configs = {d: config_from_args(argparse.Namespace(**{**vars(args), "depth": d})) for d in depths}
        refmap = scene_reference_map(scene, configs[depths[0]])   # the depth source does not change the map
        sources = {d: create_depth_source(c.depth, refmap, session_config(c)) for d, c in configs.items()}
        errors: dict[str, list] = {d: [] for d in depths}
        for r in records:
            truth, classes = r.load_depth(), r.load_classes()
            for d, source in sources.items():
                errors[d].append(evaluate.frame_errors(evaluate.predict(source, r, noise), truth, classes, r))
        for d in depths:
            name = f"onnx:{configs[d].depth.onnx_preset}" if d == "onnx" else d
            rows.append({"scene": label, "depth": name, **evaluate.pool(errors[d]).to_dict()})
    if args.json:
        print(json.dumps({"rows": rows}, indent=1))
    else:
        print(format_table(rows))
    return 0


def format_table(rows: list[dict]) -> str:
    head = (f"{'scene':14s} {'depth':16s} {'frames':>6s} {'AbsRel':>7s} {'d<1.25':>7s} {'norm deg':>8s} "
            f"{'cover':>6s} {'split':>6s} {'top':>6s} {'wall':>6s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['scene'][:14]:14s} {r['depth'][:16]:16s} {r['frames']:6d} {r['abs_rel']:7.3f} "
                     f"{r['delta1']:7.3f} {r['normal_median_deg']:8.1f} {r['coverage']:6.3f} "
                     f"{r['split_accuracy']:6.3f} {r['top_recall']:6.3f} {r['wall_recall']:6.3f}")
    return "\n".join(lines)


def register(subparsers) -> None:
    from deco_tools.commands.common import add_config_arguments, run_guarded
    from deco_tools.model_export import DEFAULT_EXPORT_VENV

    parser = subparsers.add_parser("mde", help="DECO-MDE: render its training set, train it, evaluate depth sources")
    sub = parser.add_subparsers(dest="mde_command", required=True)
    for name, func, text in (("data", _data, "render the training set into the cache (resumable)"),
                             ("train", _train, "render the training set, train, export and check the ONNX model")):
        p = sub.add_parser(name, help=text, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        p.add_argument("--scenes", type=int, default=DEFAULT_SCENES, help="generated training scenes")
        p.add_argument("--workers", type=int, default=2, help="rendering processes")
        p.set_defaults(func=func)
        if name == "train":
            p.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="optimiser steps of 8 frames")
            p.add_argument("--seed", type=int, default=DEFAULT_SEED)
            p.add_argument("--threads", type=int, default=2, help="torch threads (results depend on it)")
            p.add_argument("--out", type=Path, default=SHIPPED_MODEL, help="ONNX file (a .json card beside it)")
            p.add_argument("--venv", default=str(DEFAULT_EXPORT_VENV), help="export environment with torch")
    p = sub.add_parser("eval", help="depth metrics on held-out scenes (AbsRel, delta, normals, top/wall split)")
    p.add_argument("--set", action="append",
                   choices=["oblique", "nadir", "cross-domain", "suburban", "suburban-nadir"],
                   help="held-out set (repeatable; default: all)")
    p.add_argument("--scene", action="append", help="or any scene folder with depth and classes (repeatable)")
    p.add_argument("--json", action="store_true")
    add_config_arguments(p, repeatable_depth=True)
    p.set_defaults(func=lambda a: run_guarded(_eval, a))
