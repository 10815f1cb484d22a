"""Pre-flight map preparation: the map feature database (deco_core.mapdb) that
``deco map build`` writes.

For every (yaw bin, GSD level) a flight in the given altitude and pitch ranges needs,
the reference cache's sheet is cut into its tiles and every tile is detected with the
configured detector, exactly as the cache does in flight; the database then replaces
in-flight detection. Levels follow from the ranges through the localizer's own patch
planning (refpatch.plan_patch), plus one level of margin on each side.

Descriptors are stored as float16 when the configured matcher gives the same matches
from fp16-rounded reference descriptors as from float32 ones on real tiles of this
map (at least PARITY_AGREEMENT's share of them the same pairs; the counts are recorded in the
manifest), else as float32. As int8 (``BuildRequest.descriptors``; the default,
DEFAULT_DESCRIPTORS), they are stored as int8 with a scale per descriptor
(deco_core.mapdb.quantise_int8) where the same check holds for int8-rounded ones, else
as float16. A tile keeps ``BuildRequest.tile_keep``'s features (deco_core.mapdb.TileKeep:
by default DEFAULT_TILE_KEEP, the best of each cell of the core first; or the best by
score, or all).

Resumable and atomic: each finished sheet is kept in ``MAPDIR.partial/sheets/`` (built
in a ``.tmp`` folder and renamed, its ``sheet.json`` the done marker), a rerun skips
finished sheets, and MAPDIR appears only when the finished folder is renamed to it.

Distributed (``BuildRequest.cluster``): the tiles are detected by Dask workers
(deco_tools.distributed), a task per ``tiles_per_task`` tiles of one sheet, and come
back to this process, which alone writes each sheet once all its tiles are in, laid
out in tile order; the same inputs give the same bytes whatever the number of workers
and the order tasks finish in. The database therefore holds no time: the build's
timings are in its BuildReport (``--json``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pyproj import Transformer

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.config import LocalizerConfig
from deco_core.assembly import configured_detector, session_config
from deco_core.mapdb import (FORMAT, FORMAT_VERSION, FORMAT_VERSION_INT8, MANIFEST, NO_MAP, NOT_BUILT, SCALES,
                             MapIdentity, TileFeatures, TileKeep, database_lock, dequantise_int8, detector_identity, map_identity,
                             quantise_int8, sheet_name)
from deco_core.models import pipelines
from deco_core.models.features import Features
from deco_core.models.matchers import Matcher, create_matcher
from deco_core.refcache import ReferenceFeatureCache, Sheet
from deco_core.refmap import ReferenceMap, pixel_from_local
from deco_core.refpatch import PatchConfig, plan_patch
from deco_tools.distributed import ClusterSpec, dask_client, fan_out, on_worker, run_one, worker_config

log = logging.getLogger(__name__)

BUILD_STATE = "build.json"
# fp16 rounding (~5e-4 relative) moves match confidences by ~1e-3: a match at the
# threshold or a near tie can flip (measured: 1 of 969 on the demo map, 0 of ~3500
# elsewhere), which PnP RANSAC over hundreds of inliers does not feel. int8 moves them by
# ~1e-2, 20 times more: on four flight maps it lost 0, 2, 2 and 1 of 556, 539, 622 and 347
# matches (99.4-100 %) and benched as accurately as fp16 (docs/performance.md); a storage
# that breaks matching changes most of them.
PARITY_AGREEMENT = {"float16": 0.995, "int8": 0.99}
SHEET_DONE = "sheet.json"
TILES_PER_TASK = 2
"""Tiles a task detects: a 512-pixel ALIKED tile takes about 0.5 s, the scheduler's
round trip a few milliseconds (docs/performance.md, "Distributed map build")."""
DEFAULT_DESCRIPTORS = "int8"
DEFAULT_TILE_KEEP = TileKeep(1024, "spread")
"""The default storage: the best 1024 features of a tile spread over its core, int8
(0.88 GB per km2 at 0.2 m/px over the default envelope, against 4.13 for every feature
in fp16): T@1 and T@3 as good or better on the random-heading, demo, 5 Hz and 180
cross-domain frames pooled, a patch 3 times cheaper to cut; X1's 60 frames alone lose
2 within 1 m (docs/performance.md, "2026-12-24 (afternoon)"). ``TileKeep()`` and
float16: every feature, as before."""


class MapBuildError(ValueError):
    """A build that cannot start: bad ranges, an output that is in the way, a foreign partial build."""


@dataclass(frozen=True)
class FlightEnvelope:
    """The flights the database serves: they decide which GSD levels are needed."""

    altitude_m: tuple[float, float] = (80.0, 300.0)
    """Camera height above the ground, metres."""
    pitch_deg: tuple[float, float] = (20.0, 90.0)
    """Camera depression below the horizon (90 = nadir)."""
    image_size: tuple[int, int] = (640, 480)
    fx: float = 0.0
    """Focal length in pixels; 0: the image width."""
    prior_sigma_m: float = 10.0
    """Position prior uncertainty (it grows the patch, which can coarsen its GSD)."""

    def __post_init__(self) -> None:
        lo, hi = self.altitude_m
        if not (np.isfinite(lo) and np.isfinite(hi) and 5.0 <= lo <= hi <= 20000.0):
            raise MapBuildError(f"altitude range must satisfy 5 <= MIN <= MAX <= 20000 m, got {lo!r} {hi!r}")
        lo, hi = self.pitch_deg
        if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi <= 90.0):
            raise MapBuildError(f"pitch range must satisfy 0 <= MIN <= MAX <= 90 degrees, got {lo!r} {hi!r}")
        if min(self.image_size) < 16 or not 0.0 <= self.fx <= 1e5 or not 0.0 < self.prior_sigma_m <= 1e4:
            raise MapBuildError(f"camera {self.image_size[0]}x{self.image_size[1]} px, fx {self.fx!r} and prior sigma "
                                f"{self.prior_sigma_m!r} m must be positive (images of 16 px or more)")

    @property
    def intrinsics(self) -> Intrinsics:
        w, h = self.image_size
        f = self.fx or float(w)
        return Intrinsics(f, f, (w - 1) / 2.0, (h - 1) / 2.0, w, h)


@dataclass(frozen=True)
class FlightPlan:
    """Planned camera poses (local ENU centre, attitude, intrinsics) and how far the
    flight's priors may stray from them: the database holds what their patches need."""

    poses: tuple[tuple[np.ndarray, Attitude, Intrinsics], ...]
    prior_sigma_m: float = 10.0
    """The sigma the priors claim (it sizes the patch), and that of their position error."""
    prior_yaw_sigma_deg: float = 5.0
    """The sigma of the attitude prior's yaw error."""
    offset_m: float | None = None
    """Patches are planned from priors up to this far from each pose; None:
    PLAN_SIGMAS x prior_sigma_m."""
    yaw_margin_deg: float | None = None
    """... and with the yaw off by up to this much either way; None: PLAN_SIGMAS x
    prior_yaw_sigma_deg."""

    def __post_init__(self) -> None:
        if not self.poses:
            raise MapBuildError("the flight plan has no pose")
        # the margins follow from the priors' errors unless given
        if self.offset_m is None:
            object.__setattr__(self, "offset_m", PLAN_SIGMAS * self.prior_sigma_m)
        if self.yaw_margin_deg is None:
            object.__setattr__(self, "yaw_margin_deg", PLAN_SIGMAS * self.prior_yaw_sigma_deg)
        if not (0 < self.prior_sigma_m <= 1e4 and 0 <= self.prior_yaw_sigma_deg <= 60 and 0 <= self.offset_m <= 1e4
                and 0 <= self.yaw_margin_deg <= 180):
            raise MapBuildError(f"flight margins out of range: sigma {self.prior_sigma_m!r} m, yaw sigma "
                                f"{self.prior_yaw_sigma_deg!r} deg, offset {self.offset_m!r} m, yaw "
                                f"{self.yaw_margin_deg!r} deg")

    @classmethod
    def from_scene(cls, scene, prior_sigma_m: float = 10.0, prior_yaw_sigma_deg: float = 5.0,
                   offset_m: float | None = None, yaw_margin_deg: float | None = None) -> "FlightPlan":
        """The poses of a dataset folder's frames (deco_tools.dataset.Scene) as the plan."""
        return cls(tuple((r.position_enu, r.attitude, r.intrinsics) for r in scene.frames), prior_sigma_m,
                   prior_yaw_sigma_deg, offset_m, yaw_margin_deg)

    def digest(self) -> list:
        return [[round(float(v), 3) for v in (*p, a.yaw, a.pitch, a.roll, i.fx, i.width, i.height)]
                for p, a, i in self.poses] + [[self.prior_sigma_m, self.offset_m, self.yaw_margin_deg]]

    def prior_offsets(self) -> np.ndarray:
        """(n, 2) horizontal offsets of the priors planned around each pose: the centre,
        and rings at half and all of ``offset_m`` (dense enough that a tile boundary
        between two samples is rare next to a tile's 90 m or more)."""
        rings = [np.zeros((1, 2))]
        for radius, directions in ((self.offset_m / 2.0, 8), (self.offset_m, 16)):
            if radius > 0:
                a = np.radians(np.arange(directions) * 360.0 / directions)
                rings.append(radius * np.column_stack([np.cos(a), np.sin(a)]))
        return np.concatenate(rings)

    def yaw_offsets(self, yaw_bin_deg: float) -> np.ndarray:
        """Yaw errors planned for each pose: -yaw_margin_deg to +yaw_margin_deg at most
        half a bin apart, so every bin the range reaches is planned."""
        steps = int(np.ceil(self.yaw_margin_deg / (yaw_bin_deg / 2.0)))
        return np.linspace(-self.yaw_margin_deg, self.yaw_margin_deg, 2 * steps + 1)


PLAN_SIGMAS = 3.0
"""A flight's tiles cover the priors within this many sigmas of its poses (position and yaw)."""


def flight_tiles(cache: ReferenceFeatureCache, flight: FlightPlan, patch: PatchConfig,
                 tracked_sigmas_m: tuple[float, ...] = ()) -> dict[tuple[int, int], set]:
    """(yaw bin, level) -> {(row, col)}: every tile a patch planned along the flight reads:
    those of its priors (prior_sigma_m, the offsets and yaw errors around each pose) and,
    at each pose and yaw error, those of tracked frames, whose patches are planned with
    the prediction's smaller sigmas (``tracked_sigmas_m``), so smaller and at finer levels."""
    out: dict[tuple[int, int], set] = {}
    offsets = flight.prior_offsets()
    plans = [(offset, flight.prior_sigma_m) for offset in offsets] + [(offsets[0], s) for s in tracked_sigmas_m]
    for position, attitude, intrinsics in flight.poses:
        for dyaw in flight.yaw_offsets(cache.yaw_bin_deg):
            att = Attitude(attitude.yaw + float(dyaw), attitude.pitch, attitude.roll)
            R = camera_to_world(att)
            for offset, sigma in plans:
                centre = np.asarray(position, float) + np.array([offset[0], offset[1], 0.0])
                if not cache.refmap.contains(centre[:2])[0]:
                    continue
                try:
                    plan = plan_patch(centre, sigma, R, att.yaw, intrinsics,
                                      cache.refmap.ground_height(centre[:2]), cache.refmap.gsd, patch)
                except ValueError:
                    continue
                key, tiles = cache.tiles_for(plan)
                out.setdefault(key, set()).update(tiles)
    return out


def tracked_sigmas(config: LocalizerConfig) -> tuple[float, ...]:
    """The prediction sigmas a tracked frame's patch is planned with, from a fresh fix's
    to the largest tracked (tracking.max_sigma_m); none without tracking."""
    t = config.tracking
    return (TRACKED_SIGMA_MIN_M, t.max_sigma_m) if t.enabled and t.guided else ()


TRACKED_SIGMA_MIN_M = 0.3
"""About the sigma of a fix (covariance floor included) carried one frame at 5 Hz."""


@dataclass(frozen=True)
class BuildRequest:
    ortho: Path
    dsm: Path
    out: Path
    config: LocalizerConfig = LocalizerConfig()
    origin: tuple[float, float, float] | None = None
    """Local frame origin (E0, N0, h0) the localizer will use; None: ReferenceMap's default."""
    envelope: FlightEnvelope = FlightEnvelope()
    levels: tuple[int, ...] = ()
    """Explicit GSD levels instead of the envelope's."""
    yaw_bins: tuple[int, ...] = ()
    """Yaw bin indices to build; empty: all."""
    bounds: tuple[float, float, float, float] | None = None
    """(west, south, east, north) in the orthophoto's CRS: only tiles that cut it are
    detected (the area the flights' reference patches cover); a frame's patch outside
    gets the tiles held (deco_core.refcache), the others are detected between frames."""
    force: bool = False
    """Replace an existing database and discard a partial build of another map or pipeline."""
    progress: bool = True
    flight: FlightPlan | None = None
    """Only the tiles the patches along this flight read (of priors within its margins);
    it then decides the levels and yaw bins too, unless they are given."""
    cluster: ClusterSpec | None = None
    """Detect on this Dask cluster (deco_tools.distributed); None: here, in this process."""
    tiles_per_task: int = TILES_PER_TASK
    descriptors: str = DEFAULT_DESCRIPTORS
    """float16: fp16 where its parity holds, else float32; int8: int8 where its parity
    holds, else as float16 (DESCRIPTOR_STORAGE)."""
    tile_keep: TileKeep = DEFAULT_TILE_KEEP
    """The features each tile keeps (TileKeep(): all)."""

    def __post_init__(self) -> None:
        if not 1 <= self.tiles_per_task <= 10000:
            raise MapBuildError(f"tiles per task must be in [1, 10000], got {self.tiles_per_task!r}")
        if self.descriptors not in DESCRIPTOR_STORAGE:
            raise MapBuildError(f"descriptors must be one of {', '.join(DESCRIPTOR_STORAGE)}, got "
                                f"{self.descriptors!r}")


@dataclass(frozen=True)
class TileSource:
    """What detects a map's tiles in any process (this one, or a worker's): the
    rasters, the local frame origin and the configuration."""

    ortho: Path
    dsm: Path
    config: LocalizerConfig
    origin: tuple[float, float, float] | None
    tile_keep: TileKeep = TileKeep()

    def open_map(self) -> ReferenceMap:
        m = self.config.map
        return ReferenceMap(self.ortho, self.dsm, m.memory_budget_mb, m.crs_override or None, m.geoid_height_m,
                            origin=self.origin)

    def cache(self, refmap: ReferenceMap, detector) -> ReferenceFeatureCache:
        r = self.config.reference
        return ReferenceFeatureCache(refmap, detector, r.yaw_bin_deg, tile_keep=self.tile_keep,
                                     yaw_span_deg=r.yaw_span_deg)

    def worker_cache(self) -> ReferenceFeatureCache:
        """A worker's cache: the map opened and the detector loaded there, single-threaded."""
        return self.cache(self.open_map(), configured_detector(worker_config(self.config)))


@dataclass(frozen=True)
class TileBatch:
    """What one task detected: tiles of one sheet, their features (None: no map pixel)."""

    key: tuple[int, int]
    tiles: tuple[tuple[int, int], ...]
    features: tuple[TileFeatures | None, ...]
    seconds: float


DESCRIPTOR_STORAGE = ("float16", "int8")
"""What a build may store descriptors as (float32 where the parity of either fails)."""


@dataclass(frozen=True)
class DescriptorParity:
    """Reference descriptors rounded to ``dtype`` vs float32, matched by the configured matcher."""

    dtype: str
    matcher: str
    pairs: int
    matches_fp32: int
    matches_rounded: int
    common: int
    max_score_change: float
    """Largest confidence change of a match found both ways."""
    holds: bool
    """At least PARITY_AGREEMENT[dtype] of the matches are the same pairs both ways."""


@dataclass(frozen=True)
class BuildReport:
    path: Path
    levels: tuple[int, ...]
    yaw_bins: tuple[int, ...]
    sheets: int
    sheets_resumed: int
    tiles: int
    tiles_detected: int
    features: int
    bytes: int
    seconds: float
    """Wall time of this run."""
    work_seconds: float
    """Parity check and sheet detection, summed over the runs that built the database."""
    descriptor_dtype: str
    parity: DescriptorParity
    """The check that decided the dtype (fp16's where float32 is stored)."""
    workers: int = 0
    """Dask workers this run detected on (0: in this process)."""
    tasks: int = 0
    """Tasks this run ran (the parity check's included)."""
    task_seconds: float = 0.0
    """What those tasks took, summed as each measured itself (no scheduling, no transfer)."""

    def to_json(self) -> dict:
        out = asdict(self)
        out["path"] = str(self.path)
        return out


def needed_levels(cache: ReferenceFeatureCache, envelope: FlightEnvelope, patch: PatchConfig) -> tuple[int, ...]:
    """The cache's GSD levels of patches planned over the envelope, one level of margin each side."""
    levels = set()
    for altitude in np.linspace(*envelope.altitude_m, 8):
        for pitch in np.linspace(*envelope.pitch_deg, 10):
            R = camera_to_world(Attitude(0.0, float(pitch), 0.0))
            plan = plan_patch(np.array([0.0, 0.0, altitude]), envelope.prior_sigma_m, R, 0.0, envelope.intrinsics,
                              0.0, cache.refmap.gsd, patch)
            levels.add(cache.gsd_level(plan.gsd)[0])
    return tuple(range(max(0, min(levels) - 1), max(levels) + 2))


def build_database(request: BuildRequest) -> BuildReport:
    """Write the database ``request.out`` (resuming a partial build of the same map and pipeline)."""
    t0 = time.perf_counter()
    cfg = request.config
    source = TileSource(request.ortho, request.dsm, cfg, request.origin, request.tile_keep)
    refmap = source.open_map()
    _check_output(request.out, request.force)
    # with a cluster, the workers detect: this process only cuts the sheets into tiles
    cache = source.cache(refmap, configured_detector(cfg) if request.cluster is None
                         else _DetectorElsewhere(cfg.models.detector_name))
    along = flight_tiles(cache, request.flight, cfg.patch, tracked_sigmas(cfg)) if request.flight else None
    if along is not None:
        levels = request.levels or tuple(sorted({lv for _, lv in along}))
        yaw_bins = request.yaw_bins or tuple(sorted({y for y, _ in along}))
    else:
        levels = request.levels or needed_levels(cache, request.envelope, cfg.patch)
        yaw_bins = request.yaw_bins or tuple(range(cache.num_yaw_bins))
    bad = [y for y in yaw_bins if not 0 <= y < cache.num_yaw_bins] + [lv for lv in levels if not 0 <= lv <= 40]
    if bad:
        raise MapBuildError(f"yaw bins must be in [0, {cache.num_yaw_bins - 1}] and levels in [0, 40], got {bad}")
    keys = [(y, lv) for lv in sorted(set(levels)) for y in sorted(set(yaw_bins))
            if along is None or (y, lv) in along]
    if not keys:
        raise MapBuildError("nothing to build: no patch planned along the flight cuts the map" if along is not None
                            else "nothing to build: no level or yaw bin selected")
    bounds_local = _bounds_local(refmap, request.bounds) if request.bounds else None
    identity = {"map": _map_json(map_identity(refmap), refmap),
                "pipeline": {**asdict(detector_identity(cfg.models, cfg.covis.num_candidates)), **asdict(cache.tiling)},
                "keys": [list(k) for k in keys], "bounds": list(request.bounds) if request.bounds else None,
                "flight": request.flight.digest() if request.flight else None}
    # only where not the default: a partial build of the default storage from before still resumes
    if request.descriptors != "float16":
        identity["descriptor_storage"] = request.descriptors
    if request.tile_keep != TileKeep():
        identity["tile_features"] = asdict(request.tile_keep)

    partial = request.out.with_name(request.out.name + ".partial")
    state = _open_partial(partial, identity, request.force)
    done = {k for k in keys if (partial / "sheets" / sheet_name(*k) / SHEET_DONE).is_file()}
    todo = [k for k in keys if k not in done]
    plans = {k: _tiles_to_detect(cache, cache.sheet(*k), bounds_local, along and along[k]) for k in todo}
    tasks = [(k, tuple(batch)) for k in todo
             for batch in _batches([(int(r), int(c)) for r, c in np.argwhere(plans[k])], request.tiles_per_task)]
    run = _Run()
    # no descriptor check yet, or one from before int8 (without its dtype)
    needs_parity = "dtype" not in state.get("descriptors", {}).get("parity", {})
    distributed = request.cluster is not None and (tasks or needs_parity)
    with dask_client(request.cluster) if distributed else nullcontext() as client:
        run.workers = len(client.scheduler_info()["workers"]) if client is not None else 0
        if needs_parity:
            state["descriptors"], state["parity_seconds"] = _check_parity(client, source, cache, keys[0], run,
                                                                          request.descriptors)
            _write_json(partial / BUILD_STATE, state)
        dtype = np.dtype(state["descriptors"]["dtype"])
        # int8 is quantised here, when the sheet is written: the tiles come as float32
        carried = "float32" if dtype == np.int8 else dtype.name
        if client is None:
            detect, args = (lambda *task: detect_batch(cache, *task)), [(*t, carried) for t in tasks]
        else:
            detect, args = _detect_on_worker, [(source, *t, carried) for t in tasks]
        received: dict[tuple[int, int], dict] = {k: {} for k in todo}
        seconds = {k: 0.0 for k in todo}
        for key in todo:
            if not plans[key].any():
                _write_sheet(cache, key, plans[key], {}, dtype, partial, state, 0.0)
        for _, batch in fan_out(client, detect, args, [len(t[1]) for t in tasks], "map features", "tile",
                                request.progress):
            run.add(batch.seconds, len(batch.tiles))
            key = batch.key
            received[key].update(zip(batch.tiles, batch.features))
            seconds[key] += batch.seconds
            if len(received[key]) == int(plans[key].sum()):
                _write_sheet(cache, key, plans[key], received.pop(key), dtype, partial, state, seconds[key])
    entries = [json.loads((partial / "sheets" / sheet_name(*k) / SHEET_DONE).read_text()) for k in keys]
    work_seconds = state.get("parity_seconds", 0.0) + sum(state.get("sheet_seconds", {}).get(e["name"], 0.0) for e in entries)
    size = _finish(partial, request.out, identity, state, entries)
    return BuildReport(request.out, tuple(sorted(set(levels))), tuple(sorted(set(yaw_bins))), len(keys), len(done),
                       sum(e["tile_rows"] * e["tile_cols"] for e in entries), run.tiles,
                       sum(e["features"] for e in entries), size, time.perf_counter() - t0, work_seconds,
                       dtype.name, DescriptorParity(**state["descriptors"]["parity"]), run.workers, run.tasks,
                       run.task_seconds)


class _DetectorElsewhere:
    """The detector of a cache that only cuts sheets into tiles: workers detect them."""

    def __init__(self, name: str):
        self.name = name

    def detect(self, image):
        raise RuntimeError("this process does not detect: the build's workers do")


class _Run:
    """What this run's tasks did."""

    def __init__(self):
        self.workers = self.tasks = self.tiles = 0
        self.task_seconds = 0.0

    def add(self, seconds: float, tiles: int = 0) -> None:
        self.tasks += 1
        self.tiles += tiles
        self.task_seconds += seconds


def _batches(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def _check_parity(client, source: TileSource, cache: ReferenceFeatureCache, key: tuple[int, int],
                  run: _Run, storage: str) -> tuple[dict, float]:
    """The descriptor dtype and the parity that decided it (on a worker with a cluster);
    the seconds it took. ``storage`` int8 checks int8 first, then fp16 (the same tiles)."""
    t0 = time.perf_counter()
    dtypes = ("int8", "float16") if storage == "int8" else ("float16",)
    if client is None:
        cfg = source.config
        matcher = create_matcher(cfg.models.matcher_name, cfg.models.match_threshold, session_config(cfg))
        checks = descriptor_parity(cache, matcher, key, cfg.covis.top_k, dtypes)
    else:
        checks = run_one(client, _parity_on_worker, source, key, dtypes)
    seconds = round(time.perf_counter() - t0, 2)
    run.add(seconds)
    for parity in checks:
        log.info("%s descriptor parity: %s", parity.dtype, parity)
    decided = next((p for p in checks if p.holds), checks[-1])
    out = {"dtype": decided.dtype if decided.holds else "float32", "parity": asdict(decided)}
    rejected = checks[:checks.index(decided)]
    if rejected:
        out["rejected"] = [asdict(p) for p in rejected]
        for p in rejected:
            # a larger database than asked for: say so where the user looks, not only in the manifest
            log.warning("%s descriptors failed the matching parity check (%d of %d matches unchanged, %.1f %% "
                        "asked): the database stores %s", p.dtype, p.common, max(p.matches_fp32, p.matches_rounded),
                        100 * PARITY_AGREEMENT[p.dtype], out["dtype"])
    return out, seconds


def detect_batch(cache: ReferenceFeatureCache, key: tuple[int, int], tiles: tuple[tuple[int, int], ...],
                 dtype: str) -> TileBatch:
    """Detect ``tiles`` of sheet ``key``, descriptors as ``dtype`` (what the database stores)."""
    t0 = time.perf_counter()
    sheet = cache.sheet(*key)
    out = []
    for r, c in tiles:
        tile = cache.detect_tile(sheet, r, c)
        out.append(None if tile is None else
                   TileFeatures(tile.keypoints_xy, tile.scores, tile.descriptors.astype(dtype, copy=False)))
    return TileBatch(key, tuple(tiles), tuple(out), time.perf_counter() - t0)


def _detect_on_worker(source: TileSource, key: tuple[int, int], tiles: tuple[tuple[int, int], ...],
                      dtype: str) -> TileBatch:
    return on_worker(("mapbuild", source), source.worker_cache, lambda cache: detect_batch(cache, key, tiles, dtype))


def _parity_on_worker(source: TileSource, key: tuple[int, int],
                      dtypes: tuple[str, ...]) -> tuple[DescriptorParity, ...]:
    def check(cache: ReferenceFeatureCache) -> tuple[DescriptorParity, ...]:
        cfg = worker_config(source.config)
        matcher = create_matcher(cfg.models.matcher_name, cfg.models.match_threshold, session_config(cfg))
        return descriptor_parity(cache, matcher, key, cfg.covis.top_k, dtypes)

    return on_worker(("mapbuild", source), source.worker_cache, check)


def stored_descriptors(descriptors: np.ndarray, dtype: str) -> np.ndarray:
    """float32 descriptors as a database of ``dtype`` gives them back."""
    if dtype == "int8":
        return dequantise_int8(*quantise_int8(descriptors))
    return descriptors.astype(dtype).astype(np.float32)


def descriptor_parity(cache: ReferenceFeatureCache, matcher: Matcher, key: tuple[int, int], query_size: int,
                      dtypes: tuple[str, ...] = ("float16",)) -> tuple[DescriptorParity, ...]:
    """Match the map-centre tile of ``key``'s sheet (its best ``query_size`` features,
    as a frame's selection) against the same ground in the next yaw bin and in the next
    level (their best max_features, as a patch), with float32 and with descriptors
    rounded to each of ``dtypes`` on that second, database side."""
    yaw_index, level = key
    x0, x1, y0, y1 = cache.refmap.bounds_local
    centre = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
    first = _tile_at(cache, key, centre, query_size)
    counts = {d: np.zeros(3, int) for d in dtypes}
    max_change = dict.fromkeys(dtypes, 0.0)
    pairs = 0
    for other in ((yaw_index + 1) % cache.num_yaw_bins, level), (yaw_index, level + 1):
        second = _tile_at(cache, other, centre, cache.max_features)
        if first is None or second is None:
            continue
        a = matcher.match(first, second)
        pa = set(map(tuple, a.indices.tolist()))
        score_a = dict(zip(map(tuple, a.indices.tolist()), a.scores.tolist()))
        for d in dtypes:
            rounded = Features(second.keypoints_xy, second.scores, stored_descriptors(second.descriptors, d),
                               second.image_size)
            b = matcher.match(first, rounded)
            pb = set(map(tuple, b.indices.tolist()))
            counts[d] += (len(pa), len(pb), len(pa & pb))
            score_b = dict(zip(map(tuple, b.indices.tolist()), b.scores.tolist()))
            max_change[d] = max([max_change[d]] + [abs(score_a[k] - score_b[k]) for k in pa & pb])
        pairs += 1
    out = []
    for d in dtypes:
        c = counts[d]
        holds = bool(pairs > 0 and c[2] >= PARITY_AGREEMENT[d] * max(c[0], c[1], 1) and c[0] > 0)
        out.append(DescriptorParity(d, matcher.name, pairs, *map(int, c), max_change[d], holds))
    return tuple(out)


def _tile_at(cache: ReferenceFeatureCache, key: tuple[int, int], xy: np.ndarray, keep: int) -> Features | None:
    """The best ``keep`` features of the tile whose core holds local point ``xy``, in tile pixels."""
    sheet = cache.sheet(*key)
    u, v = pixel_from_local(sheet.local_from_pixel, xy)[0]
    step = cache.tile_step
    row, col = int(v // step), int(u // step)
    tile = cache.detect_tile(sheet, row, col)
    if tile is None or len(tile.scores) < 2:
        return None
    origin = np.array([col * step - cache.overlap_px, row * step - cache.overlap_px], np.float32)
    best = np.argsort(-tile.scores, kind="stable")[:keep]
    return Features(tile.keypoints_xy[best] - origin, tile.scores[best], tile.descriptors[best],
                    (cache.tile_px, cache.tile_px))


def _map_json(identity: MapIdentity, refmap: ReferenceMap) -> dict:
    return {**asdict(identity), "origin": list(identity.origin), "ortho_path": str(refmap.ortho.path.resolve()),
            "dsm_path": str(refmap.dsm.path.resolve())}


def _bounds_local(refmap: ReferenceMap, bounds: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    west, south, east, north = bounds
    if not (west < east and south < north):
        raise MapBuildError(f"bounds must be WEST SOUTH EAST NORTH with west < east and south < north, got {bounds}")
    to_frame = Transformer.from_crs(refmap.ortho.crs, refmap.frame.crs, always_xy=True)
    e, n = to_frame.transform([west, east, west, east], [south, south, north, north])
    x = np.asarray(e) - refmap.frame.origin_e
    y = np.asarray(n) - refmap.frame.origin_n
    mx0, mx1, my0, my1 = refmap.bounds_local
    if x.max() < mx0 or x.min() > mx1 or y.max() < my0 or y.min() > my1:
        raise MapBuildError(f"bounds {bounds} ({refmap.ortho.crs.to_string()}) do not cut the map")
    return float(x.min()), float(x.max()), float(y.min()), float(y.max())


def _tiles_to_detect(cache: ReferenceFeatureCache, sheet: Sheet, bounds_local, only: set | None = None) -> np.ndarray:
    """(rows, cols) bool: tiles whose core cuts the bounds (all without bounds), and
    among them only those in ``only`` when it is given (a flight's tiles)."""
    rows, cols = cache.tile_grid(sheet)
    if only is not None:
        mask = np.zeros((rows, cols), bool)
        for r, c in only:
            mask[r, c] = True
        if bounds_local is not None:
            mask &= _tiles_to_detect(cache, sheet, bounds_local)
        return mask
    if bounds_local is None:
        return np.ones((rows, cols), bool)
    step = cache.tile_step
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    corners = np.stack([np.stack([(c + dc) * step - 0.5, (r + dr) * step - 0.5], -1) for dc in (0, 1) for dr in (0, 1)])
    xy = corners @ sheet.local_from_pixel[:, :2].T + sheet.local_from_pixel[:, 2]
    x0, x1, y0, y1 = bounds_local
    return (xy[..., 0].max(0) >= x0) & (xy[..., 0].min(0) <= x1) & (xy[..., 1].max(0) >= y0) & (xy[..., 1].min(0) <= y1)


def _write_sheet(cache: ReferenceFeatureCache, key: tuple[int, int], wanted: np.ndarray,
                 features: dict[tuple[int, int], TileFeatures | None], dtype: np.dtype, partial: Path,
                 state: dict, seconds: float) -> None:
    """Lay the detected ``features`` of sheet ``key`` out in tile order and move the
    finished sheet into ``partial``'s sheets; the ``seconds`` its detection took go to
    the build state first (the database itself holds no time)."""
    sheet = cache.sheet(*key)
    rows, cols = wanted.shape
    tiles = np.empty((rows, cols, 2), np.int64)
    kps, scores, descs = [], [], []
    n = 0
    for r in range(rows):
        for c in range(cols):
            if not wanted[r, c]:
                tiles[r, c] = (n, NOT_BUILT)
                continue
            tile = features[(r, c)]
            if tile is None:
                tiles[r, c] = (n, NO_MAP)
                continue
            tiles[r, c] = (n, len(tile.scores))
            n += len(tile.scores)
            kps.append(tile.keypoints_xy)
            scores.append(tile.scores)
            descs.append(tile.descriptors)
    dim = pipelines.detector(cache.detector.name).descriptor_dim
    descriptors = np.concatenate(descs) if descs else np.zeros((0, dim), np.float32)
    arrays = {
        "keypoints": np.concatenate(kps) if kps else np.zeros((0, 2), np.float32),
        "scores": np.concatenate(scores) if scores else np.zeros(0, np.float32),
        "descriptors": descriptors.astype(dtype, copy=False),
        "tiles": tiles,
    }
    if dtype == np.int8:
        arrays["descriptors"], arrays[SCALES] = quantise_int8(descriptors)
    name = sheet_name(*key)
    sheets_dir = partial / "sheets"
    tmp = sheets_dir / (name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for array_name in arrays:
        with open(tmp / f"{array_name}.npy", "wb") as f:
            np.save(f, arrays[array_name])
            f.flush()
            os.fsync(f.fileno())
    entry = {"name": name, "yaw_index": key[0], "yaw_deg": sheet.yaw, "level": key[1],
             "gsd": cache.level_gsd(key[1]), "width": sheet.width, "height": sheet.height,
             "local_from_pixel": sheet.local_from_pixel.tolist(), "tile_rows": rows, "tile_cols": cols,
             "features": n, "tiles_built": int(wanted.sum()),
             "arrays": {k: {"shape": list(v.shape), "dtype": v.dtype.name} for k, v in arrays.items()}}
    _write_json(tmp / SHEET_DONE, entry)
    state.setdefault("sheet_seconds", {})[name] = round(seconds, 3)
    _write_json(partial / BUILD_STATE, state)
    os.rename(tmp, sheets_dir / name)
    _fsync_dir(sheets_dir)


def _check_output(out: Path, force: bool) -> None:
    if not out.exists():
        return
    if not force:
        raise MapBuildError(f"{out} exists; pass --force to replace it")
    if not _is_database(out):
        raise MapBuildError(f"{out} exists and is not a map feature database (no {FORMAT} {MANIFEST}): "
                            "not replacing it")


def _is_database(path: Path) -> bool:
    try:
        return json.loads((path / MANIFEST).read_text()).get("format") == FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _open_partial(partial: Path, identity: dict, force: bool) -> dict:
    """The partial build's state: resumed when it is for the same map, pipeline and
    sheets, discarded with ``force``, else an error naming what differs."""
    state_file = partial / BUILD_STATE
    if partial.exists():
        try:
            state = json.loads(state_file.read_text())
        except (OSError, ValueError):
            raise MapBuildError(f"{partial} exists but is not a partial map build (no readable {BUILD_STATE}): "
                                "remove it") from None
        differs = next((k for k in identity if state.get(k) != identity[k]), None)
        if differs is None:
            log.info("resuming the partial build %s", partial)
            return state
        if not force:
            field = differs
            if isinstance(identity[differs], dict):
                field += "." + next(k for k in identity[differs] if state[differs].get(k) != identity[differs][k])
            raise MapBuildError(f"{partial} is a partial build for another {differs} ({field} differs); pass --force "
                                "to discard it")
        shutil.rmtree(partial)
    (partial / "sheets").mkdir(parents=True)
    state = dict(identity)
    _write_json(state_file, state)
    return state


def _finish(partial: Path, out: Path, identity: dict, state: dict, entries: list[dict]) -> int:
    """Write the manifest and move the finished folder to ``out``; returns its size in bytes."""
    (partial / BUILD_STATE).unlink()
    size = sum(f.stat().st_size for f in partial.rglob("*") if f.is_file())
    manifest = {
        "format": FORMAT, "format_version": FORMAT_VERSION_INT8 if state["descriptors"]["dtype"] == "int8" else
        FORMAT_VERSION, "map": identity["map"], "pipeline": identity["pipeline"],
        "descriptors": state["descriptors"], "bounds": identity["bounds"], "flight": identity["flight"],
        "sheets": entries, "build": {"bytes": size, "features": sum(e["features"] for e in entries)},
    }
    if "tile_features" in identity:
        manifest["tile_features"] = identity["tile_features"]
    _write_json(partial / MANIFEST, manifest)
    _fsync_dir(partial)
    with database_lock(out, exclusive=True):  # no reader is between manifest and sheets
        if out.exists():
            old = out.with_name(f"{out.name}.old{os.getpid()}")
            os.rename(out, old)
            os.rename(partial, out)
            shutil.rmtree(old)  # open readers keep their memory maps of it
        else:
            os.rename(partial, out)
    _fsync_dir(out.parent)
    return size + (out / MANIFEST).stat().st_size


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def cached_flight_database(scene_dir: Path, config: LocalizerConfig, prior_sigma_m: float = 10.0,
                           prior_yaw_sigma_deg: float = 5.0) -> Path:
    """The database of a scene's own flight (its frames as the flight plan, its priors'
    sigmas) for this configuration's detector, in $XDG_CACHE_HOME/deco/mapdb: built once
    (resuming an interrupted build), then reused while it opens for this map and pipeline."""
    from deco_core.mapdb import MapDatabase, MapDatabaseError
    from deco_tools.dataset import load_scene
    from deco_tools.scene_cache import cache_root

    scene = load_scene(scene_dir)
    info = scene.info
    origin = (info.origin_easting, info.origin_northing, info.origin_height)
    detector = detector_identity(config.models, config.covis.num_candidates)
    flight = FlightPlan.from_scene(scene, prior_sigma_m, prior_yaw_sigma_deg)
    identity = json.dumps(asdict(detector), sort_keys=True)
    r = config.reference
    identity += (repr(r.yaw_bin_deg) + repr(r.yaw_span_deg) + repr(config.patch) + json.dumps(flight.digest())
                 + DEFAULT_DESCRIPTORS + repr(DEFAULT_TILE_KEEP))
    key = hashlib.sha256(identity.encode()).hexdigest()[:12]
    out = cache_root().parent / "mapdb" / f"{Path(scene_dir).name}-{config.models.detector_name}-{key}"
    if out.is_dir():
        refmap = ReferenceMap(scene.ortho_path, scene.dsm_path, origin=origin)
        try:
            MapDatabase.open(out, refmap, detector)
            return out
        except MapDatabaseError as exc:
            log.warning("rebuilding %s: %s", out, exc)
    build_database(BuildRequest(scene.ortho_path, scene.dsm_path, out, config, origin, flight=flight,
                                force=out.is_dir()))
    return out
