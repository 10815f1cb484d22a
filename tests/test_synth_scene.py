"""Generated scenes: geometry consistency, the co-visibility gap, georeferencing,
determinism. One small scene per preset is generated once per test session."""

from __future__ import annotations

import filecmp

import cv2
import numpy as np
import pytest
import rasterio

from deco_tools.dataset import load_scene
from deco_tools.synth.generate import build_scene, generate_scene
from deco_tools.synth.imu import R_BODY_CAMERA
from deco_tools.synth.options import SynthOptions
from deco_core.heightfield import SURFACE_HORIZONTAL, SURFACE_VERTICAL

pytestmark = pytest.mark.slow

# Small but realistic: a 600 m tile (the footprint constraint needs room for oblique
# views), 0.25 m cells, fx = 1.2 width. Oblique frames at the full 640x480 for the
# keypoint test; nadir and mixed at 320x240 with more frames to average over.
SMALL = dict(tile_m=600.0, cell_m=0.25, dsm_gsd_m=0.5, seed=3, fx_factor=1.2,
             orientation_noise_deg=0.0, gyro_noise_rad_s=0.0, accel_noise_m_s2=0.0)
PER_PRESET = {"oblique": dict(frames=6), "nadir": dict(frames=12, camera="320x240"),
              "mixed": dict(frames=4, camera="320x240")}


@pytest.fixture(scope="session")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    out = {}
    for preset, extra in PER_PRESET.items():
        opts = SynthOptions(preset=preset, **SMALL, **extra)
        generate_scene(opts, root / preset)
        out[preset] = (opts, load_scene(root / preset))
    return out


@pytest.fixture(scope="session")
def oblique_model(scenes):
    return build_scene(scenes["oblique"][0])


def _world_points(frame):
    depth = frame.load_depth()
    K = frame.intrinsics
    uv = np.stack(np.meshgrid(np.arange(K.width), np.arange(K.height)), -1).reshape(-1, 2).astype(float)
    pts = frame.position_enu + (K.rays(uv) * depth.reshape(-1, 1)) @ frame.R_wc.T
    return pts, depth.ravel(), frame.load_classes().ravel()


def test_building_corners_project_onto_pixels_with_their_depth(scenes, oblique_model):
    _, scene = scenes["oblique"]
    r = oblique_model.tracer.raster
    corners = np.array([(r.west + c * r.gsd, r.north - rr * r.gsd, b.top)
                        for b in oblique_model.layout.buildings for rr, c in b.corner_cells()])
    seen = matched = 0
    for frame in scene.frames:
        depth = frame.load_depth()
        K = frame.intrinsics
        pc = (corners - frame.position_enu) @ frame.R_wc
        uv = K.project(pc)
        ok = np.isfinite(uv[:, 0]) & (uv[:, 0] > 2) & (uv[:, 0] < K.width - 3) & (uv[:, 1] > 2) & (uv[:, 1] < K.height - 3)
        for (u, v), z in zip(uv[ok], pc[ok, 2]):
            win = depth[int(round(v)) - 1:int(round(v)) + 2, int(round(u)) - 1:int(round(u)) + 2]
            seen += 1
            if np.any(np.abs(win - z) < 0.01 * z):
                matched += 1
            else:
                # not visible: something nearer must cover the corner, never see-through
                assert np.nanmin(win) < z, f"corner at depth {z:.2f} m rendered behind: {win}"
    assert seen >= 20 and matched >= 0.3 * seen, (seen, matched)


def test_backprojected_depth_lies_on_surfaces_and_on_the_dsm(scenes, oblique_model):
    opts, scene = scenes["oblique"]
    r = oblique_model.tracer.raster
    with rasterio.open(scene.dsm_path) as ds:
        dsm = ds.read(1)
        inv = ~ds.transform
    dist_all, dsm_err = [], []
    for frame in scene.frames:
        pts, depth, cls = _world_points(frame)
        fin = np.isfinite(depth)
        row, col = r.cell_of(pts[fin, 0], pts[fin, 1])
        row = np.clip(row, 0, r.shape[0] - 1)
        col = np.clip(col, 0, r.shape[1] - 1)
        c = cls[fin]
        top = c == SURFACE_HORIZONTAL
        dist = np.empty(fin.sum())
        dist[top] = np.abs(pts[fin][top, 2] - r.heights[row[top], col[top]])
        gx = (pts[fin, 0] - r.west) / r.gsd
        gy = (r.north - pts[fin, 1]) / r.gsd
        to_line = np.minimum(np.abs(gx - np.round(gx)), np.abs(gy - np.round(gy))) * r.gsd
        dist[~top] = to_line[~top]
        dist_all.append(dist)
        e = pts[fin][top, 0] + scene.info.origin_easting
        n = pts[fin][top, 1] + scene.info.origin_northing
        cc, rr = inv * (e, n)
        rr, cc = np.floor(rr).astype(int), np.floor(cc).astype(int)
        h = dsm[np.clip(rr, 0, dsm.shape[0] - 1), np.clip(cc, 0, dsm.shape[1] - 1)]
        dsm_err.append(np.abs(pts[fin][top, 2] + scene.info.origin_height - h))
    assert np.median(np.concatenate(dist_all)) < 0.2
    assert np.nanmedian(np.concatenate(dsm_err)) < 0.2


def test_vertical_fraction_oblique_vs_nadir(scenes):
    def mean_vertical(scene):
        return float(np.mean([np.mean(f.load_classes() == SURFACE_VERTICAL) for f in scene.frames]))
    assert mean_vertical(scenes["oblique"][1]) >= 0.25
    assert mean_vertical(scenes["nadir"][1]) <= 0.10


def test_sift_keypoints_fire_on_facades_in_oblique_frames(scenes):
    sift = cv2.SIFT_create(nfeatures=1024)
    fractions = []
    for frame in scenes["oblique"][1].frames:
        kps = sift.detect(cv2.cvtColor(frame.load_image(), cv2.COLOR_RGB2GRAY), None)
        kps = sorted(kps, key=lambda k: -k.response)[:1024]
        cls = frame.load_classes()
        fractions.append(np.mean([cls[min(int(round(k.pt[1])), cls.shape[0] - 1),
                                      min(int(round(k.pt[0])), cls.shape[1] - 1)] == SURFACE_VERTICAL for k in kps]))
    assert np.mean(fractions) >= 0.30, fractions


def test_geotiffs_georeferenced_and_footprints_inside(scenes):
    for preset, (opts, scene) in scenes.items():
        with rasterio.open(scene.ortho_path) as o, rasterio.open(scene.dsm_path) as d:
            assert o.crs.to_string() == opts.crs and d.crs.to_string() == opts.crs
            assert o.count == 3 and o.dtypes[0] == "uint8"
            assert d.count == 1 and d.dtypes[0] == "float32" and np.isnan(d.nodata)
            half = 0.5 * opts.tile_m
            for ds, gsd in ((o, opts.ortho_gsd_m), (d, opts.dsm_gsd_m)):
                assert ds.transform.a == pytest.approx(gsd) and ds.transform.e == pytest.approx(-gsd)
                assert ds.transform.c == pytest.approx(opts.origin_easting - half)
                assert ds.transform.f == pytest.approx(opts.origin_northing + half)
            bounds = o.bounds
        for frame in scene.frames:
            pts, depth, _ = _world_points(frame)
            pts = pts[np.isfinite(depth)]
            e = pts[:, 0] + scene.info.origin_easting
            n = pts[:, 1] + scene.info.origin_northing
            assert np.all((e > bounds.left) & (e < bounds.right) & (n > bounds.bottom) & (n < bounds.top)), preset
            assert opts.pitch_range[0] <= frame.attitude.pitch <= opts.pitch_range[1]
            assert abs(frame.attitude.roll) <= opts.roll_max_deg + 1e-9


def test_imu_orientation_is_body_in_enu_through_the_mount(scenes):
    opts, scene = scenes["mixed"]
    imu = scene.load_imu()
    np.testing.assert_allclose(scene.info.R_body_camera, R_BODY_CAMERA)
    assert np.all(np.diff(imu.stamp_ns) == int(1e9 / opts.imu_rate_hz))
    from deco_core.attitude import quaternion_to_matrix
    for frame in scene.frames:
        i = int(np.searchsorted(imu.stamp_ns, frame.stamp_ns))
        assert imu.stamp_ns[i] == frame.stamp_ns
        np.testing.assert_allclose(quaternion_to_matrix(imu.quaternion[i]), frame.R_wc @ R_BODY_CAMERA.T, atol=1e-6)


def test_same_seed_gives_identical_files_and_cross_domain_differs(tmp_path):
    opts = SynthOptions(tile_m=160.0, cell_m=0.4, max_range_m=150.0, frames=2, camera="160x120", seed=11,
                        altitude_min_m=60.0, dsm_holes=2, distortion=(-0.05, 0.01, 0.0, 0.0))
    for name in ("a", "b"):
        generate_scene(opts, tmp_path / name)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) >= 10
    _, mismatch, errors = filecmp.cmpfiles(tmp_path / "a", tmp_path / "b", [str(f) for f in files], shallow=False)
    assert not mismatch and not errors
    cross = SynthOptions(**{**opts.to_dict(), "distortion": tuple(opts.distortion), "cross_domain": True})
    generate_scene(cross, tmp_path / "c")
    with rasterio.open(tmp_path / "a/reference/ortho.tif") as a, rasterio.open(tmp_path / "c/reference/ortho.tif") as c:
        assert a.transform == c.transform and a.shape == c.shape
        diff = np.abs(a.read().astype(float) - c.read().astype(float)).mean()
    assert diff > 5.0
    with rasterio.open(tmp_path / "a/reference/dsm.tif") as d:
        assert np.isnan(d.read(1)).any()  # nodata holes


@pytest.mark.parametrize("trajectory", ["lawnmower", "orbit"])
def test_structured_trajectories_stay_inside_the_map(tmp_path, trajectory):
    opts = SynthOptions(trajectory=trajectory, tile_m=400.0, cell_m=0.5, tex_factor=1, max_range_m=250.0,
                        frames=8, camera="160x120", preset="oblique", seed=5, dsm_gsd_m=0.5)
    generate_scene(opts, tmp_path)
    scene = load_scene(tmp_path)
    assert len(scene.frames) == 8
    steps = [np.linalg.norm(b.position_enu - a.position_enu) for a, b in zip(scene.frames, scene.frames[1:])]
    assert np.allclose(steps, opts.speed_mps / opts.frame_rate_hz, rtol=0.35)
    for f in scene.frames:
        assert 20.0 <= f.attitude.pitch <= 60.0
