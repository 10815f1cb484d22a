"""`deco map build (--ortho O --dsm D [--origin E N H] | --scene DIR) --out MAPDIR
[--altitude-range MIN MAX] [--pitch-range MIN MAX] [--bounds W S E N] [--pipeline P]
[--config F] [--workers N | --scheduler ADDRESS] [--tiles-per-task K] [--descriptors D]
[--tile-features K] [--tile-selection score|spread] [--force] [--json]`:
the map feature database (deco_tools.mapbuild), detected on a Dask cluster
(deco_tools.distributed).

`deco map import-odm PROJECT_DIR --out DIR [--world-frame auto|projected|topocentric]
[--gnss-prior] [--force] [--json]`: an OpenDroneMap project's orthophoto and DSM as the
map, and its posed photos as a scene folder (deco_tools.odm, docs/real-maps.md), with
the photos' GNSS as each frame's prior when asked.

`deco map tile IN OUT [--force]`: a tiled copy of a raster with overviews, which the
map reads by windows faster than a striped file (deco_core.rasterlayout)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from deco_core.mapdb import TILE_SELECTIONS
from deco_tools.commands.common import check_output_folder, run_guarded, setup_logging
from deco_tools.distributed import add_cluster_arguments
from deco_tools.mapbuild import DEFAULT_DESCRIPTORS, DEFAULT_TILE_KEEP, DESCRIPTOR_STORAGE


def _build(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from deco_core.config import load_config, tracking_config, tracking_database_name
    from deco_core.mapdb import TileKeep
    from deco_tools.dataset import load_scene
    from deco_tools.distributed import cluster_from_args
    from deco_tools.mapbuild import BuildRequest, FlightEnvelope, FlightPlan, MapBuildError, build_database

    setup_logging(args)
    if args.scene:
        if args.ortho or args.dsm or args.origin:
            raise MapBuildError("--scene gives the rasters and the origin: do not combine it with --ortho, --dsm "
                                "or --origin")
        scene = load_scene(args.scene)
        ortho, dsm = scene.ortho_path, scene.dsm_path
        info = scene.info
        origin = (info.origin_easting, info.origin_northing, info.origin_height)
    elif args.ortho and args.dsm:
        ortho, dsm, origin = Path(args.ortho), Path(args.dsm), tuple(args.origin) if args.origin else None
    else:
        raise MapBuildError("give --ortho and --dsm, or --scene")
    overrides = {"models": {"pipeline": args.pipeline}} if args.pipeline else {}
    config = load_config(args.config, overrides)
    width, height = _image_size(args.camera)
    envelope = FlightEnvelope(tuple(args.altitude_range), tuple(args.pitch_range), (width, height), args.fx,
                              args.prior_sigma_m)
    flight = None
    if args.flight:
        flight = FlightPlan.from_scene(load_scene(args.flight), args.prior_sigma_m, args.prior_yaw_sigma_deg,
                                       args.flight_offset_m, args.flight_yaw_margin_deg)
    request = BuildRequest(ortho, dsm, Path(args.out), config, origin, envelope, tuple(args.levels or ()),
                           tuple(args.yaw_bins or ()), tuple(args.bounds) if args.bounds else None, args.force,
                           flight=flight, cluster=cluster_from_args(args), descriptors=args.descriptors,
                           tile_keep=TileKeep(args.tile_features, args.tile_selection),
                           **({"tiles_per_task": args.tiles_per_task} if args.tiles_per_task is not None else {}))
    report = build_database(request)
    # tracked frames planned for another detector (the pipeline's tracker, tracking.detector) read its own tiles
    tracked = tracking_config(config, planned=True)
    track_report = None if tracked is config else build_database(
        replace(request, out=request.out / tracking_database_name(tracked.models.detector_name), config=tracked))
    if args.json:
        print(json.dumps({**report.to_json(), **({"tracking": track_report.to_json()} if track_report else {})}))
    else:
        p = report.parity
        print(f"{report.path}: {report.sheets} sheets ({report.sheets_resumed} resumed), levels "
              f"{list(report.levels)}, {len(report.yaw_bins)} yaw bins, {report.tiles} tiles "
              f"({report.tiles_detected} detected now), {report.features} features, {report.bytes / 2**20:.1f} MiB, "
              f"{report.seconds:.1f} s on {report.workers} workers ({report.work_seconds:.1f} s of detection over "
              f"all runs); descriptors "
              f"{report.descriptor_dtype} ({p.dtype} parity with {p.matcher}: {p.common}/{p.matches_fp32} matches "
              f"equal{'' if p.holds else ', not held'})")
        if track_report is not None:
            print(f"{track_report.path}: the tracked frames' {tracked.models.detector_name} tiles, "
                  f"{track_report.tiles} tiles, {track_report.bytes / 2**20:.1f} MiB, {track_report.seconds:.1f} s")
    return 0


def _import_odm(args: argparse.Namespace) -> int:
    from deco_tools.odm import ImportRequest, import_odm

    setup_logging(args)
    check_output_folder(args.out, args.force)
    report = import_odm(ImportRequest(Path(args.project), Path(args.out), args.world_frame, args.gnss_prior))
    if args.json:
        print(json.dumps(report.to_json()))
    else:
        scene = f"a scene of {report.frames} frames" if report.frames else "no scene (no photo in images/ has a pose)"
        cameras = ", ".join(f"{k} ({v})" for k, v in report.cameras.items()) or "none"
        print(f"{report.out}: the map (reference/ortho.tif, reference/dsm.tif: {report.dsm_nodata_cells} nodata "
              f"cells) and {scene}; {report.crs}, origin {list(report.origin)}; poses from {report.reconstruction} "
              f"({report.world_frame}); cameras {cameras}; {len(report.shots_without_image)} shots without a photo, "
              f"{len(report.images_without_shot)} photos without a pose"
              + (f"; {report.gnss_priors} frames with their GNSS as the prior" if args.gnss_prior else ""))
    return 0


def _tile(args: argparse.Namespace) -> int:
    from deco_core.rasterlayout import tile_copy

    width, height = tile_copy(Path(args.input), Path(args.output), args.force)
    print(f"{args.output}: {width} x {height} px in 512 px tiles, with overviews")
    return 0


def _image_size(text: str) -> tuple[int, int]:
    from deco_tools.mapbuild import MapBuildError

    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise MapBuildError(f"--camera must be WIDTHxHEIGHT, got {text!r}")
    return int(parts[0]), int(parts[1])


def register(subparsers) -> None:
    parser = subparsers.add_parser("map", help="pre-flight map preparation: the map feature database")
    sub = parser.add_subparsers(dest="map_command", required=True)
    p = sub.add_parser("build", help="detect the reference features of the whole map for the flights' yaw bins and "
                                     "ground resolutions; write MAPDIR (localizer option map.features)")
    p.add_argument("--ortho", help="orthophoto GeoTIFF")
    p.add_argument("--dsm", help="DSM GeoTIFF")
    p.add_argument("--origin", type=float, nargs=3, metavar=("E0", "N0", "H0"),
                   help="local frame origin the localizer uses (the node's map.origin); default: the orthophoto "
                        "centre")
    p.add_argument("--scene", help="scene folder: its rasters and local origin (instead of --ortho/--dsm/--origin)")
    p.add_argument("--out", required=True, help="database folder to write (appears only when complete)")
    p.add_argument("--altitude-range", type=float, nargs=2, metavar=("MIN", "MAX"), default=(80.0, 300.0),
                   help="camera height above ground of the flights, metres (default %(default)s)")
    p.add_argument("--pitch-range", type=float, nargs=2, metavar=("MIN", "MAX"), default=(20.0, 90.0),
                   help="camera depression, degrees, 90 = nadir (default %(default)s)")
    p.add_argument("--camera", default="640x480", help="flight camera WIDTHxHEIGHT (default %(default)s)")
    p.add_argument("--fx", type=float, default=0.0, help="flight camera focal length, pixels (default: the width)")
    p.add_argument("--prior-sigma-m", type=float, default=10.0, help="position prior uncertainty of the flights "
                   "(it grows the patch; default %(default)s)")
    p.add_argument("--flight", metavar="SCENE",
                   help="planned flight: a folder in the dataset format (frames.jsonl poses and intrinsics); only the "
                        "tiles its patches read are built, with the margins below, and the levels and yaw bins follow")
    p.add_argument("--prior-yaw-sigma-deg", type=float, default=5.0,
                   help="with --flight: yaw error of the flight's attitude priors, one sigma (default %(default)s)")
    p.add_argument("--flight-offset-m", type=float,
                   help="with --flight: plan patches from priors up to this far from each pose (default: 3 x "
                        "--prior-sigma-m)")
    p.add_argument("--flight-yaw-margin-deg", type=float,
                   help="with --flight: and with the yaw off by up to this much either way (default: 3 x "
                        "--prior-yaw-sigma-deg)")
    p.add_argument("--bounds", type=float, nargs=4, metavar=("WEST", "SOUTH", "EAST", "NORTH"),
                   help="only the area the reference patches cover, in the orthophoto's CRS; a frame outside gets "
                        "only the tiles held, the node detecting the others between frames")
    p.add_argument("--levels", type=int, nargs="+", metavar="L",
                   help="GSD levels to build (map GSD x 2^(L/2)) instead of those the ranges need")
    p.add_argument("--yaw-bins", type=int, nargs="+", metavar="I",
                   help="yaw bin indices to build (bin I is I x reference.yaw_bin_deg); default: all")
    p.add_argument("--config", help="localizer YAML (its models, covis, reference, patch and map options count)")
    p.add_argument("--pipeline", help="override models.pipeline")
    add_cluster_arguments(p, "detect the tiles", "default: one per CPU core")
    p.add_argument("--tiles-per-task", type=int,
                   help="tiles a Dask task detects (default: deco_tools.mapbuild.TILES_PER_TASK)")
    p.add_argument("--descriptors", choices=DESCRIPTOR_STORAGE, default=DEFAULT_DESCRIPTORS,
                   help="descriptor storage: float16 (where its matching parity holds, else float32) or int8 with a "
                        "scale per descriptor (where its parity holds, else as float16): 46 %% smaller "
                        "(docs/performance.md; default %(default)s)")
    p.add_argument("--tile-features", type=int, default=DEFAULT_TILE_KEEP.max_features, metavar="K",
                   help="features a tile keeps (0: all the detector finds in its core, about 2600: 4.13 GB per "
                        "km2 in float16 instead of 0.88 for the default, docs/performance.md; default %(default)s)")
    p.add_argument("--tile-selection", choices=TILE_SELECTIONS, default=DEFAULT_TILE_KEEP.selection,
                   help="with --tile-features: the K best by detector score, or the best of each cell of a 4 x 4 grid "
                        "of the tile's core first (default %(default)s)")
    p.add_argument("--force", action="store_true", help="replace an existing database at --out and discard a "
                   "partial build of another map or pipeline")
    p.add_argument("--json", action="store_true", help="print one JSON summary")
    p.add_argument("-v", "--verbose", action="store_true", help="log INFO messages")
    p.set_defaults(func=lambda a: run_guarded(_build, a))

    from deco_tools.odm import WORLD_FRAMES

    p = sub.add_parser("import-odm", help="an OpenDroneMap project's orthophoto and DSM as the map, and its photos "
                                          "with the reconstruction's poses as a scene folder for `deco bench`")
    p.add_argument("project", metavar="PROJECT_DIR", help="the ODM project (odm_orthophoto/, odm_dem/, opensfm/, "
                                                          "images/)")
    p.add_argument("--out", required=True, help="folder to write: reference/ortho.tif, reference/dsm.tif and, when "
                                                "photos have poses, scene.yaml, frames.jsonl, frames/")
    p.add_argument("--world-frame", choices=WORLD_FRAMES, default="auto",
                   help="the frame of the shots' poses: projected (reconstruction.json as ODM exports it, offsets "
                        "from odm_georeferencing/coords.txt), topocentric (at reference_lla); auto: projected when "
                        "opensfm/reconstruction.topocentric.json is beside it (default %(default)s)")
    p.add_argument("--gnss-prior", action="store_true",
                   help="write each frame's prior from the GNSS OpenSfM recorded for its photo (the shot's "
                        "gps_position, sigma its gps_dop), for `deco bench --prior-source scene`; every posed photo "
                        "must have it. The truth stays the reconstruction's pose")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument("--json", action="store_true", help="print one JSON summary")
    p.add_argument("-v", "--verbose", action="store_true", help="log INFO messages")
    p.set_defaults(func=lambda a: run_guarded(_import_odm, a))

    p = sub.add_parser("tile", help="a tiled copy of a raster, with overviews (a striped orthophoto or DSM is read "
                                    "by windows more slowly)")
    p.add_argument("input", metavar="IN", help="the raster (GeoTIFF or anything GDAL reads)")
    p.add_argument("output", metavar="OUT", help="the GeoTIFF to write")
    p.add_argument("--force", action="store_true", help="replace an existing OUT")
    p.set_defaults(func=lambda a: run_guarded(_tile, a))
