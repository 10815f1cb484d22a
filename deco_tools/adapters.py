"""Converters from public dataset formats to the scene folder (docs/synthetic-scenes.md, "Scene folder").

AnyVisLoc (UAV-AVL/Benchmark): ``Lxx_reference.json`` + ``Lxx_NNNN.npz`` samples.
  Their local frame has its origin at the aerial map's upper-left corner, x East,
  y *South* (row = (y - origin_y) / res) and z = height - mean DSM elevation; maps
  are PNG, DSMs NPY. The right-handed frame they solve PnP in is (x, -y, z), i.e.
  x East, y North: that is the scene's local ENU, and ``pose_w2c`` is read in it.
  It is verified against ``xyz`` (the camera centre) and a mismatch is an error.
  No CRS is published with the samples: the scene gets a local transverse Mercator
  CRS (WGS84 outputs are then only locally meaningful) unless ``crs`` and the
  map corner's coordinates are given.

OrthoLoC: one ``.npz`` per sample holding ``image_query``, ``point_map`` (per-pixel
  world XYZ: a ground-truth depth), ``image_dop`` (orthophoto), ``dsm`` (H x W x 3
  of x, y, z per pixel), ``scale``, ``extrinsics`` (3x4 world->camera, OpenCV) and
  ``intrinsics`` (3x3). Each sample has its own orthophoto, so each becomes a scene.
  World z is up; a south-up raster (y growing with the row) is flipped north-up.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
import yaml
from pyproj import CRS, Transformer
from rasterio.transform import from_origin

from deco_core.attitude import attitude_from_camera_to_world, camera_centre_from_extrinsic, matrix_to_quaternion
from deco_core.camera import Intrinsics

SCENE_FORMAT = "deco-scene/1"
LOCAL_TMERC = "+proj=tmerc +lat_0=0 +lon_0=0 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"


class AdapterError(ValueError):
    """A dataset file that does not have the expected contents."""


@dataclass(frozen=True)
class _Georef:
    crs: str
    origin_e: float
    origin_n: float
    origin_h: float


def _write_geotiff(path: Path, data: np.ndarray, west: float, north: float, gsd: float, crs: str,
                   nodata: float | None = None) -> None:
    data = data if data.ndim == 3 else data[..., None]
    profile = dict(driver="GTiff", width=data.shape[1], height=data.shape[0], count=data.shape[2],
                   dtype=data.dtype, crs=CRS.from_user_input(crs), transform=from_origin(west, north, gsd, gsd))
    if nodata is not None:
        profile["nodata"] = nodata
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(np.moveaxis(data, -1, 0))


class _SceneFolder:
    """Writes frames/, depth/, frames.jsonl and scene.yaml of one scene."""

    def __init__(self, root: Path, geo: _Georef):
        self.root = Path(root)
        (self.root / "frames").mkdir(parents=True, exist_ok=True)
        self.geo = geo
        self._to_wgs84 = Transformer.from_crs(CRS.from_user_input(geo.crs), "EPSG:4326", always_xy=True)
        self.records: list[dict] = []

    def add(self, frame_id: int, image_rgb: np.ndarray, intrinsics: Intrinsics, R_wc: np.ndarray,
            centre: np.ndarray, depth: np.ndarray | None = None, stamp_ns: int | None = None) -> None:
        name = f"{frame_id:06d}"
        cv2.imwrite(str(self.root / "frames" / f"{name}.png"), np.ascontiguousarray(image_rgb[..., ::-1]))
        att = attitude_from_camera_to_world(R_wc)
        e, n, h = centre[0] + self.geo.origin_e, centre[1] + self.geo.origin_n, centre[2] + self.geo.origin_h
        lon, lat = self._to_wgs84.transform(e, n)
        rec = {
            "id": int(frame_id), "image": f"frames/{name}.png",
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


def _load_npz(path: Path, keys: tuple[str, ...]) -> dict:
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise AdapterError(f"{path}: not a readable .npz file ({exc})") from None
    missing = [k for k in keys if k not in data.files]
    if missing:
        raise AdapterError(f"{path}: missing field(s) {missing}; present: {sorted(data.files)}")
    return {k: data[k] for k in data.files}


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise AdapterError(f"{path}: cannot read the image")
    return img[..., ::-1].copy()


ANYVISLOC_FIELDS = ("image", "K", "dist", "pose_w2c", "xyz", "euler_deg")


def convert_anyvisloc(reference_json: str | Path, samples: list[str | Path], out_dir: str | Path,
                      mode: str = "aerial", crs: str = LOCAL_TMERC,
                      map_corner_en: tuple[float, float] = (0.0, 0.0)) -> Path:
    """One scene from an AnyVisLoc reference and its samples.

    ``map_corner_en`` are the CRS coordinates of the map's upper-left corner, when
    known. Their z is relative to the mean DSM elevation, so the scene's local origin
    height is that mean and the DSM is written as it is.
    """
    reference_json = Path(reference_json)
    try:
        ref = json.loads(reference_json.read_text())["modes"][mode]
        map_res = float(ref["map_resolution"][0])
        dsm_res = float(ref["dsm_resolution"][0])
        map_path = reference_json.parent / ref["map_path"]
        dsm_path = reference_json.parent / ref["dsm_path"]
        dsm_origin = np.asarray(ref["dsm_origin_local"], float)
        map_origin = np.asarray(ref.get("map_origin_local", [0.0, 0.0]), float)
    except (OSError, json.JSONDecodeError) as exc:
        raise AdapterError(f"{reference_json}: cannot read the reference description ({exc})") from None
    except KeyError as exc:
        raise AdapterError(f"{reference_json}: missing field {exc.args[0]!r} (mode {mode!r})") from None
    out = Path(out_dir)
    dsm = np.load(dsm_path).astype(np.float32)
    if dsm.ndim != 2 or not np.isfinite(dsm).any():
        raise AdapterError(f"{dsm_path}: DSM must be a 2-D array with finite heights, got shape {dsm.shape}")
    geo = _Georef(crs, float(map_corner_en[0]), float(map_corner_en[1]), float(np.nanmean(dsm)))
    ortho = _read_image(map_path)
    # Local y (North) = -y_south: the map's top edge is at y = -map_origin_y.
    _write_geotiff(out / "reference" / "ortho.tif", ortho, geo.origin_e + map_origin[0], geo.origin_n - map_origin[1],
                   map_res, crs)
    dsm_w, dsm_n = map_origin[0] + dsm_origin[0], -(map_origin[1] + dsm_origin[1])
    _write_geotiff(out / "reference" / "dsm.tif", dsm, geo.origin_e + dsm_w, geo.origin_n + dsm_n, dsm_res, crs,
                   nodata=float("nan"))
    folder = _SceneFolder(out, geo)
    for i, sample in enumerate(samples):
        d = _load_npz(Path(sample), ANYVISLOC_FIELDS)
        M = np.asarray(d["pose_w2c"], float)
        centre = camera_centre_from_extrinsic(M)
        xyz = np.asarray(d["xyz"], float).reshape(3)
        enu = np.array([xyz[0], -xyz[1], xyz[2]])
        if np.linalg.norm(centre - enu) > 0.05 * max(1.0, np.linalg.norm(enu)):
            raise AdapterError(f"{sample}: pose_w2c centre {centre.round(2).tolist()} does not match xyz "
                               f"{xyz.round(2).tolist()} read as (x, -y, z)")
        image = np.asarray(d["image"])
        if image.ndim != 3 or image.dtype != np.uint8:
            raise AdapterError(f"{sample}: image must be H x W x 3 uint8, got {image.shape} {image.dtype}")
        intr = Intrinsics.from_matrix(d["K"], image.shape[1], image.shape[0], np.asarray(d["dist"], float).ravel())
        # Camera z is relative to the mean DSM elevation, as the scene's local z.
        folder.add(i, image, intr, M[:3, :3].T, centre)
    return folder.finish({"name": "anyvisloc", "reference": str(reference_json), "mode": mode},
                         "converted from AnyVisLoc; local frame = their (x, -y, z)")


ORTHOLOC_FIELDS = ("image_query", "point_map", "image_dop", "dsm", "extrinsics", "intrinsics")


def convert_ortholoc(sample: str | Path, out_dir: str | Path, crs: str = LOCAL_TMERC) -> Path:
    """One scene from one OrthoLoC sample; the point map becomes the frame's depth."""
    sample = Path(sample)
    d = _load_npz(sample, ORTHOLOC_FIELDS)
    dsm_xyz = np.asarray(d["dsm"], float)
    dop = np.asarray(d["image_dop"])
    if dsm_xyz.ndim != 3 or dsm_xyz.shape[2] != 3 or dsm_xyz.shape[:2] != dop.shape[:2]:
        raise AdapterError(f"{sample}: dsm must be H x W x 3 like image_dop {dop.shape[:2]}, got {dsm_xyz.shape}")
    sx = float(dsm_xyz[0, 1, 0] - dsm_xyz[0, 0, 0])
    sy = float(dsm_xyz[1, 0, 1] - dsm_xyz[0, 0, 1])
    if sx <= 0 or abs(abs(sx) - abs(sy)) > 1e-6 * abs(sx):
        raise AdapterError(f"{sample}: dsm x/y grid must be square and x must grow with the column, got "
                           f"steps {sx} and {sy}")
    heights = dsm_xyz[..., 2].astype(np.float32)
    if sy > 0:  # rows go North: flip to a north-up raster
        dop, heights, dsm_xyz = dop[::-1], heights[::-1], dsm_xyz[::-1]
    gsd = sx
    # Local frame: the world coordinates minus the raster's centre, rounded to metres.
    origin = np.round(dsm_xyz[dsm_xyz.shape[0] // 2, dsm_xyz.shape[1] // 2, :2])
    geo = _Georef(crs, float(origin[0]), float(origin[1]), 0.0)
    west = dsm_xyz[0, 0, 0] - gsd / 2
    north = dsm_xyz[0, 0, 1] + gsd / 2
    out = Path(out_dir)
    _write_geotiff(out / "reference" / "ortho.tif", np.ascontiguousarray(dop.astype(np.uint8)), west, north, gsd, crs)
    _write_geotiff(out / "reference" / "dsm.tif", np.ascontiguousarray(heights), west, north, gsd, crs, nodata=float("nan"))
    M = np.asarray(d["extrinsics"], float)
    R_cw, t = M[:3, :3], M[:3, 3]
    # World coordinates -> local: shifting the world shifts t.
    shift = np.array([origin[0], origin[1], 0.0])
    centre = camera_centre_from_extrinsic(M) - shift
    image = np.asarray(d["image_query"])
    pm = np.asarray(d["point_map"], float)
    depth = (pm @ R_cw[2] + t[2]).astype(np.float32)
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    intr = Intrinsics.from_matrix(d["intrinsics"], image.shape[1], image.shape[0])
    folder = _SceneFolder(out, geo)
    folder.add(0, image, intr, R_cw.T, centre, depth=depth)
    return folder.finish({"name": "ortholoc", "sample": str(sample)}, "converted from OrthoLoC")
