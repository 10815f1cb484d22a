"""AnyVisLoc and OrthoLoC samples written in their published formats from one of our
generated scenes, converted back, and compared with the original scene."""

import json

import cv2
import numpy as np
import pytest
import rasterio

from deco_tools.adapters import AdapterError, convert_anyvisloc, convert_ortholoc
from deco_core.attitude import extrinsic_from_pose
from deco_core.config import LocalizerConfig
from deco_tools.dataset import load_scene
from deco_tools.evaluate import scene_reference_map
from deco_tools.scene_cache import cached_scene
from deco_tools.synth.options import SynthOptions

pytestmark = pytest.mark.slow

TINY = SynthOptions(preset="oblique", frames=2, seed=5, tile_m=200.0, altitude_min_m=80.0, altitude_max_m=120.0)


@pytest.fixture(scope="module")
def scene():
    return load_scene(cached_scene(TINY, "test-adapters"))


def _rasters(scene):
    with rasterio.open(scene.ortho_path) as o, rasterio.open(scene.dsm_path) as d:
        return np.moveaxis(o.read(), 0, -1), o.transform, d.read(1).astype(np.float32), d.transform


def _write_anyvisloc(scene, root):
    ortho, ot, dsm, dt = _rasters(scene)
    info = scene.info
    west, north = ot.c - info.origin_easting, ot.f - info.origin_northing  # map corner, local ENU
    mean = float(np.nanmean(dsm))
    cv2.imwrite(str(root / "L01_map.png"), ortho[..., ::-1])
    np.save(root / "L01_dsm.npy", dsm)
    ref = {"modes": {"aerial": {
        "map_path": "L01_map.png", "dsm_path": "L01_dsm.npy",
        "map_resolution": [ot.a, ot.a], "dsm_resolution": [dt.a, dt.a], "map_origin_local": [0.0, 0.0],
        "dsm_origin_local": [dt.c - ot.c, ot.f - dt.f]}}}
    (root / "L01_reference.json").write_text(json.dumps(ref))
    samples = []
    for rec in scene.frames:
        c = rec.position_enu
        z = c[2] + info.origin_height - mean
        xyz = np.array([c[0] - west, north - c[1], z])  # their x East, y South
        M = extrinsic_from_pose(rec.attitude, [xyz[0], -xyz[1], xyz[2]])
        path = root / f"L01_{rec.id:04d}.npz"
        np.savez(path, image=rec.load_image(), K=rec.intrinsics.K, K_original=rec.intrinsics.K, dist=np.zeros(5),
                 uav_downsample=1, image_size=[rec.intrinsics.height, rec.intrinsics.width],
                 pose_c2w=np.linalg.inv(np.vstack([M, [0, 0, 0, 1]])), pose_w2c=np.vstack([M, [0, 0, 0, 1]]),
                 xyz=xyz, euler_deg=[rec.attitude.roll, -rec.attitude.pitch, rec.attitude.yaw], scene_id=1,
                 sample_id=rec.id)
        samples.append(path)
    return root / "L01_reference.json", samples, (info.origin_easting + west, info.origin_northing + north)


def test_anyvisloc_round_trip(scene, tmp_path):
    ref, samples, corner = _write_anyvisloc(scene, tmp_path)
    out = convert_anyvisloc(ref, samples, tmp_path / "scene", crs=scene.info.crs, map_corner_en=corner)
    conv = load_scene(out)
    assert len(conv.frames) == len(scene.frames)
    for a, b in zip(conv.frames, scene.frames):
        np.testing.assert_allclose(a.position_crs, b.position_crs, atol=1e-3)
        np.testing.assert_allclose(a.R_wc, b.R_wc, atol=1e-9)
        np.testing.assert_allclose(a.position_wgs84[:2], b.position_wgs84[:2], atol=1e-8)
    cfg = LocalizerConfig()
    m_conv, m_orig = scene_reference_map(conv, cfg), scene_reference_map(scene, cfg)
    # Same world point, same height and same map pixel through both frames.
    p = np.array([10.0, -15.0])
    p_conv = m_conv.crs_to_local(m_orig.local_to_crs([[*p, 0.0]]))[0, :2]
    assert m_conv.dsm_height([p_conv])[0] + conv.info.origin_height == pytest.approx(
        m_orig.dsm_height([p])[0] + scene.info.origin_height, abs=1e-3)
    np.testing.assert_allclose(m_conv.ortho_pixel_from_local([p_conv]), m_orig.ortho_pixel_from_local([p]), atol=1e-6)


def test_anyvisloc_rejects_inconsistent_pose(scene, tmp_path):
    ref, samples, corner = _write_anyvisloc(scene, tmp_path)
    d = dict(np.load(samples[0]))
    d["xyz"] = d["xyz"] * [1, -1, 1]  # y read the wrong way round
    np.savez(samples[0], **d)
    with pytest.raises(AdapterError, match="does not match xyz"):
        convert_anyvisloc(ref, samples, tmp_path / "scene", crs=scene.info.crs, map_corner_en=corner)
    bad = tmp_path / "bad.npz"
    np.savez(bad, image=np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(AdapterError, match="missing field"):
        convert_anyvisloc(ref, [bad], tmp_path / "scene2", crs=scene.info.crs, map_corner_en=corner)


def _write_ortholoc(scene, path, size=256):
    ortho, ot, _, _ = _rasters(scene)
    rec = scene.frames[0]
    info = scene.info
    cfg = LocalizerConfig()
    refmap = scene_reference_map(scene, cfg)
    r0 = c0 = (ortho.shape[0] - size) // 2
    dop = ortho[r0:r0 + size, c0:c0 + size]
    cols, rows = np.meshgrid(np.arange(c0, c0 + size), np.arange(r0, r0 + size))
    E = ot.c + (cols + 0.5) * ot.a
    N = ot.f + (rows + 0.5) * ot.e
    h = refmap.dsm_height(np.column_stack([E.ravel() - info.origin_easting, N.ravel() - info.origin_northing]))
    dsm = np.stack([E, N, h.reshape(size, size) + info.origin_height], axis=-1)
    depth = rec.load_depth()
    pts_cam = rec.intrinsics.backproject_depth_map(np.nan_to_num(depth, nan=1.0))
    world_local = pts_cam @ rec.R_wc.T + rec.position_enu
    point_map = world_local + [info.origin_easting, info.origin_northing, info.origin_height]
    point_map[~np.isfinite(depth)] = np.nan
    M = extrinsic_from_pose(rec.attitude, rec.position_crs)
    np.savez(path, image_query=rec.load_image(), point_map=point_map, image_dop=dop, dsm=dsm, scale=ot.a,
             extrinsics=M, intrinsics=rec.intrinsics.K)
    return rec


def test_ortholoc_round_trip(scene, tmp_path):
    rec = _write_ortholoc(scene, tmp_path / "sample.npz")
    conv = load_scene(convert_ortholoc(tmp_path / "sample.npz", tmp_path / "scene", crs=scene.info.crs))
    (frame,) = conv.frames
    np.testing.assert_allclose(frame.position_crs, rec.position_crs, atol=1e-3)
    np.testing.assert_allclose(frame.R_wc, rec.R_wc, atol=1e-9)
    d0, d1 = rec.load_depth(), frame.load_depth()
    both = np.isfinite(d0) & np.isfinite(d1)
    assert both.mean() > 0.5
    np.testing.assert_allclose(d1[both], d0[both], rtol=1e-4)
    m = scene_reference_map(conv, LocalizerConfig())
    assert m.gsd == pytest.approx(0.2)


def test_ortholoc_rejects_malformed_dsm(scene, tmp_path):
    _write_ortholoc(scene, tmp_path / "sample.npz")
    d = dict(np.load(tmp_path / "sample.npz"))
    d["dsm"] = d["dsm"][:10]
    np.savez(tmp_path / "broken.npz", **d)
    with pytest.raises(AdapterError, match="dsm must be"):
        convert_ortholoc(tmp_path / "broken.npz", tmp_path / "scene")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(AdapterError, match="not a readable"):
        convert_ortholoc(tmp_path / "junk.npz", tmp_path / "scene2")
