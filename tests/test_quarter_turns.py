"""Quarter-compass reference sheets (reference.yaw_span_deg: 90): the camera image
turned by quarter turns onto a sheet of a bin in [0, 90). Pins the turning direction
against the map itself, the keypoints' way back, the sheet and patch a heading reads,
and localization on the small scene's frames, whose headings go all round."""

import cv2
import numpy as np
import pytest
from geotiffs import utm_tile

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.config import load_config
from deco_core.models.detectors import SiftDetector
from deco_core.models.features import Features
from deco_core.quarterturn import turn_image, turned_features, turned_size, turned_xy, unturned_xy
from deco_core.refcache import ReferenceFeatureCache
from deco_core.refmap import ReferenceMap, grid_affine
from deco_core.refpatch import PatchConfig, plan_patch
from deco_tools.evaluate import PriorNoise, frame_from_record, horizontal_error

INTR = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)


@pytest.fixture(scope="module")
def texture_map(tmp_path_factory):
    import rasterio

    d = tmp_path_factory.mktemp("tile")
    ortho, dsm = utm_tile(d, gsd=0.5, size=400)
    rng = np.random.default_rng(1)
    tex = cv2.equalizeHist(cv2.GaussianBlur(rng.integers(0, 255, (400, 400)).astype(np.uint8), (0, 0), 2.0))
    with rasterio.open(ortho, "r+") as ds:
        ds.write(np.stack([tex, tex, tex]))
    return ReferenceMap(ortho, dsm)


def _view(texture_map, heading_deg, size=(120, 80)):
    """The map as a nadir camera heading ``heading_deg`` sees it (up = heading)."""
    w, h = size
    A = grid_affine(np.array([3.0, -7.0]), heading_deg, 0.5, w, h)
    return texture_map.resample_region(A, w, h, heading_deg).image.astype(float)


def _corr(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_a_view_turned_by_its_quarter_turns_is_the_view_at_the_sheets_yaw(texture_map):
    sheet = _view(texture_map, 20.0)
    for heading in (110.0, 200.0, 290.0):
        turns = round((heading - 20.0) / 90.0)
        seen = _view(texture_map, heading, size=turned_size((120, 80), turns))
        assert turn_image(seen, turns).shape == sheet.shape
        assert _corr(turn_image(seen, turns), sheet) > 0.99
        # turned the other way (a half turn off the right one): a sign error fails here
        assert _corr(turn_image(seen, turns + 2), sheet) < 0.5


def test_keypoints_follow_the_turned_pixels_and_come_back():
    image = np.zeros((5, 7), np.uint8)
    image[1, 6] = 255  # (x, y) = (6, 1) in a 7 x 5 image
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 5, (20, 2)).astype(np.float32)
    for turns in range(4):
        turned = turn_image(image, turns)
        y, x = np.argwhere(turned == 255)[0]
        np.testing.assert_allclose(turned_xy([[6.0, 1.0]], turns, (7, 5))[0], [x, y])
        assert turned.shape[::-1] == turned_size((7, 5), turns)
        np.testing.assert_allclose(unturned_xy(turned_xy(xy, turns, (7, 5)), turns, (7, 5)), xy, atol=1e-5)
    f = Features(xy, np.ones(20, np.float32), np.zeros((20, 4), np.float32), (7, 5), turns=1)
    g = turned_features(f, 1)
    assert g.image_size == (5, 7) and g.turns == 1 and f.subset(np.arange(3)).turns == 1
    np.testing.assert_allclose(g.keypoints_xy, turned_xy(xy, 1, (7, 5)))


def test_a_quarter_compass_cache_reads_a_bin_in_the_first_quarter_and_its_turns():
    class _Map:
        gsd = 0.2

    cache = ReferenceFeatureCache(_Map(), SiftDetector(10), yaw_bin_deg=15.0, yaw_span_deg=90.0)
    assert cache.num_yaw_bins == 6 and cache.tiling.yaw_span_deg == 90.0
    for heading, (index, sheet_yaw, turns) in {100.0: (1, 15.0, 1), 359.0: (0, 0.0, 0), 265.0: (0, 0.0, 3),
                                               80.0: (5, 75.0, 0), 83.0: (0, 0.0, 1), -112.2: (5, 75.0, 2)}.items():
        assert cache.yaw_bin(heading) == (index, sheet_yaw) and cache.quarter_turns(heading) == turns, heading
    compass = ReferenceFeatureCache(_Map(), SiftDetector(10), yaw_bin_deg=15.0)
    assert compass.yaw_bin(265.0) == (18, 270.0) and compass.quarter_turns(265.0) == 0
    with pytest.raises(ValueError, match="yaw_span_deg"):
        ReferenceFeatureCache(_Map(), SiftDetector(10), yaw_span_deg=180.0)
    with pytest.raises(ValueError, match="divide 90"):
        ReferenceFeatureCache(_Map(), SiftDetector(10), yaw_bin_deg=40.0, yaw_span_deg=90.0)
    with pytest.raises(ValueError, match="yaw_span_deg must be 90 or 360"):
        load_config(overrides={"reference": {"yaw_span_deg": 180.0}})


def test_a_turned_patch_covers_the_ground_of_the_compass_patch(texture_map):
    refmap = texture_map
    att = Attitude(100.0, 60.0, 0.0)  # oblique: the footprint is longer along the heading
    plan = plan_patch(np.array([5.0, -3.0, 600.0]), 2.0, camera_to_world(att), att.yaw, INTR, 500.0, refmap.gsd,
                      PatchConfig(max_patch_px=256))
    assert plan.width_px != plan.height_px
    quarter = ReferenceFeatureCache(refmap, SiftDetector(2000), tile_px=128, overlap_px=16, yaw_span_deg=90.0)
    compass = ReferenceFeatureCache(refmap, SiftDetector(2000), tile_px=128, overlap_px=16)
    q, c = quarter.patch(plan), compass.patch(plan)
    assert (q.yaw_deg, q.quarter_turns, q.heading_deg) == (15.0, 1, 105.0)
    assert (c.yaw_deg, c.quarter_turns, c.heading_deg) == (105.0, 0, 105.0)
    assert (q.width_px, q.height_px) == (c.height_px, c.width_px)

    def corners(p):
        w, h = p.width_px - 1, p.height_px - 1  # the outer pixel centres
        return p.local_xy([[0, 0], [w, 0], [0, h], [w, h]])

    # the same rectangle of ground, its corners named from another side
    d = np.linalg.norm(corners(q)[:, None] - corners(c)[None], axis=2).min(axis=1)
    assert d.max() < 0.01, d
    assert len(q.features) > 50 and refmap.contains(q.local_xy(q.features.keypoints_xy)).all()


@pytest.mark.models
def test_the_small_scene_localizes_on_quarter_compass_sheets_as_on_the_compass(scene, localizers):
    noise = PriorNoise(offset_m=10.0, yaw_deg=5.0)
    errors = {}
    for span in (360.0, 90.0):
        loc = localizers(load_config(overrides={"reference": {"yaw_span_deg": span}, "tracking": {"enabled": False}}))
        out = errors[span] = []
        for rec in scene.frames:
            r = loc.localize(frame_from_record(rec, noise))
            out.append(horizontal_error(r, rec) if r.success else np.inf)
    turned = [loc.reference.quarter_turns(rec.attitude.yaw) for rec in scene.frames]
    assert sum(t != 0 for t in turned) >= 5 and len(set(turned)) >= 3, turned
    within = {span: sum(e < 1.0 for e in errs) for span, errs in errors.items()}
    assert within[90.0] >= within[360.0] - 1 and within[90.0] >= 6, errors
