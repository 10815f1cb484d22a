"""The public datasets' own layouts, written here from one textured flat world with
known camera poses, converted by deco_tools.adapters and benched by `deco bench
--dataset`. Each writer follows its dataset's published layout:

AnyVisLoc   github.com/UAV-AVL/Benchmark README.md "Dataset Format", avl_data.py,
            docs/GROUND_TRUTH.md "Coordinate Sanitization" (heights minus the DSM mean)
OrthoLoC    github.com/deepscenario/OrthoLoC README.md "Structure of the Dataset", "Sample",
            ortholoc/dataset/OrthoLoC.py (dsm holds pixel centres, NaN where empty)
UAV-VisLoc  github.com/IntelliSensing/UAV-VisLoc README.md "More detailed file structure"
            (columns num,filename,date,lat,lon,height,Omega,Kappa,Phi1,Phi2, issue 3)

Images are the world's texture seen through each pose (a camera over a plane sees a
homography of it), so a pose the converter gets wrong is a frame that does not match
its map.
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest
import rasterio
from pyproj import Geod, Transformer
from rasterio.transform import from_origin
from rasterio.warp import Resampling, calculate_default_transform, reproject

from deco_core.attitude import Attitude, attitude_from_camera_to_world, camera_to_world, extrinsic_from_pose
from deco_core.camera import Intrinsics
from deco_core.config import LocalizerConfig
from deco_tools.adapters import (AdapterError, DatasetOptions, SkippedSample, Terrain, convert_anyvisloc,
                                 convert_ortholoc, convert_uavvisloc, prepare_dataset)
from deco_tools.cli import main as deco
from deco_tools.dataset import load_scene
from deco_tools.evaluate import scene_reference_map

GSD = 0.25
SIZE = 1200                     # texture pixels: a 300 m square world
GROUND = 12.0                   # absolute height of the flat ground
CAMERA = Intrinsics(260.0, 260.0, 159.5, 119.5, 320, 240)
# Local ENU, origin at the world's upper-left corner: x East in [0, 300], y North in [-300, 0].
POSES = [((150.0, -150.0, GROUND + 80.0), Attitude(30.0, 90.0, 0.0)),
         ((130.0, -165.0, GROUND + 70.0), Attitude(200.0, 75.0, 2.0)),
         ((170.0, -140.0, GROUND + 85.0), Attitude(100.0, 65.0, -3.0))]


def _texture(seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((SIZE, SIZE, 3), np.float32)
    for cells, weight in ((8, 0.35), (30, 0.3), (120, 0.2), (400, 0.15)):
        img += weight * cv2.resize(rng.random((cells, cells, 3), dtype=np.float32), (SIZE, SIZE),
                                   interpolation=cv2.INTER_CUBIC)
    img = np.clip(img * 255, 0, 255).astype(np.uint8)
    for _ in range(900):
        x, y = rng.integers(0, SIZE, 2)
        w, h = rng.integers(4, 40, 2)
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), tuple(int(c) for c in rng.integers(0, 256, 3)),
                      -1 if rng.random() < 0.6 else 2)
    return img


TEXTURE = _texture()


def _render(centre, attitude: Attitude, K: Intrinsics = CAMERA):
    """The image (RGB) and z-depth of a camera at local ``centre`` over the flat world."""
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1) @ camera_to_world(attitude).T
    s = (GROUND - centre[2]) / rays[..., 2]
    x, y = centre[0] + s * rays[..., 0], centre[1] + s * rays[..., 1]
    col, row = (x / GSD - 0.5).astype(np.float32), (-y / GSD - 0.5).astype(np.float32)
    image = cv2.remap(TEXTURE, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return image, s.astype(np.float32), np.stack([x, y, np.full_like(x, GROUND)], axis=-1)


# -- AnyVisLoc ----------------------------------------------------------------------------

SAT_OFFSET_PX = (40, 80)         # the satellite map starts 10 m East, 20 m South of the aerial one


def _dsm_abs() -> np.ndarray:
    dsm = np.full((300, 300), GROUND, np.float32)   # 1 m cells over the aerial map
    dsm[:25, :25] += 20.0                           # a block in a corner, outside every view: mean != ground
    return dsm


def write_anyvisloc(root, relpath_sample: int | None = 2):
    """ROOT/Scene_01/ as the release has it; returns (scene folder, the DSM mean)."""
    scene = root / "Scene_01"
    scene.mkdir(parents=True)
    dsm = _dsm_abs()
    mean = float(dsm.mean())
    cv2.imwrite(str(scene / "aerial_map.png"), TEXTURE[..., ::-1])
    np.save(scene / "aerial_dsm.npy", dsm - mean)
    r0, c0 = SAT_OFFSET_PX[1], SAT_OFFSET_PX[0]
    sat = cv2.resize(TEXTURE[r0:, c0:], None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(scene / "satellite_map.png"), sat[..., ::-1])
    np.save(scene / "satellite_dsm.npy", np.full((11, 11, 1), GROUND - mean, np.float32))  # 30 m, H x W x 1
    origin_sat = [c0 * GSD, r0 * GSD]
    ref = {"modes": {
        "aerial": {"map_path": "aerial_map.png", "dsm_path": "aerial_dsm.npy", "map_resolution": [GSD, GSD],
                   "dsm_resolution": [1.0, 1.0], "map_origin_local": [0.0, 0.0], "dsm_origin_local": [0.0, 0.0]},
        "satellite": {"map_path": "satellite_map.png", "dsm_path": "satellite_dsm.npy",
                      "map_resolution": [2 * GSD, 2 * GSD], "dsm_resolution": [30.0, 30.0],
                      "map_origin_local": origin_sat, "dsm_origin_local": [-15.0, -15.0]}}}
    (scene / "L01_reference.json").write_text(json.dumps(ref))
    (scene / "images").mkdir()
    for i, (c, att) in enumerate(POSES):
        image, _, _ = _render(c, att)
        enu = np.array([c[0], c[1], c[2] - mean])          # their z: height minus the DSM mean
        M = np.vstack([extrinsic_from_pose(att, enu), [0, 0, 0, 1]])   # in their PnP frame (x, -y, z)
        fields = dict(image=image, K=CAMERA.K, K_original=CAMERA.K, dist=np.zeros(5), uav_downsample=1.0,
                      image_size=np.array([CAMERA.height, CAMERA.width]), pose_w2c=M, pose_c2w=np.linalg.inv(M),
                      xyz=np.array([enu[0], -enu[1], enu[2]]), euler_deg=np.array([att.roll, 90 - att.pitch, att.yaw]),
                      scene_id=1, sample_id=f"L01_{i + 1:04d}")
        if i == relpath_sample:   # the release's other form: the image beside the sample
            cv2.imwrite(str(scene / "images" / f"L01_{i + 1:04d}.png"), image[..., ::-1])
            fields.update(image=np.zeros((0,), np.uint8), image_relpath=f"images/L01_{i + 1:04d}.png")
        np.savez(scene / f"L01_{i + 1:04d}.npz", **fields)
    return scene, mean


def test_anyvisloc_converted_poses_are_the_known_ones_with_heights_above_the_published_dsm(tmp_path):
    scene_dir, mean = write_anyvisloc(tmp_path / "AnyVisLoc")
    samples = sorted(scene_dir.glob("L01_????.npz"))
    conv = load_scene(convert_anyvisloc(scene_dir / "L01_reference.json", samples, tmp_path / "scene"))
    refmap = scene_reference_map(conv, LocalizerConfig())
    assert len(conv.frames) == len(POSES)
    for frame, (c, att) in zip(conv.frames, POSES):
        np.testing.assert_allclose(frame.position_enu, [c[0], c[1], c[2] - mean], atol=1e-6)
        np.testing.assert_allclose(frame.R_wc, camera_to_world(att), atol=1e-9)
        # the DSM and the camera share one height origin: the camera flies c_z - GROUND above the ground
        ground = refmap.dsm_height(np.array([[c[0] + 5.0, c[1] + 5.0]]))[0]
        assert frame.position_enu[2] - ground == pytest.approx(c[2] - GROUND, abs=1e-4)
        # the map's upper-left corner is the local origin (GDAL's corner convention)
        np.testing.assert_allclose(refmap.ortho_pixel_from_local(np.array([[c[0], c[1]]]))[0],
                                   [c[0] / GSD - 0.5, -c[1] / GSD - 0.5], atol=1e-6)
        np.testing.assert_array_equal(frame.load_image(), _render(c, att)[0])


def test_anyvisloc_satellite_mode_places_its_own_map_and_3d_dsm(tmp_path):
    scene_dir, mean = write_anyvisloc(tmp_path / "AnyVisLoc")
    samples = sorted(scene_dir.glob("L01_????.npz"))
    conv = load_scene(convert_anyvisloc(scene_dir / "L01_reference.json", samples, tmp_path / "sat", mode="satellite"))
    refmap = scene_reference_map(conv, LocalizerConfig())
    c = POSES[0][0]
    col, row = refmap.ortho_pixel_from_local(np.array([[c[0], c[1]]]))[0]
    assert (col, row) == pytest.approx(((c[0] - 10.0) / (2 * GSD) - 0.5, (-c[1] - 20.0) / (2 * GSD) - 0.5), abs=1e-6)
    assert conv.frames[0].position_enu[2] - refmap.dsm_height(np.array([c[:2]]))[0] == pytest.approx(c[2] - GROUND)


def test_anyvisloc_rejects_a_pose_that_is_not_at_xyz_and_names_missing_fields(tmp_path):
    scene_dir, _ = write_anyvisloc(tmp_path / "AnyVisLoc")
    samples = sorted(scene_dir.glob("L01_????.npz"))
    d = dict(np.load(samples[0]))
    d["xyz"] = d["xyz"] * [1, -1, 1]  # y read the wrong way round
    np.savez(samples[0], **d)
    with pytest.raises(AdapterError, match="does not match xyz"):
        convert_anyvisloc(scene_dir / "L01_reference.json", samples, tmp_path / "scene")
    np.savez(samples[0], image=np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(AdapterError, match=r"L01_0001\.npz: missing field\(s\) \['K', 'dist', 'pose_w2c', 'xyz'\]"):
        convert_anyvisloc(scene_dir / "L01_reference.json", samples, tmp_path / "scene2")
    ref = json.loads((scene_dir / "L01_reference.json").read_text())
    del ref["modes"]["aerial"]["dsm_resolution"]
    (scene_dir / "L01_reference.json").write_text(json.dumps(ref))
    with pytest.raises(AdapterError, match="L01_reference.json: missing field 'dsm_resolution'"):
        convert_anyvisloc(scene_dir / "L01_reference.json", samples[1:], tmp_path / "scene3")


# -- OrthoLoC -----------------------------------------------------------------------------

WORLD_EN = (691_000.0, 5_334_000.0)   # OrthoLoC's world: metric, z up, large offsets


def write_ortholoc(root, pose_index: int, name: str, dop_px: int = 640):
    """One sample .npz with every published key; the DOP/DSM window is centred on the view."""
    c, att = POSES[pose_index]
    image, depth, ground = _render(c, att)
    c0 = r0 = (SIZE - dop_px) // 2
    cols, rows = np.meshgrid(np.arange(c0, c0 + dop_px), np.arange(r0, r0 + dop_px))
    x, y = (cols + 0.5) * GSD + WORLD_EN[0], -(rows + 0.5) * GSD + WORLD_EN[1]   # pixel centres, north up
    dsm = np.stack([x, y, np.full(x.shape, GROUND)], axis=-1)
    dsm[:3, 1:40] = np.nan                     # no data in the first row, beside dsm[0, 0]
    centre = np.array([c[0] + WORLD_EN[0], c[1] + WORLD_EN[1], c[2]])
    point_map = ground + [WORLD_EN[0], WORLD_EN[1], 0.0]
    path = root / name
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, sample_id=path.stem, image_query=image, point_map=point_map, image_dop=TEXTURE[r0:r0 + dop_px,
             c0:c0 + dop_px], dsm=dsm, scale=np.array([GSD, GSD]), extrinsics=extrinsic_from_pose(att, centre),
             intrinsics=CAMERA.K, keypoints=np.zeros((0, 3)), vertices=np.zeros((0, 3)),
             faces=np.zeros((0, 3), np.int64), extrinsics_refined=extrinsic_from_pose(att, centre + [0.3, 0, 0]))
    return path, centre, depth


def test_ortholoc_converted_pose_and_depth_are_the_known_ones_despite_nodata_cells(tmp_path):
    path, centre, depth = write_ortholoc(tmp_path / "full" / "test_inPlace", 1, "L01_R0000.npz")
    conv = load_scene(convert_ortholoc(path, tmp_path / "scene"))
    (frame,) = conv.frames
    np.testing.assert_allclose(frame.position_crs, centre, atol=1e-6)
    np.testing.assert_allclose(frame.R_wc, camera_to_world(POSES[1][1]), atol=1e-9)
    np.testing.assert_allclose(frame.load_depth(), depth, rtol=1e-5)
    refmap = scene_reference_map(conv, LocalizerConfig())
    assert refmap.gsd == pytest.approx(GSD)
    local = refmap.crs_to_local(np.array([[centre[0], centre[1], GROUND]]))[0]
    assert frame.position_enu[2] - refmap.dsm_height(np.array([local[:2]]))[0] == pytest.approx(centre[2] - GROUND)


def test_ortholoc_names_a_malformed_sample(tmp_path):
    path, _, _ = write_ortholoc(tmp_path, 0, "L01_R0000.npz")
    d = dict(np.load(path))
    d["dsm"] = d["dsm"][:10]
    np.savez(tmp_path / "broken.npz", **d)
    with pytest.raises(AdapterError, match="dsm must be"):
        convert_ortholoc(tmp_path / "broken.npz", tmp_path / "scene")
    d = dict(np.load(path))
    d["scale"] = np.array([0.5, 0.5])
    np.savez(tmp_path / "scale.npz", **d)
    with pytest.raises(AdapterError, match=r"scale \[0.5, 0.5\] m/px disagrees"):
        convert_ortholoc(tmp_path / "scale.npz", tmp_path / "scene2")
    del d["extrinsics"]
    np.savez(tmp_path / "noext.npz", **d)
    with pytest.raises(AdapterError, match=r"missing field\(s\) \['extrinsics'\]"):
        convert_ortholoc(tmp_path / "noext.npz", tmp_path / "scene3")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(AdapterError, match="not a readable"):
        convert_ortholoc(tmp_path / "junk.npz", tmp_path / "scene4")


# ortholoc/assets/demo/urban_residential_{extrinsics,intrinsics}.json of
# github.com/deepscenario/OrthoLoC (d931732), as published: pose_w2c and K of a
# 1024 x 768 query over the demo's DOP (0.18 m, x -92.82..+91.5, y +92.84 down).
ORTHOLOC_DEMO_W2C = np.array([[0.10554596036672592, -0.9943498969078064, 0.01132544782012701, -10.356325149536133],
                              [-0.9026838541030884, -0.10058131814002991, -0.4183841347694397, -22.606689453125],
                              [0.41715937852859497, 0.03393545746803284, -0.9081996083259583, 101.86456298828125]])
ORTHOLOC_DEMO_K = np.array([[772.4036254882812, 0.0, 516.1470947265625], [0.0, 772.4036254882812, 385.53125],
                            [0.0, 0.0, 1.0]])


def test_ortholoc_the_published_demo_pose_is_world_to_camera_with_opencv_axes(tmp_path):
    """Read as world->camera with OpenCV axes, the demo's pose is a camera 83 m over
    its DOP looking 65 degrees down, and its point map (here: the ground z = 0 seen
    through that pose) is in front of it: read as camera->world, or with OpenGL's
    -z forward, it would look up and see none of the ground."""
    R, t = ORTHOLOC_DEMO_W2C[:, :3], ORTHOLOC_DEMO_W2C[:, 3]
    centre = -R.T @ t
    u, v = np.meshgrid(np.arange(1024, dtype=float), np.arange(768, dtype=float))
    rays = np.stack([(u - ORTHOLOC_DEMO_K[0, 2]) / ORTHOLOC_DEMO_K[0, 0],
                     (v - ORTHOLOC_DEMO_K[1, 2]) / ORTHOLOC_DEMO_K[1, 1], np.ones_like(u)], axis=-1) @ R
    with np.errstate(divide="ignore"):
        s = np.where(rays[..., 2] < 0, -centre[2] / rays[..., 2], np.nan)   # z-depth: the camera ray's z is 1
    point_map = centre + s[..., None] * rays
    cols, rows = np.meshgrid(np.arange(1024), np.arange(1024))
    dsm = np.stack([-92.82 + (cols + 0.5) * 0.18, 92.84 - (rows + 0.5) * 0.18, np.zeros(cols.shape)], axis=-1)
    path = tmp_path / "test_inPlace" / "L01_R0000.npz"
    path.parent.mkdir()
    np.savez(path, sample_id="L01_R0000", image_query=TEXTURE[:768, :1024], point_map=point_map,
             image_dop=TEXTURE[:1024, :1024], dsm=dsm, scale=np.array([0.18, 0.18]), extrinsics=ORTHOLOC_DEMO_W2C,
             intrinsics=ORTHOLOC_DEMO_K, keypoints=np.zeros((0, 3)), vertices=np.zeros((0, 3)),
             faces=np.zeros((0, 3), np.int64), extrinsics_refined=ORTHOLOC_DEMO_W2C)
    conv = load_scene(convert_ortholoc(path, tmp_path / "scene"))
    (frame,) = conv.frames
    np.testing.assert_allclose(frame.position_crs, [-61.807, -16.028, 83.172], atol=1e-3)
    att = attitude_from_camera_to_world(frame.R_wc)
    assert att.pitch == pytest.approx(65.3, abs=0.1) and att.yaw == pytest.approx(85.3, abs=0.1)
    depth = frame.load_depth()
    assert np.isfinite(depth).mean() > 0.99
    np.testing.assert_allclose(depth[np.isfinite(s)], s[np.isfinite(s)], rtol=1e-5)


def test_ortholoc_an_empty_sample_is_skipped_as_their_loader_drops_it(tmp_path):
    root = tmp_path / "OrthoLoC"
    write_ortholoc(root / "test_inPlace", 0, "L01_R0000.npz")
    empty, _, _ = write_ortholoc(root / "test_inPlace", 1, "L01_R0001.npz")
    d = dict(np.load(empty))
    d["image_query"] = np.zeros_like(d["image_query"])
    np.savez(empty, **d)
    with pytest.raises(SkippedSample, match=r"L01_R0001\.npz: image_query is all zero"):
        convert_ortholoc(empty, tmp_path / "one")
    assert not (tmp_path / "one").exists()
    made = prepare_dataset("ortholoc", root, out=tmp_path / "out")
    assert [s.name for s in made.scenes] == ["test_inPlace-L01_R0000"]
    assert any(n.startswith("test_inPlace-L01_R0001 skipped:") and "all zero" in n for n in made.notes)
    with pytest.raises(AdapterError, match="every sample was skipped"):
        prepare_dataset("ortholoc", empty, out=tmp_path / "out2")


# -- UAV-VisLoc ---------------------------------------------------------------------------

UTM51 = "EPSG:32651"
VISLOC_EN = (235_000.0, 3_584_000.0)   # near Taizhou (flight 03 of the sample release)
HFOV = 60.0
VISLOC_CAMERA = Intrinsics(200 / np.tan(np.radians(HFOV / 2)), 200 / np.tan(np.radians(HFOV / 2)), 199.5, 149.5,
                           400, 300)
# (local centre, Phi1: degrees clockwise from true north)
VISLOC_POSES = [((150.0, -150.0, GROUND + 100.0), 35.0), ((140.0, -160.0, GROUND + 110.0), 215.0),
                ((160.0, -145.0, GROUND + 95.0), 300.0)]
_TO_UTM51 = Transformer.from_crs("EPSG:4326", UTM51, always_xy=True)


def _visloc_lonlat(c):
    lon, lat = Transformer.from_crs(UTM51, "EPSG:4326", always_xy=True).transform(c[0] + VISLOC_EN[0],
                                                                                  c[1] + VISLOC_EN[1])
    return lon, lat


def _grid_bearing(c, phi1: float) -> float:
    """The UTM grid bearing of the true heading ``phi1`` at ``c``: 100 m along the
    geodesic, both ends projected (not deco_core.north's meridian step)."""
    lon, lat = _visloc_lonlat(c)
    lon2, lat2, _ = Geod(ellps="WGS84").fwd(lon, lat, phi1, 100.0)
    (e0, e1), (n0, n1) = _TO_UTM51.transform([lon, lon2], [lat, lat2])
    return float(np.degrees(np.arctan2(e1 - e0, n1 - n0)))


def _render_heading_up(centre, bearing: float, K: Intrinsics = VISLOC_CAMERA, ground: float = GROUND):
    """A nadir frame of the flat world whose top points along the grid ``bearing``
    (clockwise from grid north) and whose right is 90 degrees clockwise of it: the
    texture sampled along those two axes, as a heading-turned crop of the map
    (github.com/YousefAyman005/UAV_Localization helpers/utils.py metric_crop); no
    deco_core rotation is used."""
    b = np.radians(bearing)
    top, right = np.array([np.sin(b), np.cos(b)]), np.array([np.cos(b), -np.sin(b)])
    metres_per_px = (centre[2] - ground) / K.fx
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    xy = np.asarray(centre[:2]) + metres_per_px * ((u - K.cx)[..., None] * right - (v - K.cy)[..., None] * top)
    col, row = (xy[..., 0] / GSD - 0.5).astype(np.float32), (-xy[..., 1] / GSD - 0.5).astype(np.float32)
    return cv2.remap(TEXTURE, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _satellite03():
    """The world's texture as a WGS84 raster: (bands x H x W, transform)."""
    src_transform = from_origin(VISLOC_EN[0], VISLOC_EN[1], GSD, GSD)
    dst_transform, w, h = calculate_default_transform(UTM51, "EPSG:4326", SIZE, SIZE,
                                                      *rasterio.transform.array_bounds(SIZE, SIZE, src_transform))
    sat = np.zeros((3, h, w), np.uint8)
    reproject(np.moveaxis(TEXTURE, -1, 0), sat, src_transform=src_transform, src_crs=UTM51,
              dst_transform=dst_transform, dst_crs="EPSG:4326", resampling=Resampling.bilinear)
    return sat, dst_transform


def write_uavvisloc(root):
    """ROOT/03/ as README.md draws it: drone/03_000N.JPG, satellite03.tif (WGS84), 03.csv."""
    flight = root / "03"
    (flight / "drone").mkdir(parents=True)
    sat, transform = _satellite03()
    h, w = sat.shape[1:]
    with rasterio.open(flight / "satellite03.tif", "w", driver="GTiff", width=w, height=h, count=3, dtype="uint8",
                       crs="EPSG:4326", transform=transform) as dst:
        dst.write(sat)
    west, north = transform.c, transform.f
    (root / "satellite_coordinates_range.csv").write_text(
        "mapname,LT_lat_map,LT_lon_map,RB_lat_map,RB_lon_map,region\n"
        f"satellite03.tif,{north},{west},{north + h * transform.e},{west + w * transform.a},Taizhou\n")
    lines = ["num,filename,date,lat,lon,height,Omega,Kappa,Phi1,Phi2"]
    for i, (c, phi1) in enumerate(VISLOC_POSES, 1):
        image = _render_heading_up(c, _grid_bearing(c, phi1))
        cv2.imwrite(str(flight / "drone" / f"03_{i:04d}.JPG"), image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 97])
        lon, lat = _visloc_lonlat(c)
        phi = "" if i == 2 else f"{phi1:.6f}"          # a blank Phi1: Phi2 stands in
        lines.append(f"{i},03_{i:04d}.JPG,2018-10-23T10:0{i}:00,{lat:.10f},{lon:.10f},{c[2]:.3f},1.2,-0.8,"
                     f"{phi},{phi1:.6f}")
    lines.append("4,03_0004.JPG,2018-10-23T10:09:00,32.35,120.05,466.0,0.1,0.2,,")   # no heading at all
    (flight / "03.csv").write_text("\n".join(lines) + "\n")
    return flight


def _image_top_bearing(R_wc) -> float:
    """Grid bearing of the image's up direction (camera -y) of a converted frame."""
    up = R_wc @ np.array([0.0, -1.0, 0.0])
    return float(np.degrees(np.arctan2(up[0], up[1])))


def _bearing_error(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _patch(img, x, y):
    return img[int(y) - 8:int(y) + 8, int(x) - 8:int(x) + 8].astype(float)


def test_uavvisloc_converted_poses_are_the_known_ones_on_a_flat_dsm(tmp_path):
    flight = write_uavvisloc(tmp_path / "UAV-VisLoc")
    conv = load_scene(convert_uavvisloc(flight, tmp_path / "scene", HFOV, max_side=1024))
    assert conv.info.crs == UTM51 and len(conv.frames) == 3
    assert "flat DSM at 0 m" in conv.info.notes and "1 row(s) without a heading" in conv.info.notes
    refmap = scene_reference_map(conv, LocalizerConfig())
    with rasterio.open(conv.ortho_path) as o:
        ortho = np.moveaxis(o.read(), 0, -1)
    for frame, (c, phi1) in zip(conv.frames, VISLOC_POSES):
        np.testing.assert_allclose(frame.position_crs, [c[0] + VISLOC_EN[0], c[1] + VISLOC_EN[1], c[2]], atol=1e-3)
        # nadir, the image's top along Phi1 turned into the grid (1.5 degrees here: Phi1 read as grid north fails)
        np.testing.assert_allclose(frame.R_wc[:, 2], [0.0, 0.0, -1.0], atol=1e-9)
        assert _bearing_error(_image_top_bearing(frame.R_wc), _grid_bearing(c, phi1)) < 0.05
        assert frame.intrinsics.fx == pytest.approx(VISLOC_CAMERA.fx)
        assert frame.position_enu[2] - refmap.dsm_height(np.array([frame.position_enu[:2]]))[0] == pytest.approx(c[2])
        # the map carries the world where the frame says it flies
        col, row = refmap.ortho_pixel_from_local(np.array([frame.position_enu[:2]]))[0]
        assert np.abs(_patch(ortho, col, row) - _patch(TEXTURE, c[0] / GSD - 0.5, -c[1] / GSD - 0.5)).mean() < 20
    assert [f.stamp_ns for f in conv.frames] == sorted(f.stamp_ns for f in conv.frames)


def _reprojection_error(frame, refmap, ortho, R_wc) -> float:
    """Mean |frame - the converted map seen through (R_wc, the frame's intrinsics and
    centre)| over every fourth pixel, ground at the DSM's local 0."""
    K = frame.intrinsics
    u, v = np.meshgrid(np.arange(0, K.width, 4, dtype=float), np.arange(0, K.height, 4, dtype=float))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1) @ np.asarray(R_wc).T
    p = np.asarray(frame.position_enu)
    s = -p[2] / rays[..., 2]
    xy = p[:2] + s[..., None] * rays[..., :2]
    colrow = refmap.ortho_pixel_from_local(xy.reshape(-1, 2)).reshape(xy.shape).astype(np.float32)
    seen = cv2.remap(ortho, colrow[..., 0], colrow[..., 1], cv2.INTER_LINEAR)
    return float(np.abs(seen.astype(float) - frame.load_image()[::4, ::4].astype(float)).mean())


def test_uavvisloc_frames_turned_by_phi1_are_their_map_seen_through_the_converted_pose(tmp_path):
    """Each frame is the map cut along Phi1 (top along the heading, clockwise from
    north; YousefAyman005/UAV_Localization cache/yaw_calibration.json measured the
    real frames that way): seen through the converted pose the map is the frame
    again, and it is not with Phi1's sign flipped or turned a quarter or a half."""
    flight = write_uavvisloc(tmp_path / "UAV-VisLoc")
    conv = load_scene(convert_uavvisloc(flight, tmp_path / "scene", HFOV, Terrain(ground_height_m=GROUND)))
    refmap = scene_reference_map(conv, LocalizerConfig())
    with rasterio.open(conv.ortho_path) as o:
        ortho = np.ascontiguousarray(np.moveaxis(o.read(), 0, -1))
    for frame, (c, phi1) in zip(conv.frames, VISLOC_POSES):
        right = _reprojection_error(frame, refmap, ortho, frame.R_wc)
        assert right < 12
        grid = _grid_bearing(c, phi1)
        for wrong in (-grid, grid + 90.0, grid - 90.0, grid + 180.0):
            assert _reprojection_error(frame, refmap, ortho, camera_to_world(Attitude(wrong, 90.0, 0.0))) > 3 * right


def test_uavvisloc_dem_replaces_the_flat_ground(tmp_path):
    flight = write_uavvisloc(tmp_path / "UAV-VisLoc")
    lon0, lat0 = _visloc_lonlat((0.0, 0.0))
    dem_path = tmp_path / "dem.tif"
    cols = np.arange(400)
    dem = np.tile(5.0 + 0.05 * cols, (400, 1)).astype(np.float32)   # rises 0.05 m per 1e-5 degree East
    with rasterio.open(dem_path, "w", driver="GTiff", width=400, height=400, count=1, dtype="float32",
                       crs="EPSG:4326", transform=from_origin(lon0 - 0.001, lat0 + 0.001, 1e-5, 1e-5)) as dst:
        dst.write(dem[None])
    conv = load_scene(convert_uavvisloc(flight, tmp_path / "scene", HFOV, Terrain(dem=dem_path)))
    refmap = scene_reference_map(conv, LocalizerConfig())
    frame = conv.frames[0]
    lon, lat = frame.position_wgs84[1], frame.position_wgs84[0]
    expected = 5.0 + 0.05 * ((lon - (lon0 - 0.001)) / 1e-5 - 0.5)
    height = refmap.dsm_height(np.array([frame.position_enu[:2]]))[0] + conv.info.origin_height
    assert height == pytest.approx(expected, abs=0.1)
    assert "terrain DEM" in conv.info.notes


def _ungeoreferenced(path, data):
    with pytest.warns(rasterio.errors.NotGeoreferencedWarning):
        with rasterio.open(path, "w", driver="GTiff", width=data.shape[2], height=data.shape[1], count=3,
                           dtype="uint8") as dst:
            dst.write(data)


def _ortho_carries_the_world_under_the_frames(conv):
    refmap = scene_reference_map(conv, LocalizerConfig())
    with rasterio.open(conv.ortho_path) as o:
        ortho = np.moveaxis(o.read(), 0, -1)
    for frame, (c, _) in zip(conv.frames, VISLOC_POSES):
        col, row = refmap.ortho_pixel_from_local(np.array([frame.position_enu[:2]]))[0]
        assert np.abs(_patch(ortho, col, row) - _patch(TEXTURE, c[0] / GSD - 0.5, -c[1] / GSD - 0.5)).mean() < 20


def test_uavvisloc_an_ungeoreferenced_map_takes_the_range_files_corners(tmp_path):
    flight = write_uavvisloc(tmp_path / "UAV-VisLoc")
    with rasterio.open(flight / "satellite03.tif") as src:
        data = src.read()
    (flight / "satellite03.tif").unlink()
    _ungeoreferenced(flight / "satellite03.tif", data)
    # the spellings the sample release carries: a blank in the file name, mapname 03.tif
    rng = flight.parent / "satellite_coordinates_range.csv"
    rng.rename(flight.parent / "satellite_ coordinates_range.csv")
    text = (flight.parent / "satellite_ coordinates_range.csv").read_text()
    (flight.parent / "satellite_ coordinates_range.csv").write_text(text.replace("satellite03.tif,", "03.tif,"))
    _ortho_carries_the_world_under_the_frames(load_scene(convert_uavvisloc(flight, tmp_path / "scene", HFOV)))


def test_uavvisloc_a_map_in_ungeoreferenced_tiles_is_laid_out_in_its_range_row(tmp_path):
    """Flight 09's map comes as satellite09_RR-CC.tif with one range row for
    satellite09.tif (UAV-VisLoc issue 9): here flight 03's, cut into 2 x 2 tiles of
    unequal size."""
    flight = write_uavvisloc(tmp_path / "UAV-VisLoc")
    (flight / "satellite03.tif").unlink()
    sat, _ = _satellite03()
    r, c = sat.shape[1] * 2 // 5, sat.shape[2] * 3 // 5
    for (i, j), tile in {(1, 1): sat[:, :r, :c], (1, 2): sat[:, :r, c:], (2, 1): sat[:, r:, :c],
                         (2, 2): sat[:, r:, c:]}.items():
        _ungeoreferenced(flight / f"satellite03_{i:02d}-{j:02d}.tif", np.ascontiguousarray(tile))
    _ortho_carries_the_world_under_the_frames(load_scene(convert_uavvisloc(flight, tmp_path / "scene", HFOV)))
    (flight / "satellite03_02-01.tif").unlink()
    with pytest.raises(AdapterError, match="the tiles of satellite03.tif do not fill a grid; missing 02-01"):
        convert_uavvisloc(flight, tmp_path / "scene2", HFOV)


def test_uavvisloc_a_flight_without_headings_is_skipped_and_said(tmp_path):
    root = tmp_path / "UAV-VisLoc"
    write_uavvisloc(root)
    other = root / "07"
    (other / "drone").mkdir(parents=True)
    (other / "07.csv").write_text("num,filename,date,lat,lon,height\n1,07_0001.JPG,2019-01-01,32.3,120.0,500\n")
    made = prepare_dataset("uav-visloc", root, DatasetOptions(hfov_deg=HFOV), tmp_path / "out")
    assert [s.name for s in made.scenes] == ["flight-03"]
    assert any(n.startswith("flight 07 skipped:") and "headings are unknown" in n for n in made.notes)


def test_uavvisloc_refuses_what_it_cannot_convert_in_one_line_naming_it(tmp_path):
    flight = write_uavvisloc(tmp_path / "UAV-VisLoc")
    with pytest.raises(AdapterError, match="needs --hfov DEG: UAV-VisLoc publishes no camera intrinsics"):
        prepare_dataset("uav-visloc", flight, DatasetOptions(), tmp_path / "out")
    with pytest.raises(AdapterError, match=r"03\.csv: frame 1 flies at height 112 m, not above the ground under it "
                                           r"\(200 m, --ground-height 200\)"):
        prepare_dataset("uav-visloc", flight, DatasetOptions(hfov_deg=HFOV, ground_height_m=200.0), tmp_path / "out")
    assert not list(tmp_path.glob("out*"))   # nothing half-made left behind
    (flight / "satellite03.tif").unlink()
    with pytest.raises(AdapterError, match=r"satellite03\.tif: the flight's satellite map is missing"):
        convert_uavvisloc(flight, tmp_path / "scene", HFOV)
    (flight / "03.csv").unlink()
    with pytest.raises(AdapterError, match="no flight folder NN/ holding NN.csv"):
        prepare_dataset("uav-visloc", flight.parent, DatasetOptions(hfov_deg=HFOV), tmp_path / "out")


# -- prepare_dataset: the cache and --scene-out -------------------------------------------

def test_a_conversion_is_made_once_keyed_by_its_inputs_and_options(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    root = tmp_path / "AnyVisLoc"
    write_anyvisloc(root)
    first = prepare_dataset("anyvisloc", root)
    assert not first.reused and first.root.parent == tmp_path / "cache" / "deco" / "scenes"
    assert [s.name for s in first.scenes] == ["Scene_01-aerial"]
    again = prepare_dataset("anyvisloc", root)
    assert again.reused and again.root == first.root
    satellite = prepare_dataset("anyvisloc", root, DatasetOptions(map_mode="satellite"))
    assert satellite.root != first.root and satellite.scenes[0].name == "Scene_01-satellite"
    sample = root / "Scene_01" / "L01_0001.npz"
    os.utime(sample, ns=(sample.stat().st_atime_ns, sample.stat().st_mtime_ns + 10**9))
    assert prepare_dataset("anyvisloc", root).root != first.root


def test_scene_out_is_never_a_folder_of_someone_elses(tmp_path):
    root = tmp_path / "OrthoLoC"
    write_ortholoc(root / "test_inPlace", 0, "L01_R0000.npz")
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "keep.txt").write_text("mine")
    with pytest.raises(AdapterError, match="--scene-out exists and holds something other than this conversion"):
        prepare_dataset("ortholoc", root, out=theirs)
    assert (theirs / "keep.txt").read_text() == "mine"
    made = prepare_dataset("ortholoc", root, out=tmp_path / "new")
    assert [s.name for s in made.scenes] == ["test_inPlace-L01_R0000"]
    assert prepare_dataset("ortholoc", root, out=tmp_path / "new").reused
    with pytest.raises(AdapterError, match="--map-mode applies to --dataset anyvisloc, not ortholoc"):
        prepare_dataset("ortholoc", root, DatasetOptions(map_mode="aerial"), out=tmp_path / "other")


@pytest.mark.parametrize("argv, words", [
    (["--dataset", "visloc", "{root}"], "KIND must be one of anyvisloc, uav-visloc, ortholoc"),
    (["--dataset", "uav-visloc", "{root}"], "needs --hfov DEG"),
    (["--dataset", "anyvisloc", "{root}", "--dem", "x.tif"], "--dem applies to --dataset uav-visloc, not anyvisloc"),
    (["--dataset", "anyvisloc", "{root}"], "no L??_reference.json found"),
    (["--scene", "x", "--hfov", "60"], "--hfov applies to --dataset KIND PATH only"),
    (["--dataset", "uav-visloc", "{root}", "--hfov", "60", "--ground-height", "nan"], "--ground-height nan: must be"),
    (["--dataset", "uav-visloc", "{root}", "--hfov", "60", "--dem", "{root}/none.tif"], "the --dem file does not exist"),
])
def test_bench_refuses_a_bad_dataset_in_one_line_with_exit_code_2(tmp_path, capsys, argv, words):
    (tmp_path / "empty").mkdir()
    assert deco(["bench"] + [a.format(root=tmp_path / "empty") for a in argv]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1


# -- deco bench --dataset, end to end -----------------------------------------------------

@pytest.mark.models
@pytest.mark.slow
@pytest.mark.parametrize("kind, write, extra, note", [
    ("anyvisloc", lambda root: write_anyvisloc(root), [], "their (x, -y, z)"),
    ("ortholoc", lambda root: [write_ortholoc(root / "test_inPlace", i, f"L01_R000{i}.npz") for i in range(2)], [],
     "OrthoLoC L01_R0000"),
    ("uav-visloc", lambda root: write_uavvisloc(root), ["--hfov", str(HFOV), "--ground-height", str(GROUND)],
     f"flat DSM at {GROUND:g} m"),
])
def test_bench_dataset_converts_and_benches_each_layout(tmp_path, capsys, kind, write, extra, note):
    root = tmp_path / kind
    write(root)
    out = tmp_path / "scenes"
    assert deco(["bench", "--dataset", kind, str(root), "--scene-out", str(out), "--json"] + extra) == 0
    result = json.loads(capsys.readouterr().out)
    assert any(note in n for n in result["dataset"]["notes"])
    rows = [r for r in result["runs"] if not r["scene"].startswith("pooled")]
    assert {r["mode"] for r in rows} == {"baseline", "deco"}
    assert sum(r["frames"] for r in rows if r["mode"] == "baseline") == (2 if kind == "ortholoc" else 3)
    # the fixtures' frames are the map seen from the known pose: the baseline finds them
    assert all(r["t3"] > 0 for r in rows if r["mode"] == "baseline")
    assert deco(["bench", "--dataset", kind, str(root), "--scene-out", str(out), "--frames", "1"] + extra) == 0
    text = capsys.readouterr().out
    assert "(converted before)" in text and note in text
