"""Map feature database: the reference cache's tiles detected before the flight
(``deco map build``) and read here, memory-mapped, so that no tile is detected in
flight.

A database is a folder::

    manifest.json                   format, map and pipeline identity, sheets, build
    sheets/y<yaw bin>-l<level>/     one sheet of the reference cache (refcache.py)
        keypoints.npy    (N, 2) float32, sheet pixels
        scores.npy       (N,) float32
        descriptors.npy  (N, D) float16 (or float32 where fp16 matching parity failed),
                         or int8 (``deco map build --descriptors int8``, format version 2)
        descriptor_scales.npy  (N,) float32, int8 only: descriptor = int8 row x its scale
        tiles.npy        (rows, cols, 2) int64: start, count of each tile's features;
                         count NO_MAP: the tile holds no map pixel; NOT_BUILT: outside
                         the build's bounds (detected lazily when a patch needs it)

A tile holds the detector's features whose keypoint lies in its core, or only
``TileKeep.max_features`` of them (the manifest's ``tile_features``; tiles detected in
flight for such a database keep the same).

A database answers for one map (sha256 and size of both rasters, CRS, local origin)
and one pipeline (detector, its exported model, candidates, max edge, tiling); opening
it against anything else raises MapDatabaseError naming the field and both values, as
does any array whose size, shape or dtype differs from the manifest (truncated copy).
"""

from __future__ import annotations

import fcntl
import json
import os
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from deco_core.config import ModelsConfig
from deco_core.models import pipelines, registry
from deco_core.models.registry import file_sha256
from deco_core.refmap import ReferenceMap

FORMAT = "deco-map-features"
FORMAT_VERSION = 1
FORMAT_VERSION_INT8 = 2
"""Version 2 adds int8 descriptors with their scales; a database of float descriptors
stays version 1, which readers from before int8 still open."""
READABLE_VERSIONS = (FORMAT_VERSION, FORMAT_VERSION_INT8)
MANIFEST = "manifest.json"
ARRAYS = ("keypoints", "scores", "descriptors", "tiles")
SCALES = "descriptor_scales"
NO_MAP = -1
NOT_BUILT = -2
TILE_SELECTIONS = ("score", "spread")
SPREAD_GRID = 4
"""spread: a tile's core is cut into SPREAD_GRID x SPREAD_GRID cells, each of which keeps
its share of max_features, best first, before the best of the rest fill what is left."""


class MapDatabaseError(ValueError):
    """A map feature database that cannot be used with this map or pipeline."""


@dataclass(frozen=True)
class TileFeatures:
    """Features of one reference tile, in sheet pixels (owned by the tile whose core holds them)."""

    keypoints_xy: np.ndarray
    scores: np.ndarray
    descriptors: np.ndarray
    descriptor_scales: np.ndarray | None = None
    """Set for a database's int8 rows (``descriptors`` then the stored rows): a patch
    dequantises only the features it keeps (dequantise_int8)."""


@dataclass(frozen=True)
class TileKeep:
    """How many of a tile's features a database keeps, and which."""

    max_features: int = 0
    """0: all of them."""
    selection: str = "score"
    """score: the best by detector score; spread: the best of each cell of the core first (TILE_SELECTIONS)."""

    def __post_init__(self) -> None:
        if not 0 <= self.max_features <= 1 << 20 or self.selection not in TILE_SELECTIONS:
            raise ValueError(f"tile features must be 0 (all) or more, selection one of {', '.join(TILE_SELECTIONS)}; "
                             f"got {self.max_features!r}, {self.selection!r}")

    def apply(self, tile: TileFeatures, core_xy: tuple[int, int], step: int) -> TileFeatures:
        """``tile``'s kept features (in their stored order); ``core_xy``: the core's
        top-left sheet pixel, ``step``: its side."""
        n = len(tile.scores)
        if not self.max_features or n <= self.max_features:
            return tile
        order = np.argsort(-tile.scores, kind="stable")
        if self.selection == "score":
            kept = order[:self.max_features]
        else:
            cell = (tile.keypoints_xy[order] - np.asarray(core_xy, np.float32)) * (SPREAD_GRID / step)
            c = np.clip(cell.astype(int), 0, SPREAD_GRID - 1)
            cells = c[:, 1] * SPREAD_GRID + c[:, 0]
            # rank of each feature among those of its cell, best first
            by_cell = np.argsort(cells, kind="stable")
            starts = np.searchsorted(cells[by_cell], np.arange(SPREAD_GRID ** 2))
            rank = np.empty(n, int)
            rank[by_cell] = np.arange(n) - starts[cells[by_cell]]
            first = rank < self.max_features // SPREAD_GRID ** 2
            kept = np.concatenate([order[first], order[~first][:self.max_features - int(first.sum())]])
        kept = np.sort(kept)
        return TileFeatures(tile.keypoints_xy[kept], tile.scores[kept], tile.descriptors[kept])


@dataclass(frozen=True)
class MapIdentity:
    ortho_bytes: int
    dsm_bytes: int
    crs: str
    origin: tuple[float, float, float]
    ortho_sha256: str
    dsm_sha256: str


@dataclass(frozen=True)
class DetectorIdentity:
    detector: str
    detector_model: str
    """sha256 of the exported ONNX file, or the OpenCV version of a built-in detector."""
    num_candidates: int
    detector_max_edge: int


@dataclass(frozen=True)
class Tiling:
    """How the reference cache cuts a sheet: a database holds tiles of exactly this."""

    tile_px: int
    overlap_px: int
    max_features: int
    yaw_bin_deg: float
    yaw_span_deg: float = 360.0
    """The sheets' yaw bins cover the compass (360) or a quarter of it (90)."""


@dataclass(frozen=True)
class StoredSheet:
    name: str
    yaw_index: int
    level: int
    width: int
    height: int
    local_from_pixel: np.ndarray
    tiles: np.ndarray
    keypoints: np.ndarray
    scores: np.ndarray
    descriptors: "RowFile"
    descriptor_scales: np.ndarray | None = None
    """Per-descriptor scales of int8 descriptors; None for float ones."""


@contextmanager
def database_lock(path: Path, exclusive: bool):
    """The lock file beside a database folder (``<name>.lock``); readers share it, the
    builder's final swap takes it alone. Without write access beside it (a read-only
    map medium) readers go on unlocked: nothing there can be rebuilt."""
    lock_path = Path(path).with_name(Path(path).name + ".lock")
    try:
        handle = open(lock_path, "a+")
    except OSError:
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield


def sheet_name(yaw_index: int, level: int) -> str:
    return f"y{yaw_index:03d}-l{level}"


def map_identity(refmap: ReferenceMap) -> MapIdentity:
    """The map a database answers for (hashes both rasters)."""
    f = refmap.frame
    return MapIdentity(refmap.ortho.path.stat().st_size, refmap.dsm.path.stat().st_size, f.crs.to_string(),
                       (f.origin_e, f.origin_n, f.origin_h), file_sha256(refmap.ortho.path),
                       file_sha256(refmap.dsm.path))


def detector_identity(models: ModelsConfig, num_candidates: int,
                      reg: registry.ModelRegistry | None = None) -> DetectorIdentity:
    """The detector ``models`` runs with ``num_candidates``: for ONNX, the sha256 of
    the export OnnxDetector.from_registry loads (which verifies the file's sha256)."""
    name = models.detector_name
    if pipelines.detector(name).backend == "opencv":
        model = f"opencv-{cv2.__version__}"
    else:
        entry = (reg or registry.ModelRegistry()).detector_export(name, num_candidates, models.detector_precision,
                                                                  verify=False)
        model = entry.manifest["sha256_onnx"]
    return DetectorIdentity(name, model, int(num_candidates), int(models.detector_max_edge))


class MapDatabase:
    """An opened, checked database; tiles are views of memory-mapped arrays."""

    def __init__(self, path: Path, manifest: dict, sheets: dict[tuple[int, int], StoredSheet],
                 tile_keep: TileKeep = TileKeep()):
        self.path = path
        self.manifest = manifest
        self.sheets = sheets
        p = manifest["pipeline"]
        # databases from before quarter-compass sheets cover the compass
        self.tiling = Tiling(p["tile_px"], p["overlap_px"], p["max_features"], p["yaw_bin_deg"],
                             p.get("yaw_span_deg", 360.0))
        self.tile_keep = tile_keep

    @classmethod
    def open(cls, path: str | Path, refmap: ReferenceMap, detector: DetectorIdentity) -> "MapDatabase":
        """Open ``path`` for this map and detector, or raise MapDatabaseError. The open
        holds the database's lock shared, so a rebuild (which swaps the folder under the
        lock held exclusively) never hands it one version's manifest and another's
        sheets; once open, the memory maps keep their version whatever replaces it."""
        path = Path(path)
        with database_lock(path, exclusive=False):
            manifest = read_manifest(path)
            try:
                _check_map(path, manifest, refmap)
                _check_fields(path, "pipeline", manifest["pipeline"], asdict(detector))
                tile_keep = TileKeep(**manifest.get("tile_features", {}))
                sheets = {}
                for entry in manifest["sheets"]:
                    sheet = _open_sheet(path, entry)
                    sheets[(sheet.yaw_index, sheet.level)] = sheet
            except MapDatabaseError:
                raise
            except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
                # a damaged manifest that still parses: a missing or mistyped field
                raise MapDatabaseError(f"map feature database {path}: {MANIFEST} is damaged "
                                       f"({type(exc).__name__}: {exc})") from None
        return cls(path, manifest, sheets, tile_keep)

    def has_sheet(self, yaw_index: int, level: int) -> bool:
        return (yaw_index, level) in self.sheets

    def covers(self, yaw_index: int, level: int, row: int, col: int) -> bool:
        """The database holds this tile's result (features, or no map under it)."""
        sheet = self.sheets.get((yaw_index, level))
        return sheet is not None and int(sheet.tiles[row, col, 1]) != NOT_BUILT

    def tile(self, yaw_index: int, level: int, row: int, col: int) -> TileFeatures | None:
        """The stored features of a covered tile; None where it holds no map pixel."""
        sheet = self.sheets[(yaw_index, level)]
        start, count = (int(v) for v in sheet.tiles[row, col])
        if count == NO_MAP:
            return None
        end = start + count
        scales = None if sheet.descriptor_scales is None else sheet.descriptor_scales[start:end]
        return TileFeatures(sheet.keypoints[start:end], sheet.scores[start:end], sheet.descriptors[start:end], scales)


def quantise_int8(descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(int8 rows, float32 scales): each descriptor scaled so that its largest
    component is 127, then rounded (symmetric, per descriptor)."""
    d = np.asarray(descriptors, np.float32)
    scales = np.abs(d).max(axis=1, initial=0.0) / 127.0
    scales[scales == 0] = 1.0
    return np.clip(np.rint(d / scales[:, None]), -127, 127).astype(np.int8), scales.astype(np.float32)


def dequantise_int8(rows: np.ndarray, scales: np.ndarray) -> np.ndarray:
    return rows.astype(np.float32) * np.asarray(scales, np.float32)[:, None]


def read_manifest(path: Path) -> dict:
    """The manifest of a database folder, checked for format and version."""
    file = path / MANIFEST
    if not file.is_file():
        raise MapDatabaseError(f"map feature database {path}: no {MANIFEST} (not a database, or an unfinished build)")
    try:
        manifest = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapDatabaseError(f"map feature database {path}: {MANIFEST} is not valid JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise MapDatabaseError(f"map feature database {path}: {MANIFEST} is not a {FORMAT} manifest")
    if manifest.get("format_version") not in READABLE_VERSIONS:
        raise MapDatabaseError(f"map feature database {path}: format_version is {manifest.get('format_version')!r} "
                               f"in the database, this reader reads {' and '.join(map(str, READABLE_VERSIONS))}; "
                               "rebuild it with `deco map build`")
    return manifest


def _check_map(path: Path, manifest: dict, refmap: ReferenceMap) -> None:
    stored, f = manifest["map"], refmap.frame
    # Sizes, CRS and origin first: a different map is then refused without hashing it.
    _check_fields(path, "map", stored, {"ortho_bytes": refmap.ortho.path.stat().st_size,
                                        "dsm_bytes": refmap.dsm.path.stat().st_size, "crs": f.crs.to_string(),
                                        "origin": [f.origin_e, f.origin_n, f.origin_h]})
    _check_fields(path, "map", stored, {"ortho_sha256": file_sha256(refmap.ortho.path),
                                        "dsm_sha256": file_sha256(refmap.dsm.path)})


def _check_fields(path: Path, section: str, stored: dict, actual: dict) -> None:
    for key, value in actual.items():
        if stored.get(key) != json.loads(json.dumps(value)):
            raise MapDatabaseError(f"map feature database {path} does not match: {section}.{key} is "
                                   f"{stored.get(key)!r} in the database, {value!r} here")


def _open_sheet(path: Path, entry: dict) -> StoredSheet:
    folder = path / "sheets" / entry["name"]
    int8 = np.dtype(entry["arrays"]["descriptors"]["dtype"]) == np.int8
    names = ARRAYS + ((SCALES,) if int8 else ())
    arrays = {name: _open_array(folder / f"{name}.npy", entry["arrays"][name]) for name in names}
    rows, cols = entry["tile_rows"], entry["tile_cols"]
    if arrays["tiles"].shape != (rows, cols, 2):
        raise MapDatabaseError(f"map feature database {path}: {folder / 'tiles.npy'} is {arrays['tiles'].shape}, "
                               f"the sheet has {rows} x {cols} tiles")
    if int8 and arrays[SCALES].shape != (len(arrays["descriptors"]),):
        raise MapDatabaseError(f"map feature database {path}: {folder / (SCALES + '.npy')} holds "
                               f"{arrays[SCALES].shape} scales for {len(arrays['descriptors'])} descriptors")
    return StoredSheet(entry["name"], entry["yaw_index"], entry["level"], entry["width"], entry["height"],
                       np.asarray(entry["local_from_pixel"], float), arrays["tiles"], arrays["keypoints"],
                       arrays["scores"], arrays["descriptors"], arrays.get(SCALES))


def _open_array(file: Path, expected: dict) -> np.ndarray:
    """Memory-map one array after checking its header and its size against the manifest."""
    shape, dtype = tuple(expected["shape"]), np.dtype(expected["dtype"])
    if not file.is_file():
        raise MapDatabaseError(f"map feature database: {file} is missing")
    try:
        with open(file, "rb") as f:
            version = np.lib.format.read_magic(f)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            header = read_header(f)
            offset = f.tell()
    except (ValueError, OSError) as exc:
        raise MapDatabaseError(f"map feature database: {file} has no valid .npy header ({exc})") from None
    if header[0] != shape or np.dtype(header[2]) != dtype or header[1]:
        raise MapDatabaseError(f"map feature database: {file} holds {header[0]} {np.dtype(header[2])}, "
                               f"the manifest says {shape} {dtype}")
    size = offset + int(np.prod(shape)) * dtype.itemsize
    if file.stat().st_size != size:
        raise MapDatabaseError(f"map feature database: {file} is {file.stat().st_size} bytes, {size} expected "
                               "(truncated or damaged copy)")
    if file.name == "descriptors.npy" and len(shape) == 2:
        return RowFile(file, offset, shape, dtype)
    return np.load(file, mmap_mode="r")


class RowFile:
    """Rows of a 2-D .npy array read on demand (pread). The descriptors are nearly all
    of a database; read this way, the pages a flight touched stay in the kernel's page
    cache instead of counting in the node's resident memory as a memory map's would,
    and an open database keeps reading its own file even after a rebuild replaced it."""

    def __init__(self, file: Path, offset: int, shape: tuple[int, int], dtype: np.dtype):
        self.path = file
        self.shape = shape
        self.dtype = dtype
        self._offset = offset
        self._row_bytes = shape[1] * dtype.itemsize
        self._fd = os.open(file, os.O_RDONLY)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows: slice) -> np.ndarray:
        if not isinstance(rows, slice) or rows.step not in (None, 1):
            raise TypeError(f"{self.path}: rows are read by contiguous slices, got {rows!r}")
        start, stop, _ = rows.indices(self.shape[0])
        n = max(0, stop - start)
        data = os.pread(self._fd, n * self._row_bytes, self._offset + start * self._row_bytes)
        if len(data) != n * self._row_bytes:
            raise MapDatabaseError(f"map feature database: {self.path} ended early (read {len(data)} of "
                                   f"{n * self._row_bytes} bytes at row {start})")
        return np.frombuffer(data, self.dtype).reshape(n, self.shape[1])

    def __del__(self) -> None:
        fd, self._fd = getattr(self, "_fd", None), None
        if fd is not None:
            os.close(fd)
