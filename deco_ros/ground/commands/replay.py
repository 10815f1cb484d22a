"""`deco replay --bag BAG [--params F] --out OUTBAG [--rate R] [--json]`"""

from __future__ import annotations

import argparse
import json
import signal
from dataclasses import asdict
import sys
from pathlib import Path


def _main(args: argparse.Namespace) -> int:
    # ROS imports only when the command runs: `deco` itself must work without rclpy.
    from deco_ros.ground.bag_eval import evaluate, format_report
    from deco_ros.ground.replay import ReplayError, ReplayOptions, replay
    from deco_tools.report import finite

    overrides = {"attitude.mode": "gimbal"} if args.gimbal else {}
    if args.map_features:
        # The node runs in its own process and working directory.
        overrides["map.features"] = str(Path(args.map_features).resolve())
    options = ReplayOptions(rate=args.rate, params=args.params, overrides=overrides, storage=args.storage,
                            memory_at=tuple(args.memory_at), lockstep=args.lockstep, domain_id=args.domain_id,
                            system_network=args.system_network, faults=tuple(args.fault), loops=args.loops)
    # SIGTERM (a supervisor, a timeout) unwinds like Ctrl-C: the node is stopped and the outputs closed.
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        run = replay(args.bag, args.out, options, force=args.force)
    except ReplayError as exc:
        print(f"deco replay: error: {exc}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)
    report = evaluate(args.bag, run.out)
    if args.report:
        from deco_ros.ground.commands.report import build_report

        build_report(run.out, Path(args.report), Path(args.bag), tum=True, kitti=True)
    if args.json:
        out = report.to_json()
        if run.memory_mb:
            out["memory_mb"] = {str(k): v for k, v in sorted(run.memory_mb.items())}
            out["memory_detail_mb"] = {str(k): v for k, v in sorted(run.memory_detail_mb.items())}
        if args.report:
            out["report"] = str(Path(args.report) / "report.html")
        if run.faults:
            out["faults"] = [asdict(f) for f in run.faults]
        out["node"] = {"images": run.images, "statuses": run.statuses, "fixes": run.fixes}
        out["cpu"] = run.cpu
        print(json.dumps(finite(out)))
    else:
        print(format_report(report))
        for at, mb in sorted(run.memory_mb.items()):
            print(f"node memory after {at} frames: {mb:.0f} MB")
        for f in run.faults:
            after = "no fix after it" if f.frames_to_fix_after is None else \
                f"first fix {f.frames_to_fix_after} frame(s) after it"
            reloc = "" if f.frames_to_relocalization is None else \
                f", relocalized {f.frames_to_relocalization} frame(s) from its start"
            print(f"fault {f.fault} ({f.start_s:g}-{f.end_s:g} s): {f.frames_during} frame(s) during "
                  f"{f.statuses_during}, {after}{'' if f.recovered else ' (NOT RECOVERED)'}{reloc}")
        print(cpu_line(run.cpu))
        print(f"outputs: {run.out} (node log {run.log})")
        if args.report:
            print(f"report: {Path(args.report) / 'report.html'}")
    return 0


def cpu_line(cpu: dict) -> str:
    """'CPU over 61.2 s: node 1.52 cores, player 0.21 cores; machine busy 88 %, steal 3 %'"""
    procs = ", ".join(f"{k} {v['cores']:.2f} cores" for k, v in cpu.get("process", {}).items())
    machine = cpu.get("machine_pct")
    tail = f"; machine busy {machine['busy']:.0f} %, steal {machine['steal']:.0f} %" if machine else ""
    return f"CPU over {cpu.get('wall_s', 0.0):.1f} s: {procs or 'no process figures'}{tail}"


def register(subparsers) -> None:
    from deco_tools.commands.common import run_guarded

    p = subparsers.add_parser("replay", help="replay a bag through the live deco_node, record and evaluate")
    p.add_argument("--bag", required=True, help="input rosbag2 (from `deco bag build`, or any bag with the topics)")
    p.add_argument("--out", required=True, help="output bag with every node output; it, OUT.params.yaml and "
                   "OUT.node.log must not exist, unless --force")
    p.add_argument("--force", action="store_true", help="replace an earlier replay's output bag and any "
                   "OUT.params.yaml / OUT.node.log")
    p.add_argument("--params", help="deco_node parameter file applied over the bag's defaults")
    p.add_argument("--rate", type=float, default=1.0, help="playback rate (1 = real time)")
    p.add_argument("--gimbal", action="store_true", help="gimbal mode: attitude from the camera orientation topic")
    p.add_argument("--map-features", metavar="MAPDIR", help="map feature database from `deco map build` (the "
                   "node's map.features)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="format of the output bag")
    p.add_argument("--memory-at", type=int, action="append", default=[],
                   help="record the node's resident memory after this many frames (repeatable)")
    p.add_argument("--lockstep", action="store_true",
                   help="publish each image only after the node reported the previous one (no drops)")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the player and the node (default: a free one "
                   "on this host; with --system-network the environment's)")
    p.add_argument("--system-network", action="store_true", help="publish on the environment's ROS network "
                   "instead of an isolated one (a live system hears the replay's /clock and sensor topics)")
    p.add_argument("--loops", type=int, default=1, help="play the bag N times, each pass later than the last "
                   "(a soak; with --memory-at to sample the node's memory)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, KIND@SECONDS[:key=value,...] (repeatable; kinds: deco_ros/ground/faults.py, "
                        "docs/integration.md); the output reports what the node did around each")
    p.add_argument("--report", metavar="DIR", help="write the flight report (`deco report`, with TUM and KITTI "
                   "trajectories) into DIR at the end")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=lambda a: run_guarded(_main, a))
