"""The map feature database: build, load, refusals (another map, another pipeline, a
truncated or unfinished database), resume after a crash, and the localizer with a
database against the lazy cache. OpenCV SIFT keeps the round-trip tests weight-free;
the localizer comparison runs the default ALIKED + LightGlue."""

import json
import re
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import rasterio

from deco_core import mapdb
from deco_core.assembly import build_localizer
from deco_core.attitude import camera_to_world
from deco_core.config import load_config
from deco_core.mapdb import RowFile, MapDatabase, MapDatabaseError, TileFeatures, TileKeep, detector_identity
from deco_core.models.detectors import SiftDetector
from deco_core.refcache import ReferenceFeatureCache
from deco_core.refmap import ReferenceMap
from deco_core.refpatch import PatchPlan, plan_patch
from deco_tools.evaluate import PriorNoise, frame_from_record
from deco_tools import mapbuild
from deco_tools.mapbuild import BuildRequest, MapBuildError, build_database

# native size and the paper's K: SIFT + MNN needs them on the small scene
SIFT = load_config(overrides={"models": {"pipeline": "sift+mnn", "query_edge": 0}, "covis": {"top_k": 1024},
                              "reference": {"max_keypoints": 2048}})
LEVEL, YAW_BINS = 3, (0, 1)


EVERY_FEATURE = {"descriptors": "float16", "tile_keep": TileKeep()}
"""The storage these tests compare against the lazy cache (every feature, fp16), not the default."""


def _request(*args, **kw) -> BuildRequest:
    return BuildRequest(*args, **{**EVERY_FEATURE, **kw})


def _origin(scene):
    i = scene.info
    return (i.origin_easting, i.origin_northing, i.origin_height)


def _copy_uncompressed(src, dst):
    """A copy whose pixels can change without changing the file size."""
    with rasterio.open(src) as ds:
        profile = {**ds.profile, "compress": None}
        data = ds.read()
    with rasterio.open(dst, "w", **profile) as out:
        out.write(data)
    return dst


@pytest.fixture(scope="module")
def rasters(scene, tmp_path_factory):
    d = tmp_path_factory.mktemp("rasters")
    return _copy_uncompressed(scene.ortho_path, d / "ortho.tif"), _copy_uncompressed(scene.dsm_path, d / "dsm.tif")


@pytest.fixture(scope="module")
def sift_db(scene, rasters, tmp_path_factory):
    out = tmp_path_factory.mktemp("db") / "sift"
    report = build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=YAW_BINS,
                                         progress=False))
    return out, report


def _map(scene, rasters):
    return ReferenceMap(*rasters, origin=_origin(scene))


def _open(path, refmap, config=SIFT):
    return MapDatabase.open(path, refmap, detector_identity(config.models, config.covis.num_candidates))


def _with_features(config, path):
    """``config`` reading the map database at ``path``, as the node does (map.features)."""
    return replace(config, map=replace(config.map, features=str(path)))


def _plan(cache, yaw_deg, level):
    return PatchPlan(centre_xy=np.array([12.0, -30.0]), yaw_deg=yaw_deg, gsd=cache.level_gsd(level), width_px=300,
                     height_px=220, footprint_xy=np.zeros((4, 2)))


def test_round_trip_gives_the_lazy_cache_patch(scene, rasters, sift_db):
    path, report = sift_db
    assert report.sheets == 2 and report.sheets_resumed == 0 and report.features > 1000
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["format_version"] == 1 and manifest["descriptors"]["dtype"] == "float16"
    assert manifest["descriptors"]["parity"]["holds"] and manifest["pipeline"]["detector"] == "sift"
    assert not path.with_name(path.name + ".partial").exists()
    refmap = _map(scene, rasters)
    db = _open(path, refmap)
    stored = db.sheets[(0, LEVEL)].descriptors  # read by rows, not memory-mapped (resident memory)
    assert isinstance(stored, RowFile)
    whole = np.load(path / "sheets" / db.sheets[(0, LEVEL)].name / "descriptors.npy")
    np.testing.assert_array_equal(stored[3:40], whole[3:40])
    assert stored[5:5].shape == (0, whole.shape[1])
    with_db = ReferenceFeatureCache(refmap, SiftDetector(4096), database=db)
    lazy = ReferenceFeatureCache(refmap, SiftDetector(4096))
    for yaw in (3.0, 16.0):  # bins 0 and 1
        a, b = with_db.patch(_plan(with_db, yaw, LEVEL)), lazy.patch(_plan(lazy, yaw, LEVEL))
        assert len(a.features) > 100
        np.testing.assert_array_equal(a.features.keypoints_xy, b.features.keypoints_xy)
        np.testing.assert_array_equal(a.features.scores, b.features.scores)
        fp16 = b.features.descriptors.astype(np.float16).astype(np.float32)
        np.testing.assert_array_equal(a.features.descriptors, fp16)
        assert a.features.descriptors.dtype == np.float32
        np.testing.assert_array_equal(a.local_from_pixel, b.local_from_pixel)
    assert with_db.tiles_detected == 0 and lazy.tiles_detected > 0
    assert with_db.patches_substituted == 0 and with_db.tiles_not_in_database == 0
    # A bin the database lacks (45 deg): the patch is cut from the nearest it holds (15
    # deg), not detected in flight.
    a, b = with_db.patch(_plan(with_db, 45.0, LEVEL)), lazy.patch(_plan(lazy, 15.0, LEVEL))
    assert with_db.tiles_detected == 0 and with_db.patches_substituted == 1 and with_db.tiles_not_in_database > 0
    assert a.yaw_deg == 15.0 and a.substitute.yaw_deg == 45.0 and a.substitute.tiles_answered == a.substitute.tiles
    assert "for yaw 45 deg" in a.substitute_note
    np.testing.assert_array_equal(a.features.keypoints_xy, b.features.keypoints_xy)


def test_bounds_build_only_the_tiles_that_cut_them(scene, rasters, tmp_path):
    e, n, _ = _origin(scene)
    out = tmp_path / "db"
    build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=(0,), progress=False,
                                bounds=(e - 200.0, n - 200.0, e - 100.0, n - 100.0)))
    tiles = np.load(out / "sheets" / "y000-l3" / "tiles.npy")
    assert tiles.shape == (2, 2, 2) and (tiles[..., 1] == mapdb.NOT_BUILT).sum() == 3 and tiles[1, 0, 1] > 0
    refmap = _map(scene, rasters)
    cache = ReferenceFeatureCache(refmap, SiftDetector(4096), database=_open(out, refmap))
    inside = PatchPlan(np.array([-150.0, -150.0]), 0.0, cache.level_gsd(LEVEL), 100, 100, np.zeros((4, 2)))
    assert len(cache.patch(inside).features) > 50 and cache.tiles_detected == 0
    outside = PatchPlan(np.array([100.0, 100.0]), 0.0, cache.level_gsd(LEVEL), 100, 100, np.zeros((4, 2)))
    # no bin or level holds it: the frame gets what there is (nothing), never waits for a detection ...
    patch = cache.patch(outside)
    assert len(patch.features) == 0 and patch.substitute.tiles_answered == 0 and cache.tiles_detected == 0
    assert cache.tiles_not_in_database == cache.tiles_unanswered == 1 and cache.patches_substituted == 0
    # ... which the prefetcher does between frames
    assert cache.prefetch(outside) == 1 and cache.prefetch(outside) == 0
    patch = cache.patch(outside)
    assert len(patch.features) > 50 and patch.substitute is None and cache.tiles_detected == 1


def test_a_patch_of_int8_tiles_and_tiles_detected_in_flight_holds_both_as_float32(scene, rasters, tmp_path):
    """A patch dequantises only the int8 rows it keeps, beside the float32 ones of tiles
    detected in flight (a bounded database): the same keypoints as the lazy cache's, the
    stored tile's descriptors within half an int8 step, the detected ones exact."""
    e, n, _ = _origin(scene)
    out = tmp_path / "db"
    build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=(0,), progress=False,
                                bounds=(e - 200.0, n - 200.0, e - 100.0, n - 100.0), descriptors="int8"))
    refmap = _map(scene, rasters)
    cache = ReferenceFeatureCache(refmap, SiftDetector(4096), database=_open(out, refmap))
    lazy = ReferenceFeatureCache(refmap, SiftDetector(4096))
    sheet = cache.sheet(0, LEVEL)
    x0, x1, y0, y1 = refmap.bounds_local
    whole = PatchPlan(np.array([(x0 + x1) / 2, (y0 + y1) / 2]), 0.0, cache.level_gsd(LEVEL), sheet.width, sheet.height,
                      np.zeros((4, 2)))
    while cache.prefetch(whole):
        pass
    a, b = cache.patch(whole, 1 << 20), lazy.patch(whole, 1 << 20)
    assert cache.tiles_detected == 3 and a.substitute is None and a.features.descriptors.dtype == np.float32
    np.testing.assert_array_equal(a.features.keypoints_xy, b.features.keypoints_xy)
    step = np.abs(b.features.descriptors).max(axis=1) / 127
    diff = np.abs(a.features.descriptors - b.features.descriptors).max(axis=1)
    assert np.all(diff <= 0.5 * step + 1e-6) and (diff == 0).sum() > 100 and (diff > 0).sum() > 50


class _Counting:
    """A detector that counts its calls."""

    def __init__(self, inner):
        self.inner, self.name, self.calls = inner, inner.name, 0

    def detect(self, image):
        self.calls += 1
        return self.inner.detect(image)


@pytest.fixture(scope="module")
def gap_db(scene, rasters, tmp_path_factory):
    """Yaw bins 1 (15 deg) and 22 (330 deg) at levels 3 and 4: bins 0 and 23 missing."""
    out = tmp_path_factory.mktemp("gap") / "db"
    build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL, LEVEL + 1), yaw_bins=(1, 22),
                                progress=False))
    return out


@pytest.mark.parametrize("yaw, level, answered", [
    (356.0, LEVEL, (1, LEVEL)),  # bin 0 missing: 15 deg is 19 deg away across 360, 330 deg 26
    (-4.0, LEVEL, (1, LEVEL)),
    (343.0, LEVEL, (22, LEVEL)),  # bin 23 missing: 330 deg is 13 deg away, 15 deg 32 (beyond 30)
    (15.0, LEVEL - 1, (1, LEVEL)),  # a missing level: the nearest one
    (15.0, LEVEL + 2, (1, LEVEL + 1)),
])
def test_a_missing_bin_or_level_is_answered_by_the_nearest_without_detecting(scene, rasters, gap_db, yaw, level,
                                                                               answered):
    refmap = _map(scene, rasters)
    detector = _Counting(SiftDetector(4096))
    cache = ReferenceFeatureCache(refmap, detector, database=_open(gap_db, refmap))
    plan = _plan(cache, yaw, level)
    patch = cache.patch(plan)
    assert detector.calls == 0 and cache.tiles_detected == 0
    assert (cache.yaw_bin(patch.yaw_deg)[0], cache.gsd_level(patch.gsd)[0]) == answered
    assert patch.substitute.tiles_answered == patch.substitute.tiles > 0 and cache.patches_substituted == 1
    # the same ground and features as a plan of the answering key's own
    expected = cache.patch(replace(plan, yaw_deg=answered[0] * 15.0, gsd=cache.level_gsd(answered[1]),
                                   width_px=patch.width_px, height_px=patch.height_px))
    assert expected.substitute is None and len(expected.features) > 50
    np.testing.assert_array_equal(patch.features.keypoints_xy, expected.features.keypoints_xy)
    np.testing.assert_array_equal(patch.local_from_pixel, expected.local_from_pixel)
    # a substitute holds the whole patch: nothing to detect between frames
    assert cache.prefetch(plan) == 0 and detector.calls == 0


def test_a_bin_beyond_the_substitute_limit_is_left_out_and_said_once(scene, rasters, gap_db, caplog):
    refmap = _map(scene, rasters)
    detector = _Counting(SiftDetector(4096))
    cache = ReferenceFeatureCache(refmap, detector, database=_open(gap_db, refmap))
    plan = _plan(cache, 180.0, LEVEL)  # 165 deg from the nearest bin it holds
    with caplog.at_level("WARNING", logger="deco_core.refcache"):
        first, second = cache.patch(plan), cache.patch(plan)
    assert len(first.features) == len(second.features) == 0 and detector.calls == 0
    assert first.yaw_deg == 180.0 and first.substitute.tiles_answered == 0 and cache.patches_substituted == 0
    assert cache.tiles_unanswered == 2 * first.substitute.tiles
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1 and "lacks tiles of yaw bin 180 deg" in warnings[0], warnings


def test_the_localizer_reports_the_substitute_and_detects_no_tile(scene, rasters, tmp_path):
    """Frame 3 of the small scene plans its patch at yaw 88 deg (bin 6), level 1; the
    database holds bin 5 (75 deg) only."""
    refmap = _map(scene, rasters)
    out = tmp_path / "db"
    build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(1,), yaw_bins=(5,), progress=False))
    loc = build_localizer(_with_features(SIFT, out), refmap)
    result = loc.localize(frame_from_record(scene.frames[3]))
    assert result.reference_substitute.endswith("tiles at yaw 75 deg, 0.28 m/px for yaw 90 deg, 0.28 m/px")
    assert result.to_json()["reference_substitute"] == result.reference_substitute
    assert loc.reference.tiles_detected == 0 and loc.reference.patches_substituted >= 1
    assert result.num_reference > 100


def test_a_flight_plan_covers_the_priors_within_three_sigmas(scene, rasters):
    """A prior up to 3 sigmas off in position and yaw reads only planned tiles: with a
    yaw sigma of 5 deg, a pose at 3 deg plans bins 345, 0 and 15 deg."""
    refmap = _map(scene, rasters)
    cache = ReferenceFeatureCache(refmap, SiftDetector(), 15.0)
    config = load_config(overrides={"models": {"pipeline": "sift+mnn"}})
    record = scene.frames[3]
    attitude = replace(record.attitude, yaw=3.0)
    flight = mapbuild.FlightPlan(((record.position_enu, attitude, record.intrinsics),), prior_sigma_m=10.0,
                                 prior_yaw_sigma_deg=5.0)
    assert flight.offset_m == 30.0 and flight.yaw_margin_deg == 15.0
    built = mapbuild.flight_tiles(cache, flight, config.patch)
    assert {y for y, _ in built} == {23, 0, 1}
    for dyaw, distance, angle in ((14.0, 28.0, 100.0), (-14.5, 29.0, 200.0), (-8.0, 18.0, 333.0), (6.0, 9.0, 20.0)):
        a = np.radians(angle)
        position = record.position_enu + distance * np.array([np.cos(a), np.sin(a), 0.0])
        att = replace(attitude, yaw=attitude.yaw + dyaw)
        plan = plan_patch(position, 10.0, camera_to_world(att), att.yaw, record.intrinsics,
                          refmap.ground_height(position[:2]), refmap.gsd, config.patch)
        key, tiles = cache.tiles_for(plan)
        assert set(tiles) <= built.get(key, set()), (dyaw, distance, angle, key)
    narrow = mapbuild.FlightPlan(flight.poses, prior_yaw_sigma_deg=1.0, offset_m=0.0)
    assert {y for y, _ in mapbuild.flight_tiles(cache, narrow, config.patch)} == {0}


def test_int8_descriptors_are_stored_where_their_parity_holds(scene, rasters, sift_db, tmp_path):
    out = tmp_path / "db"
    report = build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=YAW_BINS,
                                         progress=False, descriptors="int8"))
    assert report.descriptor_dtype == "int8" and report.parity.dtype == "int8" and report.parity.holds
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format_version"] == mapdb.FORMAT_VERSION_INT8 and manifest["descriptors"]["dtype"] == "int8"
    assert report.features == sift_db[1].features
    sheet = out / "sheets" / "y000-l3"
    q, scales = np.load(sheet / "descriptors.npy"), np.load(sheet / "descriptor_scales.npy")
    assert q.dtype == np.int8 and scales.shape == (len(q),) and np.abs(q).max(axis=1).min() == 127
    fp16 = sift_db[0] / "sheets" / "y000-l3" / "descriptors.npy"
    assert (sheet / "descriptors.npy").stat().st_size + (sheet / "descriptor_scales.npy").stat().st_size \
        < 0.54 * fp16.stat().st_size
    refmap = _map(scene, rasters)
    with_db = ReferenceFeatureCache(refmap, SiftDetector(4096), database=_open(out, refmap))
    lazy = ReferenceFeatureCache(refmap, SiftDetector(4096))
    a, b = with_db.patch(_plan(with_db, 16.0, LEVEL)), lazy.patch(_plan(lazy, 16.0, LEVEL))
    assert len(a.features) > 100 and a.features.descriptors.dtype == np.float32 and with_db.tiles_detected == 0
    np.testing.assert_array_equal(a.features.keypoints_xy, b.features.keypoints_xy)
    np.testing.assert_array_equal(a.features.descriptors, mapbuild.stored_descriptors(b.features.descriptors, "int8"))
    # int8 keeps each descriptor within half a step of its largest component
    step = np.abs(b.features.descriptors).max(axis=1, keepdims=True) / 127
    assert np.all(np.abs(a.features.descriptors - b.features.descriptors) <= 0.5 * step + 1e-6)
    (sheet / "descriptor_scales.npy").unlink()
    with pytest.raises(MapDatabaseError, match=re.escape(str(sheet / "descriptor_scales.npy")) + " is missing"):
        _open(out, refmap)


def test_the_default_storage_keeps_1024_features_a_tile_spread_in_int8(scene, rasters, tmp_path):
    out = tmp_path / "db"
    report = build_database(BuildRequest(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=(0,),
                                         progress=False))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["tile_features"] == {"max_features": 1024, "selection": "spread"}
    assert report.descriptor_dtype == manifest["descriptors"]["dtype"] == "int8" and report.parity.holds
    counts = np.load(out / "sheets" / "y000-l3" / "tiles.npy")[..., 1]
    assert counts.max() == 1024 and (counts[counts >= 0] <= 1024).all()


def test_a_tile_keeps_its_best_features_or_the_best_of_each_cell():
    # 4 x 4 cells of 16 px; the 40 best features crowd the first cell, 10 weaker ones in each other
    rng = np.random.default_rng(0)
    crowd = rng.uniform(100, 115, (40, 2))
    rest = np.concatenate([np.array([100 + 16 * (c % 4), 100 + 16 * (c // 4)]) + rng.uniform(1, 15, (10, 2))
                           for c in range(1, 16)])
    kp = np.concatenate([crowd, rest]).astype(np.float32)
    scores = np.concatenate([np.linspace(1.0, 0.9, 40), np.linspace(0.5, 0.1, 150)]).astype(np.float32)
    tile = TileFeatures(kp, scores, np.arange(190 * 4, dtype=np.float32).reshape(190, 4))
    assert TileKeep().apply(tile, (100, 100), 64) is tile
    best = TileKeep(32).apply(tile, (100, 100), 64)
    np.testing.assert_array_equal(best.scores, scores[:32])   # the best, in their stored order
    np.testing.assert_array_equal(best.descriptors, tile.descriptors[:32])
    spread = TileKeep(32, "spread").apply(tile, (100, 100), 64)
    cells = ((spread.keypoints_xy - 100) // 16).astype(int)
    counts = np.bincount(cells[:, 1] * 4 + cells[:, 0], minlength=16)
    # two a cell (32 // 16), the best two of each, and nothing left to fill
    assert len(spread.scores) == 32 and counts.tolist() == [2] * 16
    assert set(spread.scores[:2]) == {scores[0], scores[1]}
    more = TileKeep(40, "spread").apply(tile, (100, 100), 64)   # two a cell, then the 8 best of the rest
    np.testing.assert_array_equal(more.scores[:10], scores[:10])
    assert len(more.scores) == 40 and np.sum(np.isin(more.scores, scores[:40])) == 10
    with pytest.raises(ValueError, match="tile features must be 0"):
        TileKeep(-1)
    with pytest.raises(ValueError, match="selection one of score, spread"):
        TileKeep(8, "random")


def test_a_database_of_k_features_a_tile_keeps_the_best_and_so_do_tiles_detected_in_flight(scene, rasters, sift_db,
                                                                                         tmp_path):
    out = tmp_path / "db"
    report = build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=YAW_BINS,
                                         progress=False, tile_keep=TileKeep(64)))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["tile_features"] == {"max_features": 64, "selection": "score"}
    assert "tile_features" not in json.loads((sift_db[0] / "manifest.json").read_text())
    refmap = _map(scene, rasters)
    kept, full = _open(out, refmap), _open(sift_db[0], refmap)
    assert kept.tile_keep == TileKeep(64) and full.tile_keep == TileKeep()
    sheet = kept.sheets[(0, LEVEL)]
    counts = sheet.tiles[..., 1][sheet.tiles[..., 1] >= 0]
    assert counts.max() == 64 and report.features < 0.5 * sift_db[1].features
    rows, cols = sheet.tiles.shape[:2]
    for r in range(rows):
        for c in range(cols):
            a, b = kept.tile(0, LEVEL, r, c), full.tile(0, LEVEL, r, c)
            if b is None:
                assert a is None
                continue
            best = np.sort(np.argsort(-b.scores, kind="stable")[:64])
            np.testing.assert_array_equal(a.keypoints_xy, b.keypoints_xy[best])
            np.testing.assert_array_equal(a.descriptors, b.descriptors[best])
    # a tile this database lacks, detected in flight, keeps the same 64
    cache = ReferenceFeatureCache(refmap, SiftDetector(4096), database=kept)
    lazy = ReferenceFeatureCache(refmap, SiftDetector(4096))
    s = cache.sheet(2, LEVEL)
    tile, whole = cache.detect_tile(s, 1, 1), lazy.detect_tile(lazy.sheet(2, LEVEL), 1, 1)
    assert len(whole.scores) > 64 and len(tile.scores) == 64
    np.testing.assert_array_equal(np.sort(tile.scores), np.sort(whole.scores)[-64:])


def test_int8_falls_back_to_float16_where_its_parity_fails(scene, rasters, tmp_path, monkeypatch, caplog):
    stored = mapbuild.stored_descriptors

    def garbled_int8(descriptors, dtype):
        """Each int8 descriptor given to its neighbour's keypoint: few matches stay."""
        out = stored(descriptors, dtype)
        return np.roll(out, 1, axis=0) if dtype == "int8" else out

    monkeypatch.setattr(mapbuild, "stored_descriptors", garbled_int8)
    out = tmp_path / "db"
    report = build_database(_request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=(0,),
                                         progress=False, descriptors="int8"))
    assert report.descriptor_dtype == "float16" and report.parity.dtype == "float16" and report.parity.holds
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING" and "parity" in r.getMessage()]
    assert len(warned) == 1 and warned[0].startswith("int8 descriptors failed the matching parity check")
    assert warned[0].endswith("the database stores float16"), warned
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format_version"] == 1
    rejected = manifest["descriptors"]["rejected"]
    assert [r["dtype"] for r in rejected] == ["int8"] and not rejected[0]["holds"]
    assert np.load(out / "sheets" / "y000-l3" / "descriptors.npy").dtype == np.float16
    with pytest.raises(MapBuildError, match="descriptors must be one of float16, int8, got 'int4'"):
        _request(*rasters, out, SIFT, descriptors="int4")


def test_a_changed_map_is_refused(scene, rasters, sift_db, tmp_path):
    ortho = tmp_path / "ortho.tif"
    shutil.copy(rasters[0], ortho)
    with rasterio.open(ortho, "r+") as ds:
        pixel = ds.read(window=((100, 101), (200, 201)))
        ds.write(255 - pixel, window=((100, 101), (200, 201)))
    assert ortho.stat().st_size == rasters[0].stat().st_size
    with pytest.raises(MapDatabaseError, match=r"map\.ortho_sha256 is '[0-9a-f]{64}' in the database") as exc:
        _open(sift_db[0], ReferenceMap(ortho, rasters[1], origin=_origin(scene)))
    assert "\n" not in str(exc.value)
    with pytest.raises(MapDatabaseError, match=r"map\.origin is \[691350.0"):
        _open(sift_db[0], ReferenceMap(*rasters))


def test_another_pipeline_is_refused(scene, rasters, sift_db):
    refmap = _map(scene, rasters)
    fewer = load_config(overrides={"models": {"pipeline": "sift+mnn"}, "covis": {"top_k": 256}})
    with pytest.raises(MapDatabaseError, match=f"pipeline.num_candidates is {SIFT.covis.num_candidates} in the "
                                               f"database, {fewer.covis.num_candidates} here"):
        _open(sift_db[0], refmap, fewer)
    db = _open(sift_db[0], refmap)
    with pytest.raises(MapDatabaseError, match="pipeline.yaw_bin_deg is 15.0 in the database, 10.0 here"):
        ReferenceFeatureCache(refmap, SiftDetector(4096), yaw_bin_deg=10.0, database=db)
    with pytest.raises(MapDatabaseError, match="pipeline.tile_px is 512 in the database, 256 here"):
        ReferenceFeatureCache(refmap, SiftDetector(4096), tile_px=256, database=db)


def test_truncated_or_unfinished_database_is_refused(scene, rasters, sift_db, tmp_path):
    refmap = _map(scene, rasters)
    copy = tmp_path / "db"
    shutil.copytree(sift_db[0], copy)
    victim = copy / "sheets" / "y001-l3" / "descriptors.npy"
    with open(victim, "r+b") as f:
        f.truncate(victim.stat().st_size - 256)
    with pytest.raises(MapDatabaseError, match=re.escape(str(victim)) + " is .* bytes, .* expected"):
        _open(copy, refmap)
    (copy / "manifest.json").unlink()
    with pytest.raises(MapDatabaseError, match="no manifest.json"):
        _open(copy, refmap)


def test_interrupted_build_resumes_and_never_leaves_a_database(scene, rasters, sift_db, tmp_path, monkeypatch):
    out = tmp_path / "db"
    request = _request(*rasters, out, SIFT, _origin(scene), levels=(LEVEL,), yaw_bins=YAW_BINS, progress=False)
    write_sheet = mapbuild._write_sheet

    def crash_in_the_second_sheet(cache, key, wanted, features, dtype, partial, state, seconds):
        if any((partial / "sheets").iterdir()):
            (partial / "sheets" / "y001-l3.tmp").mkdir()  # half written when the power went
            raise KeyboardInterrupt
        write_sheet(cache, key, wanted, features, dtype, partial, state, seconds)

    monkeypatch.setattr(mapbuild, "_write_sheet", crash_in_the_second_sheet)
    with pytest.raises(KeyboardInterrupt):
        build_database(request)
    assert not out.exists()
    done = [p.name for p in (tmp_path / "db.partial" / "sheets").iterdir() if (p / "sheet.json").exists()]
    assert done == ["y000-l3"]
    monkeypatch.setattr(mapbuild, "_write_sheet", write_sheet)
    report = build_database(request)
    assert report.sheets_resumed == 1 and report.features == sift_db[1].features
    for name in ("y000-l3", "y001-l3"):
        for array in ("keypoints", "descriptors", "tiles"):
            np.testing.assert_array_equal(np.load(out / "sheets" / name / f"{array}.npy"),
                                          np.load(sift_db[0] / "sheets" / name / f"{array}.npy"))
    with pytest.raises(MapBuildError, match="exists; pass --force"):
        build_database(request)
    stranger = tmp_path / "photos"
    stranger.mkdir()
    with pytest.raises(MapBuildError, match="not a map feature database"):
        build_database(_request(*rasters, stranger, SIFT, levels=(LEVEL,), yaw_bins=(0,), force=True,
                                    progress=False))
    assert stranger.is_dir()


@pytest.mark.models
def test_a_map_build_writes_the_tracked_frames_tiles_beside_the_pipelines(scene, tmp_path):
    """The ALIKED pipelines track with ALIKED-t16 (pipelines.tracker): `deco map build`
    writes its tiles beside the pipeline's, where the localizer's tracked frames find them."""
    from deco_core.config import tracking_config

    out = tmp_path / "db"
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "map", "build", "--scene", str(scene.info.root),
                          "--out", str(out), "--bounds", "691300", "5334670", "691400", "5334770", "--levels", "0",
                          "--yaw-bins", "0", "--workers", "1", "--json"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    nested = out / "tracking-aliked-t16"
    assert summary["tracking"]["path"] == str(nested) and summary["tracking"]["tiles"] == summary["tiles"] > 0
    pipelines = [json.loads((d / "manifest.json").read_text())["pipeline"]["detector"] for d in (out, nested)]
    assert pipelines == ["aliked-n16", "aliked-t16"]
    tracked = tracking_config(load_config(overrides={"map": {"features": str(out)}}))
    assert tracked.models.detector_name == "aliked-t16" and tracked.map.features == str(nested)


def test_cli_builds_and_localize_takes_the_database(scene, tmp_path):
    out = tmp_path / "db"
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "map", "build", "--scene", str(scene.info.root),
                          "--out", str(out), "--pipeline", "sift+mnn", "--levels", "4", "--yaw-bins", "0", "--json"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["sheets"] == 1 and summary["descriptor_dtype"] == "int8"  # the default storage
    results = tmp_path / "r.jsonl"
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "localize", "--scene", str(scene.info.root),
                          "--pipeline", "sift+mnn", "--depth", "oracle", "--frames", "1", "--map-features", str(out),
                          "--out", str(results)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "localize", "--scene", str(scene.info.root),
                          "--frames", "1", "--map-features", str(out), "--out", str(results), "--pipeline",
                          "sift+mnn", "--config", str(_write(tmp_path / "c.yaml", "covis:\n  top_k: 256\n"))],
                         capture_output=True, text=True)
    built = load_config().covis.num_candidates
    asked = load_config(overrides={"covis": {"top_k": 256}}).covis.num_candidates
    assert run.returncode == 2 and f"pipeline.num_candidates is {built} in the database, {asked} here" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("args, message", [
    (["--ortho", "missing.tif", "--dsm", "missing.tif"], "orthophoto missing.tif does not exist"),
    (["--altitude-range", "100", "50"], "altitude range must satisfy"),
    (["--pipeline", "nope"], "models.pipeline must be one of"),
    (["--tile-features", "-1"], "tile features must be 0 (all) or more"),
])
def test_cli_bad_input_is_one_line_and_exit_code_2(scene, tmp_path, args, message):
    if "--ortho" not in args:
        args = ["--scene", str(scene.info.root)] + args
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "map", "build", "--out", str(tmp_path / "db")] + args,
                         capture_output=True, text=True)
    assert run.returncode == 2 and message in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert not (tmp_path / "db").exists()


@pytest.mark.models
def test_localizer_with_a_database_gives_the_lazy_cache_fixes(scene, refmap, localizers, tmp_path):
    config = load_config(overrides={"depth": {"source": "oracle"}})
    lazy = localizers(config)
    noise = PriorNoise(offset_m=10.0, yaw_deg=5.0)  # as test_localizer: its tiles are cached already
    frames = [frame_from_record(scene.frames[i], noise, with_depth=True) for i in (0, 3, 6, 7)]
    expected = [lazy.localize(f, debug=True) for f in frames]
    cache = lazy.reference
    patches = [r.debug.reference for r in expected]
    out = tmp_path / "db"
    report = build_database(_request(
        scene.ortho_path, scene.dsm_path, out, config, _origin(scene), progress=False,
        levels=tuple({cache.gsd_level(p.gsd)[0] for p in patches}),
        yaw_bins=tuple({cache.yaw_bin(p.yaw_deg)[0] for p in patches})))
    assert report.descriptor_dtype == "float16" and report.parity.holds, report.parity
    with_db = localizers(_with_features(config, out))
    reference = with_db.reference
    assert reference.database is not None and reference is not cache and with_db.detector is lazy.detector
    got = [with_db.localize(f) for f in frames]
    assert reference.tiles_detected == 0
    assert sum(r.success for r in expected) >= 3
    for a, b in zip(got, expected):
        assert a.status == b.status
        if b.success:
            assert np.linalg.norm(a.position_enu - b.position_enu) < 0.1
    disk = load_config(overrides={"models": {"pipeline": "disk+lightglue"}})
    with pytest.raises(MapDatabaseError, match="pipeline.detector is 'aliked-n16' in the database, 'disk' here"):
        _open(out, refmap, disk)


def _flight(scene):
    return mapbuild.FlightPlan.from_scene(scene, prior_sigma_m=10.0, offset_m=15.0, yaw_margin_deg=10.0)


@pytest.fixture(scope="module")
def flight_db(scene, rasters, tmp_path_factory):
    """The small scene's flight database (SIFT, sheets all round the compass)."""
    out = tmp_path_factory.mktemp("flight") / "db"
    return out, build_database(_request(*rasters, out, SIFT, _origin(scene), flight=_flight(scene), progress=False))


def test_a_flight_plan_builds_only_what_its_displaced_priors_read(scene, rasters, flight_db):
    refmap = _map(scene, rasters)
    flight = _flight(scene)
    out, report = flight_db
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["flight"] == flight.digest()
    loc = build_localizer(_with_features(SIFT, out), refmap)
    cache = loc.reference
    full_tiles = sum(np.prod(cache.tile_grid(cache.sheet(y, lv))) for y in report.yaw_bins for lv in report.levels)
    assert 0 < report.tiles_detected < 0.5 * full_tiles
    results = [loc.localize(frame_from_record(r, PriorNoise(offset_m=10.0, yaw_deg=5.0))) for r in scene.frames]
    assert sum(r.success for r in results) >= 3
    assert cache.tiles_not_in_database == 0 and cache.tiles_detected == 0
    with pytest.raises(MapBuildError, match="no pose"):
        mapbuild.FlightPlan(())


def test_a_quarter_compass_flight_database_holds_bins_0_to_5_and_answers_every_heading(scene, rasters, flight_db,
                                                                                        tmp_path):
    """reference.yaw_span_deg 90: the small scene's headings go all round, its flight
    database holds bins 0 to 5 only (a flight's frames each read their own bins, so it
    saves only where headings share a bin modulo 90 degrees; a whole map's database
    holds 6 bins of 24), and every frame reads it without detecting."""
    quarter = replace(SIFT, reference=replace(SIFT.reference, yaw_span_deg=90.0))
    refmap = _map(scene, rasters)
    compass = flight_db[1]
    report = build_database(_request(*rasters, tmp_path / "quarter", quarter, _origin(scene), flight=_flight(scene),
                                         progress=False))
    assert set(report.yaw_bins) <= set(range(6)) and len(compass.yaw_bins) > 6
    assert report.tiles_detected < compass.tiles_detected
    manifest = json.loads((tmp_path / "quarter" / "manifest.json").read_text())
    assert manifest["pipeline"]["yaw_span_deg"] == 90.0
    loc = build_localizer(_with_features(quarter, tmp_path / "quarter"), refmap)
    results = [loc.localize(frame_from_record(r, PriorNoise(offset_m=10.0, yaw_deg=5.0))) for r in scene.frames]
    assert {loc.reference.quarter_turns(r.attitude.yaw) for r in scene.frames} == {1, 2, 3}
    assert sum(r.success for r in results) >= 3
    assert loc.reference.tiles_not_in_database == 0 and loc.reference.tiles_detected == 0
    with pytest.raises(MapDatabaseError, match="pipeline.yaw_span_deg is 90.0 in the database, 360.0 here"):
        ReferenceFeatureCache(refmap, SiftDetector(4096), database=_open(tmp_path / "quarter", refmap))


def test_a_flight_plan_holds_the_finer_patches_of_tracked_frames(scene, rasters):
    """A tracked frame's patch is planned with the prediction's sigma (a fraction of a
    metre to tracking.max_sigma_m): smaller, so it may sit at a finer level than any
    prior's patch; the flight's tiles include it."""
    refmap = _map(scene, rasters)
    cache = ReferenceFeatureCache(refmap, SiftDetector(), 15.0)
    config = load_config(overrides={"models": {"pipeline": "sift+mnn"}})
    flight = mapbuild.FlightPlan.from_scene(scene, prior_sigma_m=10.0, offset_m=15.0, yaw_margin_deg=10.0)
    sigmas = mapbuild.tracked_sigmas(config)
    assert sigmas == (mapbuild.TRACKED_SIGMA_MIN_M, config.tracking.max_sigma_m)
    built = mapbuild.flight_tiles(cache, flight, config.patch, sigmas)
    priors_only = mapbuild.flight_tiles(cache, flight, config.patch)
    for position, attitude, intrinsics in flight.poses:
        for sigma in sigmas:
            plan = plan_patch(position, sigma, camera_to_world(attitude), attitude.yaw, intrinsics,
                              refmap.ground_height(position[:2]), refmap.gsd, config.patch)
            key, tiles = cache.tiles_for(plan)
            assert set(tiles) <= built.get(key, set()), (sigma, key)
    assert all(tiles <= built[key] for key, tiles in priors_only.items())
    # the priors' patches alone miss some of them (the finer level)
    assert sum(len(t) for t in built.values()) > sum(len(t) for t in priors_only.values())
    assert mapbuild.tracked_sigmas(load_config(overrides={"tracking": {"guided": False}})) == ()


def test_an_open_database_survives_a_rebuild_and_a_rebuild_waits_for_an_opening_reader(scene, rasters, sift_db,
                                                                                       tmp_path):
    import shutil
    import threading

    from deco_core.mapdb import database_lock

    src, _ = sift_db
    path = tmp_path / "db"
    shutil.copytree(src, path)
    refmap = _map(scene, rasters)
    db = _open(path, refmap)
    before = db.tile(0, LEVEL, 0, 0)
    before = None if before is None else before.descriptors.copy()
    # a rebuild's final swap (what mapbuild._finish does under the exclusive lock)
    replacement = tmp_path / "db.partial"
    shutil.copytree(src, replacement)
    (replacement / "sheets").rename(replacement / "sheets.moved")  # the new version differs on disk
    old = tmp_path / "db.old"
    with database_lock(path, exclusive=True):
        path.rename(old)
        replacement.rename(path)
        shutil.rmtree(old)
    after = db.tile(0, LEVEL, 0, 0)  # the open database still reads its own (deleted) version
    assert (before is None and after is None) or np.array_equal(after.descriptors, before)
    # a reader holding the lock keeps a swap out until it is done
    swapped = threading.Event()

    def swap():
        with database_lock(path, exclusive=True):
            swapped.set()

    with database_lock(path, exclusive=False):
        t = threading.Thread(target=swap)
        t.start()
        assert not swapped.wait(0.5)
    assert swapped.wait(5.0)
    t.join()
