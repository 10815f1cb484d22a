"""Reference features: detected on the map once per (yaw bin, GSD level) and reused,
so that detecting on the map is not a per-frame cost.

For each key the map is seen as a "sheet" rotated to the bin's yaw at the level's
GSD, cut into overlapping tiles that are resampled and detected the first time a
frame's patch touches them; a patch is a rectangle of its sheet, and its features
are the cached tile features inside it. Consecutive frames of a flight share most
tiles, so only the leading edge is detected. With a map feature database
(deco_core.mapdb, built before the flight by ``deco map build``) the tiles are read
from it instead; a tile or sheet it lacks is detected lazily as without one. The
uncached path (``cache_features: false``) resamples and detects the exact patch every
frame.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from deco_core.mapdb import MapDatabase, MapDatabaseError, TileFeatures, Tiling
from deco_core.models.detectors import Detector
from deco_core.models.features import Features
from deco_core.refmap import MapRegion, ReferenceMap, grid_affine, pixel_from_local
from deco_core.refpatch import PatchPlan

log = logging.getLogger(__name__)

# Features closer than this to the map's edge (or to nodata) see a cut texture.
_EDGE_MARGIN_PX = 4


@dataclass(frozen=True)
class ReferencePatch:
    """Reference features of one frame, in patch pixels, with the patch geometry."""

    features: Features
    local_from_pixel: np.ndarray
    """2x3 affine patch px -> local xy."""
    width_px: int
    height_px: int
    gsd: float
    yaw_deg: float
    from_cache: bool

    def local_xy(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, float).reshape(-1, 2)
        return uv @ self.local_from_pixel[:, :2].T + self.local_from_pixel[:, 2]


@dataclass
class Sheet:
    """The map rotated to one yaw bin at one GSD level, detected lazily tile by tile."""

    local_from_pixel: np.ndarray
    width: int
    height: int
    yaw: float


class ReferenceFeatureCache:
    def __init__(
        self,
        refmap: ReferenceMap,
        detector: Detector,
        yaw_bin_deg: float = 15.0,
        enabled: bool = True,
        tile_px: int = 512,
        overlap_px: int = 32,
        max_features: int = 2048,
        max_tiles: int = 256,
        database: MapDatabase | None = None,
        max_bytes: int = 1 << 40,
    ):
        """``database``: tiles detected before the flight, for exactly this map,
        detector and tiling (checked here: MapDatabaseError otherwise). Tiles detected
        in flight are kept up to ``max_tiles`` and ``max_bytes`` of features, the least
        recently used going first."""
        if not 0 < yaw_bin_deg <= 90:
            raise ValueError(f"yaw_bin_deg must be in (0, 90], got {yaw_bin_deg!r}")
        if not 0 <= 2 * overlap_px < tile_px:
            raise ValueError(f"overlap_px must be in [0, tile_px / 2), got {overlap_px!r} for tile_px={tile_px!r}")
        self.refmap = refmap
        self.detector = detector
        self.yaw_bin_deg = float(yaw_bin_deg)
        self.enabled = enabled
        self.tile_px = int(tile_px)
        self.overlap_px = int(overlap_px)
        self.max_features = int(max_features)
        self.max_tiles = int(max_tiles)
        self.max_bytes = int(max_bytes)
        self.cached_bytes = 0
        self._sheets: dict[tuple[int, int], Sheet] = {}
        self._tiles: OrderedDict[tuple[int, int, int, int], TileFeatures | None] = OrderedDict()
        self.tiles_detected = 0
        self.detect_seconds = 0.0
        self.database = database
        self.tiles_not_in_database = 0
        self._reported_missing: set[tuple[int, int]] = set()
        if database is not None:
            self._check_database(database)

    # -- keys and tiling -------------------------------------------------------

    def yaw_bin(self, yaw_deg: float) -> tuple[int, float]:
        index = int(round((yaw_deg % 360.0) / self.yaw_bin_deg)) % self.num_yaw_bins
        return index, index * self.yaw_bin_deg

    def gsd_level(self, gsd: float) -> tuple[int, float]:
        """GSD quantised to half-octaves of the map GSD (never finer than the map)."""
        base = self.refmap.gsd
        level = max(0, int(round(2.0 * np.log2(max(gsd, base) / base))))
        return level, self.level_gsd(level)

    def level_gsd(self, level: int) -> float:
        return self.refmap.gsd * 2.0 ** (level / 2.0)

    @property
    def num_yaw_bins(self) -> int:
        return int(round(360.0 / self.yaw_bin_deg))

    @property
    def tiling(self) -> Tiling:
        return Tiling(self.tile_px, self.overlap_px, self.max_features, self.yaw_bin_deg)

    @property
    def tile_step(self) -> int:
        """Tile cores are this many pixels apart (tiles overlap by overlap_px each side)."""
        return self.tile_px - 2 * self.overlap_px

    def tile_grid(self, sheet: Sheet) -> tuple[int, int]:
        """(rows, cols) of tiles that cut a sheet."""
        return (sheet.height - 1) // self.tile_step + 1, (sheet.width - 1) // self.tile_step + 1

    # -- public ----------------------------------------------------------------

    def patch(self, plan: PatchPlan, max_features: int | None = None) -> ReferencePatch:
        """The best ``max_features`` (default: the cache's) keypoints under the plan."""
        limit = self.max_features if max_features is None else int(max_features)
        if not self.enabled:
            return self._detect_patch(plan, limit)
        yaw_index, level, sheet, A, offset, width, height = self._layout(plan)
        gsd, yaw = self.level_gsd(level), sheet.yaw
        kps, scores, descs = [], [], []
        for tile in self._tiles_under(yaw_index, level, sheet, offset, width, height):
            kp = tile.keypoints_xy - offset.astype(np.float32)
            inside = (kp[:, 0] >= 0) & (kp[:, 1] >= 0) & (kp[:, 0] <= width - 1) & (kp[:, 1] <= height - 1)
            kps.append(kp[inside])
            scores.append(tile.scores[inside])
            descs.append(tile.descriptors[inside])
        if not kps:
            empty = Features(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros((0, 0), np.float32),
                             (width, height))
            return ReferencePatch(empty, A, width, height, gsd, yaw, True)
        kp, sc, de = np.concatenate(kps), np.concatenate(scores), np.concatenate(descs)
        keep = np.argsort(-sc, kind="stable")[:limit]
        # A database may store fp16 descriptors; matchers take float32.
        feats = Features(kp[keep], sc[keep], de[keep].astype(np.float32, copy=False), (width, height))
        return ReferencePatch(feats, A, width, height, gsd, yaw, True)

    def prefetch(self, plan: PatchPlan, max_tiles: int = 1) -> int:
        """Detect up to ``max_tiles`` tiles under ``plan`` that are neither cached nor
        in the database (a frame expected there will then find them); the number
        detected. Small steps keep a frame that arrives meanwhile from waiting long."""
        if not self.enabled:
            return 0
        (yaw_index, level), tiles = self.tiles_for(plan)
        sheet = self.sheet(yaw_index, level)
        done = 0
        for tr, tc in tiles:
            if done >= max_tiles:
                break
            key = (yaw_index, level, tr, tc)
            if key in self._tiles or (self.database is not None and self.database.covers(*key)):
                continue
            self._tile(yaw_index, level, sheet, tr, tc)
            done += 1
        return done

    def tiles_for(self, plan: PatchPlan) -> tuple[tuple[int, int], list[tuple[int, int]]]:
        """((yaw bin, level), [(row, col), ...]): the sheet and tiles a plan's patch reads."""
        yaw_index, level, sheet, _, offset, width, height = self._layout(plan)
        return (yaw_index, level), self._tile_indices(sheet, offset, width, height)

    def _layout(self, plan: PatchPlan):
        """(yaw bin, level, sheet, patch affine, patch offset in the sheet, width, height)."""
        yaw_index, yaw = self.yaw_bin(plan.yaw_deg)
        level, gsd = self.gsd_level(plan.gsd)
        sheet = self.sheet(yaw_index, level)
        width = max(16, int(np.ceil(plan.width_px * plan.gsd / gsd)))
        height = max(16, int(np.ceil(plan.height_px * plan.gsd / gsd)))
        A = grid_affine(plan.centre_xy, yaw, gsd, width, height)
        # Same yaw and GSD: patch px = sheet px - offset (sub-pixel).
        offset = pixel_from_local(sheet.local_from_pixel, A[:, 2])[0]
        return yaw_index, level, sheet, A, offset, width, height

    def resample(self, patch: ReferencePatch) -> MapRegion:
        """The map image under a patch (for visualisation)."""
        return self.refmap.resample_region(patch.local_from_pixel, patch.width_px, patch.height_px, patch.yaw_deg)

    # -- internals -------------------------------------------------------------

    def _detect_patch(self, plan: PatchPlan, limit: int) -> ReferencePatch:
        A = plan.local_from_pixel
        region = self.refmap.resample_region(A, plan.width_px, plan.height_px, plan.yaw_deg)
        feats = _detect_valid(self.detector, region)
        order = np.argsort(-feats.scores, kind="stable")[:limit]
        return ReferencePatch(feats.subset(order), A, plan.width_px, plan.height_px, plan.gsd, plan.yaw_deg, False)

    # -- sheets and tiles (deco map build detects through these too) -----------

    def sheet(self, yaw_index: int, level: int) -> Sheet:
        """The sheet of one (yaw bin, GSD level): the whole map rotated to the bin's yaw."""
        key = (yaw_index, level)
        if key not in self._sheets:
            yaw, gsd = yaw_index * self.yaw_bin_deg, self.level_gsd(level)
            x0, x1, y0, y1 = self.refmap.bounds_local
            psi = np.radians(yaw)
            right = np.array([np.cos(psi), -np.sin(psi)])
            up = np.array([np.sin(psi), np.cos(psi)])
            corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]])
            a, b = corners @ right, corners @ up
            width = int(np.ceil((a.max() - a.min()) / gsd)) + 1
            height = int(np.ceil((b.max() - b.min()) / gsd)) + 1
            centre = right * (a.max() + a.min()) / 2 + up * (b.max() + b.min()) / 2
            self._sheets[key] = Sheet(grid_affine(centre, yaw, gsd, width, height), width, height, yaw)
        return self._sheets[key]

    def _tile_indices(self, sheet: Sheet, offset: np.ndarray, width: int, height: int):
        step = self.tile_step
        rows, cols = self.tile_grid(sheet)
        c0 = max(0, int(np.floor(offset[0] / step)))
        r0 = max(0, int(np.floor(offset[1] / step)))
        c1 = min(int(np.floor((offset[0] + width) / step)), cols - 1)
        r1 = min(int(np.floor((offset[1] + height) / step)), rows - 1)
        return [(tr, tc) for tr in range(r0, r1 + 1) for tc in range(c0, c1 + 1)]

    def _tiles_under(self, yaw_index: int, level: int, sheet: Sheet, offset: np.ndarray, width: int, height: int):
        for tr, tc in self._tile_indices(sheet, offset, width, height):
            tile = self._tile(yaw_index, level, sheet, tr, tc)
            if tile is not None:
                yield tile

    def _tile(self, yaw_index: int, level: int, sheet: Sheet, tr: int, tc: int) -> TileFeatures | None:
        db = self.database
        if db is not None and db.covers(yaw_index, level, tr, tc):
            return db.tile(yaw_index, level, tr, tc)
        key = (yaw_index, level, tr, tc)
        if key in self._tiles:
            self._tiles.move_to_end(key)
            return self._tiles[key]
        if db is not None:
            self.tiles_not_in_database += 1
            if (yaw_index, level) not in self._reported_missing:
                self._reported_missing.add((yaw_index, level))
                log.warning("map feature database %s lacks tiles of yaw bin %.0f deg, %.2f m/px: detecting them "
                            "in flight", db.path, sheet.yaw, self.level_gsd(level))
        tile = self._tiles[key] = self.detect_tile(sheet, tr, tc)
        self.cached_bytes += _nbytes(tile)
        while len(self._tiles) > 1 and (len(self._tiles) > self.max_tiles or self.cached_bytes > self.max_bytes):
            self.cached_bytes -= _nbytes(self._tiles.popitem(last=False)[1])
        return tile

    def _check_database(self, db: MapDatabase) -> None:
        """The database's tiles must be the ones this cache would detect."""
        for field, value in asdict(self.tiling).items():
            # the per-patch cap picks from the stored tiles, it does not change them
            if field != "max_features" and getattr(db.tiling, field) != value:
                raise MapDatabaseError(f"map feature database {db.path} does not match: pipeline.{field} is "
                                       f"{getattr(db.tiling, field)!r} in the database, {value!r} here")
        for (yaw_index, level), stored in db.sheets.items():
            sheet = self.sheet(yaw_index, level)
            if (stored.width, stored.height) != (sheet.width, sheet.height) or not np.allclose(
                    stored.local_from_pixel, sheet.local_from_pixel, rtol=0.0, atol=1e-6):
                raise MapDatabaseError(f"map feature database {db.path}: sheet {stored.name} is {stored.width}x"
                                       f"{stored.height} px, {stored.local_from_pixel.tolist()}; this cache cuts it "
                                       f"{sheet.width}x{sheet.height} px, {sheet.local_from_pixel.tolist()}")

    def detect_tile(self, sheet: Sheet, tr: int, tc: int) -> TileFeatures | None:
        """Features of one tile, None where the tile holds no map pixel."""
        t0 = time.perf_counter()
        step = self.tile_step
        core_c, core_r = tc * step, tr * step
        oc, orow = core_c - self.overlap_px, core_r - self.overlap_px
        A = sheet.local_from_pixel.copy()
        A[:, 2] = sheet.local_from_pixel[:, :2] @ [oc, orow] + sheet.local_from_pixel[:, 2]
        region = self.refmap.resample_region(A, self.tile_px, self.tile_px, sheet.yaw)
        if region.valid.any():
            f = _detect_valid(self.detector, region)
            kp = f.keypoints_xy + np.array([oc, orow], np.float32)
            # Each keypoint belongs to the tile whose core holds it: no duplicates.
            own = (kp[:, 0] >= core_c) & (kp[:, 0] < core_c + step) & (kp[:, 1] >= core_r) & (kp[:, 1] < core_r + step)
            tile = TileFeatures(kp[own], f.scores[own], f.descriptors[own])
        else:
            tile = None
        self.tiles_detected += 1
        self.detect_seconds += time.perf_counter() - t0
        log.debug("reference tile (%d, %d) at yaw %.0f detected in %.2f s", tr, tc, sheet.yaw, time.perf_counter() - t0)
        return tile


def _detect_valid(detector: Detector, region: MapRegion) -> Features:
    feats = detector.detect(region.image)
    if len(feats) == 0:
        return feats
    inner = cv2.erode(region.valid.astype(np.uint8), np.ones((2 * _EDGE_MARGIN_PX + 1,) * 2, np.uint8)) > 0
    u = np.clip(np.round(feats.keypoints_xy[:, 0]).astype(int), 0, region.valid.shape[1] - 1)
    v = np.clip(np.round(feats.keypoints_xy[:, 1]).astype(int), 0, region.valid.shape[0] - 1)
    return feats.subset(np.flatnonzero(inner[v, u]))


def _nbytes(tile: TileFeatures | None) -> int:
    if tile is None:
        return 0
    return tile.keypoints_xy.nbytes + tile.scores.nbytes + tile.descriptors.nbytes
