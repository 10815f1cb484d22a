"""An OpenDroneMap project as a map and a scene folder (`deco map import-odm`).

Reads the project's ``odm_orthophoto/odm_orthophoto.tif``, ``odm_dem/dsm.tif``, the
OpenSfM reconstruction under ``opensfm/`` and ``images/``, and writes the map
(``reference/ortho.tif``, ``reference/dsm.tif``) and, for the shots whose photo is in
``images/``, the scene folder of docs/synthetic-scenes.md around it: the photos as
flown (their own distortion; a fisheye remapped to a pinhole, which the format has no
other way to carry), with the reconstruction's poses as the truth.

Upstream sources this follows (mapillary/OpenSfM at 238744c, OpenDroneMap/ODM at
32cfaac, OpenDroneMap/OpenSfM at 097ef20):

* Cameras, ``opensfm/io.py`` ``camera_from_json`` (l. 33-160): ``projection_type``
  (default perspective), ``focal`` or ``focal_x``/``focal_y``, ``c_x``/``c_y``,
  ``k1 k2 [k3 k4] p1 p2``, ``width``/``height``. They are normalised by the image's
  longer side: ``features.py`` ``denormalized_image_coordinates`` (l. 334-341) and
  ``src/geometry/src/camera.cc`` ``NormalizedToPixelCoordinates`` (l. 379-384) give
  ``u = x size + (width - 1) / 2`` with ``size = max(width, height)``, in OpenCV's
  pixel-centre convention. The models are ``src/geometry/camera_instances.h``
  (l. 181-193): perspective = pinhole, Disto24 (k1, k2), one focal; brown = pinhole,
  DistoBrown (k1 k2 k3 p1 p2, OpenCV's radial-tangential with the same tangential
  terms: ``camera_distortions_functions.h`` l. 707-843), Affine (focal, aspect,
  principal point); fisheye = ``FisheyeProjection`` (theta = atan2(r, z),
  ``camera_projections_functions.h`` l. 8-20) with Disto24 on theta: OpenCV's
  equidistant model with k3 = k4 = 0; fisheye_opencv the same with k1..k4, Affine;
  radial and simple_radial: pinhole, Disto24 / Disto2, Affine.
* Shots, ``io.py`` ``pose_from_json`` (l. 163) / ``shot_to_json`` (l. 498): ``rotation`` is the
  angle-axis of R_cw (world -> camera), ``translation`` t with x_cam = R x_world + t,
  so the centre is -R^T t (``src/geometry/pose.h`` ``GetOrigin``, l. 53-57). The file
  is a list of reconstructions (``reconstructions_from_json``, l. 347).
* World frames. OpenSfM reconstructs in the topocentric frame at ``reference_lla``
  (``geo.py`` ``ecef_from_topocentric_transform``, l. 80: x East, y North, z along the
  ellipsoid normal at the reference; written in the reconstruction and in
  ``opensfm/reference_lla.json``, which ODM writes from the offset with altitude 0:
  ``opendm/osfm.py`` ``write_reference_lla``, l. 586). A georeferenced ODM project then runs
  ``export_geocoords --reconstruction --proj P --offset-x X --offset-y Y``
  (ODM ``stages/run_opensfm.py`` l. 72-76) and moves the topocentric file to
  ``reconstruction.topocentric.json`` and the exported one to ``reconstruction.json``:
  there a shot's centre is (E - X, N - Y, altitude) in the projected CRS and its
  rotation R_cw A^-1, A the linear map of the frame at the reference
  (OpenDroneMap/OpenSfM ``actions/export_geocoords.py`` ``_get_transformation``
  l. 72, ``_transform_reconstruction`` l. 121). X, Y and the CRS are lines 1-2 of
  ``odm_georeferencing/coords.txt`` (ODM ``opendm/location.py`` ``extract_utm_coords``,
  l. 6-57, ``opendm/types.py`` ``ODM_GeoRef.FromCoordsFile``, l. 285); ``proj.txt``
  holds the same CRS as PROJ text (``save_proj_srs``, l. 261). The rest of coords.txt is the photos' GNSS
  positions, which this module does not read (the shots' own copy, below, is what OpenSfM used).
  Detection: a ``reconstruction.topocentric.json`` beside ``reconstruction.json``
  means the latter is the projected export; without it the reconstruction is
  topocentric. A topocentric pose goes to the map grid exactly: ECEF, then latitude,
  longitude and ellipsoidal height (pyproj), the tangent frame at the camera and the
  meridian convergence there (deco_core.north).
* Heights: the export writes OpenSfM's altitude (``geo.py`` ``lla_from_ecef``: above
  the WGS84 ellipsoid, from the reference altitude ODM sets to 0), and ODM's DSM is
  made from the same points, so camera heights and the DSM share the DSM's vertical
  datum; a camera below the DSM under it says they do not, and a DSM that declares a
  vertical CRS is not ODM's (its DSM has the 2-D CRS of proj.txt). ODM marks DSM holes with
  nodata -9999 (declared in the file); they become NaN.

* GNSS (read only with ``--gnss-prior``, and then only as each frame's ``prior``: the
  truth stays the reconstruction's pose). ODM writes each photo's GNSS into
  ``opensfm/exif/NAME.exif`` (``opendm/photo.py`` ``to_opensfm_exif``, l. 824-843: latitude,
  longitude, altitude, and ``dop``, which is max(horizontal, vertical standard deviation)
  in metres from the photo's RTK tags or ``--gps-accuracy``, 10 when unknown:
  ``get_gps_dop``, l. 775). OpenSfM turns it into the shot's ``gps_position``, topocentric
  at the reference, and ``gps_dop`` (``reconstruction_helpers.py`` ``exif_to_metadata``,
  l. 129-147: the altitude only with ``use_altitude_tag``, else 2 m, which ODM sets when
  every photo has an altitude: ``opendm/osfm.py`` l. 150-168, 319-321, written to
  ``opensfm/config.yaml`` l. 349); ``io.py`` ``shot_to_json`` writes both as keys of the
  shot (l. 509, 553-556), and ``export_geocoords`` moves the shots' poses and the points
  but not their metadata (``_transform_reconstruction``, l. 121-134), so both files hold
  it topocentric. OpenSfM's bundle adjustment takes ``gps_dop`` as the position's standard
  deviation in metres on each axis (``src/sfm/src/ba_helpers.cc`` l. 195-214,
  ``AddRigInstancePositionPrior`` with ``Vec3d::Constant(average_std)``), so it is the
  prior's sigma as it stands. The position goes to the grid exactly (ECEF, latitude,
  longitude, height, projection), as a topocentric pose does.
"""

from __future__ import annotations

import json
import shutil
import warnings
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
import rasterio
import yaml
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError
from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
from rasterio.windows import Window

from deco_core.attitude import attitude_from_camera_to_world, camera_to_world, matrix_to_quaternion
from deco_core.lens import CameraInput, LensError, camera_input
from deco_core.north import NorthAlignment, convergence_deg
from deco_core.rasterlayout import add_overviews, tiled
from deco_core.refmap import MapError, ReferenceMap
from deco_tools.dataset import SCENE_FORMAT, intrinsics_problem

ORTHO = Path("odm_orthophoto/odm_orthophoto.tif")
DSM = Path("odm_dem/dsm.tif")
RECONSTRUCTION = Path("opensfm/reconstruction.json")
TOPOCENTRIC = Path("opensfm/reconstruction.topocentric.json")
REFERENCE_LLA = Path("opensfm/reference_lla.json")
OPENSFM_CONFIG = Path("opensfm/config.yaml")
COORDS = Path("odm_georeferencing/coords.txt")
PROJ = Path("odm_georeferencing/proj.txt")
IMAGES = Path("images")
WORLD_FRAMES = ("auto", "projected", "topocentric")
SUPPORTED_MODELS = ("perspective", "brown", "fisheye", "fisheye_opencv", "radial", "simple_radial")
BELOW_DSM_TOLERANCE_M = 2.0
"""A camera this far below the DSM under it: heights in two datums (DSM noise is less)."""


class OdmError(ValueError):
    """A project file that cannot be imported; the text names the file and key."""


@dataclass(frozen=True)
class Shot:
    name: str
    camera: str
    R_cw: np.ndarray              # world -> camera, the reconstruction's frame
    t: np.ndarray                 # x_cam = R_cw x_world + t
    capture_time: float | None
    gnss: dict                    # the shot's gps_position and gps_dop as written, read only when asked

    @property
    def centre(self) -> np.ndarray:
        return -self.R_cw.T @ self.t


@dataclass(frozen=True)
class WorldFrame:
    """Where the reconstruction's coordinates are: offsets in a projected CRS
    (``offset`` east, north) or the topocentric frame at ``reference`` (lat, lon, alt)."""

    kind: str
    crs: CRS
    offset: tuple[float, float] = (0.0, 0.0)
    reference: tuple[float, float, float] | None = None

    @cached_property
    def _transformers(self) -> dict[str, Transformer]:
        pairs = {"grid->lla": (self.crs, 4326), "lla->grid": (4326, self.crs), "llh->ecef": (4979, 4978),
                 "ecef->llh": (4978, 4979)}
        return {k: Transformer.from_crs(CRS.from_user_input(a), CRS.from_user_input(b), always_xy=True)
                for k, (a, b) in pairs.items()}

    def to_grid(self, centre: np.ndarray, R_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """A camera centre and camera -> world rotation as (E, N, h) in ``crs``, camera
        -> grid ENU rotation, latitude and longitude."""
        tr = self._transformers
        if self.kind == "projected":
            enh = np.array([centre[0] + self.offset[0], centre[1] + self.offset[1], centre[2]])
            lon, lat = tr["grid->lla"].transform(enh[0], enh[1])
            return enh, R_wc, float(lat), float(lon)
        lat0, lon0, _ = self.reference
        enh, lat, lon = self.point_to_grid(centre)
        R_enu = _ecef_from_enu(lat, lon).T @ _ecef_from_enu(lat0, lon0) @ R_wc
        R_grid = NorthAlignment(convergence_deg(self.crs, lat, lon)).to_grid(R_enu)
        return enh, R_grid, lat, lon

    def point_to_grid(self, point: np.ndarray) -> tuple[np.ndarray, float, float]:
        """A topocentric point as (E, N, h) in ``crs``, latitude and longitude."""
        tr = self._transformers
        lat0, lon0, alt0 = self.reference
        ecef = np.array(tr["llh->ecef"].transform(lon0, lat0, alt0)) + _ecef_from_enu(lat0, lon0) @ point
        lon, lat, h = tr["ecef->llh"].transform(*ecef)
        e, n = tr["lla->grid"].transform(lon, lat)
        return np.array([e, n, h]), float(lat), float(lon)

    def describe(self) -> str:
        if self.kind == "projected":
            return f"offsets in {self.crs.to_string()} from ({self.offset[0]:.3f}, {self.offset[1]:.3f})"
        return "topocentric at lat {:.9f} lon {:.9f} alt {:.3f}".format(*self.reference)


def _ecef_from_enu(lat: float, lon: float) -> np.ndarray:
    """Columns: East, North, Up at (lat, lon) in ECEF (OpenSfM geo.py
    ``ecef_from_topocentric_transform``)."""
    sa, ca = np.sin(np.radians(lat)), np.cos(np.radians(lat))
    so, co = np.sin(np.radians(lon)), np.cos(np.radians(lon))
    return np.array([[-so, -sa * co, ca * co], [co, -sa * so, ca * so], [0.0, ca, sa]])


@dataclass(frozen=True)
class ImportRequest:
    project: Path
    out: Path                     # written into: the caller has checked it (commands.common.check_output_folder)
    world_frame: str = "auto"
    gnss_prior: bool = False      # write each frame's prior from its shot's GNSS


@dataclass(frozen=True)
class PosedPhoto:
    shot: Shot
    camera: CameraInput
    position_crs: np.ndarray      # (3,) E, N, h
    position_enu: np.ndarray      # (3,) local
    R_wc: np.ndarray              # camera -> local grid ENU
    lat: float
    lon: float
    prior: dict | None = None     # frames.jsonl's "prior" (--gnss-prior)


@dataclass(frozen=True)
class ImportReport:
    out: Path
    crs: str
    world_frame: str
    reconstruction: Path
    origin: tuple[float, float, float]
    frames: int
    cameras: dict[str, str]       # camera key -> projection type
    shots_without_image: tuple[str, ...]
    images_without_shot: tuple[str, ...]
    dsm_nodata_cells: int
    gnss_priors: int = 0          # frames given their GNSS as the prior

    def to_json(self) -> dict:
        return {"out": str(self.out), "crs": self.crs, "world_frame": self.world_frame,
                "reconstruction": str(self.reconstruction), "origin": list(self.origin), "frames": self.frames,
                "cameras": self.cameras, "shots_without_image": list(self.shots_without_image),
                "images_without_shot": list(self.images_without_shot), "dsm_nodata_cells": self.dsm_nodata_cells,
                "gnss_priors": self.gnss_priors}


def opensfm_camera(key: str, obj: dict, width: int, height: int, where: str) -> CameraInput:
    """The localizer's camera for an OpenSfM camera seen in ``width`` x ``height``
    images (the camera's own size or the same image resized)."""
    if not isinstance(obj, dict):
        raise OdmError(f"{where}: cameras.{key}: must be an object")
    model = obj.get("projection_type", "perspective")
    if model not in SUPPORTED_MODELS:
        raise OdmError(f"{where}: cameras.{key}.projection_type: {model!r} is not supported (supported: "
                       f"{', '.join(SUPPORTED_MODELS)})")
    cam_w, cam_h = (_number(obj, k, f"{where}: cameras.{key}") for k in ("width", "height"))
    if cam_w <= 0 or cam_h <= 0 or abs(cam_w / cam_h - width / height) > 1.0 / min(cam_w, cam_h):
        raise OdmError(f"{where}: cameras.{key}: width x height {cam_w:g}x{cam_h:g} is not the photos' "
                       f"{width}x{height} or a resize of it")

    def get(name: str, default: float | None = 0.0) -> float:
        if name not in obj and default is not None:
            return default
        return _number(obj, name, f"{where}: cameras.{key}")

    size = max(width, height)
    if model in ("perspective", "fisheye"):
        fx = fy = get("focal", None) * size
        cx, cy = (width - 1) / 2, (height - 1) / 2
    else:
        fx, fy = get("focal_x", None) * size, get("focal_y", None) * size
        cx, cy = get("c_x") * size + (width - 1) / 2, get("c_y") * size + (height - 1) / 2
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if model == "brown":
        lens, D = "plumb_bob", [get("k1"), get("k2"), get("p1"), get("p2"), get("k3")]
    elif model in ("fisheye", "fisheye_opencv"):
        lens, D = "equidistant", [get("k1"), get("k2"), get("k3"), get("k4")]
    else:
        lens, D = "plumb_bob", [get("k1"), get("k2"), 0.0, 0.0]
    try:
        cam = camera_input(K, width, height, lens, D)
    except (LensError, ValueError) as exc:
        raise OdmError(f"{where}: cameras.{key}: {exc}") from None
    problem = intrinsics_problem(cam.intrinsics)
    if problem:
        raise OdmError(f"{where}: cameras.{key}: {problem}")
    return cam


def _number(obj: dict, key: str, where: str) -> float:
    if key not in obj:
        raise OdmError(f"{where}.{key}: missing")
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise OdmError(f"{where}.{key}: must be a finite number, got {str(value)[:60]!r}")
    return float(value)


def _vector(obj: dict, key: str, where: str) -> np.ndarray:
    value = obj.get(key)
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise OdmError(f"{where}.{key}: must be 3 finite numbers, got {str(value)[:80]}")
    return v


def read_reconstruction(path: Path) -> tuple[list[dict], dict[str, dict], list[Shot]]:
    """The reconstructions, their cameras and shots of an OpenSfM reconstruction file."""
    if not path.is_file():
        raise OdmError(f"{path}: missing (the OpenSfM reconstruction; run ODM up to the opensfm stage)")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OdmError(f"{path}: not JSON: {exc}") from None
    if not isinstance(data, list) or not data or not all(isinstance(r, dict) for r in data):
        raise OdmError(f"{path}: must be a non-empty list of reconstructions (objects)")
    cameras: dict[str, dict] = {}
    shots: dict[str, Shot] = {}
    for i, rec in enumerate(data):
        for key in ("cameras", "shots"):
            if not isinstance(rec.get(key), dict):
                raise OdmError(f"{path}: [{i}].{key}: missing or not an object")
        cameras.update(rec["cameras"])
        for name, obj in rec["shots"].items():
            where = f"{path}: [{i}].shots.{name}"
            if not isinstance(obj, dict):
                raise OdmError(f"{where}: must be an object")
            if name in shots:
                raise OdmError(f"{where}: the shot is in two reconstructions")
            if obj.get("camera") not in rec["cameras"]:
                raise OdmError(f"{where}.camera: {str(obj.get('camera'))[:80]!r} is not in cameras")
            R_cw, _ = cv2.Rodrigues(_vector(obj, "rotation", where))
            time = obj.get("capture_time")
            shots[name] = Shot(name, obj["camera"], R_cw, _vector(obj, "translation", where),
                               float(time) if isinstance(time, (int, float)) and not isinstance(time, bool) else None,
                               {k: obj[k] for k in ("gps_position", "gps_dop") if obj.get(k) is not None})
    return data, cameras, list(shots.values())


def _reference_lla(project: Path, reconstructions: list[dict], path: Path) -> tuple[float, float, float]:
    refs = {json.dumps(r["reference_lla"], sort_keys=True) for r in reconstructions if "reference_lla" in r}
    source = path
    if not refs:
        source = project / REFERENCE_LLA
        if not source.is_file():
            raise OdmError(f"{path}: no reference_lla, and {source} is missing: the topocentric frame is unknown")
        try:
            refs = {json.dumps(json.loads(source.read_text()), sort_keys=True)}
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise OdmError(f"{source}: not JSON: {exc}") from None
    if len(refs) > 1:
        raise OdmError(f"{path}: the reconstructions have different reference_lla: {sorted(refs)}")
    ref = json.loads(refs.pop())
    if not isinstance(ref, dict):
        raise OdmError(f"{source}: reference_lla must be an object with latitude, longitude, altitude")
    lat, lon, alt = (_number(ref, k, f"{source}: reference_lla") for k in ("latitude", "longitude", "altitude"))
    if not (-90 <= lat <= 90 and -180 <= lon <= 360):
        raise OdmError(f"{source}: reference_lla: latitude {lat:g}, longitude {lon:g} are not degrees")
    return lat, lon, alt


def read_coords(project: Path) -> tuple[CRS, tuple[float, float]]:
    """The projected CRS and the offset of ODM's coords.txt (its first two lines;
    the photos' GNSS positions after them are not read). The CRS falls back to
    proj.txt when the header is not one ODM writes."""
    path = project / COORDS
    if not path.is_file():
        raise OdmError(f"{path}: missing: the projected reconstruction's offset and CRS are unknown")
    lines = path.read_text(errors="replace").splitlines()
    if len(lines) < 2:
        raise OdmError(f"{path}: needs the CRS on line 1 and the offset 'EAST NORTH' on line 2")
    try:
        east, north = (float(v) for v in lines[1].split())
    except ValueError:
        raise OdmError(f"{path}:2: offset must be two numbers 'EAST NORTH', got {lines[1][:80]!r}") from None
    header = lines[0].strip()
    words = header.split()
    try:
        if len(words) == 3 and words[:2] == ["WGS84", "UTM"] and words[2][-1].upper() in "NS":
            south = " +south" if words[2][-1].upper() == "S" else ""
            crs = CRS.from_proj4(f"+proj=utm +zone={int(words[2][:-1])} +datum=WGS84 +units=m +no_defs{south}")
        elif (project / PROJ).is_file():
            crs = CRS.from_user_input((project / PROJ).read_text().strip().strip("'"))
        else:
            crs = CRS.from_user_input(header.strip("'"))
    except (CRSError, ValueError):
        raise OdmError(f"{path}:1: not a CRS ODM writes ('WGS84 UTM 32N', PROJ text, EPSG:N): "
                       f"{header[:80]!r}") from None
    if not crs.is_projected:
        raise OdmError(f"{path}:1: {crs.to_string()} is not a projected CRS")
    epsg = crs.to_epsg()
    return (CRS.from_epsg(epsg) if epsg else crs), (east, north)


def world_frame(project: Path, choice: str, ortho_crs: CRS) -> tuple[Path, WorldFrame, list[dict], dict, list[Shot]]:
    """The reconstruction file to read, the frame its coordinates are in, and its
    reconstructions, cameras and shots."""
    if choice not in WORLD_FRAMES:
        raise OdmError(f"world frame must be one of {WORLD_FRAMES}, got {choice!r}")
    kind = choice
    if choice == "auto":
        kind = "projected" if (project / TOPOCENTRIC).is_file() else "topocentric"
    if kind == "projected":
        path = project / RECONSTRUCTION
        recs, cameras, shots = read_reconstruction(path)
        crs, offset = read_coords(project)
        if not crs.equals(ortho_crs, ignore_axis_order=True):
            raise OdmError(f"{project / COORDS}:1: CRS {crs.to_string()} is not the orthophoto's "
                           f"{ortho_crs.to_string()}")
        return path, WorldFrame("projected", ortho_crs, offset=offset), recs, cameras, shots
    path = project / TOPOCENTRIC if (project / TOPOCENTRIC).is_file() else project / RECONSTRUCTION
    recs, cameras, shots = read_reconstruction(path)
    frame = WorldFrame("topocentric", ortho_crs, reference=_reference_lla(project, recs, path))
    return path, frame, recs, cameras, shots


def gnss_frame(project: Path, path: Path, recs: list[dict], frame: WorldFrame) -> WorldFrame:
    """The frame of the shots' ``gps_position``: topocentric at the reference in either
    file (export_geocoords leaves the metadata as it was), refused when OpenSfM did not
    take the photos' altitudes (it puts them 2 m above the ellipsoid then)."""
    config = project / OPENSFM_CONFIG
    if not config.is_file():
        raise OdmError(f"{config}: missing: whether OpenSfM took the photos' GNSS altitudes (use_altitude_tag) is "
                       "unknown, so the GNSS heights are too")
    try:
        options = yaml.safe_load(config.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, yaml.YAMLError) as exc:
        raise OdmError(f"{config}: not YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(options, dict) or options.get("use_altitude_tag") is not True:
        raise OdmError(f"{config}: use_altitude_tag is not yes: OpenSfM put every photo's GNSS 2 m above the "
                       "ellipsoid (ODM does when a photo has no altitude), so --gnss-prior has no height to give")
    if frame.kind == "topocentric":
        return frame
    return WorldFrame("topocentric", frame.crs, reference=_reference_lla(project, recs, path))


def gnss_prior(shot: Shot, frame: WorldFrame, origin, where: str) -> dict:
    """frames.jsonl's ``prior`` of a shot: its GNSS position in the scene's local frame
    and ``gps_dop`` (OpenSfM's standard deviation in metres) as the sigma."""
    where = f"{where}: shots.{shot.name}"
    if "gps_position" not in shot.gnss:
        raise OdmError(f"{where}: no gps_position (the photo had no GNSS), but --gnss-prior gives every frame its "
                       "GNSS as the prior")
    position = _vector(shot.gnss, "gps_position", where)
    sigma = _number(shot.gnss, "gps_dop", where)
    if sigma <= 0:
        raise OdmError(f"{where}.gps_dop: must be positive metres, got {sigma:g}")
    enh, _, _ = frame.point_to_grid(position)
    return {"position_enu": (enh - np.asarray(origin)).tolist(), "sigma_m": sigma, "source": "gnss"}


def _map_paths(project: Path) -> tuple[Path, Path]:
    ortho, dsm = project / ORTHO, project / DSM
    for path, what in ((ortho, "orthophoto"), (dsm, "DSM")):
        if not path.is_file():
            raise OdmError(f"{path}: missing (the ODM {what})")
    return ortho, dsm


def _origin(ortho: Path, dsm: Path) -> tuple[float, float, float]:
    """The scene's local origin: the orthophoto's centre in whole metres (what
    deco_core.refmap takes without one) and the DSM's median height in whole metres."""
    with rasterio.open(ortho) as ds:
        e, n = ds.transform * (ds.width / 2, ds.height / 2)
    with rasterio.open(dsm) as ds:
        scale = max(1, max(ds.width, ds.height) // 512)
        sample = ds.read(1, out_shape=(max(1, ds.height // scale), max(1, ds.width // scale))).astype(np.float64)
        valid = np.isfinite(sample) & ((sample != ds.nodata) if ds.nodata is not None else True)
    # a DSM without a valid height is refused by check_map
    height = float(np.round(np.median(sample[valid]))) if valid.any() else 0.0
    return float(np.round(e)), float(np.round(n)), height


def check_map(ortho: Path, dsm: Path, origin) -> ReferenceMap:
    try:
        refmap = ReferenceMap(ortho, dsm, origin=origin)
    except MapError as exc:
        raise OdmError(str(exc)) from None
    if not refmap.frame.crs.is_projected:
        raise OdmError(f"{ortho}: {refmap.frame.crs.to_string()} is not a projected CRS (ODM writes UTM)")
    if refmap.dsm.crs.is_compound:
        raise OdmError(f"{dsm}: declares the vertical CRS {refmap.dsm.crs.sub_crs_list[-1].name!r}, but the camera "
                       "heights are the reconstruction's altitudes, which ODM's own DSM shares: import the DSM ODM "
                       "wrote")
    if not refmap.dsm.crs.equals(refmap.frame.crs, ignore_axis_order=True):
        raise OdmError(f"{dsm}: CRS {refmap.dsm.crs.to_string()} is not the orthophoto's "
                       f"{refmap.frame.crs.to_string()}")
    return refmap


def write_dsm(src: Path, dst: Path) -> int:
    """The DSM as float32 with NaN for nodata (ODM's declared -9999), in row blocks;
    returns the nodata cell count."""
    holes = 0
    with rasterio.open(src) as ds:
        profile = tiled({**ds.profile, "driver": "GTiff", "count": 1, "dtype": "float32", "nodata": float("nan"),
                         "compress": "deflate", "predictor": 3})
        rows = max(1, (32 << 20) // max(1, 4 * ds.width))
        with rasterio.open(dst, "w", **profile) as out:
            for row0 in range(0, ds.height, rows):
                window = Window(0, row0, ds.width, min(rows, ds.height - row0))
                block = ds.read(1, window=window).astype(np.float32)
                if ds.nodata is not None and np.isfinite(ds.nodata):
                    block[block == np.float32(ds.nodata)] = np.nan
                holes += int(np.count_nonzero(np.isnan(block)))
                out.write(block, 1, window=window)
            out.update_tags(**ds.tags(), SOURCE=str(src))
            add_overviews(out)
    return holes


def _images(project: Path) -> dict[str, Path]:
    folder = project / IMAGES
    return {p.name: p for p in sorted(folder.iterdir()) if p.is_file()} if folder.is_dir() else {}


def _read_photo(path: Path) -> np.ndarray:
    """The photo as OpenSfM reads it: EXIF orientation ignored (OpenSfM io.py
    ``imread_from_fileobject``)."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise OdmError(f"{path}: cannot read the photo")
    return img


def _photo_size(path: Path) -> tuple[int, int]:
    """Width and height from the file's header, EXIF orientation ignored (GDAL's)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                return ds.width, ds.height
    except RasterioIOError:
        raise OdmError(f"{path}: cannot read the photo") from None


def import_odm(request: ImportRequest) -> ImportReport:
    """Reads and checks the whole project, then writes ``request.out``."""
    project, out = Path(request.project), Path(request.out)
    if not project.is_dir():
        raise OdmError(f"{project}: not a folder (an ODM project: odm_orthophoto/, odm_dem/, opensfm/, images/)")
    ortho, dsm = _map_paths(project)
    origin = _origin(ortho, dsm)
    refmap = check_map(ortho, dsm, origin)
    path, frame, recs, cameras, shots = world_frame(project, request.world_frame, refmap.frame.crs)
    gnss = gnss_frame(project, path, recs, frame) if request.gnss_prior else None
    images = _images(project)
    posed = [s for s in shots if s.name in images]
    posed.sort(key=lambda s: (s.capture_time is None, s.capture_time or 0.0, s.name))
    cams: dict[tuple[str, tuple[int, int]], CameraInput] = {}
    frames: list[PosedPhoto] = []
    for shot in posed:
        size = _photo_size(images[shot.name])
        cam_key = (shot.camera, size)
        if cam_key not in cams:
            cams[cam_key] = opensfm_camera(shot.camera, cameras[shot.camera], *size, str(path))
        enh, R_grid, lat, lon = frame.to_grid(shot.centre, shot.R_cw.T)
        local = enh - np.asarray(origin)
        below = float(refmap.dsm_height(local[None, :2])[0] - local[2])
        if below > BELOW_DSM_TOLERANCE_M:
            raise OdmError(f"{path}: shots.{shot.name}: the camera is {below:.1f} m below the DSM {dsm} under it: "
                           "the reconstruction's heights and the DSM's are not in one vertical datum")
        prior = gnss_prior(shot, gnss, origin, str(path)) if gnss else None
        frames.append(PosedPhoto(shot, cams[cam_key], enh, local, R_grid, lat, lon, prior))
    out.mkdir(parents=True, exist_ok=True)
    (out / "reference").mkdir(exist_ok=True)
    shutil.copyfile(ortho, out / "reference" / "ortho.tif")
    holes = write_dsm(dsm, out / "reference" / "dsm.tif")
    if frames:
        _write_scene(out, frames, images, refmap, origin, project, path, frame)
    models = {k: cameras[k].get("projection_type", "perspective") for k in sorted({s.camera for s in posed})}
    return ImportReport(out, refmap.frame.crs.to_string(), frame.describe(), path, origin, len(frames), models,
                        tuple(sorted(s.name for s in shots if s.name not in images)),
                        tuple(sorted(set(images) - {s.name for s in shots})), holes,
                        sum(f.prior is not None for f in frames))


def _stamps(shots: list[Shot]) -> tuple[list[int], float]:
    """Stamps from the capture times when every shot has one and they increase, else
    one second apart; and the frame rate they make."""
    times = [s.capture_time for s in shots]
    if len(times) > 1 and None not in times and all(b > a for a, b in zip(times, times[1:])):
        stamps = [int(round((t - times[0]) * 1e9)) for t in times]
        return stamps, float(1e9 / np.median(np.diff(stamps)))
    return [i * 1_000_000_000 for i in range(len(shots))], 1.0


def _write_scene(out: Path, frames: list[PosedPhoto], images: dict[str, Path], refmap: ReferenceMap, origin,
                 project: Path, reconstruction: Path, frame: WorldFrame) -> None:
    (out / "frames").mkdir(exist_ok=True)
    stamps, rate = _stamps([f.shot for f in frames])
    with open(out / "frames.jsonl", "w", newline="\n") as fh:
        for i, (f, stamp) in enumerate(zip(frames, stamps)):
            name = f"frames/{i:06d}.png"
            if not cv2.imwrite(str(out / name), f.camera.image(_read_photo(images[f.shot.name]))):
                raise OSError(f"could not write {out / name}")
            # the reader wants R_wc = camera_to_world(attitude) exactly
            attitude = attitude_from_camera_to_world(f.R_wc)
            R_wc = camera_to_world(attitude)
            K = f.camera.intrinsics
            rec = {
                "id": i, "image": name, "stamp_ns": stamp, "odm_shot": f.shot.name,
                "intrinsics": K.to_dict(), "distortion": list(K.dist),
                "attitude": {"yaw": attitude.yaw, "pitch": attitude.pitch, "roll": attitude.roll},
                "pose": {"position_enu": f.position_enu.tolist(), "position_crs": f.position_crs.tolist(),
                         "position_wgs84": [f.lat, f.lon, float(f.position_crs[2])], "R_wc": R_wc.tolist(),
                         "quaternion_wc": matrix_to_quaternion(R_wc).tolist()},
            }
            if f.prior is not None:
                rec["prior"] = f.prior
            fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
    meta = {
        "format": SCENE_FORMAT, "crs": refmap.frame.crs.to_string(),
        "local_origin": {"easting": origin[0], "northing": origin[1], "height": origin[2]},
        "frame_rate_hz": rate,
        "generator": {"name": "deco map import-odm", "project": str(project.resolve()),
                      "reconstruction": str(reconstruction.relative_to(project)), "world_frame": frame.kind,
                      **({"gnss_prior": True} if any(f.prior is not None for f in frames) else {})},
        "reference": {"ortho": "reference/ortho.tif", "dsm": "reference/dsm.tif", "ortho_gsd_m": refmap.ortho.gsd,
                      "dsm_gsd_m": refmap.dsm.gsd, "cross_domain": False},
        "notes": f"imported from the OpenDroneMap project {project.name}; poses from {reconstruction.name} "
                 f"({frame.describe()}); heights in the DSM's vertical datum",
    }
    with open(out / "scene.yaml", "w", newline="\n") as fh:
        yaml.safe_dump(meta, fh, sort_keys=False, default_flow_style=None, width=100)
