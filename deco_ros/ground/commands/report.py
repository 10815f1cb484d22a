"""`deco report --replay OUTBAG [--bag INPUTBAG] --out DIR [--tum] [--kitti] [--json]`:
the flight report of a replay (report.html, its figures as PNG, frames.csv; TUM and
KITTI trajectories on request)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def build_report(output_bag: Path, out: Path, input_bag: Path | None = None, tum: bool = False,
                 kitti: bool = False, force: bool = False):
    """(ReportFiles, Flight); an unreadable map leaves the trajectory without its
    background and says so on the page and on stderr."""
    from deco_core.refmap import MapError
    from deco_ros.ground.flight_record import map_background, read_flight, replay_parameters
    from deco_tools.commands.common import check_output_folder
    from deco_tools.report import write_report

    check_output_folder(out, force, ours=lambda d: (d / "report.html").is_file())  # a report's folder is rewritten
    flight = read_flight(output_bag, input_bag)
    notes, background = [], None
    params = replay_parameters(output_bag, input_bag)
    if "map.ortho" in params and "map.dsm" in params:
        try:
            background = map_background(flight, params)
        except (MapError, OSError, ValueError) as exc:
            notes.append(f"no orthophoto under the trajectory: {exc}")
    else:
        notes.append(f"no orthophoto under the trajectory: {output_bag} does not record the map files")
    for note in notes:
        print(f"deco report: warning: {note}", file=sys.stderr)
    return write_report(flight, out, background, tum=tum, kitti=kitti, notes=tuple(notes)), flight


def _main(args: argparse.Namespace) -> int:
    from deco_ros.ground.replay import ReplayError
    from deco_tools.report import finite, summary_json

    try:
        files, flight = build_report(Path(args.replay), Path(args.out), Path(args.bag) if args.bag else None,
                                     args.tum, args.kitti, args.force)
    except ReplayError as exc:
        print(f"deco report: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(finite({**summary_json(flight), "files": files.to_json()})))
    else:
        print(f"report {files.html}")
        for path in [*files.figures.values(), files.csv, *files.trajectories]:
            print(f"  {path}")
    return 0


def register(subparsers) -> None:
    from deco_tools.commands.common import run_guarded

    p = subparsers.add_parser("report", help="flight report of a replay: HTML page, PNG figures, CSV, TUM/KITTI")
    p.add_argument("--replay", required=True, metavar="OUTBAG", help="output bag of `deco replay`")
    p.add_argument("--bag", metavar="INPUTBAG", help="the replayed input bag (default: the one OUTBAG records)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for report.html, the figures and frames.csv")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out that is not a report's folder")
    p.add_argument("--tum", action="store_true", help="also fixes.tum and reference.tum (t x y z qx qy qz qw)")
    p.add_argument("--kitti", action="store_true", help="also fixes.kitti, reference.kitti and times.txt")
    p.add_argument("--json", action="store_true", help="print the report's numbers as one JSON object")
    p.set_defaults(func=lambda a: run_guarded(_main, a))
