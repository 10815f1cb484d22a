"""Reader of the scene folder format (docs/synthetic-scenes.md).

A scene folder holds ``scene.yaml``, ``frames.jsonl``, ``reference/ortho.tif``,
``reference/dsm.tif``, the frames and optionally per-frame depth, surface classes
and ``imu.csv``. Every problem is a ``ValueError`` naming the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from pyproj import CRS
from pyproj.exceptions import CRSError

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.yaml_input import one_line, read_yaml

SCENE_FORMAT = "deco-scene/1"
IMU_COLUMNS = ("stamp_ns", "qx", "qy", "qz", "qw", "wx", "wy", "wz", "ax", "ay", "az")


@dataclass(frozen=True)
class SceneInfo:
    root: Path
    crs: str
    origin_easting: float
    origin_northing: float
    origin_height: float          # ellipsoidal metres; local ENU = (E - easting, N - northing, h - height)
    frame_rate_hz: float
    generator: dict
    imu_rate_hz: float | None
    imu_path: Path | None
    R_body_camera: np.ndarray | None   # camera optical -> body (FLU) mount
    notes: str


@dataclass(frozen=True)
class PositionPrior:
    """A position prior the scene recorded for a frame (the GNSS the drone had, say),
    which ``deco bench --prior-source scene`` gives the localizer instead of a draw."""

    position_enu: np.ndarray      # (3,) local metres
    sigma_m: float                # the uncertainty it claims, metres
    source: str                   # what measured it, e.g. "gnss"


@dataclass(frozen=True)
class FrameRecord:
    id: int
    stamp_ns: int
    image_path: Path
    intrinsics: Intrinsics        # distortion included in ``intrinsics.dist``
    attitude: Attitude
    R_wc: np.ndarray              # (3, 3) camera -> local ENU
    quaternion_wc: np.ndarray     # (4,) x, y, z, w
    position_enu: np.ndarray      # (3,) local metres
    position_crs: np.ndarray      # (3,) easting, northing, ellipsoidal height
    position_wgs84: np.ndarray    # (3,) lat deg, lon deg, ellipsoidal height
    depth_path: Path | None
    classes_path: Path | None
    height_above_ground_m: float | None
    prior_attitude: Attitude | None = None   # the IMU's attitude when it errs (the truth is ``attitude``)
    prior: PositionPrior | None = None       # a recorded position prior (the truth is ``position_enu``)

    def load_image(self) -> np.ndarray:
        """RGB uint8 (H, W, 3)."""
        img = cv2.imread(str(self.image_path), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{self.image_path}: cannot read the image of frame {self.id}")
        if img.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(f"{self.image_path}: image is {img.shape[1]}x{img.shape[0]}, intrinsics say "
                             f"{self.intrinsics.width}x{self.intrinsics.height}")
        return img[..., ::-1].copy()

    def load_depth(self) -> np.ndarray:
        """z-depth along the optical axis (H, W) float32 metres, NaN where nothing was hit."""
        if self.depth_path is None:
            raise ValueError(f"frame {self.id} has no depth in frames.jsonl")
        depth = np.load(self.depth_path)
        if depth.shape != (self.intrinsics.height, self.intrinsics.width) or depth.dtype != np.float32:
            raise ValueError(f"{self.depth_path}: depth must be float32 {self.intrinsics.height}x"
                             f"{self.intrinsics.width}, got {depth.dtype} {depth.shape}")
        return depth

    def load_classes(self) -> np.ndarray:
        """uint8 (H, W): 0 sky, 1 horizontal-ish top surface, 2 vertical wall."""
        if self.classes_path is None:
            raise ValueError(f"frame {self.id} has no surface_class in frames.jsonl")
        cls = cv2.imread(str(self.classes_path), cv2.IMREAD_UNCHANGED)
        if cls is None or cls.ndim != 2:
            raise ValueError(f"{self.classes_path}: cannot read a single-channel class image")
        return cls

    @property
    def centre(self) -> np.ndarray:
        return self.position_enu


@dataclass(frozen=True)
class ImuTable:
    stamp_ns: np.ndarray          # (N,) int64
    quaternion: np.ndarray        # (N, 4) body FLU in ENU, x y z w
    gyro: np.ndarray              # (N, 3) rad/s body
    accel: np.ndarray             # (N, 3) m/s^2 body, specific force


@dataclass(frozen=True)
class Scene:
    info: SceneInfo
    frames: tuple[FrameRecord, ...]

    @property
    def ortho_path(self) -> Path:
        return self.info.root / "reference" / "ortho.tif"

    @property
    def dsm_path(self) -> Path:
        return self.info.root / "reference" / "dsm.tif"

    def load_imu(self) -> ImuTable:
        return load_imu(self.info)


def load_scene(path: Path | str) -> Scene:
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"{root}: scene folder does not exist")
    info = _read_info(root)
    frames = tuple(_read_frames(root))
    if not frames:
        raise ValueError(f"{root / 'frames.jsonl'}: frames.jsonl holds no frames")
    for ref in ("ortho.tif", "dsm.tif"):
        if not (root / "reference" / ref).is_file():
            raise ValueError(f"{root / 'reference' / ref}: reference raster is missing")
    return Scene(info=info, frames=frames)


def load_imu(info: SceneInfo) -> ImuTable:
    if info.imu_path is None:
        raise ValueError(f"{info.root / 'scene.yaml'}: no imu section, the scene has no IMU samples")
    path = info.imu_path
    if not path.is_file():
        raise ValueError(f"{path}: IMU file named in scene.yaml imu.file is missing")
    try:
        lines = path.read_bytes().decode("utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    header = lines[0].strip().split(",") if lines else []
    if tuple(header) != IMU_COLUMNS:
        raise ValueError(f"{path}:1: header must be {','.join(IMU_COLUMNS)}, got {one_line(','.join(header))[:200]}")
    line_of = [i for i, text in enumerate(lines[1:], 2) if text.strip()]  # each sample's file line
    if not line_of:
        raise ValueError(f"{path}: holds no IMU samples")
    rows = [lines[i - 1] for i in line_of]
    try:
        data = np.loadtxt(rows, delimiter=",", dtype=np.float64, ndmin=2, comments=None)
        stamps = np.loadtxt(rows, delimiter=",", usecols=0, dtype=np.int64, ndmin=1, comments=None)
    except ValueError:
        raise ValueError(_first_bad_imu_row(path, rows, line_of)) from None
    bad = ~np.isfinite(data).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        column = IMU_COLUMNS[int(np.argmax(~np.isfinite(data[k])))]
        raise ValueError(f"{path}:{line_of[k]}: {column} is {data[k, IMU_COLUMNS.index(column)]}, not a finite number")
    norm = np.linalg.norm(data[:, 1:5], axis=1)
    bad = np.abs(norm - 1.0) > 1e-3
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"{path}:{line_of[k]}: quaternion qx qy qz qw has norm {norm[k]:.6g}, not 1")
    bad = np.diff(stamps) <= 0
    if bad.any():
        k = int(np.argmax(bad)) + 1
        raise ValueError(f"{path}:{line_of[k]}: stamp_ns {stamps[k]} does not follow {stamps[k - 1]} (stamps must "
                         "increase)")
    return ImuTable(stamp_ns=stamps, quaternion=data[:, 1:5], gyro=data[:, 5:8], accel=data[:, 8:11])


def _first_bad_imu_row(path: Path, rows: list[str], line_of: list[int]) -> str:
    """The one-line error of the first imu.csv row numpy could not read."""
    for text, line in zip(rows, line_of):
        fields = text.split(",")
        if len(fields) != len(IMU_COLUMNS):
            return f"{path}:{line}: {len(fields)} columns, expected {len(IMU_COLUMNS)} ({','.join(IMU_COLUMNS)})"
        for column, field_ in zip(IMU_COLUMNS, fields):
            try:
                int(field_) if column == "stamp_ns" else float(field_)
            except ValueError:
                kind = "an integer (nanoseconds)" if column == "stamp_ns" else "a number"
                return f"{path}:{line}: {column} is {one_line(field_)[:40]!r}, not {kind}"
    return f"{path}: cannot be read as CSV numbers"


def _read_info(root: Path) -> SceneInfo:
    path = root / "scene.yaml"
    if not path.exists():
        raise ValueError(f"{path}: scene.yaml is missing")
    meta = read_yaml(path, "scene metadata")
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: top level must be a mapping, got {type(meta).__name__}")
    if meta.get("format") != SCENE_FORMAT:
        raise ValueError(f"{path}: field 'format' must be {SCENE_FORMAT!r}, got {meta.get('format')!r}")
    origin = _field(meta, "local_origin", dict, path)
    imu = meta.get("imu")
    imu_path = R_bc = rate = None
    if imu is not None:
        if not isinstance(imu, dict):
            raise ValueError(f"{path}: field 'imu' must be a mapping")
        imu_path = root / str(_field(imu, "file", str, path, "imu."))
        rate = _positive(imu, "rate_hz", path, "imu.")
        R_bc = _rotation(_field(imu, "camera_mount_R_bc", list, path, "imu."), path, "imu.camera_mount_R_bc")
    crs = str(_field(meta, "crs", str, path))
    try:
        CRS.from_user_input(crs)
    except CRSError:
        raise ValueError(f"{path}: field 'crs' is not a coordinate reference system: {one_line(crs)[:80]!r}") from None
    generator = meta.get("generator") or {}
    if not isinstance(generator, dict):
        raise ValueError(f"{path}: field 'generator' must be a mapping, got {type(generator).__name__}")
    return SceneInfo(
        root=root.resolve(),
        crs=crs,
        origin_easting=_finite(origin, "easting", path, "local_origin."),
        origin_northing=_finite(origin, "northing", path, "local_origin."),
        origin_height=_finite(origin, "height", path, "local_origin."),
        frame_rate_hz=_positive(meta, "frame_rate_hz", path),
        generator=dict(generator),
        imu_rate_hz=rate,
        imu_path=imu_path,
        R_body_camera=R_bc,
        notes=str(meta.get("notes", "")),
    )


def _read_frames(root: Path):
    path = root / "frames.jsonl"
    if not path.is_file():
        raise ValueError(f"{path}: frames.jsonl is missing")
    first_line_of: dict[int, int] = {}
    with open(path, "rb") as fh:
        for line_no, raw in enumerate(fh, 1):
            where = f"{path}:{line_no}"
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise ValueError(f"{where}: not UTF-8 text (byte {exc.start})") from None
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{where}: invalid JSON: {exc}") from None
            except RecursionError:
                raise ValueError(f"{where}: invalid JSON: nested too deeply") from None
            frame = _frame(root, rec, where)
            if frame.id in first_line_of:
                raise ValueError(f"{where}: frame id {frame.id} repeats line {first_line_of[frame.id]}'s")
            first_line_of[frame.id] = line_no
            yield frame


def _frame(root: Path, rec: dict, where: str) -> FrameRecord:
    if not isinstance(rec, dict):
        raise ValueError(f"{where}: each line must be a JSON object")
    intr = _field(rec, "intrinsics", dict, where)
    dist = _field(rec, "distortion", list, where)
    try:
        K = Intrinsics.from_dict({**intr, "dist": dist})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where}: field 'intrinsics': {exc}") from None
    problem = intrinsics_problem(K)
    if problem:
        raise ValueError(f"{where}: field 'intrinsics': {problem}")
    attitude = _attitude(_field(rec, "attitude", dict, where), "attitude", where)
    prior_att = _optional(rec, "prior_attitude", dict, where)
    prior = _optional(rec, "prior", dict, where)
    pose = _field(rec, "pose", dict, where)
    R_wc = _array(pose, "R_wc", (3, 3), where)
    if not np.allclose(R_wc, camera_to_world(attitude), atol=1e-5):
        raise ValueError(f"{where}: 'pose.R_wc' disagrees with 'attitude' {attitude.as_tuple()}")
    image = root / str(_field(rec, "image", str, where))
    if not image.is_file():
        raise ValueError(f"{where}: field 'image' names a missing file {image}")
    depth = _optional(rec, "depth", str, where)
    classes = _optional(rec, "surface_class", str, where)
    hag = _optional(rec, "height_above_ground_m", (int, float), where)
    stamp_ns = int(_field(rec, "stamp_ns", int, where))
    if not 0 <= stamp_ns < MAX_STAMP_NS:
        raise ValueError(f"{where}: field 'stamp_ns' must be in [0, 2^62) nanoseconds, got {stamp_ns}")
    return FrameRecord(
        id=int(_field(rec, "id", int, where)),
        stamp_ns=stamp_ns,
        image_path=image.resolve(),
        intrinsics=K,
        attitude=attitude,
        R_wc=R_wc,
        quaternion_wc=_array(pose, "quaternion_wc", (4,), where),
        position_enu=_array(pose, "position_enu", (3,), where),
        position_crs=_array(pose, "position_crs", (3,), where),
        position_wgs84=_array(pose, "position_wgs84", (3,), where),
        depth_path=(root / depth).resolve() if depth else None,
        classes_path=(root / classes).resolve() if classes else None,
        height_above_ground_m=float(hag) if hag is not None else None,
        prior_attitude=_attitude(prior_att, "prior_attitude", where) if prior_att is not None else None,
        prior=_position_prior(prior, where) if prior is not None else None,
    )


def _position_prior(prior: dict, where) -> PositionPrior:
    source = _field(prior, "source", str, where, "prior.")
    if not source.strip():
        raise ValueError(f"{where}: field 'prior.source' must name what measured the prior, got {source!r}")
    return PositionPrior(position_enu=_array(prior, "position_enu", (3,), where, "prior."),
                         sigma_m=_positive(prior, "sigma_m", where, "prior."), source=source)


MAX_STAMP_NS = 2**62
"""Stamps are int64 nanoseconds (a bag adds its start time to them): year 2116 at most."""
MAX_IMAGE_SIDE = 100_000
FOCAL_RANGE = (0.01, 100.0)
"""Focal lengths in image sides: a field of view from 176 to 0.6 degrees."""


def intrinsics_problem(K: Intrinsics) -> str | None:
    """Why ``K`` cannot be a real camera's (None when it can): an image size, focal
    length or principal point no camera has, which would otherwise localize nothing
    and say only that it failed."""
    side = max(K.width, K.height)
    if not (float(K.width).is_integer() and float(K.height).is_integer()) or side > MAX_IMAGE_SIDE:
        return f"image size {K.width}x{K.height} is not whole pixels up to {MAX_IMAGE_SIDE}"
    lo, hi = FOCAL_RANGE
    for name, f in (("fx", K.fx), ("fy", K.fy)):
        if not lo * side <= f <= hi * side:
            return (f"{name} = {f:g} px is implausible for a {K.width}x{K.height} image (expected {lo:g} to {hi:g} "
                    f"times its longer side, {lo * side:g} to {hi * side:g} px)")
    if not 0.5 <= K.fx / K.fy <= 2.0:
        return f"fx / fy = {K.fx / K.fy:g} is implausible (pixels that much longer than wide)"
    if not (0.0 <= K.cx <= K.width and 0.0 <= K.cy <= K.height):
        return f"principal point ({K.cx:g}, {K.cy:g}) lies outside the {K.width}x{K.height} image"
    return None


def _finite(d: dict, key: str, where, prefix: str = "") -> float:
    value = float(_field(d, key, (int, float), where, prefix))
    if not np.isfinite(value):
        raise ValueError(f"{where}: field '{prefix}{key}' must be finite, got {value!r}")
    return value


def _positive(d: dict, key: str, where, prefix: str = "") -> float:
    value = _finite(d, key, where, prefix)
    if value <= 0.0:
        raise ValueError(f"{where}: field '{prefix}{key}' must be positive, got {value!r}")
    return value


def _rotation(value: list, where, key: str) -> np.ndarray:
    try:
        R = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: field '{key}' is not a 3x3 matrix of numbers: {str(value)[:80]}") from None
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise ValueError(f"{where}: field '{key}' must be 3x3 and finite, got {str(value)[:80]}")
    if not (np.allclose(R @ R.T, np.eye(3), atol=1e-3) and np.linalg.det(R) > 0):
        raise ValueError(f"{where}: field '{key}' is not a rotation (orthonormal, determinant +1): {R.tolist()}")
    return R


def _attitude(att: dict, key: str, where) -> Attitude:
    try:
        return Attitude(float(_field(att, "yaw", (int, float), where, f"{key}.")),
                        float(_field(att, "pitch", (int, float), where, f"{key}.")),
                        float(_field(att, "roll", (int, float), where, f"{key}.")))
    except ValueError as exc:
        raise ValueError(f"{where}: field '{key}': {exc}") from None


def _optional(d: dict, key: str, kind, where):
    """An optional field: None when absent or null, else of ``kind``."""
    if d.get(key) is None:
        return None
    return _field(d, key, kind, where)


def _field(d: dict, key: str, kind, where, prefix: str = ""):
    if key not in d:
        raise ValueError(f"{where}: field '{prefix}{key}' is missing")
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ValueError(f"{where}: field '{prefix}{key}' has the wrong type {type(value).__name__}: "
                         f"{one_line(repr(value))[:80]}")
    return value


def _array(d: dict, key: str, shape: tuple[int, ...], where, prefix: str = "pose.") -> np.ndarray:
    value = _field(d, key, list, where, prefix)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: field '{prefix}{key}' is not numeric: {one_line(repr(value))[:80]}") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: field '{prefix}{key}' must be finite with shape {shape}, got "
                         f"{one_line(repr(value))[:80]}")
    return arr
