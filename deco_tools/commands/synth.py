"""`deco synth`: generate a synthetic scene folder, or benchmark the renderer."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from deco_tools.synth.options import (CAMERA_PRESETS, DISTRICTS, DSM_SOURCES, ERROR_PRESETS, PITCH_PRESETS,
                                      TRAJECTORIES, SynthOptions)

# the real world's errors: argparse dest -> SynthOptions field; a flag not given takes
# the --errors preset's value, else the default
_ERROR_FLAGS = {"dsm_source": "dsm_source", "dsm_gsd": "dsm_gsd_m", "dsm_holes": "dsm_holes",
                "terrain_gsd": "terrain_gsd_m", "ortho_shift": "ortho_shift_m", "ortho_lean_height": "ortho_lean_height_m",
                "ortho_photo_spacing": "ortho_photo_spacing_m", "ortho_seams": "ortho_seams",
                "ortho_holes": "ortho_holes", "time_gap": "time_gap", "distortion": "distortion",
                "motion_blur": "motion_blur_px", "exposure_ev": "exposure_ev", "jpeg_quality": "jpeg_quality",
                "imu_tilt_error": "imu_tilt_error_deg", "imu_yaw_error": "imu_yaw_error_deg"}


def register(subparsers) -> None:
    p = subparsers.add_parser("synth", help="generate a synthetic low-altitude scene (or --bench the renderer)",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    d = SynthOptions()
    p.add_argument("--out", type=Path, help="scene folder to write (required unless --bench; refused when it "
                   "exists and is not empty, unless --force)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out (its files of the same "
                   "names are replaced; nothing is deleted)")
    p.add_argument("--preset", choices=sorted(PITCH_PRESETS), default=d.preset)
    p.add_argument("--district", choices=DISTRICTS, default=None,
                   help="city (dense blocks) or suburban (detached houses, gardens and hedges, sports fields, "
                        "parks and lawns, wide roads); default: suburban for the suburban preset, else city")
    p.add_argument("--frames", type=int, default=d.frames)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--trajectory", choices=TRAJECTORIES, default=d.trajectory,
                   help="random viewpoints; lawnmower strips or an orbit over the centre tile; transect: a "
                        "straight line across the map's middle row of tiles (eastwards or westwards within 10 degrees; "
                        "at 12 m/s and 1 Hz, 68 frames or more fly over three 700 m tiles), its frames rendered "
                        "over every tile they see")
    p.add_argument("--cross-domain", action="store_true", help="reference from another epoch, season and source "
                   "(cars moved, leaf-off trees and winter lawns, other sun and colours, blur, JPEG)")
    p.add_argument("--tile-m", type=float, default=d.tile_m)
    p.add_argument("--map-tiles", type=int, default=1, metavar="N",
                   help="reference map of N x N tiles of --tile-m (N odd), generated tile by tile in the memory of "
                        "one; the frames fly over the centre tile, or across the tiles with --trajectory transect "
                        "(default 1)")
    p.add_argument("--cell-m", type=float, default=d.cell_m)
    p.add_argument("--tex-factor", type=int, default=d.tex_factor)
    p.add_argument("--ortho-gsd", type=float, default=d.ortho_gsd_m)
    p.add_argument("--dsm-gsd", type=float, default=argparse.SUPPRESS, help=f"DSM cell (default {d.dsm_gsd_m}; 0.8 in --errors real)")
    p.add_argument("--dsm-holes", type=int, default=argparse.SUPPRESS, help=f"nodata blobs in the DSM (default {d.dsm_holes})")
    p.add_argument("--camera", default=d.camera, help=f"{sorted(CAMERA_PRESETS)} or WIDTHxHEIGHT")
    p.add_argument("--fx-factor", type=float, default=d.fx_factor, help="fx = factor * width")
    p.add_argument("--distortion", type=float, nargs="*", default=argparse.SUPPRESS, help="k1 k2 p1 p2 [k3] (default none)")
    e = p.add_argument_group("the real world's errors (docs/synthetic-scenes.md); each is off by default, "
                             "--errors real sets them all, a flag given overrides the preset")
    e.add_argument("--errors", choices=sorted(ERROR_PRESETS), default="none", help="error preset")
    e.add_argument("--dsm-source", choices=DSM_SOURCES, default=argparse.SUPPRESS,
                   help="exact top surface, photogrammetric (edges smoothed, noise, nodata under trees and at "
                        "the borders) or terrain (a coarse DEM without buildings or trees, as Copernicus GLO-30; default exact)")
    e.add_argument("--terrain-gsd", type=float, default=argparse.SUPPRESS, help=f"terrain DEM cell (default {d.terrain_gsd_m})")
    e.add_argument("--ortho-shift", type=float, default=argparse.SUPPRESS, metavar="M",
                   help="misregister the ortho against the DSM by M metres (seeded direction; default 0)")
    e.add_argument("--ortho-lean-height", type=float, default=argparse.SUPPRESS, metavar="M",
                   help="conventional ortho from photos M above ground: buildings lean (0: true ortho)")
    e.add_argument("--ortho-photo-spacing", type=float, default=argparse.SUPPRESS, metavar="M",
                   help=f"between the conventional ortho's photos (default {d.ortho_photo_spacing_m})")
    e.add_argument("--ortho-seams", action="store_const", const=True, default=argparse.SUPPRESS,
                   help="mosaic seams: photos of differing exposure and colour")
    e.add_argument("--ortho-holes", type=int, default=argparse.SUPPRESS, help="nodata blobs in the ortho (default 0)")
    e.add_argument("--time-gap", action="store_const", const=True, default=argparse.SUPPRESS,
                   help="map from an earlier year: construction sites, younger and fewer trees, winter")
    e.add_argument("--motion-blur", type=float, default=argparse.SUPPRESS, metavar="PX", help="longest motion blur of a frame (default 0: none)")
    e.add_argument("--exposure-ev", type=float, default=argparse.SUPPRESS, help="per-frame exposure error, uniform in +-EV (default 0)")
    e.add_argument("--jpeg-quality", type=int, default=argparse.SUPPRESS, help="JPEG-compress the frames (0: lossless)")
    e.add_argument("--imu-tilt-error", type=float, nargs=2, default=argparse.SUPPRESS, metavar=("LO", "HI"),
                   help="IMU roll and pitch error, degrees, each in [LO, HI] (prior and imu.csv, not the truth; default 0 0)")
    e.add_argument("--imu-yaw-error", type=float, nargs=2, default=argparse.SUPPRESS, metavar=("LO", "HI"),
                   help="IMU heading error, degrees, in [LO, HI] (default 0 0)")
    p.add_argument("--altitude", type=float, nargs=2, default=[d.altitude_min_m, d.altitude_max_m],
                   metavar=("MIN", "MAX"))
    p.add_argument("--max-range", type=float, default=d.max_range_m)
    p.add_argument("--supersample", type=int, default=d.supersample)
    p.add_argument("--frame-rate", type=float, default=d.frame_rate_hz)
    p.add_argument("--imu-rate", type=float, default=d.imu_rate_hz)
    p.add_argument("--bench", action="store_true", help="time the generator and print per-frame render times")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def options_from_args(args) -> SynthOptions:
    errors = dict(ERROR_PRESETS[args.errors])
    for flag, field in _ERROR_FLAGS.items():
        value = getattr(args, flag, None)
        if value is not None:
            errors[field] = tuple(value) if isinstance(value, list) else value
    return SynthOptions(
        preset=args.preset, district=args.district or "", frames=args.frames, seed=args.seed, trajectory=args.trajectory,
        cross_domain=args.cross_domain, tile_m=args.tile_m, cell_m=args.cell_m, tex_factor=args.tex_factor,
        ortho_gsd_m=args.ortho_gsd, camera=args.camera, fx_factor=args.fx_factor, altitude_min_m=args.altitude[0],
        altitude_max_m=args.altitude[1], max_range_m=args.max_range, supersample=args.supersample,
        frame_rate_hz=args.frame_rate, imu_rate_hz=args.imu_rate, **errors,
    )


def check_writable(out: Path) -> None:
    """Refuse, before minutes of rendering, a --out the scene cannot be written to: a
    probe file is created and removed in ``out``, or in the nearest folder above it
    that exists (nothing else is created)."""
    out = Path(out)
    existing = next(p for p in (out, *out.parents) if p.exists())
    if not existing.is_dir():
        raise ValueError(f"--out {out}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot write in {existing} ({exc.strerror})") from None


def run(args) -> int:
    from deco_tools.commands.common import check_output_folder
    from deco_tools.synth.generate import check_map_options, generate_scene

    try:
        options = options_from_args(args)
        check_map_options(options, args.map_tiles)
    except ValueError as exc:
        print(f"deco synth: {exc}", file=sys.stderr)
        return 2
    if not args.bench and args.out is None:
        print("deco synth: --out DIR is required (or use --bench)", file=sys.stderr)
        return 2
    if args.out is not None:
        try:
            check_output_folder(args.out, args.force)
            check_writable(args.out)
        except ValueError as exc:
            print(f"deco synth: error: {exc}", file=sys.stderr)
            return 2
    if args.bench:
        with tempfile.TemporaryDirectory(prefix="deco-synth-bench-") as tmp:
            t0 = time.perf_counter()
            summary = generate_scene(options, args.out or Path(tmp), progress=not args.json,
                                     map_tiles=args.map_tiles)
            wall = time.perf_counter() - t0
    else:
        summary = generate_scene(options, args.out, progress=not args.json, map_tiles=args.map_tiles)
        wall = summary.total_s
    times = summary.frame_render_s
    report = {
        "out": str(args.out) if args.out else None,
        "frames": summary.n_frames,
        "image": options.camera,
        "render_s_per_frame_median": statistics.median(times),
        "render_s_per_frame_max": max(times),
        "world_s": summary.world_s,
        "reference_s": summary.reference_s,
        "total_s": wall,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        if args.bench:
            for i, t in enumerate(times):
                print(f"frame {i:4d}  render {t:.3f} s")
        print(f"{summary.n_frames} frames {options.camera}: median render {report['render_s_per_frame_median']:.3f} s/frame "
              f"(max {report['render_s_per_frame_max']:.3f}); world {summary.world_s:.1f} s, reference rasters "
              f"{summary.reference_s:.1f} s, total {wall:.1f} s")
    return 0
