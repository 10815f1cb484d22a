"""Pieces shared by the scene-level commands (localize, bench, viz)."""

from __future__ import annotations

import argparse
import logging
import sys

from deco_core.config import DEPTH_SOURCES, ConfigError, LocalizerConfig, load_config
from deco_core.models import pipelines
from deco_tools.bench import ROW_GRAMMAR, row_overrides
from deco_tools.evaluate import YAW_MODES, PriorNoise


def add_config_arguments(p: argparse.ArgumentParser, repeatable_depth: bool = False, bench_rows: bool = False) -> None:
    p.add_argument("--config", help="localizer YAML overriding the built-in defaults (config/deco.yaml lists them)")
    if repeatable_depth:
        p.add_argument("--depth", action="append", choices=DEPTH_SOURCES,
                       help="depth source (repeatable: one row per source)")
    elif bench_rows:
        p.add_argument("--depth", action="append", type=bench_row, metavar="ROW",
                       help=f"a DECO row, {ROW_GRAMMAR}: the depth source, the do-no-harm gate, the refined "
                            "second pass (repeatable: one row each, all against one baseline row)")
    else:
        p.add_argument("--depth", choices=DEPTH_SOURCES, help="override depth.source")
    p.add_argument("--pipeline", choices=tuple(pipelines.PIPELINES), help="override models.pipeline")
    p.add_argument("--detector", choices=tuple(pipelines.DETECTORS),
                   help="override the pipeline's detector (checked against the matcher)")
    p.add_argument("--matcher", choices=tuple(pipelines.MATCHERS),
                   help="override the pipeline's matcher (checked against the detector)")
    p.add_argument("--no-cache", action="store_true", help="detect the reference patch every frame")
    p.add_argument("--map-features", metavar="MAPDIR", help="map feature database from `deco map build` (sets "
                   "map.features); without it reference tiles are detected as first needed")
    p.add_argument("--prior-offset-m", type=float, default=0.0, help="horizontal error of the position prior")
    p.add_argument("--prior-yaw-deg", type=float, default=0.0, help="yaw error of the attitude prior")
    p.add_argument("--prior-sigma-m", type=float, default=10.0, help="uncertainty the prior claims")
    p.add_argument("--prior-yaw-mode", choices=YAW_MODES, default="per_frame",
                   help="per_frame: the yaw error's sign is drawn per frame; constant: one sign for the flight, "
                        "an IMU's heading bias (what frame-to-map tracking meets)")
    p.add_argument("--frames", type=non_negative_int, default=0, help="use only the first N frames (0: all)")
    p.add_argument("-v", "--verbose", action="store_true", help="log INFO messages")


def bench_row(text: str) -> str:
    """argparse type: a bench row name (deco_tools.bench.row_overrides)."""
    try:
        row_overrides(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0 (a negative count would silently drop frames)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def config_from_args(args: argparse.Namespace) -> LocalizerConfig:
    overrides: dict = {}
    if isinstance(args.depth, str):
        overrides.setdefault("depth", {})["source"] = args.depth
    if args.pipeline:
        overrides.setdefault("models", {})["pipeline"] = args.pipeline
    if args.detector:
        overrides.setdefault("models", {})["detector"] = args.detector
    if args.matcher:
        overrides.setdefault("models", {})["matcher"] = args.matcher
    if args.no_cache:
        overrides.setdefault("reference", {})["cache_features"] = False
    if args.map_features:
        overrides.setdefault("map", {})["features"] = args.map_features
    return load_config(args.config, overrides)


def prior_noise_from_args(args: argparse.Namespace) -> PriorNoise:
    return PriorNoise(offset_m=args.prior_offset_m, yaw_deg=args.prior_yaw_deg, sigma_m=args.prior_sigma_m,
                      yaw_mode=args.prior_yaw_mode)


def setup_logging(args: argparse.Namespace) -> None:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def check_outputs(paths, force: bool = False, ours=None) -> None:
    """The output rule of every command that writes files: an existing file or
    non-empty folder among ``paths`` is refused (ValueError naming it) unless ``force``,
    or unless ``ours(path)`` recognises what this command wrote there before. Call it
    before anything is written; nothing is deleted here either way."""
    from pathlib import Path

    for path in map(Path, paths):
        if not path.exists() and not path.is_symlink():
            continue
        if (path.is_dir() and not any(path.iterdir())) or force or (ours is not None and ours(path)):
            continue
        what = "exists and is not empty" if path.is_dir() else "exists"
        raise ValueError(f"{path} {what}: not replacing what this command did not write; choose another --out or "
                         "pass --force")


def check_output_folder(out, force: bool = False, ours=None) -> None:
    """:func:`check_outputs` for a folder to write into (a scene, a report)."""
    from pathlib import Path

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    check_outputs([out], force, ours)


class Interrupted(Exception):
    """SIGINT: the command stopped early; the message says what it kept."""


def run_guarded(func, args: argparse.Namespace) -> int:
    """What a user can get wrong ends the command with one line and exit code 2: a bad
    configuration or input value, a missing, unreadable or misnamed file, an interrupt.
    Anything else is a bug and keeps its traceback."""
    name = f"deco {args.command}"
    try:
        return func(args)
    except (ConfigError, ValueError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
    except OSError as exc:
        if exc.filename is None and not isinstance(exc, FileNotFoundError):
            raise
        print(f"{name}: error: {exc if exc.filename is None else f'{exc.filename}: {exc.strerror}'}", file=sys.stderr)
    except Interrupted as exc:
        print(f"{name}: {exc}", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
    return 2
