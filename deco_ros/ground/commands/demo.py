"""`deco demo`: the main job on the embedded default scene.

0. The map feature database of the demo flight (`deco map build --flight`), built
   once and cached, unless --map-features names one: no frame waits for reference
   tiles detected in flight.
1. Offline: baseline vs DECO on the cached demo scene, side-by-side table and the
   Figure-5 panel of one frame (deco_tools.commands.demo).
2. Live: the scene's bag (built once, cached by content) replayed through the running
   deco_node; the evaluation of its fixes is printed and the output bag kept in
   ``--out`` with its flight report (``report/report.html``, as `deco report` writes
   it). By default each image is published once the node has reported the previous
   one (lockstep: every frame is localized, as offline); ``--realtime`` plays the bag
   at its recorded rate instead, where a node slower than the camera drops frames by
   design (latest-frame queue).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from dataclasses import asdict, replace
from pathlib import Path


def cached_bag(scene_dir: Path, options) -> Path:
    """The scene's bag under the cache, keyed by the scene, the options and the bag writer."""
    from deco_tools.scene_cache import cache_root, cached_build
    from deco_ros.ground import bag as bag_module

    h = hashlib.sha256(json.dumps({"scene": scene_dir.name, **asdict(options)}, sort_keys=True, default=str).encode())
    h.update(Path(bag_module.__file__).read_bytes())
    path = cache_root().parent / "bags" / f"{scene_dir.name}-{h.hexdigest()[:16]}"
    return cached_build(path, lambda tmp: bag_module.build_bag(scene_dir, tmp / "bag", options))


def _main(args: argparse.Namespace) -> int:
    from deco_core.config import from_dict, to_dict
    from deco_tools.commands.common import config_from_args, setup_logging
    from deco_tools.commands.demo import DEMO_PRIOR, DEMO_SCENE, DEMO_SCENE_NAME, run_offline_demo
    from deco_tools.mapbuild import cached_flight_database
    from deco_tools.scene_cache import cached_scene
    from deco_ros.ground.bag import BagOptions, bag_metadata
    from deco_ros.ground.bag_eval import evaluate, format_report
    from deco_ros.ground.commands.report import build_report
    from deco_ros.ground.replay import ReplayOptions, replay

    out = Path(args.out)
    setup_logging(args)
    config = config_from_args(args)
    if not config.map.features:
        print("map feature database of the demo flight (built once, then cached) ...", file=sys.stderr)
        database = cached_flight_database(cached_scene(DEMO_SCENE, DEMO_SCENE_NAME), config, DEMO_PRIOR.sigma_m)
        config = from_dict({**to_dict(config), "map": {**to_dict(config.map), "features": str(database)}})
    scene_dir = run_offline_demo(config, tuple(args.depth or ()), out, args.frames)
    if args.offline_only:
        return 0
    # the bag's heading error is one bias for the flight, as an IMU's is (the offline
    # half draws its sign per frame, the frames there being independent)
    bag = cached_bag(scene_dir, BagOptions(noise=replace(DEMO_PRIOR, yaw_mode="constant"))) / "bag"
    out_bag = out / "replay"
    if out_bag.exists():
        if not (out_bag / "metadata.yaml").is_file() or "deco.replay.input" not in bag_metadata(out_bag):
            raise ValueError(f"{out_bag} exists and is not a replay output of deco demo: refusing to replace it; "
                             "choose another --out")
        shutil.rmtree(out_bag)
    for stale in (out / "replay.params.yaml", out / "replay.node.log"):
        stale.unlink(missing_ok=True)
    how = "at its recorded rate" if args.realtime else "in lockstep (each image after the previous fix)"
    print(f"\nreplaying {bag} through deco_node {how} ...", file=sys.stderr)
    # the node gets the same map database as the offline half
    overrides = {"map.features": str(Path(config.map.features).resolve())}
    run = replay(bag, out_bag, ReplayOptions(lockstep=not args.realtime, memory_at=(10, image_count(bag)),
                                             overrides=overrides))
    report = evaluate(bag, run.out)
    print("\nlive node (deco_node on the replayed bag):")
    print(format_report(report))
    for at, mb in sorted(run.memory_mb.items()):
        print(f"node memory after {at} frames: {mb:.0f} MB")
    (out / "replay.json").write_text(json.dumps(report.to_json(), indent=2))
    files, _ = build_report(run.out, out / "report", bag, tum=True, kitti=True)
    print(f"output bag {out_bag}, evaluation {out / 'replay.json'}, node log {run.log}")
    print(f"flight report {files.html}")
    return 0


def image_count(bag: Path) -> int:
    """Number of camera frames in a bag, from its metadata."""
    import yaml

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = [t["message_count"] for t in info.get("topics_with_message_count", [])
              if t["topic_metadata"]["type"] in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")]
    return int(sum(counts))


def register(subparsers) -> None:
    from deco_tools.commands.common import add_config_arguments, run_guarded

    p = subparsers.add_parser("demo", help="baseline vs DECO on the embedded demo scene, then its bag through deco_node")
    p.add_argument("--out", default="out/demo", help="folder for bench.json, panel.png, the output bag, replay.json and report/")
    p.add_argument("--realtime", action="store_true",
                   help="replay at the bag's recorded rate (frames are dropped when the node is slower)")
    p.add_argument("--offline-only", action="store_true", help="skip the live-node replay")
    add_config_arguments(p, repeatable_depth=True)
    p.set_defaults(func=lambda a: run_guarded(_main, a))
