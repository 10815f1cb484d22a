"""The public datasets' own layouts as scene folders (docs/synthetic-scenes.md, "Scene
folder"): one converter per dataset, and ``prepare_dataset``, which finds a dataset's
samples under a path and converts them once, into a folder keyed by what it read, for
``deco bench --dataset KIND PATH``. Each layout below is the one its authors publish;
what they leave unsaid is an option the user gives or a default the scene's notes state.
Sources were read at UAV-AVL/Benchmark ec73927, deepscenario/OrthoLoC d931732 and
IntelliSensing/UAV-VisLoc 92dab48; none of the datasets was downloadable here.

AnyVisLoc, KIND anyvisloc (github.com/UAV-AVL/Benchmark: README.md "Dataset Format",
avl_data.py, avl_utils.py, docs/GROUND_TRUTH.md "Coordinate Sanitization")
  ROOT/Scene_XX/Lxx_reference.json, aerial_map.png, aerial_dsm.npy, satellite_map.png,
  satellite_dsm.npy and samples Lxx_NNNN.npz (README.md 221-241; avl_data.py 115-143
  finds scenes by the JSON, samples by L??_????.npz). The JSON's ``modes.{aerial,
  satellite}`` give ``map_path`` and ``dsm_path`` (relative to the JSON),
  ``map_resolution[2]``, ``dsm_resolution[2]``, ``map_origin_local[2]`` and
  ``dsm_origin_local[2]``, the DSM's origin relative to the map's
  (avl_utils._reference_view_from_json, 627-660). A sample holds ``image`` (H x W x 3
  RGB, or empty with ``image_relpath`` naming the file: avl_data.py 207-210), ``K`` (of
  the stored image), ``dist[5]`` (OpenCV order, passed to their solvePnPRansac),
  ``pose_w2c`` (4x4), ``xyz``, ``euler_deg`` ([roll, pitch, yaw]; yaw clockwise from
  North, pitch from nadir: avl_utils.view_center_anyvisloc 765-800), ``scene_id`` and
  ``sample_id``. The local frame has its origin at "the upper-left geographic
  coordinate of the aerial reference map" (GROUND_TRUTH.md 72; read as the raster's
  corner, as GDAL gives it), x East, y *South* ("Dataset local y points downward",
  avl_utils.estimate_drone_pose_anyvisloc 1417), and every height, the cameras' and the
  DSMs', minus the original DSM's mean elevation, which is not published
  (GROUND_TRUTH.md 72). Their PnP runs in (x, -y, z): that is the scene's local ENU.
  No code of theirs reads ``pose_w2c``; it is read in (x, -y, z) and must put the
  camera at ``xyz``, or the sample is refused. Their own code puts pixel (0, 0)'s
  *centre* on a raster's origin (map keypoints: local = col * res + origin,
  Match2Pos_all_anyvisloc 1558; DSM cells by rounding, sample_dsm_local 1228): half a
  pixel from the corner reading, 15 m on the 30 m satellite DSM. No CRS is published:
  a local transverse Mercator stands in (WGS84 outputs then mean nothing).

OrthoLoC, KIND ortholoc (github.com/deepscenario/OrthoLoC: README.md "Structure of the
Dataset" and "Sample", ortholoc/dataset/OrthoLoC.py, ortholoc/utils/pose.py)
  ROOT/{train,val,test_inPlace,test_outPlace}/L{location}_{R|xDOP|xDSM|xDOPDSM}{index}.npz
  (README.md 170-213; the loader searches recursively), keys sample_id, image_query,
  point_map (per-pixel world XYZ, NaN where nothing), image_dop, dsm (x, y, z of each
  pixel's centre, NaN where no data: the loader takes dsm[0, 0] as the raster's offset
  and pixel = (world - offset) / scale, pose.compute_raster_intrinsics_extrinsics),
  scale (m/px), extrinsics (3x4 world->camera, OpenCV axes: the demo's
  urban_residential_extrinsics.json looks along camera +z down onto a z-up world; the
  benchmark's truth, not extrinsics_refined, OrthoLoC.py use_refined_extrinsics=False),
  intrinsics (pixels, OpenCV's pixel-centre origin: pose.opencv_to_colmap_intrinsics
  adds 0.5 for COLMAP), keypoints, vertices, faces. A sample whose image_query is all
  zero is dropped by their loader (OrthoLoC.py getitem_np) and skipped here. Each
  sample has its own orthophoto, so each becomes a scene; the point map becomes the
  frame's depth. World z is up; no CRS is published (the demo's GeoTIFFs label a local
  metric frame EPSG:4326), so a local transverse Mercator stands in.

UAV-VisLoc, KIND uav-visloc (github.com/IntelliSensing/UAV-VisLoc README.md, "More
detailed file structure"; the download's README_example.txt, as issue 3 and an audit
of the sample release quote it; its GitHub issues)
  ROOT/satellite_coordinates_range.csv (mapname, LT_lat_map, LT_lon_map, RB_lat_map,
  RB_lon_map, region; some downloads spell it "satellite_ coordinates_range.csv", the
  sample release's row names NN.tif), ROOT/NN/drone/NN_XXXX.JPG (no EXIF),
  ROOT/NN/satelliteNN.tif (a WGS84 GeoTIFF; the range file's corners georeference one
  that is not; flight 09's is four tiles, issue 9) and ROOT/NN/NN.csv (num, filename,
  date, lat, lon, height, Omega, Kappa, Phi1, Phi2: lat/lon of the image centre, Omega
  the pitch, Kappa the roll, Phi1 the yaw, Phi2 a less trusted yaw; a CSV without
  the Phi columns skips its flight). Phi1 (README.md 35: "drone heading angle (Phi)")
  is read as a compass heading, degrees clockwise from true north (magnetic or true is
  not said), along which the image's top points, and turned into the UTM grid by the
  meridian convergence (deco_core.north; about 1.6 degrees at Taizhou, flight 03). The
  authors state no convention; github.com/YousefAyman005/UAV_Localization (d821913)
  measured it on the real frames: helpers/utils.py metric_crop ("compass-convention
  (CW from north); pass Phi1 directly") turns a crop so that its top points along the
  heading, analyze/check_crop_rotation.py matches frames against crops turned by +Phi1
  and by -Phi1, and cache/yaw_calibration.json keeps what +Phi1 leaves per flight leg:
  -23 to +14 degrees (flight 08), 15 of 18 legs within 9. Two scripts turn frames the
  other way, unmeasured: that repository's caption_crops (its north_up_drone calls it
  the opposite sign) and a crop script whose comment says to adjust the sign to the
  CSV's definition. Not published: the camera (issues 4, 8 and 11 ask for it), so the
  field of view is the user's (--hfov); the datum of ``height`` (issue 6 asks); the
  signs of Omega and Kappa (a few degrees), which are not used: the frames are nadir
  with yaw Phi1 (Phi2 where Phi1 is blank). There is no DSM: the map gets a flat one
  at the ground height (``height`` is then read as above that ground) or the user's
  terrain DEM, and PnP lifts every keypoint onto that surface: a roof or a hillside it
  does not know pulls the fix, more the higher it is. The frames are stored at most
  ``max_side`` pixels wide (twice the localizer's default query_edge).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import re
import shutil
import warnings
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import rasterio
import yaml
from pyproj import CRS, Transformer
from rasterio.enums import Resampling
from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
from rasterio.transform import array_bounds, from_bounds, from_origin
from rasterio.vrt import WarpedVRT
from rasterio.warp import transform_bounds
from rasterio.windows import Window

from deco_core.attitude import (Attitude, attitude_from_camera_to_world, camera_centre_from_extrinsic,
                                camera_to_world, matrix_to_quaternion)
from deco_core.camera import Intrinsics
from deco_core.north import NorthAlignment, convergence_deg
from deco_core.rasterlayout import add_overviews, tiled
from deco_tools.scene_cache import cache_root, cached_build, with_core_imports

SCENE_FORMAT = "deco-scene/1"
LOCAL_TMERC = "+proj=tmerc +lat_0=0 +lon_0=0 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
KINDS = ("anyvisloc", "uav-visloc", "ortholoc")
MANIFEST = "dataset.json"


class AdapterError(ValueError):
    """A dataset file that does not have the expected contents."""


class SkippedSample(AdapterError):
    """A sample the dataset's own loader leaves out; a conversion of many skips it
    and says so."""


@dataclass(frozen=True)
class _Georef:
    crs: str
    origin_e: float
    origin_n: float
    origin_h: float


def _write_geotiff(path: Path, data: np.ndarray, west: float, north: float, gsd: float, crs: str,
                   nodata: float | None = None) -> None:
    data = data if data.ndim == 3 else data[..., None]
    profile = tiled(dict(driver="GTiff", width=data.shape[1], height=data.shape[0], count=data.shape[2],
                         dtype=data.dtype, crs=CRS.from_user_input(crs), transform=from_origin(west, north, gsd, gsd),
                         compress="deflate"))  # thousands of OrthoLoC samples: a cache of GB, not tens of GB
    if nodata is not None:
        profile["nodata"] = nodata
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(np.moveaxis(data, -1, 0))
        add_overviews(dst)


class _SceneFolder:
    """Writes frames/, depth/, frames.jsonl and scene.yaml of one scene."""

    def __init__(self, root: Path, geo: _Georef, image_ext: str = ".png"):
        self.root = Path(root)
        (self.root / "frames").mkdir(parents=True, exist_ok=True)
        self.geo = geo
        self.image_ext = image_ext
        self._to_wgs84 = Transformer.from_crs(CRS.from_user_input(geo.crs), "EPSG:4326", always_xy=True)
        self.records: list[dict] = []

    def add(self, frame_id: int, image_rgb: np.ndarray, intrinsics: Intrinsics, R_wc: np.ndarray,
            centre: np.ndarray, depth: np.ndarray | None = None, stamp_ns: int | None = None) -> None:
        name = f"{frame_id:06d}"
        image = f"frames/{name}{self.image_ext}"
        cv2.imwrite(str(self.root / image), np.ascontiguousarray(image_rgb[..., ::-1]),
                    [cv2.IMWRITE_JPEG_QUALITY, 95] if self.image_ext == ".jpg" else [])
        att = attitude_from_camera_to_world(R_wc)
        e, n, h = centre[0] + self.geo.origin_e, centre[1] + self.geo.origin_n, centre[2] + self.geo.origin_h
        lon, lat = self._to_wgs84.transform(e, n)
        rec = {
            "id": int(frame_id), "image": image,
            "stamp_ns": int(stamp_ns if stamp_ns is not None else frame_id * 1_000_000_000),
            "intrinsics": intrinsics.to_dict(), "distortion": list(intrinsics.dist),
            "attitude": {"yaw": att.yaw, "pitch": att.pitch, "roll": att.roll},
            "pose": {"position_enu": [float(v) for v in centre], "position_crs": [float(e), float(n), float(h)],
                     "position_wgs84": [float(lat), float(lon), float(h)],
                     "R_wc": np.asarray(R_wc, float).tolist(), "quaternion_wc": matrix_to_quaternion(R_wc).tolist()},
        }
        if depth is not None:
            (self.root / "depth").mkdir(exist_ok=True)
            np.save(self.root / "depth" / f"{name}.npy", depth.astype(np.float32))
            rec["depth"] = f"depth/{name}.npy"
        self.records.append(rec)

    def finish(self, generator: dict, notes: str) -> Path:
        with open(self.root / "frames.jsonl", "w") as fh:
            for rec in self.records:
                fh.write(json.dumps(rec) + "\n")
        meta = {"format": SCENE_FORMAT, "crs": self.geo.crs,
                "local_origin": {"easting": self.geo.origin_e, "northing": self.geo.origin_n, "height": self.geo.origin_h},
                "frame_rate_hz": 1.0, "generator": generator, "notes": notes}
        (self.root / "scene.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
        return self.root


def _load_npz(path: Path, keys: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict:
    """The named fields only: the datasets' loaders allow pickles, this one reads none."""
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in keys if k not in data.files]
            if missing:
                raise AdapterError(f"{path}: missing field(s) {missing}; present: {sorted(data.files)}")
            return {k: data[k] for k in keys + optional if k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        if isinstance(exc, AdapterError):
            raise
        raise AdapterError(f"{path}: not a readable .npz file ({exc})") from None


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise AdapterError(f"{path}: cannot read the image")
    return img[..., ::-1].copy()


def _rgb_uint8(image: np.ndarray, where: str) -> np.ndarray:
    """H x W x 3 uint8 from uint8, or from floats in [0, 1] (a torch-style image)."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or min(image.shape[:2]) < 1:
        raise AdapterError(f"{where}: image must be H x W x 3, got shape {image.shape}")
    image = image[..., :3]
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if np.issubdtype(image.dtype, np.floating) and np.nanmax(image) <= 1.0 + 1e-6:
        return np.ascontiguousarray(np.clip(np.nan_to_num(image) * 255.0 + 0.5, 0, 255).astype(np.uint8))
    raise AdapterError(f"{where}: image must be uint8 or floats in [0, 1], got {image.dtype}")


# -- AnyVisLoc -------------------------------------------------------------------------

ANYVISLOC_FIELDS = ("K", "dist", "pose_w2c", "xyz")
ANYVISLOC_MODES = ("aerial", "satellite")


def convert_anyvisloc(reference_json: str | Path, samples: list[str | Path], out_dir: str | Path,
                      mode: str = "aerial", crs: str = LOCAL_TMERC,
                      map_corner_en: tuple[float, float] = (100_000.0, 100_000.0)) -> Path:
    """One scene from an AnyVisLoc reference and its samples.

    ``map_corner_en`` are the CRS coordinates of the aerial map's upper-left corner,
    when known (the default is off zero: GDAL takes a geotransform (1, 0, 0, 0, -1, 0)
    for none). Heights stay relative to the original DSM's mean elevation (the
    dataset's own z): the scene's local origin height is 0.
    """
    reference_json = Path(reference_json)
    try:
        ref = json.loads(reference_json.read_text())["modes"][mode]
        map_res = _square_resolution(ref["map_resolution"], reference_json, f"modes.{mode}.map_resolution")
        dsm_res = _square_resolution(ref["dsm_resolution"], reference_json, f"modes.{mode}.dsm_resolution")
        map_path = reference_json.parent / ref["map_path"]
        dsm_path = reference_json.parent / ref["dsm_path"]
        dsm_origin = np.asarray(ref.get("dsm_origin_local", [0.0, 0.0]), float).ravel()[:2]
        map_origin = np.asarray(ref.get("map_origin_local", [0.0, 0.0]), float).ravel()[:2]
    except (OSError, json.JSONDecodeError) as exc:
        raise AdapterError(f"{reference_json}: cannot read the reference description ({exc})") from None
    except KeyError as exc:
        raise AdapterError(f"{reference_json}: missing field {exc.args[0]!r} (mode {mode!r})") from None
    except (TypeError, ValueError) as exc:
        raise AdapterError(f"{reference_json}: mode {mode!r}: {exc}") from None
    out = Path(out_dir)
    if not dsm_path.is_file():
        raise AdapterError(f"{reference_json}: modes.{mode}.dsm_path names a missing file {dsm_path}")
    try:
        dsm = np.load(dsm_path, allow_pickle=False).astype(np.float32)
    except (OSError, ValueError) as exc:
        raise AdapterError(f"{dsm_path}: not a readable .npy DSM ({exc})") from None
    if dsm.ndim == 3:  # as their dsm_to_2d: the first channel
        dsm = dsm[..., 0]
    if dsm.ndim != 2 or not np.isfinite(dsm).any():
        raise AdapterError(f"{dsm_path}: DSM must be a 2-D array with finite heights, got shape {dsm.shape}")
    geo = _Georef(crs, float(map_corner_en[0]), float(map_corner_en[1]), 0.0)
    if not map_path.is_file():
        raise AdapterError(f"{reference_json}: modes.{mode}.map_path names a missing file {map_path}")
    ortho = _read_image(map_path)
    # Local y (North) = -y_south: the map's top edge is at y = -map_origin_y.
    _write_geotiff(out / "reference" / "ortho.tif", ortho, geo.origin_e + map_origin[0], geo.origin_n - map_origin[1],
                   map_res, crs)
    dsm_w, dsm_n = map_origin[0] + dsm_origin[0], -(map_origin[1] + dsm_origin[1])
    _write_geotiff(out / "reference" / "dsm.tif", dsm, geo.origin_e + dsm_w, geo.origin_n + dsm_n, dsm_res, crs,
                   nodata=float("nan"))
    folder = _SceneFolder(out, geo)
    for i, sample in enumerate(samples):
        sample = Path(sample)
        d = _load_npz(sample, ANYVISLOC_FIELDS, ("image", "image_relpath"))
        M = np.asarray(d["pose_w2c"], float)
        if M.shape not in ((4, 4), (3, 4)):
            raise AdapterError(f"{sample}: pose_w2c must be 4x4, got shape {M.shape}")
        centre = camera_centre_from_extrinsic(M)
        xyz = np.asarray(d["xyz"], float).reshape(3)
        enu = np.array([xyz[0], -xyz[1], xyz[2]])
        # a check of the frame, not of precision: a y read the wrong way is off by 2|y|
        if np.linalg.norm(centre - enu) > 0.05 * max(1.0, np.linalg.norm(enu)):
            raise AdapterError(f"{sample}: pose_w2c centre {centre.round(2).tolist()} does not match xyz "
                               f"{xyz.round(2).tolist()} read as (x, -y, z)")
        image = _anyvisloc_image(sample, d)
        intr = Intrinsics.from_matrix(d["K"], image.shape[1], image.shape[0], np.asarray(d["dist"], float).ravel())
        folder.add(i, image, intr, M[:3, :3].T, centre)
    return folder.finish({"name": "anyvisloc", "reference": str(reference_json), "mode": mode},
                         f"AnyVisLoc {reference_json.parent.name}, {mode} map; local frame = their (x, -y, z), "
                         "heights relative to the original DSM's unpublished mean elevation; no CRS published")


def _square_resolution(value, path: Path, key: str) -> float:
    res = np.asarray(value, float).ravel()
    if res.size < 1 or not np.all(np.isfinite(res)) or np.any(res <= 0):
        raise AdapterError(f"{path}: {key} must be positive metres per pixel, got {value!r}")
    if res.size > 1 and abs(res[1] - res[0]) > 1e-6 * res[0]:
        raise AdapterError(f"{path}: {key} {res[:2].tolist()} is not square; non-square pixels are not supported")
    return float(res[0])


def _anyvisloc_image(sample: Path, d: dict) -> np.ndarray:
    image = d.get("image")
    if image is not None and np.asarray(image).size:
        return _rgb_uint8(image, str(sample))
    if "image_relpath" not in d:
        raise AdapterError(f"{sample}: image is empty and there is no image_relpath")
    path = sample.parent / str(np.asarray(d["image_relpath"]).item())
    if not path.is_file():
        raise AdapterError(f"{sample}: image_relpath names a missing file {path}")
    return _read_image(path)


def anyvisloc_scenes(path: Path) -> list[tuple[Path, list[Path]]]:
    """Each scene under ``path`` (the dataset root or one Scene_XX folder): its
    reference JSON and samples, as avl_data.AnyVisLocNPZDataset finds them."""
    refs = sorted(path.rglob("L??_reference.json")) if path.is_dir() else []
    if not refs:
        raise AdapterError(f"{path}: no L??_reference.json found (AnyVisLoc: ROOT/Scene_XX/Lxx_reference.json)")
    scenes = []
    for ref in refs:
        samples = sorted(ref.parent.glob(f"{ref.name[:3]}_????.npz"))
        if not samples:
            raise AdapterError(f"{ref.parent}: no {ref.name[:3]}_NNNN.npz sample beside {ref.name}")
        scenes.append((ref, samples))
    return scenes


# -- OrthoLoC --------------------------------------------------------------------------

ORTHOLOC_FIELDS = ("image_query", "point_map", "image_dop", "dsm", "extrinsics", "intrinsics")


def convert_ortholoc(sample: str | Path, out_dir: str | Path, crs: str = LOCAL_TMERC) -> Path:
    """One scene from one OrthoLoC sample; the point map becomes the frame's depth."""
    sample = Path(sample)
    d = _load_npz(sample, ORTHOLOC_FIELDS, ("scale",))
    image = _rgb_uint8(d["image_query"], f"{sample}: image_query")
    if not image.any():  # their loader drops these (OrthoLoC.py getitem_np, "Empty image found")
        raise SkippedSample(f"{sample}: image_query is all zero (an empty sample OrthoLoC's loader drops)")
    dsm_xyz = np.asarray(d["dsm"], float)
    dop = _rgb_uint8(d["image_dop"], f"{sample}: image_dop")
    if dsm_xyz.ndim != 3 or dsm_xyz.shape[2] != 3 or dsm_xyz.shape[:2] != dop.shape[:2] or min(dop.shape[:2]) < 2:
        raise AdapterError(f"{sample}: dsm must be H x W x 3 like image_dop {dop.shape[:2]}, got {dsm_xyz.shape}")
    sx, sy = _ortholoc_steps(sample, dsm_xyz, d.get("scale"))
    heights = dsm_xyz[..., 2].astype(np.float32)
    offset = dsm_xyz[0, 0, :2]
    if not np.all(np.isfinite(offset)):
        raise AdapterError(f"{sample}: dsm[0, 0] has no x, y (their loader needs it as the raster's offset)")
    gsd = sx
    h, w = heights.shape
    west = offset[0] - gsd / 2
    if sy > 0:  # rows go North: flip to a north-up raster
        dop, heights = dop[::-1], heights[::-1]
        north = offset[1] + (h - 1) * sy + gsd / 2
    else:
        north = offset[1] + gsd / 2
    # Local frame: the world coordinates minus the raster's centre, rounded to metres.
    origin = np.round([west + w * gsd / 2, north - h * gsd / 2])
    geo = _Georef(crs, float(origin[0]), float(origin[1]), 0.0)
    out = Path(out_dir)
    _write_geotiff(out / "reference" / "ortho.tif", np.ascontiguousarray(dop), west, north, gsd, crs)
    _write_geotiff(out / "reference" / "dsm.tif", np.ascontiguousarray(heights), west, north, gsd, crs, nodata=float("nan"))
    M = np.asarray(d["extrinsics"], float)
    if M.shape not in ((3, 4), (4, 4)):
        raise AdapterError(f"{sample}: extrinsics must be 3x4, got shape {M.shape}")
    R_cw, t = M[:3, :3], M[:3, 3]
    centre = camera_centre_from_extrinsic(M) - np.array([origin[0], origin[1], 0.0])
    pm = np.asarray(d["point_map"], float)
    if pm.shape != image.shape[:2] + (3,):
        raise AdapterError(f"{sample}: point_map must be {image.shape[:2] + (3,)} like image_query, got {pm.shape}")
    with np.errstate(invalid="ignore"):
        depth = (pm @ R_cw[2] + t[2]).astype(np.float32)
        depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    intr = Intrinsics.from_matrix(d["intrinsics"], image.shape[1], image.shape[0])
    folder = _SceneFolder(out, geo)
    folder.add(0, image, intr, R_cw.T, centre, depth=depth)
    return folder.finish({"name": "ortholoc", "sample": str(sample)},
                         f"OrthoLoC {sample.stem}; world frame as published, no CRS published")


def _ortholoc_steps(sample: Path, dsm_xyz: np.ndarray, scale) -> tuple[float, float]:
    """The raster's x step per column and y step per row, from every finite
    neighbour pair (a NaN cell anywhere does not matter), checked against ``scale``."""
    with np.errstate(invalid="ignore"):
        sx = float(np.nanmedian(np.diff(dsm_xyz[..., 0], axis=1))) if np.isfinite(dsm_xyz[..., 0]).any() else math.nan
        sy = float(np.nanmedian(np.diff(dsm_xyz[..., 1], axis=0))) if np.isfinite(dsm_xyz[..., 1]).any() else math.nan
    if not (np.isfinite(sx) and np.isfinite(sy)) or sx <= 0 or abs(abs(sx) - abs(sy)) > 1e-6 * abs(sx):
        raise AdapterError(f"{sample}: dsm x/y grid must be square and x must grow with the column, got "
                           f"steps {sx} and {sy}")
    if scale is not None:
        s = np.abs(np.asarray(scale, float).ravel())
        if s.size == 0 or not np.all(np.isfinite(s)) or np.any(np.abs(s - sx) > 0.01 * sx):
            raise AdapterError(f"{sample}: scale {np.asarray(scale).tolist()} m/px disagrees with the dsm grid's "
                               f"{sx:g} m step")
    return sx, sy


def ortholoc_samples(path: Path) -> list[Path]:
    """The samples under ``path`` (one .npz, or a folder searched recursively, as
    OrthoLoC's own loader does)."""
    if path.is_file():
        return [path]
    samples = sorted(path.rglob("*.npz")) if path.is_dir() else []
    if not samples:
        raise AdapterError(f"{path}: no .npz sample found (OrthoLoC: ROOT/<set>/L01_R0000.npz)")
    return samples


# -- UAV-VisLoc ------------------------------------------------------------------------

UAVVISLOC_COLUMNS = ("filename", "lat", "lon", "height")
HEADINGS_UNKNOWN = "the flight's headings are unknown"
RANGE_FILES = ("satellite_coordinates_range.csv", "satellite_ coordinates_range.csv")
MAP_MARGIN_M = 1000.0
"""The orthophoto is cut to the flight's extent plus this much: far more than any
prior's error, a fraction of a 9 km satellite map."""


@dataclass(frozen=True)
class Terrain:
    """The surface a UAV-VisLoc map gets: a flat ground or a DEM file."""

    ground_height_m: float = 0.0
    dem: Path | None = None

    def source(self) -> str:
        return f"--ground-height {self.ground_height_m:g}" if self.dem is None else f"--dem {self.dem}"

    def describe(self) -> str:
        if self.dem is None:
            return (f"flat DSM at {self.ground_height_m:g} m (no DSM published; the CSV height read as above that "
                    "ground): PnP lifts every keypoint to that plane, so roofs and slopes bias the fix")
        return (f"terrain DEM {self.dem} as the DSM (the CSV height read in its vertical datum): PnP lifts roof "
                "keypoints to the ground under them")


def convert_uavvisloc(flight_dir: str | Path, out_dir: str | Path, hfov_deg: float, terrain: Terrain = Terrain(),
                      max_side: int = 1024) -> Path:
    """One scene from one UAV-VisLoc flight folder NN/ (NN.csv, drone/, satelliteNN.tif)."""
    flight = Path(flight_dir)
    if not 1.0 <= hfov_deg <= 170.0:
        raise AdapterError(f"--hfov {hfov_deg:g}: a horizontal field of view must lie in [1, 170] degrees")
    rows, skipped = _uavvisloc_rows(flight)
    maps = _uavvisloc_maps(flight)
    lonlat = np.array([[r["lon"], r["lat"]] for r in rows])
    centre_lon, centre_lat = lonlat.mean(axis=0)
    utm = _utm_crs(centre_lon, centre_lat)
    to_utm = Transformer.from_crs("EPSG:4326", utm, always_xy=True)
    e, n = to_utm.transform(lonlat[:, 0], lonlat[:, 1])
    bounds = (e.min() - MAP_MARGIN_M, n.min() - MAP_MARGIN_M, e.max() + MAP_MARGIN_M, n.max() + MAP_MARGIN_M)
    out = Path(out_dir)
    west, north, gsd, width, height = _warp_ortho(maps, utm, bounds, out / "reference" / "ortho.tif")
    if not (west <= e.min() and e.max() <= west + width * gsd and north - height * gsd <= n.min() and n.max() <= north):
        raise AdapterError(f"{flight}: the flight's frames lie outside its satellite map {maps[0].path.name}")
    origin_h = _write_terrain(terrain, utm, (west, north, width * gsd, height * gsd), out / "reference" / "dsm.tif")
    with rasterio.open(out / "reference" / "dsm.tif") as dsm:
        ground = np.array([v[0] for v in dsm.sample(zip(e, n))], float)
    low = np.flatnonzero(np.isfinite(ground) & (np.array([r["height"] for r in rows]) <= ground))
    if low.size:
        r = rows[low[0]]
        raise AdapterError(f"{flight / f'{flight.name}.csv'}: frame {r['id']} flies at height {r['height']:g} m, not "
                           f"above the ground under it ({ground[low[0]]:g} m, {terrain.source()}): the heights are "
                           "in another datum than the ground's")
    geo = _Georef(utm.to_string(), float(np.round(west + width * gsd / 2)), float(np.round(north - height * gsd / 2)),
                  origin_h)
    folder = _SceneFolder(out, geo, image_ext=".jpg")
    stamps = _stamps(rows)
    for row, ee, nn, stamp in zip(rows, e, n, stamps):
        image = _read_image(row["path"])
        s = min(1.0, max_side / max(image.shape[:2]))
        if s < 1.0:
            image = cv2.resize(image, (round(image.shape[1] * s), round(image.shape[0] * s)), interpolation=cv2.INTER_AREA)
        h, w = image.shape[:2]
        f = (w / 2) / math.tan(math.radians(hfov_deg) / 2)
        intr = Intrinsics(f, f, (w - 1) / 2, (h - 1) / 2, w, h)
        # Phi1 is against true north, the scene's axes are the UTM grid's (deco_core.north)
        north = NorthAlignment(convergence_deg(utm, row["lat"], row["lon"]))
        R_wc = north.to_grid(camera_to_world(Attitude(yaw=row["yaw"], pitch=90.0, roll=0.0)))
        centre = np.array([ee - geo.origin_e, nn - geo.origin_n, row["height"] - origin_h])
        folder.add(row["id"], image, intr, R_wc, centre, stamp_ns=stamp)
    notes = (f"UAV-VisLoc flight {flight.name}: {terrain.describe()}; nadir frames, yaw = Phi1 clockwise from true "
             "north, the image's top along it, turned to grid north (Omega, Kappa unused), "
             f"hfov {hfov_deg:g} deg given (no intrinsics published), truth = the CSV's GNSS lat/lon")
    if skipped:
        notes += f"; {skipped} row(s) without a heading (Phi1 and Phi2 blank) skipped"
    return folder.finish({"name": "uav-visloc", "flight": str(flight), "hfov_deg": hfov_deg,
                          "terrain": {"ground_height_m": terrain.ground_height_m,
                                      "dem": None if terrain.dem is None else str(terrain.dem)}}, notes)


def _uavvisloc_rows(flight: Path) -> tuple[list[dict], int]:
    path = flight / f"{flight.name}.csv"
    if not path.is_file():
        raise AdapterError(f"{path}: the flight's CSV is missing (UAV-VisLoc: ROOT/NN/NN.csv)")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            header = [c.strip() for c in reader.fieldnames or []]
            table = [{k.strip(): (v or "").strip() for k, v in r.items() if k is not None} for r in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise AdapterError(f"{path}: not a readable CSV ({exc})") from None
    missing = [c for c in UAVVISLOC_COLUMNS if c not in header]
    if missing:
        raise AdapterError(f"{path}: missing column(s) {missing} (header: {','.join(header)[:200]})")
    if not {"Phi1", "Phi2"} & set(header):
        raise AdapterError(f"{path}: no Phi1 column (header: {','.join(header)[:200]}): {HEADINGS_UNKNOWN}")
    rows, skipped = [], 0
    for i, r in enumerate(table):
        line = i + 2
        yaw = r.get("Phi1") or r.get("Phi2")
        if not yaw:
            skipped += 1
            continue
        try:
            lat, lon, height, yaw_deg = float(r["lat"]), float(r["lon"]), float(r["height"]), float(yaw)
            frame_id = int(r["num"]) if r.get("num") else i + 1
        except ValueError:
            raise AdapterError(f"{path}:{line}: lat, lon, height, num and Phi1 must be numbers, got "
                               f"{ {k: r.get(k) for k in ('num', 'lat', 'lon', 'height', 'Phi1')} }") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 360 and all(map(math.isfinite, (height, yaw_deg)))):
            raise AdapterError(f"{path}:{line}: lat {lat}, lon {lon} are not WGS84 degrees")
        image = flight / "drone" / r["filename"]
        if not image.is_file():
            raise AdapterError(f"{path}:{line}: filename names a missing image {image}")
        rows.append({"id": frame_id, "path": image, "lat": lat, "lon": lon, "height": height, "yaw": yaw_deg % 360.0,
                     "date": r.get("date", "")})
    if not rows:
        raise AdapterError(f"{path}: holds no frame with a heading")
    ids = [r["id"] for r in rows]
    if len(set(ids)) != len(ids):
        raise AdapterError(f"{path}: column num repeats {next(x for x in ids if ids.count(x) > 1)}")
    return rows, skipped


def _stamps(rows: list[dict]) -> list[int]:
    """Capture times from ``date`` where every row has a time of day and they
    increase; else frames 1 s apart (a date alone says no order)."""
    try:
        times = [datetime.fromisoformat(r["date"]) for r in rows]
    except ValueError:
        times = []
    if times and all("T" in r["date"] or " " in r["date"] for r in rows):
        ns = [int((t if t.tzinfo else t.replace(tzinfo=timezone.utc)).timestamp() * 1e9) for t in times]
        if all(b > a for a, b in zip(ns, ns[1:])):
            return ns
    return [r["id"] * 1_000_000_000 for r in rows]


@dataclass(frozen=True)
class _SourceMap:
    path: Path
    crs: CRS
    transform: object
    width: int
    height: int


def _uavvisloc_maps(flight: Path) -> list[_SourceMap]:
    """Each satellite*.tif of the flight, georeferenced by itself or, where it is
    not, by the range file's corners (WGS84). Flight 09 ships its map as tiles
    satellite09_RR-CC.tif with one range row, satellite09.tif's (issue 9): an
    ungeoreferenced tile takes its place in that row's corners by its grid position,
    as github.com/YousefAyman005/UAV_Localization helpers/utils.py
    load_flight09_tiles (c74fb7a) places them."""
    tifs = sorted(flight.glob("satellite*.tif"))
    if not tifs:
        raise AdapterError(f"{flight / f'satellite{flight.name}.tif'}: the flight's satellite map is missing")
    maps, tiles = [], {}
    for tif in tifs:
        try:
            with _open_map(tif) as src:
                crs, transform, width, height = src.crs, src.transform, src.width, src.height
        except RasterioIOError as exc:
            raise AdapterError(f"{tif}: cannot be read as a raster ({exc})") from None
        tile = _TILE_NAME.fullmatch(tif.name)
        if (crs is None or transform.is_identity) and tile:
            tiles.setdefault(tile["map"], {})[(int(tile["row"]), int(tile["col"]))] = (tif, width, height)
            continue
        if crs is None or transform.is_identity:
            lt_lat, lt_lon, rb_lat, rb_lon = _range_corners(flight.parent, tif, tif.name)
            crs = CRS.from_epsg(4326)
            transform = from_bounds(lt_lon, rb_lat, rb_lon, lt_lat, width, height)
        maps.append(_SourceMap(tif, CRS.from_user_input(crs), transform, width, height))
    for name, grid in tiles.items():
        maps += _grid_tiles(flight, f"{name}.tif", grid)
    return maps


_TILE_NAME = re.compile(r"(?P<map>satellite\d+)_(?P<row>\d+)-(?P<col>\d+)\.tif")


def _grid_tiles(flight: Path, mapname: str, grid: dict) -> list[_SourceMap]:
    """The tiles of one map, laid out by row and column inside the range file's
    corners for ``mapname``: columns as wide as the first row's tiles, rows as tall
    as the first column's."""
    rows, cols = sorted({r for r, _ in grid}), sorted({c for _, c in grid})
    missing = [f"{r:02d}-{c:02d}" for r in rows for c in cols if (r, c) not in grid]
    if missing:
        raise AdapterError(f"{flight}: the tiles of {mapname} do not fill a grid; missing {', '.join(missing)}")
    widths = [grid[(rows[0], c)][1] for c in cols]
    heights = [grid[(r, cols[0])][2] for r in rows]
    lt_lat, lt_lon, rb_lat, rb_lon = _range_corners(flight.parent, grid[(rows[0], cols[0])][0], mapname)
    dlon, dlat = (rb_lon - lt_lon) / sum(widths), (lt_lat - rb_lat) / sum(heights)
    maps = []
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            tif, width, height = grid[(r, c)]
            transform = from_origin(lt_lon + sum(widths[:j]) * dlon, lt_lat - sum(heights[:i]) * dlat, dlon, dlat)
            maps.append(_SourceMap(tif, CRS.from_epsg(4326), transform, width, height))
    return maps


def _open_map(path: Path):
    """The map opened without the warning an ungeoreferenced one raises: the range
    file georeferences it."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        return rasterio.open(path)


def _range_corners(root: Path, tif: Path, mapname: str) -> tuple[float, float, float, float]:
    """LT_lat, LT_lon, RB_lat, RB_lon of ``mapname`` (satelliteNN.tif; the sample
    release spells it NN.tif)."""
    path = next((root / name for name in RANGE_FILES if (root / name).is_file()), None)
    if path is None:
        raise AdapterError(f"{tif}: not georeferenced, and {root / RANGE_FILES[0]} (its corners) is missing")
    with open(path, newline="", encoding="utf-8-sig") as fh:
        for r in csv.DictReader(fh):
            r = {k.strip(): (v or "").strip() for k, v in r.items() if k is not None}
            if r.get("mapname") in (mapname, mapname.removeprefix("satellite")):
                try:
                    return tuple(float(r[k]) for k in ("LT_lat_map", "LT_lon_map", "RB_lat_map", "RB_lon_map"))
                except (KeyError, ValueError):
                    raise AdapterError(f"{path}: row {mapname} needs numbers LT_lat_map, LT_lon_map, RB_lat_map, "
                                       "RB_lon_map") from None
    raise AdapterError(f"{path}: no row with mapname {mapname} (the corners of an ungeoreferenced map)")


def _utm_crs(lon: float, lat: float) -> CRS:
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


def _warp_ortho(maps: list[_SourceMap], utm: CRS, bounds: tuple[float, float, float, float],
                path: Path) -> tuple[float, float, float, int, int]:
    """The satellite map(s) warped into ``utm`` at their own ground resolution over
    ``bounds`` cut to the maps, written by strips (a 2.5 GB map never sits in memory).
    Returns west, north, gsd, width, height."""
    gsd = min(_ground_resolution(m.crs, m.transform) for m in maps)
    extents = [transform_bounds(m.crs, utm, *array_bounds(m.height, m.width, m.transform)) for m in maps]
    x0 = max(bounds[0], min(b[0] for b in extents))
    y0 = max(bounds[1], min(b[1] for b in extents))
    x1 = min(bounds[2], max(b[2] for b in extents))
    y1 = min(bounds[3], max(b[3] for b in extents))
    if x1 <= x0 or y1 <= y0:
        raise AdapterError(f"{maps[0].path}: the satellite map does not cover the flight's frames")
    width, height = int(math.ceil((x1 - x0) / gsd)), int(math.ceil((y1 - y0) / gsd))
    transform = from_origin(x0, y1, gsd, gsd)
    path.parent.mkdir(parents=True, exist_ok=True)
    profile = tiled(dict(driver="GTiff", width=width, height=height, count=3, dtype="uint8", crs=utm,
                         transform=transform, compress="deflate"))
    strip = 1024
    with rasterio.open(path, "w+", **profile) as dst:  # w+: a later tile reads what is written
        for i, m in enumerate(maps):
            with _open_map(m.path) as src:
                if src.count not in (1, 3, 4):
                    raise AdapterError(f"{m.path}: {src.count} bands; a satellite map has 1, 3 or 4")
                bands = [1, 1, 1] if src.count == 1 else [1, 2, 3]
                with WarpedVRT(src, src_crs=m.crs, src_transform=m.transform, crs=utm, transform=transform,
                               width=width, height=height, resampling=Resampling.bilinear, nodata=0) as vrt:
                    for r0 in range(0, height, strip):
                        win = Window(0, r0, width, min(strip, height - r0))
                        data = vrt.read(bands, window=win)
                        if i:  # a later tile fills only what the earlier ones left empty
                            have = dst.read(window=win)
                            data = np.where((have == 0).all(axis=0), data, have)
                        dst.write(data, window=win)
        add_overviews(dst)
    return x0, y1, gsd, width, height


def _ground_resolution(crs: CRS, transform) -> float:
    if not crs.is_geographic:
        return float(abs(transform.a))
    return float(abs(transform.e)) * 111_132.0  # metres per degree of latitude, to 1 %


def _write_terrain(terrain: Terrain, utm: CRS, box: tuple[float, float, float, float], path: Path) -> float:
    """The map's DSM over ``box`` (west, north, width m, height m); returns the local
    origin height (the ground's, or the DEM's median)."""
    west, north, width_m, height_m = box
    if terrain.dem is None:
        cell = 10.0
        flat = np.full((int(math.ceil(height_m / cell)), int(math.ceil(width_m / cell))), terrain.ground_height_m,
                       np.float32)
        _write_geotiff(path, flat, west, north, cell, utm.to_string())
        return float(terrain.ground_height_m)
    try:
        with rasterio.open(terrain.dem) as src:
            if src.crs is None:
                raise AdapterError(f"{terrain.dem}: the DEM has no CRS")
            cell = max(1.0, _ground_resolution(CRS.from_user_input(src.crs), src.transform))
            w, h = int(math.ceil(width_m / cell)), int(math.ceil(height_m / cell))
            with WarpedVRT(src, crs=utm, transform=from_origin(west, north, cell, cell), width=w, height=h,
                           resampling=Resampling.bilinear, nodata=float("nan"), dtype="float32") as vrt:
                dem = vrt.read(1).astype(np.float32)
            if src.nodata is not None and np.isfinite(src.nodata):
                dem[dem == np.float32(src.nodata)] = np.nan
    except RasterioIOError as exc:
        raise AdapterError(f"{terrain.dem}: cannot be read as a raster ({exc})") from None
    if not np.isfinite(dem).any():
        raise AdapterError(f"{terrain.dem}: the DEM holds no height under the flight")
    _write_geotiff(path, dem, west, north, cell, utm.to_string(), nodata=float("nan"))
    return float(np.nanmedian(dem))


def uavvisloc_flights(path: Path) -> list[Path]:
    """The flight folders under ``path``: the dataset root, or one NN/ folder."""
    if (path / f"{path.name}.csv").is_file():
        return [path]
    flights = sorted(p for p in path.iterdir() if p.is_dir() and (p / f"{p.name}.csv").is_file()) \
        if path.is_dir() else []
    if not flights:
        raise AdapterError(f"{path}: no flight folder NN/ holding NN.csv (UAV-VisLoc: ROOT/NN/NN.csv, "
                           "ROOT/NN/drone/, ROOT/NN/satelliteNN.tif)")
    return flights


# -- deco bench --dataset --------------------------------------------------------------

@dataclass(frozen=True)
class DatasetOptions:
    """What a conversion needs beyond the files; each applies to one KIND."""

    map_mode: str | None = None
    """anyvisloc: the reference map, aerial (default) or satellite."""
    hfov_deg: float | None = None
    """uav-visloc (required): the camera's horizontal field of view."""
    ground_height_m: float | None = None
    """uav-visloc: height of the flat DSM (default 0: the CSV height is above ground)."""
    dem: Path | None = None
    """uav-visloc: a terrain DEM to use as the DSM instead of the flat ground."""
    max_side: int = 1024
    """uav-visloc: longest side of the stored frames."""


@dataclass(frozen=True)
class PreparedDataset:
    kind: str
    source: Path
    root: Path
    """Folder holding the converted scenes (the cache's or --scene-out)."""
    scenes: tuple[Path, ...]
    notes: tuple[str, ...]
    """What each scene assumes (its scene.yaml notes), and what was skipped."""
    reused: bool
    """The conversion was found done: nothing was converted."""


_OPTION_KINDS = {"map_mode": ("anyvisloc", "--map-mode"), "hfov_deg": ("uav-visloc", "--hfov"),
                 "ground_height_m": ("uav-visloc", "--ground-height"), "dem": ("uav-visloc", "--dem")}


def prepare_dataset(kind: str, path: str | Path, options: DatasetOptions = DatasetOptions(),
                    out: str | Path | None = None) -> PreparedDataset:
    """The scenes of the dataset ``kind`` found under ``path``, converted into ``out``
    or, without it, into the cache (``cache_root()/KIND-KEY``); a conversion already
    there, of the same files (path, size, modification time), options and converter
    code, is used as it is. ``out`` must be new, empty, or such a conversion: nothing
    else in it is ever replaced."""
    if kind not in KINDS:
        raise AdapterError(f"--dataset {kind!r}: KIND must be one of {', '.join(KINDS)}")
    source = Path(path).expanduser().resolve()
    if not source.exists():
        raise AdapterError(f"{source}: the dataset path does not exist")
    options = _checked_options(kind, options)
    plan = _plan(kind, source, options)
    key = _key(kind, options, plan.inputs)
    root = Path(out).expanduser().resolve() if out is not None else cache_root() / f"{kind}-{key}"
    done = root / MANIFEST
    if done.is_file() and json.loads(done.read_text()).get("key") == key:
        return _prepared(kind, source, root, True)
    if out is not None and root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise AdapterError(f"{root}: --scene-out exists and holds something other than this conversion "
                           "(other files, or other inputs or options); give a new or empty folder")

    def build(tmp: Path) -> None:
        scenes, skipped = [], list(plan.skipped)
        for name, convert in plan.scenes:
            try:
                convert(tmp / name)
                scenes.append(name)
            except SkippedSample as exc:
                skipped.append(f"{name} skipped: {exc}")
        if not scenes:
            raise AdapterError(f"{source}: every sample was skipped; " + "; ".join(skipped))
        (tmp / MANIFEST).write_text(json.dumps({"key": key, "kind": kind, "source": str(source),
                                                "options": _json_options(options), "scenes": scenes,
                                                "skipped": skipped}, indent=1))

    if out is None:
        cached_build(root, build)
    else:
        # built beside it and renamed in: an interrupted conversion never looks done
        root.parent.mkdir(parents=True, exist_ok=True)
        tmp = root.with_name(root.name + f".tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            build(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if root.exists():
            root.rmdir()  # empty, checked above
        tmp.rename(root)
    return _prepared(kind, source, root, False)


def _checked_options(kind: str, options: DatasetOptions) -> DatasetOptions:
    for name, (owner, flag) in _OPTION_KINDS.items():
        if getattr(options, name) is not None and owner != kind:
            raise AdapterError(f"{flag} applies to --dataset {owner}, not {kind}")
    if kind == "anyvisloc" and options.map_mode not in (None,) + ANYVISLOC_MODES:
        raise AdapterError(f"--map-mode {options.map_mode!r}: must be one of {', '.join(ANYVISLOC_MODES)}")
    if kind == "uav-visloc":
        if options.hfov_deg is None:
            raise AdapterError("--dataset uav-visloc needs --hfov DEG: UAV-VisLoc publishes no camera intrinsics "
                               "(github.com/IntelliSensing/UAV-VisLoc issues 4 and 8)")
        if options.ground_height_m is not None and not math.isfinite(options.ground_height_m):
            raise AdapterError(f"--ground-height {options.ground_height_m}: must be a finite height in metres")
        if options.dem is not None and options.ground_height_m is not None:
            raise AdapterError("--ground-height is the flat DSM's height; with --dem the DEM gives the ground")
        if options.dem is not None:
            dem = Path(options.dem).expanduser().resolve()
            if not dem.is_file():
                raise AdapterError(f"{dem}: the --dem file does not exist")
            options = DatasetOptions(hfov_deg=options.hfov_deg, dem=dem, max_side=options.max_side)
    return options


@dataclass(frozen=True)
class _Plan:
    scenes: tuple  # (folder name, convert(out_dir) -> Path | None)
    inputs: tuple[Path, ...]
    skipped: tuple[str, ...] = field(default=())


def _plan(kind: str, source: Path, options: DatasetOptions) -> _Plan:
    """The scenes to convert and every file they read (for the key), before any
    conversion starts: a missing file fails now, not an hour in."""
    if kind == "anyvisloc":
        mode = options.map_mode or "aerial"
        found = anyvisloc_scenes(source)
        scenes = tuple((f"{ref.parent.name}-{mode}", lambda out, r=ref, s=samples: convert_anyvisloc(r, s, out, mode))
                       for ref, samples in found)
        inputs = [p for ref, samples in found for p in (ref, *_anyvisloc_rasters(ref), *samples)]
        return _Plan(scenes, tuple(inputs))
    if kind == "ortholoc":
        samples = ortholoc_samples(source)
        names = [str(p.relative_to(source).with_suffix("")).replace(os.sep, "-") if p != source else p.stem
                 for p in samples]
        return _Plan(tuple((n, lambda out, p=p: convert_ortholoc(p, out)) for n, p in zip(names, samples)),
                     tuple(samples))
    flights = uavvisloc_flights(source)
    terrain = Terrain(options.ground_height_m or 0.0, options.dem)
    scenes, inputs, skipped = [], [], []
    for flight in flights:
        try:
            rows, _ = _uavvisloc_rows(flight)
        except AdapterError as exc:
            if HEADINGS_UNKNOWN not in str(exc):
                raise
            skipped.append(f"flight {flight.name} skipped: {exc}")
            continue
        maps = sorted(flight.glob("satellite*.tif"))
        inputs += [flight / f"{flight.name}.csv", *maps, *(r["path"] for r in rows)]
        scenes.append((f"flight-{flight.name}", lambda out, f=flight: convert_uavvisloc(
            f, out, options.hfov_deg, terrain, options.max_side)))
    if not scenes:
        raise AdapterError(f"{source}: no flight has headings; " + "; ".join(skipped))
    parents = dict.fromkeys(f.parent for f in flights)
    inputs += [p / n for p in parents for n in RANGE_FILES if (p / n).is_file()]
    inputs += [options.dem] if options.dem is not None else []
    return _Plan(tuple(scenes), tuple(inputs), tuple(skipped))


def _anyvisloc_rasters(ref: Path) -> list[Path]:
    try:
        modes = json.loads(ref.read_text()).get("modes", {})
    except (OSError, json.JSONDecodeError, AttributeError) as exc:
        raise AdapterError(f"{ref}: cannot read the reference description ({exc})") from None
    return [ref.parent / m[k] for m in modes.values() if isinstance(m, dict) for k in ("map_path", "dsm_path")
            if isinstance(m.get(k), str) and (ref.parent / m[k]).is_file()]


def _key(kind: str, options: DatasetOptions, inputs: tuple[Path, ...]) -> str:
    """Hash of the kind, the options, every input's path, size and modification time
    (hashing the bytes of a 16 GB dataset would cost minutes a run) and the
    converter's source with the deco_core modules it imports."""
    h = hashlib.sha256(json.dumps({"kind": kind, "options": _json_options(options)}, sort_keys=True).encode())
    for p in inputs:
        st = Path(p).stat()
        h.update(f"{Path(p).resolve()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    for source in with_core_imports([Path(__file__)]):
        h.update(source.name.encode())
        h.update(source.read_bytes())
    return h.hexdigest()[:16]


def _json_options(options: DatasetOptions) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()}


def _prepared(kind: str, source: Path, root: Path, reused: bool) -> PreparedDataset:
    manifest = json.loads((root / MANIFEST).read_text())
    scenes = tuple(root / name for name in manifest["scenes"])
    notes = [f"{s.name}: {yaml.safe_load((s / 'scene.yaml').read_text()).get('notes', '')}" for s in scenes]
    return PreparedDataset(kind, source, root, scenes, tuple(notes) + tuple(manifest.get("skipped", [])), reused)
