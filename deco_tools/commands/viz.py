"""`deco viz --scene DIR --frame N --out panel.png`"""

from __future__ import annotations

import argparse

import cv2

from deco_tools.commands.common import (add_config_arguments, check_outputs, config_from_args, prior_noise_from_args,
                                        run_guarded, setup_logging)
from deco_tools.dataset import load_scene
from deco_tools.evaluate import frame_from_record, horizontal_error, scene_reference_map
from deco_core.assembly import build_localizer
from deco_tools.viz import panel


def _main(args: argparse.Namespace) -> int:
    setup_logging(args)
    config = config_from_args(args)
    scene = load_scene(args.scene)
    by_id = {r.id: r for r in scene.frames}
    if args.frame not in by_id:
        raise ValueError(f"frame {args.frame} is not in {args.scene} (ids {min(by_id)}..{max(by_id)})")
    record = by_id[args.frame]
    check_outputs([args.out], args.force)
    localizer = build_localizer(config, scene_reference_map(scene, config))
    frame = frame_from_record(record, prior_noise_from_args(args), with_depth=config.depth.source == "oracle")
    base = localizer.localize(frame, mode="baseline", debug=True)
    deco = localizer.localize(frame, mode="deco", debug=True)
    img = panel(frame.image, base, deco, localizer.reference, (horizontal_error(base, record), horizontal_error(deco, record)))
    if not cv2.imwrite(args.out, img[..., ::-1]):
        raise ValueError(f"cannot write {args.out}")
    print(f"frame {args.frame}: baseline {base.status.name} ({base.num_inliers} inliers), "
          f"DECO {deco.status.name} ({deco.num_inliers} inliers) -> {args.out}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("viz", help="write the paper-style panel of one frame")
    p.add_argument("--scene", required=True)
    p.add_argument("--frame", type=int, required=True, help="frame id")
    p.add_argument("--out", required=True, help="PNG path (must not exist, unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    add_config_arguments(p)
    p.set_defaults(func=lambda a: run_guarded(_main, a))
