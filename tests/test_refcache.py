"""Reference features cached per (yaw bin, GSD level) tile by tile, against direct
detection on the patch; OpenCV SIFT keeps this fast and weight-free."""

import numpy as np
import pytest
from geotiffs import utm_tile

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.models.detectors import SiftDetector
from deco_core.refcache import ReferenceFeatureCache
from deco_core.refmap import ReferenceMap
from deco_core.refpatch import PatchConfig, plan_patch

INTR = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)


@pytest.fixture(scope="module")
def refmap(tmp_path_factory):
    d = tmp_path_factory.mktemp("tile")
    rng = np.random.default_rng(0)
    ortho, dsm = utm_tile(d, gsd=0.5, size=400)
    # Replace the pattern with blob texture SIFT can find everywhere.
    import cv2
    import rasterio

    tex = cv2.GaussianBlur(rng.integers(0, 255, (400, 400)).astype(np.uint8), (0, 0), 2.0)
    tex = cv2.equalizeHist(tex)
    with rasterio.open(ortho, "r+") as ds:
        ds.write(np.stack([tex, tex, tex]))
    return ReferenceMap(ortho, dsm)


def _plan(yaw, gsd_map=0.5):
    att = Attitude(yaw, 90.0, 0.0)
    return plan_patch(np.array([5.0, -3.0, 600.0]), 2.0, camera_to_world(att), yaw, INTR, 500.0, gsd_map,
                      PatchConfig(max_patch_px=256))


def test_cached_patch_features_are_where_the_map_is(refmap):
    cache = ReferenceFeatureCache(refmap, SiftDetector(2000), yaw_bin_deg=15.0, tile_px=128, overlap_px=16)
    plan = _plan(37.0)
    patch = cache.patch(plan)
    assert patch.from_cache and patch.yaw_deg == 30.0  # 37 deg falls in the 30 deg bin
    f = patch.features
    assert len(f) > 50
    assert f.keypoints_xy.min() >= 0 and f.keypoints_xy[:, 0].max() <= patch.width_px - 1
    # No keypoint counted twice by overlapping tiles (SIFT itself repeats a location
    # with another orientation, hence the descriptor in the key).
    near = np.linalg.norm(f.keypoints_xy[:, None] - f.keypoints_xy[None], axis=2) < 0.5
    np.fill_diagonal(near, False)
    i, j = np.nonzero(near)
    assert not (np.linalg.norm(f.descriptors[i] - f.descriptors[j], axis=1) < 0.1).any()
    # The same world point seen through the patch affine and through the map: a
    # keypoint's local xy lies inside the map and the patch's own image shows texture there.
    xy = patch.local_xy(f.keypoints_xy)
    assert refmap.contains(xy).all()
    region = cache.resample(patch)
    assert region.valid[np.round(f.keypoints_xy[:, 1]).astype(int), np.round(f.keypoints_xy[:, 0]).astype(int)].all()


def test_second_frame_in_the_same_bin_detects_nothing_new(refmap):
    cache = ReferenceFeatureCache(refmap, SiftDetector(2000), tile_px=128, overlap_px=16)
    cache.patch(_plan(2.0))
    n = cache.tiles_detected
    assert n > 0
    again = cache.patch(_plan(-4.0))  # same 0-degree bin, same place
    assert cache.tiles_detected == n and len(again.features) > 0


def test_tiles_detected_in_flight_stay_within_the_byte_budget(refmap):
    unbounded = ReferenceFeatureCache(refmap, SiftDetector(2000), tile_px=128, overlap_px=16)
    for yaw in (0.0, 45.0, 90.0, 135.0):
        unbounded.patch(_plan(yaw))
    per_tile = unbounded.cached_bytes / len(unbounded._tiles)
    budget = int(3.5 * per_tile)
    cache = ReferenceFeatureCache(refmap, SiftDetector(2000), tile_px=128, overlap_px=16, max_bytes=budget)
    for yaw in (0.0, 45.0, 90.0, 135.0):
        cache.patch(_plan(yaw))
    assert cache.tiles_detected == unbounded.tiles_detected > 8
    assert 0 < cache.cached_bytes <= budget and len(cache._tiles) < len(unbounded._tiles)
    assert cache.cached_bytes == sum(t.keypoints_xy.nbytes + t.scores.nbytes + t.descriptors.nbytes
                                     for t in cache._tiles.values() if t is not None)


def test_cache_agrees_with_direct_detection(refmap):
    plan = _plan(0.0)
    cached = ReferenceFeatureCache(refmap, SiftDetector(4000), tile_px=128, overlap_px=16).patch(plan)
    direct = ReferenceFeatureCache(refmap, SiftDetector(4000), enabled=False).patch(plan)
    assert not direct.from_cache
    # Same yaw (bin 0) and GSD (map level): the same world points are found.
    a, b = cached.local_xy(cached.features.keypoints_xy), direct.local_xy(direct.features.keypoints_xy)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2).min(axis=1)
    assert np.mean(d < 0.5) > 0.6


def test_gsd_levels_and_yaw_bins():
    class _Map:
        gsd = 0.2

    cache = ReferenceFeatureCache(_Map(), SiftDetector(10), yaw_bin_deg=15.0)
    assert cache.gsd_level(0.1) == (0, 0.2)
    assert cache.gsd_level(0.4)[0] == 2 and cache.gsd_level(0.4)[1] == pytest.approx(0.4)
    assert cache.yaw_bin(359.0) == (0, 0.0) and cache.yaw_bin(-8.0) == (23, 345.0)
    with pytest.raises(ValueError, match="yaw_bin_deg"):
        ReferenceFeatureCache(_Map(), SiftDetector(10), yaw_bin_deg=0.0)
