"""Reference features: detected on the map once per (yaw bin, GSD level) and reused,
so that detecting on the map is not a per-frame cost.

For each key the map is seen as a "sheet" rotated to the bin's yaw at the level's
GSD, cut into overlapping tiles that are resampled and detected the first time a
frame's patch touches them; a patch is a rectangle of its sheet, and its features
are the cached tile features inside it. Consecutive frames of a flight share most
tiles, so only the leading edge is detected. With a map feature database
(deco_core.mapdb, built before the flight by ``deco map build``) the tiles are read
from it instead and a frame never detects: where the database lacks a tile of the
patch's own (yaw bin, level), the patch is cut from the nearest bin or level that holds
all of its tiles (at most ``max_substitute_yaw_deg`` from the plan's yaw and
``max_substitute_levels`` away), else from the one that holds most of them; only where
none of those is complete, and ``detect_missing`` says so, are the missing tiles of the
patch's own key detected, between frames (``prefetch``; the node's default leaves them
out: a 512 px detection beside the node's own grew its arena by 0.4-0.6 GB and made the
next frame wait). The uncached path (``cache_features: false``) resamples and
detects the exact patch every frame.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from deco_core.mapdb import MapDatabase, MapDatabaseError, TileFeatures, TileKeep, Tiling, dequantise_int8
from deco_core.models.detectors import Detector
from deco_core.models.features import Features
from deco_core.refmap import MapRegion, ReferenceMap, grid_affine, pixel_from_local
from deco_core.refpatch import PatchPlan

log = logging.getLogger(__name__)

# Features closer than this to the map's edge (or to nodata) see a cut texture.
_EDGE_MARGIN_PX = 4
MAX_SUBSTITUTE_YAW_DEG = 30.0
"""A database's bin this far from the plan's yaw still answers for a missing one (two
bins of the default 15 degrees; on the demo flight the default matcher still localized
frames 25 to 32 degrees from their bin: docs/performance.md, "Map database: missing
tiles, flight planning, int8, fewer yaw bins")."""
MAX_SUBSTITUTE_LEVELS = 2
"""... and a level this many half-octaves from the plan's (a factor 2 in GSD)."""


@dataclass(frozen=True)
class Substitute:
    """A patch the database answered from another yaw bin or level than the plan's own
    (``yaw_deg``, ``gsd``), which lacks some of its tiles."""

    yaw_deg: float
    gsd: float
    missing: int
    """Tiles of the plan's own key under the patch that nothing holds."""
    tiles: int
    """Tiles of the answering key under the patch ..."""
    tiles_answered: int
    """... and those the database (or the tiles detected between frames) holds."""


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
    substitute: Substitute | None = None
    """Set where the patch's own (yaw bin, level) was not complete in the database."""
    quarter_turns: int = 0
    """The camera image is matched against this patch turned this many quarter turns
    clockwise (deco_core.quarterturn): a sheet of a quarter-compass database answers a
    heading of ``yaw_deg`` plus that many times 90 degrees."""

    @property
    def heading_deg(self) -> float:
        """The camera heading this patch answers for (its sheet's yaw with the turns)."""
        return (self.yaw_deg + 90.0 * self.quarter_turns) % 360.0

    @property
    def substitute_note(self) -> str:
        """What answered instead of the plan's own key ("" when nothing was substituted)."""
        s = self.substitute
        if s is None:
            return ""
        used = f"{s.tiles_answered} of {s.tiles} tiles at yaw {self.yaw_deg:.0f} deg, {self.gsd:.2f} m/px"
        if (self.yaw_deg, self.gsd) == (s.yaw_deg, s.gsd):
            return used
        return f"{used} for yaw {s.yaw_deg:.0f} deg, {s.gsd:.2f} m/px"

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
        max_substitute_yaw_deg: float = MAX_SUBSTITUTE_YAW_DEG,
        max_substitute_levels: int = MAX_SUBSTITUTE_LEVELS,
        tile_keep: TileKeep = TileKeep(),
        detect_missing: bool = True,
        yaw_span_deg: float = 360.0,
    ):
        """``database``: tiles detected before the flight, for exactly this map,
        detector and tiling (checked here: MapDatabaseError otherwise); what a patch
        may be cut from where it lacks the patch's own key: ``max_substitute_*``.
        Tiles detected in flight are kept up to ``max_tiles`` and ``max_bytes`` of
        features, the least recently used going first. ``tile_keep``: the features a
        detected tile keeps (a database's own, where one is given). ``detect_missing``:
        with a database, ``prefetch`` detects the tiles no key within the substitute
        limits holds (false: those patches go without them). ``yaw_span_deg``: the
        sheets cover the whole compass (360) or a quarter of it (90: a heading outside
        [0, 90) reads a sheet of a bin there, the camera image turned by quarter turns
        onto it, deco_core.quarterturn)."""
        if not 0 < yaw_bin_deg <= 90:
            raise ValueError(f"yaw_bin_deg must be in (0, 90], got {yaw_bin_deg!r}")
        if yaw_span_deg not in (90.0, 360.0):
            raise ValueError(f"yaw_span_deg must be 90 or 360, got {yaw_span_deg!r}")
        if yaw_span_deg == 90.0 and abs(90.0 / yaw_bin_deg - round(90.0 / yaw_bin_deg)) > 1e-9:
            raise ValueError(f"yaw_bin_deg must divide 90 when yaw_span_deg is 90, got {yaw_bin_deg!r}")
        if not 0 <= 2 * overlap_px < tile_px:
            raise ValueError(f"overlap_px must be in [0, tile_px / 2), got {overlap_px!r} for tile_px={tile_px!r}")
        self.refmap = refmap
        self.detector = detector
        self.yaw_bin_deg = float(yaw_bin_deg)
        self.yaw_span_deg = float(yaw_span_deg)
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
        self.max_substitute_yaw_deg = float(max_substitute_yaw_deg)
        self.max_substitute_levels = int(max_substitute_levels)
        self.tiles_not_in_database = 0
        """Tiles of patches' own keys the database lacked (answered by a substitute, or not at all)."""
        self.patches_substituted = 0
        """Patches cut from another key than their own."""
        self.tiles_unanswered = 0
        """Tiles of the answering keys nothing held: those patches lack their features."""
        self._reported_missing: set[tuple[int, int]] = set()
        self.tile_keep = tile_keep
        self.detect_missing = bool(detect_missing)
        if database is not None:
            self._check_database(database)
            self.tile_keep = database.tile_keep

    # -- keys and tiling -------------------------------------------------------

    def yaw_bin(self, yaw_deg: float) -> tuple[int, float]:
        """(bin index, the bin's sheet yaw) a heading reads."""
        index = self._compass_bin(yaw_deg) % self.num_yaw_bins
        return index, index * self.yaw_bin_deg

    def quarter_turns(self, yaw_deg: float) -> int:
        """The quarter turns of the camera image onto the sheet ``yaw_bin`` gives a
        heading (0 with sheets all round the compass)."""
        return self._compass_bin(yaw_deg) // self.num_yaw_bins % 4

    def _compass_bin(self, yaw_deg: float) -> int:
        per_turn = int(round(360.0 / self.yaw_bin_deg))
        return int(round((yaw_deg % 360.0) / self.yaw_bin_deg)) % per_turn

    def gsd_level(self, gsd: float) -> tuple[int, float]:
        """GSD quantised to half-octaves of the map GSD (never finer than the map)."""
        base = self.refmap.gsd
        level = max(0, int(round(2.0 * np.log2(max(gsd, base) / base))))
        return level, self.level_gsd(level)

    def level_gsd(self, level: int) -> float:
        return self.refmap.gsd * 2.0 ** (level / 2.0)

    @property
    def num_yaw_bins(self) -> int:
        """Sheets a level has (over the yaw span)."""
        return int(round(self.yaw_span_deg / self.yaw_bin_deg))

    @property
    def tiling(self) -> Tiling:
        return Tiling(self.tile_px, self.overlap_px, self.max_features, self.yaw_bin_deg, self.yaw_span_deg)

    @property
    def tile_step(self) -> int:
        """Tile cores are this many pixels apart (tiles overlap by overlap_px each side)."""
        return self.tile_px - 2 * self.overlap_px

    def tile_grid(self, sheet: Sheet) -> tuple[int, int]:
        """(rows, cols) of tiles that cut a sheet."""
        return (sheet.height - 1) // self.tile_step + 1, (sheet.width - 1) // self.tile_step + 1

    # -- public ----------------------------------------------------------------

    def patch(self, plan: PatchPlan, max_features: int | None = None) -> ReferencePatch:
        """The best ``max_features`` (default: the cache's) keypoints under the plan;
        with a database, from the key ``answering`` picks, never detected here."""
        limit = self.max_features if max_features is None else int(max_features)
        if not self.enabled:
            return self._detect_patch(plan, limit)
        key, substitute = self.answering(plan) if self.database is not None else (None, None)
        if substitute is not None:
            self._count_missing(plan, key, substitute)
        yaw_index, level, sheet, A, offset, width, height = self._layout(plan, key)
        gsd, yaw = self.level_gsd(level), sheet.yaw
        indices = self._tile_indices(sheet, offset, width, height)
        if self.database is None:
            tiles = [self._tile(yaw_index, level, sheet, tr, tc) for tr, tc in indices]
        else:
            tiles = [self._held(yaw_index, level, tr, tc) for tr, tc in indices
                     if self._holds(yaw_index, level, tr, tc)]
        kps, scores, descs, scales = [], [], [], []
        for tile in tiles:
            if tile is None:
                continue
            kp = tile.keypoints_xy - offset.astype(np.float32)
            inside = (kp[:, 0] >= 0) & (kp[:, 1] >= 0) & (kp[:, 0] <= width - 1) & (kp[:, 1] <= height - 1)
            kps.append(kp[inside])
            scores.append(tile.scores[inside])
            descs.append(tile.descriptors[inside])
            scales.append(None if tile.descriptor_scales is None else tile.descriptor_scales[inside])
        if not kps:
            empty = Features(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros((0, 0), np.float32),
                             (width, height))
            return ReferencePatch(empty, A, width, height, gsd, yaw, True, substitute,
                                  self.quarter_turns(plan.yaw_deg))
        kp, sc = np.concatenate(kps), np.concatenate(scores)
        keep = np.argsort(-sc, kind="stable")[:limit]
        # matchers take float32: a database's fp16 or int8 rows are converted once kept
        if any(s is not None for s in scales):
            if all(s is not None for s in scales):
                de = dequantise_int8(np.concatenate(descs)[keep], np.concatenate(scales)[keep])
            else:  # int8 tiles beside tiles detected in flight
                de = np.concatenate([d if s is None else dequantise_int8(d, s) for d, s in zip(descs, scales)])[keep]
        else:
            de = np.concatenate(descs)[keep].astype(np.float32, copy=False)
        feats = Features(kp[keep], sc[keep], de, (width, height))
        return ReferencePatch(feats, A, width, height, gsd, yaw, True, substitute, self.quarter_turns(plan.yaw_deg))

    def answering(self, plan: PatchPlan) -> tuple[tuple[int, int], Substitute | None]:
        """The (yaw bin, level) a database patch of ``plan`` is cut from: its own when
        the database (with the tiles detected between frames) holds all its tiles, else
        the nearest key within the substitute limits that does, else the one of those
        holding the largest share of its tiles (its own first). Nearest: in yaw bins
        from the plan's yaw (wrapping at 360) plus half-octave levels from its GSD; in a
        quarter-compass database a sheet answers at the plan's own quarter turns (the
        camera image is detected turned by those before its patch is known)."""
        own = (self.yaw_bin(plan.yaw_deg)[0], self.gsd_level(plan.gsd)[0])
        turned = 90.0 * self.quarter_turns(plan.yaw_deg)
        own_held, own_total = self._coverage(plan, own)
        if own_held == own_total:
            return own, None
        plan_level = 2.0 * np.log2(max(plan.gsd, self.refmap.gsd) / self.refmap.gsd)
        candidates = []
        for key in set(self.database.sheets) - {own}:
            yaw_off = abs((key[0] * self.yaw_bin_deg + turned - plan.yaw_deg + 180.0) % 360.0 - 180.0)
            if yaw_off <= self.max_substitute_yaw_deg and abs(key[1] - own[1]) <= self.max_substitute_levels:
                candidates.append((yaw_off / self.yaw_bin_deg + abs(key[1] - plan_level), key))
        best, (held, total) = own, (own_held, own_total)
        for _, key in sorted(candidates):
            key_held, key_total = self._coverage(plan, key)
            if key_total and (key_held == key_total or key_held * total > held * key_total):
                best, held, total = key, key_held, key_total
            if held == total:
                break
        return best, Substitute(self.sheet(*own).yaw, self.level_gsd(own[1]), own_total - own_held, total, held)

    def prefetch(self, plan: PatchPlan, max_tiles: int = 1) -> int:
        """Detect up to ``max_tiles`` tiles under ``plan`` that are neither cached nor
        in the database (a frame expected there will then find them); the number
        detected. With a database, only where no key within the substitute limits
        holds the whole patch (a frame would get a partial one), and only with
        ``detect_missing``. Small steps keep a frame that arrives meanwhile from
        waiting long."""
        if not self.enabled:
            return 0
        if self.database is not None and (not self.detect_missing or self._substitute_complete(plan)):
            return 0
        (yaw_index, level), tiles = self.tiles_for(plan)
        sheet = self.sheet(yaw_index, level)
        done = 0
        for tr, tc in tiles:
            if done >= max_tiles:
                break
            if self._holds(yaw_index, level, tr, tc):
                continue
            self._tile(yaw_index, level, sheet, tr, tc)
            done += 1
        return done

    def tiles_for(self, plan: PatchPlan) -> tuple[tuple[int, int], list[tuple[int, int]]]:
        """((yaw bin, level), [(row, col), ...]): the sheet and tiles a plan's patch reads."""
        yaw_index, level, sheet, _, offset, width, height = self._layout(plan)
        return (yaw_index, level), self._tile_indices(sheet, offset, width, height)

    def _layout(self, plan: PatchPlan, key: tuple[int, int] | None = None):
        """(yaw bin, level, sheet, patch affine, patch offset in the sheet, width, height)
        of the plan's patch cut from its own key, or from ``key``: the same ground at
        that key's yaw and GSD."""
        if key is None:
            yaw_index, level = self.yaw_bin(plan.yaw_deg)[0], self.gsd_level(plan.gsd)[0]
        else:
            yaw_index, level = key
        sheet = self.sheet(yaw_index, level)
        yaw, gsd = sheet.yaw, self.level_gsd(level)
        # the plan's rectangle lies along its heading: across the sheet's yaw after an odd turn
        plan_w, plan_h = ((plan.height_px, plan.width_px) if self.quarter_turns(plan.yaw_deg) % 2
                          else (plan.width_px, plan.height_px))
        width = max(16, int(np.ceil(plan_w * plan.gsd / gsd)))
        height = max(16, int(np.ceil(plan_h * plan.gsd / gsd)))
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

    def _holds(self, yaw_index: int, level: int, tr: int, tc: int) -> bool:
        """The database or the tiles detected in flight hold this tile."""
        db = self.database
        return (yaw_index, level, tr, tc) in self._tiles or (db is not None and db.covers(yaw_index, level, tr, tc))

    def _held(self, yaw_index: int, level: int, tr: int, tc: int) -> TileFeatures | None:
        db = self.database
        if db is not None and db.covers(yaw_index, level, tr, tc):
            return db.tile(yaw_index, level, tr, tc)
        key = (yaw_index, level, tr, tc)
        self._tiles.move_to_end(key)
        return self._tiles[key]

    def _coverage(self, plan: PatchPlan, key: tuple[int, int]) -> tuple[int, int]:
        """(tiles held, tiles) of the plan's patch cut from ``key``."""
        _, _, sheet, _, offset, width, height = self._layout(plan, key)
        indices = self._tile_indices(sheet, offset, width, height)
        return sum(self._holds(*key, tr, tc) for tr, tc in indices), len(indices)

    def _substitute_complete(self, plan: PatchPlan) -> bool:
        substitute = self.answering(plan)[1]
        return substitute is None or substitute.tiles_answered == substitute.tiles

    def _count_missing(self, plan: PatchPlan, used: tuple[int, int], substitute: Substitute) -> None:
        """Count a patch whose own key lacks tiles, and say so once per key."""
        own = (self.yaw_bin(plan.yaw_deg)[0], self.gsd_level(plan.gsd)[0])
        s = substitute
        self.tiles_not_in_database += s.missing
        self.tiles_unanswered += s.tiles - s.tiles_answered
        self.patches_substituted += used != own
        if own in self._reported_missing:
            return
        self._reported_missing.add(own)
        if used == own:
            then = "they are detected between frames" if self.detect_missing else "map.detect_missing_tiles is off"
            how = (f"{s.missing} of the patch's {s.tiles} tiles are left out (no bin or level within "
                   f"{self.max_substitute_yaw_deg:.0f} deg and {self.max_substitute_levels} levels holds them all; "
                   f"{then})")
        else:
            how = (f"answered from yaw bin {self.sheet(*used).yaw:.0f} deg at {self.level_gsd(used[1]):.2f} m/px, the "
                   f"nearest it holds ({s.tiles_answered} of {s.tiles} tiles)")
        log.warning("map feature database %s lacks tiles of yaw bin %.0f deg at %.2f m/px: %s", self.database.path,
                    s.yaw_deg, s.gsd, how)

    def _tile(self, yaw_index: int, level: int, sheet: Sheet, tr: int, tc: int) -> TileFeatures | None:
        """A tile from the database or the in-flight cache, else detected now (and cached)."""
        key = (yaw_index, level, tr, tc)
        if self._holds(*key):
            return self._held(*key)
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
            tile = self.tile_keep.apply(TileFeatures(kp[own], f.scores[own], f.descriptors[own]), (core_c, core_r),
                                        step)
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
