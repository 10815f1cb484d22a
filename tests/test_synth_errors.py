"""The real world's errors of `deco synth` (issue 31 items 3 and 5): each option does
what it says on tiny scenes, is deterministic by seed and leaves the ground truth
exact."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
import yaml

from deco_core.attitude import angle_between_deg, camera_to_world, quaternion_to_matrix
from deco_tools.cli import main as deco_main
from deco_tools.commands import synth
from deco_tools.commands.synth import options_from_args
from deco_tools.dataset import load_scene
from deco_tools.evaluate import PriorNoise, noisy_prior
from deco_tools.synth.camera_errors import CameraErrors, apply_camera_errors, motion_kernel
from deco_tools.synth.city import draw_cars
from deco_tools.synth.conventional import plan_mosaic
from deco_tools.synth.epoch import earlier_world
from deco_tools.synth.generate import build_scene, generate_scene, rng_for
from deco_tools.synth.imu import R_BODY_CAMERA
from deco_tools.synth.options import DJI_DISTORTION, ERROR_PRESETS, SynthOptions, with_errors
from deco_tools.synth.surface import rasterize

TINY = SynthOptions(tile_m=200.0, cell_m=0.5, dsm_gsd_m=0.5, tex_factor=1, ortho_gsd_m=0.25, frames=2,
                    camera="160x120", altitude_min_m=50.0, altitude_max_m=120.0, max_range_m=250.0, seed=3)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Tiny scenes by options, each generated once for the module."""
    made: dict[SynthOptions, Path] = {}

    def make(**changes) -> Path:
        options = replace(TINY, **changes)
        if options not in made:
            made[options] = tmp_path_factory.mktemp("scene")
            generate_scene(options, made[options])
        return made[options]
    return make


def _ortho(scene: Path) -> np.ndarray:
    with rasterio.open(scene / "reference" / "ortho.tif") as ds:
        return np.moveaxis(ds.read(), 0, -1)


def _dsm(scene: Path):
    with rasterio.open(scene / "reference" / "dsm.tif") as ds:
        return ds.read(1), ds.transform, ds.tags()


def _meta(scene: Path) -> dict:
    return yaml.safe_load((scene / "scene.yaml").read_text())


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)


def _truth(scene: Path) -> list[dict]:
    """Each frame's ground truth as frames.jsonl holds it (the IMU's prior left out)."""
    recs = [json.loads(line) for line in (scene / "frames.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "prior_attitude"} for r in recs]


def _frames_equal(a: Path, b: Path) -> bool:
    return all((a / "frames" / p.name).read_bytes() == p.read_bytes() for p in sorted((b / "frames").iterdir()))


# -- the map's errors ------------------------------------------------------------


def test_photogrammetric_dsm_smooths_edges_and_has_holes_under_trees_and_at_the_borders(scenes):
    exact = scenes(dsm_gsd_m=0.8)
    photo = scenes(dsm_gsd_m=0.8, dsm_source="photogrammetric")
    z_exact, transform, _ = _dsm(exact)
    z_photo, transform_photo, tags = _dsm(photo)
    assert transform_photo == transform and transform.a == pytest.approx(0.8)
    assert tags["DSM_KIND"] == "surface" and _meta(photo)["reference"]["dsm_source"] == "photogrammetric"
    # every border has its ragged nodata band; the inside is mostly valid
    nan = np.isnan(z_photo)
    for edge in (nan[0], nan[-1], nan[:, 0], nan[:, -1]):
        assert edge.mean() > 0.5
    assert nan[40:-40, 40:-40].mean() < 0.15
    # nodata under many crowns (the map's trees: the time gap is off, so the flight's)
    layout = build_scene(replace(TINY, dsm_gsd_m=0.8)).layout
    px = TINY.cell_m / 0.8
    inner = [t for t in layout.trees if 40 < t.row * px < z_photo.shape[0] - 40 and 40 < t.col * px < z_photo.shape[1] - 40]
    under = [nan[int(t.row * px), int(t.col * px)] for t in inner]
    assert len(inner) >= 10 and 0.4 < np.mean(under) < 0.85
    # building edges smoothed: the steepest steps are much lower; heights stay close elsewhere
    valid = ~nan & ~np.isnan(z_exact)
    steps_exact = np.abs(np.diff(z_exact, axis=1))[valid[:, 1:] & valid[:, :-1]]
    steps_photo = np.abs(np.diff(z_photo, axis=1))[valid[:, 1:] & valid[:, :-1]]
    assert np.percentile(steps_photo, 99.9) < 0.6 * np.percentile(steps_exact, 99.9)
    assert np.median(np.abs(z_photo - z_exact)[valid]) < 0.2


def test_terrain_dem_is_coarse_and_has_no_building_or_tree(scenes):
    scene = scenes(dsm_source="terrain")
    dem, transform, tags = _dsm(scene)
    assert transform.a == pytest.approx(30.0) and -transform.e == pytest.approx(30.0)
    assert dem.shape == (7, 7) and np.isfinite(dem).all()            # 200 m tile in 30 m cells, covered
    assert tags["DSM_KIND"] == "terrain"
    assert _meta(scene)["reference"]["dsm_kind"] == "terrain" and _meta(scene)["reference"]["dsm_gsd_m"] == 30.0
    local = dem - 560.0
    layout = build_scene(TINY).layout
    assert np.abs(local.mean() - layout.terrain.mean()) < 0.3
    # no building height anywhere: the slope of a gentle terrain, and below every roof
    gy, gx = np.gradient(local, 30.0)
    assert np.hypot(gx, gy).max() < 0.05
    assert local.max() < min(b.base + b.height for b in layout.buildings) - 2.0
    # the exact DSM of the same scene says surface
    assert _meta(scenes())["reference"]["dsm_kind"] == "surface"
    assert _truth(scene) == _truth(scenes())


def test_misregistration_shifts_the_ortho_by_the_given_metres_against_the_dsm(scenes):
    clean, shifted = scenes(), scenes(ortho_shift_m=1.5)
    e, n = _meta(shifted)["reference"]["errors"]["ortho_shift_en_m"]
    assert np.hypot(e, n) == pytest.approx(1.5, abs=1e-5)
    (dx, dy), _ = cv2.phaseCorrelate(_gray(_ortho(clean)), _gray(_ortho(shifted)))
    assert (dx * TINY.ortho_gsd_m, -dy * TINY.ortho_gsd_m) == pytest.approx((e, n), abs=0.05)
    assert (clean / "reference/dsm.tif").read_bytes() == (shifted / "reference/dsm.tif").read_bytes()
    assert _truth(shifted) == _truth(clean)


def test_conventional_ortho_leans_roofs_away_from_the_photo_nadir(scenes):
    height = 300.0
    true, lean = scenes(), scenes(ortho_lean_height_m=height, ortho_photo_spacing_m=200.0)
    assert _meta(lean)["reference"]["errors"]["ortho_photos"] == 1
    model = build_scene(TINY)
    geo = model.geo
    centre = plan_mosaic(geo.west, geo.north, geo.size_m, TINY.ortho_gsd_m, 200.0, rng_for(TINY.seed, "mosaic")).centres[0]
    z_flight = model.layout.terrain.mean() + height
    gsd, cell = TINY.ortho_gsd_m, TINY.cell_m
    a, b = _gray(_ortho(true)), _gray(_ortho(lean))
    tested = 0
    for bld in sorted(model.layout.buildings, key=lambda x: -x.height):
        r0, c0, r1, c1 = bld.rect
        if min(r1 - r0, c1 - c0) * cell < 14.0 or bld.roof != "flat" or bld.notch is not None:
            continue
        p = np.array([geo.west + 0.5 * (c0 + c1) * cell, geo.north - 0.5 * (r0 + r1) * cell])
        z_roof, z_ground = bld.base + bld.height, bld.base
        g = centre + (p - centre) * (z_flight - z_ground) / (z_flight - z_roof)
        shift = g - p
        if np.hypot(*shift) < 1.0:
            continue
        # the roof window of the true ortho, found displaced in the conventional one
        win, reach = int(min(r1 - r0, c1 - c0) * cell / gsd * 0.7), int(12.0 / gsd)
        row, col = int((geo.north - p[1]) / gsd) - win // 2, int((p[0] - geo.west) / gsd) - win // 2
        template = a[row:row + win, col:col + win].astype(np.float32)
        if min(row, col) < reach or max(row, col) + win + reach > b.shape[0]:
            continue
        region = b[row - reach:row + win + reach, col - reach:col + win + reach].astype(np.float32)
        score = cv2.matchTemplate(region, template, cv2.TM_CCOEFF_NORMED)
        dy, dx = np.unravel_index(np.argmax(score), score.shape)
        assert score.max() > 0.5
        assert ((dx - reach) * gsd, -(dy - reach) * gsd) == pytest.approx(tuple(shift), abs=0.75), bld
        tested += 1
        if tested == 3:
            break
    assert tested >= 2
    assert _truth(lean) == _truth(true)


def test_mosaic_seams_change_the_exposure_per_photo(scenes):
    clean, seams = scenes(), scenes(ortho_seams=True, ortho_photo_spacing_m=100.0)
    geo = build_scene(TINY).geo
    labels = plan_mosaic(geo.west, geo.north, geo.size_m, TINY.ortho_gsd_m, 100.0, rng_for(TINY.seed, "mosaic")).labels
    a, b = _ortho(clean).astype(float), _ortho(seams).astype(float)
    gains = []
    for k in range(labels.max() + 1):
        m = (labels == k) & (a.min(-1) > 20) & (a.max(-1) < 200)
        gains.append(np.median(b[m].sum(-1) / a[m].sum(-1)))
    assert len(gains) == 4 and np.ptp(gains) > 0.03          # the cells differ ...
    for k, g in enumerate(gains):                              # ... and each is one gain throughout
        m = (labels == k) & (a.min(-1) > 20) & (a.max(-1) < 200)
        assert np.percentile(np.abs(b[m].sum(-1) / a[m].sum(-1) - g), 90) < 0.03


def test_ortho_holes_are_declared_nodata(scenes):
    scene = scenes(ortho_holes=3)
    with rasterio.open(scene / "reference" / "ortho.tif") as ds:
        assert ds.nodata == 0
        rgb = np.moveaxis(ds.read(), 0, -1)
        valid = ds.dataset_mask() > 0
    hole = (rgb == 0).all(-1)
    assert 0.002 < hole.mean() < 0.2
    assert (valid == ~hole).all() and (rgb[~hole] > 0).all()
    assert _meta(scene)["reference"]["ortho_nodata"] == 0


def test_time_gap_map_is_older_than_the_flight(scenes):
    clean, gap = scenes(), scenes(time_gap=True)
    model = build_scene(TINY)
    earlier = earlier_world(model.layout, rng_for(TINY.seed, "time_gap"))
    meta = _meta(gap)["reference"]["errors"]["time_gap"]
    assert meta == {"buildings_built_since": len(earlier.sites), "trees_planted_since": earlier.trees_missing}
    assert len(earlier.sites) >= 1 and earlier.trees_missing >= 5
    z_clean, _, _ = _dsm(clean)
    z_gap, _, _ = _dsm(gap)
    px = TINY.cell_m / TINY.dsm_gsd_m
    for r0, c0, r1, c1 in earlier.sites:       # a building of the flight is bare ground in the map
        sl = np.s_[int((r0 + 2) * px):int((r1 - 2) * px), int((c0 + 2) * px):int((c1 - 2) * px)]
        terrain = model.layout.terrain[r0:r1, c0:c1].mean() + 560.0
        assert np.median(z_clean[sl]) > terrain + 3.0
        assert np.abs(np.median(z_gap[sl]) - terrain) < 0.5
    # less stands above the ground (fewer buildings and trees), and the ortho's season is another
    def raised(z):                             # share of the map above the ground (DSM cell = heightfield cell)
        return ((z - 560.0) - model.layout.terrain > 2.0).mean()
    assert raised(z_gap) < raised(z_clean)
    assert np.abs(_gray(_ortho(gap)) - _gray(_ortho(clean))).mean() > 5.0
    assert _truth(gap) == _truth(clean) and _frames_equal(gap, clean)


def test_time_gap_map_keeps_the_roofs_of_the_buildings_standing_then(scenes):
    """The buildings put up since are razed, not left out of the surface's draws:
    leaving them out repainted every roof drawn after the first of them."""
    clean, gap = _ortho(scenes()).astype(np.float64), _ortho(scenes(time_gap=True)).astype(np.float64)
    model = build_scene(TINY)
    earlier = earlier_world(model.layout, rng_for(TINY.seed, "time_gap"))
    px = TINY.cell_m / TINY.ortho_gsd_m
    kept = [b for b in model.layout.buildings if b.id not in earlier.built_since]
    assert len(kept) >= 5 and len(earlier.built_since) == len(earlier.sites) >= 1
    for b in kept:                             # the same colour, under the winter sun's dimmer light
        r0, c0, r1, c1 = b.rect
        sl = np.s_[int((r0 + 2) * px):int((r1 - 2) * px), int((c0 + 2) * px):int((c1 - 2) * px)]
        now, then = clean[sl].reshape(-1, 3), gap[sl].reshape(-1, 3)
        def chroma(rgb):
            return np.median(rgb / np.maximum(rgb.sum(1, keepdims=True), 1.0), 0)
        assert np.abs(chroma(then) - chroma(now)).max() < 0.005, b.id
        assert np.median(then.sum(1)) < np.median(now.sum(1)), b.id
    # the surface: the kept roofs' albedo the flight's (but where a crown of another size
    # overhangs), the razed footprints bare terrain
    flight = rasterize(model.layout, draw_cars(rng_for(TINY.seed, "cars"), model.layout.car_slots,
                                               TINY.car_occupancy), rng_for(TINY.seed, "surface"), TINY.tex_factor)
    ref = rasterize(earlier.drawn, (), rng_for(TINY.seed, "surface"), TINY.tex_factor, leaf_off=True,
                    razed=earlier.built_since)
    for b in model.layout.buildings:
        roof = flight.building_id == b.id
        if b.id in earlier.built_since:
            assert (ref.building_id[roof] == 0).all()
            assert np.array_equal(ref.heights[roof], model.layout.terrain[roof])
        else:
            assert (ref.building_id[roof] == b.id).all()
            assert (ref.albedo[roof] == flight.albedo[roof]).all(1).mean() > 0.99, b.id


# -- the camera's and the IMU's errors --------------------------------------------


def test_strong_barrel_distortion_of_the_preset_is_rendered_and_recorded(scenes):
    assert ERROR_PRESETS["real"]["distortion"] == DJI_DISTORTION and DJI_DISTORTION[0] == pytest.approx(-0.26)
    scene = load_scene(scenes(distortion=DJI_DISTORTION))
    K = scene.frames[0].intrinsics
    assert K.dist == DJI_DISTORTION
    # barrel: the image corners map to rays further out than the pinhole's, and the
    # model inverts over the whole image (no fold-over)
    corners = np.array([[0.0, 0.0], [K.width - 1.0, K.height - 1.0]])
    rays = K.rays(corners)
    pinhole = K.undistorted().rays(corners)
    assert (np.abs(rays[:, 0] / rays[:, 2]) > np.abs(pinhole[:, 0] / pinhole[:, 2]) * 1.02).all()
    assert K.project(rays) == pytest.approx(corners, abs=0.05)
    assert not _frames_equal(scenes(), scenes(distortion=DJI_DISTORTION))


def _sharpness(img: np.ndarray) -> float:
    return float(cv2.Laplacian(_gray(img), cv2.CV_64F).var())


def test_motion_blur_blurs_frames_and_leaves_depth_and_truth(scenes):
    clean, blur = scenes(), scenes(motion_blur_px=6.0)
    for name in ("000000", "000001"):
        a = cv2.imread(str(clean / "frames" / f"{name}.png"))
        b = cv2.imread(str(blur / "frames" / f"{name}.png"))
        assert a.shape == b.shape and _sharpness(b) < 0.8 * _sharpness(a)
        assert abs(float(a.mean()) - float(b.mean())) < 1.0
        assert (clean / "depth" / f"{name}.npy").read_bytes() == (blur / "depth" / f"{name}.npy").read_bytes()
    assert _truth(blur) == _truth(clean)


def test_motion_blur_kernel_blurs_along_its_direction():
    img = np.zeros((64, 64), np.float32)
    img[:, ::8] = 255.0                                       # vertical lines
    across = cv2.filter2D(img, -1, motion_kernel(6.0, 0.0), borderType=cv2.BORDER_REFLECT)
    along = cv2.filter2D(img, -1, motion_kernel(6.0, np.pi / 2), borderType=cv2.BORDER_REFLECT)
    assert motion_kernel(6.0, 0.3).sum() == pytest.approx(1.0)
    assert np.abs(along - img).max() < 1e-3 < 100.0 < np.abs(across - img).max()
    rgb = np.dstack([img] * 3).astype(np.uint8)
    once = apply_camera_errors(rgb, CameraErrors(motion_blur_px=6.0), np.random.default_rng(1))
    assert np.array_equal(once, apply_camera_errors(rgb, CameraErrors(motion_blur_px=6.0), np.random.default_rng(1)))


def test_exposure_changes_scale_each_frame_within_the_range(scenes):
    clean, exposed = scenes(), scenes(exposure_ev=0.5)
    ratios = []
    for name in ("000000", "000001"):
        a = cv2.imread(str(clean / "frames" / f"{name}.png")).astype(float)
        b = cv2.imread(str(exposed / "frames" / f"{name}.png")).astype(float)
        m = a.max(-1) < 150                                   # below saturation at +0.5 EV
        ratios.append(np.median(b[m] / np.maximum(a[m], 1.0)))
    assert all(2 ** -0.5 - 0.02 < r < 2 ** 0.5 + 0.02 for r in ratios)
    assert max(abs(np.log2(r)) for r in ratios) > 0.05 and ratios[0] != pytest.approx(ratios[1], abs=0.01)
    assert _truth(exposed) == _truth(clean)


def test_jpeg_changes_bytes_but_keeps_size(scenes):
    clean, jpeg = scenes(), scenes(jpeg_quality=60)
    for name in ("000000", "000001"):
        a = cv2.imread(str(clean / "frames" / f"{name}.png"))
        b = cv2.imread(str(jpeg / "frames" / f"{name}.png"))
        assert a.shape == b.shape and not np.array_equal(a, b)
        assert cv2.PSNR(a, b) > 25.0
    assert _meta(jpeg)["camera_errors"]["jpeg_quality"] == 60
    assert _truth(jpeg) == _truth(clean)


def test_attitude_errors_go_into_the_imu_and_the_prior_not_the_truth(scenes):
    clean, errs = scenes(), scenes(imu_tilt_error_deg=(1.0, 2.0), imu_yaw_error_deg=(5.0, 20.0))
    assert _truth(errs) == _truth(clean) and _frames_equal(errs, clean)
    err = _meta(errs)["imu"]["attitude_error"]
    assert 1.0 <= abs(err["tilt_east_deg"]) <= 2.0 and 1.0 <= abs(err["tilt_north_deg"]) <= 2.0
    assert 5.0 <= abs(err["yaw_deg"]) <= 20.0
    scene = load_scene(errs)
    imu = scene.load_imu()
    for f in scene.frames:
        assert f.prior_attitude is not None
        R_true, R_prior = camera_to_world(f.attitude), camera_to_world(f.prior_attitude)
        E = R_prior @ R_true.T
        yaw = np.degrees(np.arctan2(E[1, 0], E[0, 0]))
        assert 0.75 * abs(err["yaw_deg"]) - 0.5 < abs(yaw) < 1.25 * abs(err["yaw_deg"]) + 0.5
        tilt = angle_between_deg(E[:, 2], np.array([0.0, 0.0, 1.0]))
        assert 0.7 < tilt < 2.0 * 1.25 * np.sqrt(2) + 0.1
        # imu.csv says the same (its white orientation noise aside)
        q = imu.quaternion[np.searchsorted(imu.stamp_ns, f.stamp_ns)]
        assert angle_between_deg((quaternion_to_matrix(q) @ R_BODY_CAMERA)[:, 2], R_prior[:, 2]) < 0.3
        # and the bench's prior starts from it
        _, att = noisy_prior(f, PriorNoise())
        assert att == f.prior_attitude
    assert load_scene(clean).frames[0].prior_attitude is None


# -- presets, validation, determinism ---------------------------------------------


def test_the_real_preset_sets_every_error():
    o = with_errors(TINY, "real")
    assert o.dsm_source == "photogrammetric" and 0.5 <= o.dsm_gsd_m <= 1.0
    assert 0.5 <= o.ortho_shift_m <= 2.0 and o.ortho_lean_height_m > 0 and o.ortho_seams and o.ortho_holes > 0
    assert o.time_gap and o.distortion[0] == pytest.approx(-0.26)
    assert o.motion_blur_px > 0 and o.exposure_ev > 0 and 0 < o.jpeg_quality < 100
    assert o.imu_tilt_error_deg == (1.0, 2.0) and o.imu_yaw_error_deg == (5.0, 20.0)
    assert with_errors(TINY, "none") == TINY
    with pytest.raises(ValueError, match="error preset must be one of"):
        with_errors(TINY, "bad")


@pytest.mark.parametrize("changes, message", [
    ({"dsm_source": "lidar"}, "dsm_source must be one of"),
    ({"ortho_shift_m": -1.0}, "ortho_shift_m must be in"),
    ({"ortho_lean_height_m": 50.0}, "ortho_lean_height_m must be 0"),
    ({"jpeg_quality": 101}, "jpeg_quality must be 0"),
    ({"imu_yaw_error_deg": (20.0, 5.0)}, "imu_yaw_error_deg must be a range"),
    ({"imu_tilt_error_deg": (1.0,)}, "imu_tilt_error_deg must be a range"),
    ({"dsm_source": "terrain", "dsm_holes": 2}, "do not apply to dsm_source terrain"),
    ({"terrain_gsd_m": 1.0}, "terrain_gsd_m must be in"),
    ({"motion_blur_px": 100.0}, "motion_blur_px must be in"),
])
def test_bad_error_options_are_refused_in_one_line(changes, message):
    with pytest.raises(ValueError, match=message) as exc:
        replace(TINY, **changes)
    assert "\n" not in str(exc.value)


def test_cli_errors_preset_with_an_override(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    synth.register(parser.add_subparsers())
    args = parser.parse_args(["synth", "--errors", "real", "--jpeg-quality", "0", "--imu-yaw-error", "0", "0"])
    o = options_from_args(args)
    assert o.jpeg_quality == 0 and o.imu_yaw_error_deg == (0.0, 0.0) and o.time_gap and o.dsm_gsd_m == 0.8
    assert options_from_args(parser.parse_args(["synth"])) == SynthOptions()
    assert deco_main(["synth", "--out", str(tmp_path / "s"), "--ortho-shift", "20"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "ortho_shift_m must be in [0, 10], got 20.0" in err
    assert not (tmp_path / "s").exists()


def test_the_real_preset_is_deterministic_and_keeps_the_truth(tmp_path):
    o = with_errors(TINY, "real")
    generate_scene(o, tmp_path / "a")
    generate_scene(o, tmp_path / "b")
    for p in sorted((tmp_path / "a").rglob("*")):
        if p.is_file():
            assert p.read_bytes() == (tmp_path / "b" / p.relative_to(tmp_path / "a")).read_bytes(), p
    # the truth is the error-free scene's with the same camera (the distortion is the camera's own)
    generate_scene(replace(TINY, distortion=o.distortion), tmp_path / "c")
    assert _truth(tmp_path / "a") == _truth(tmp_path / "c")
    for p in sorted((tmp_path / "c" / "depth").iterdir()):
        assert p.read_bytes() == (tmp_path / "a" / "depth" / p.name).read_bytes()
