"""`deco map import-odm` on OpenDroneMap projects written here in ODM's layout from the
small generated scene, whose poses are known.

The layout and conventions are those deco_tools/odm.py cites: opensfm/reconstruction.json
as OpenSfM's io.py writes it (a list of reconstructions; cameras normalised by the longer
image side; shot rotation the angle-axis of world -> camera, x_cam = R x + t), the
georeferenced variant as ODM's stages/run_opensfm.py leaves it (reconstruction.json in
projected offsets from odm_georeferencing/coords.txt, the topocentric original in
reconstruction.topocentric.json) and the topocentric one (geo.py's frame at reference_lla).
This file converts the scene's poses into those frames its own way (OpenSfM's geo.py
formulas and a numerical Jacobian), not with the importer's code. The shots' GNSS
(``gps_position``, ``gps_dop``) is topocentric in both files, as OpenSfM's
reconstruction_helpers.py writes it and export_geocoords.py leaves it.
"""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest
import rasterio
from pyproj import CRS, Transformer

from deco_core.config import LocalizerConfig
from deco_core.localizer import LocalizationResult, Status
from deco_tools import bench
from deco_tools.cli import main
from deco_tools.dataset import load_scene
from deco_tools.evaluate import scene_reference_map
from deco_tools.odm import OdmError, opensfm_camera

OFFSET = (691000.0, 5334000.0)       # coords.txt line 2, as ODM floors the photos' mean position
GNSS_ERROR_M = 100.0                 # the shots' gps_position (EXIF) is this far off: never the truth
WGS84_A, WGS84_B = 6378137.0, 6356752.314245


def _ecef_from_lla(lat, lon, alt):
    """OpenSfM geo.py ecef_from_lla."""
    a2, b2 = WGS84_A**2, WGS84_B**2
    lat, lon = np.radians(lat), np.radians(lon)
    L = 1.0 / np.sqrt(a2 * np.cos(lat) ** 2 + b2 * np.sin(lat) ** 2)
    return np.array([(a2 * L + alt) * np.cos(lat) * np.cos(lon), (a2 * L + alt) * np.cos(lat) * np.sin(lon),
                     (b2 * L + alt) * np.sin(lat)])


def _topocentric_axes(lat, lon):
    """OpenSfM geo.py ecef_from_topocentric_transform, rotation part."""
    sa, ca, so, co = math.sin(math.radians(lat)), math.cos(math.radians(lat)), math.sin(math.radians(lon)), \
        math.cos(math.radians(lon))
    return np.array([[-so, -sa * co, ca * co], [co, -sa * so, ca * so], [0, ca, sa]])


class Topocentric:
    """Grid (E, N, h) -> the topocentric frame at reference_lla, for writing projects."""

    def __init__(self, crs: str, reference):
        self.to_lla = Transformer.from_crs(CRS.from_user_input(crs), CRS.from_epsg(4326), always_xy=True)
        self.ref = reference
        self.origin = _ecef_from_lla(*reference)
        self.axes = _topocentric_axes(reference[0], reference[1])

    def point(self, enh):
        lon, lat = self.to_lla.transform(enh[0], enh[1])
        return self.axes.T @ (_ecef_from_lla(lat, lon, enh[2]) - self.origin)

    def rotation(self, enh):
        """topocentric <- grid at enh: the rotation of the map's Jacobian."""
        J = np.column_stack([(self.point(enh + d) - self.point(enh - d)) / 2.0 for d in np.eye(3)])
        U, _, Vt = np.linalg.svd(J)
        return U @ Vt


def photo_name(i):
    return f"DJI_{i + 1:04d}.JPG"


def gnss_crs(f):
    """Where frame ``f``'s GNSS put it (E, N, h in the scene's CRS): GNSS_ERROR_M off
    horizontally in a direction of its own, and a height error of its own."""
    a = 0.7 * f.id
    return np.asarray(f.position_crs, float) + [GNSS_ERROR_M * math.cos(a), GNSS_ERROR_M * math.sin(a),
                                                 3.0 - 0.5 * f.id]


def gnss_dop(f):
    return 2.0 + 0.25 * f.id


def _perspective(scene):
    K = scene.frames[0].intrinsics
    size = max(K.width, K.height)
    return {"projection_type": "perspective", "width": K.width, "height": K.height, "focal": K.fx / size,
            "k1": 0.0, "k2": 0.0}


CAMERAS = {
    "perspective": None,  # the scene's own camera
    "brown": {"projection_type": "brown", "width": 640, "height": 480, "focal_x": 1.19, "focal_y": 1.21,
              "c_x": 0.012, "c_y": -0.008, "k1": -0.12, "k2": 0.03, "k3": -0.004, "p1": 0.001, "p2": -0.0015},
    "fisheye": {"projection_type": "fisheye", "width": 640, "height": 480, "focal": 0.9, "k1": -0.05, "k2": 0.01},
    "fisheye_opencv": {"projection_type": "fisheye_opencv", "width": 640, "height": 480, "focal_x": 0.9,
                       "focal_y": 0.91, "c_x": 0.01, "c_y": 0.005, "k1": -0.05, "k2": 0.01, "k3": -0.002,
                       "k4": 0.0005},
    "radial": {"projection_type": "radial", "width": 640, "height": 480, "focal_x": 1.2, "focal_y": 1.19,
               "c_x": -0.01, "c_y": 0.02, "k1": -0.1, "k2": 0.02},
    "simple_radial": {"projection_type": "simple_radial", "width": 640, "height": 480, "focal_x": 1.2,
                      "focal_y": 1.2, "c_x": 0.0, "c_y": 0.0, "k1": -0.1},
}


def write_project(root, scene, variant="projected"):
    """An ODM project of the scene: rasters, georeferencing, reconstruction, photos."""
    crs = scene.info.crs
    for sub in ("odm_orthophoto", "odm_dem", "odm_georeferencing", "opensfm", "images"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    with rasterio.open(scene.ortho_path) as src:
        rgb, profile = src.read(), src.profile
    alpha = np.full(rgb.shape[1:], 255, np.uint8)
    alpha[:, :20] = 0                                    # ODM's ortho: transparent outside the flown area
    profile.update(count=4, photometric="RGB", alpha="YES")
    with rasterio.open(root / "odm_orthophoto/odm_orthophoto.tif", "w", **profile) as dst:
        dst.write(np.concatenate([rgb, alpha[None]]))
    with rasterio.open(scene.dsm_path) as src:
        dsm, profile = src.read(1), src.profile
    dsm = np.where(np.isfinite(dsm), dsm, -9999.0).astype(np.float32)
    dsm[10:20, 30:45] = -9999.0
    profile.update(nodata=-9999.0)
    with rasterio.open(root / "odm_dem/dsm.tif", "w", **profile) as dst:
        dst.write(dsm[None])
    to_lla = Transformer.from_crs(CRS.from_user_input(crs), CRS.from_epsg(4326), always_xy=True)
    lon0, lat0 = to_lla.transform(*OFFSET)
    reference = {"latitude": lat0, "longitude": lon0, "altitude": 0.0}
    (root / "opensfm/reference_lla.json").write_text(json.dumps(reference, indent=4))
    (root / "odm_georeferencing/proj.txt").write_text("+proj=utm +zone=32 +datum=WGS84 +units=m +no_defs")
    (root / "opensfm/config.yaml").write_text("use_exif_size: no\nuse_altitude_tag: yes\nalign_method: auto")
    gnss_lines = [f"{gnss_crs(f)[0] - OFFSET[0]} {gnss_crs(f)[1] - OFFSET[1]} {gnss_crs(f)[2]}" for f in scene.frames]
    (root / "odm_georeferencing/coords.txt").write_text("WGS84 UTM 32N\n%d %d\n" % OFFSET + "\n".join(gnss_lines))
    topo = Topocentric(crs, (lat0, lon0, 0.0))
    cam = _perspective(scene)
    frames = {"projected": {}, "topocentric": {}}
    for i, f in enumerate(scene.frames):
        name = photo_name(i)
        cv2.imwrite(str(root / "images" / name), f.load_image()[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        enh = np.asarray(f.position_crs, float)
        poses = {"projected": (f.R_wc.T, enh - [OFFSET[0], OFFSET[1], 0.0]),
                 "topocentric": ((topo.rotation(enh) @ f.R_wc).T, topo.point(enh))}
        gnss = topo.point(gnss_crs(f)).tolist()   # topocentric in both files
        for kind, (R_cw, centre) in poses.items():
            frames[kind][name] = {"rotation": cv2.Rodrigues(R_cw)[0].ravel().tolist(),
                                  "translation": (-R_cw @ centre).tolist(), "camera": "v2 test camera",
                                  "orientation": 1, "capture_time": 1_700_000_000.0 + 2.0 * i,
                                  "gps_dop": gnss_dop(f), "gps_position": gnss}
    recs = {kind: [{"cameras": {"v2 test camera": cam}, "shots": shots, "points": {}, "biases": {},
                    "reference_lla": reference}] for kind, shots in frames.items()}
    if variant == "projected":
        (root / "opensfm/reconstruction.json").write_text(json.dumps(recs["projected"]))
        (root / "opensfm/reconstruction.topocentric.json").write_text(json.dumps(recs["topocentric"]))
    else:
        (root / "opensfm/reconstruction.json").write_text(json.dumps(recs["topocentric"]))
    return root


@pytest.fixture(scope="module")
def projects(scene, tmp_path_factory):
    """Both variants of the scene's project, written once (tests that change one copy it)."""
    root = tmp_path_factory.mktemp("odm")
    return {variant: write_project(root / variant, scene, variant) for variant in ("projected", "topocentric")}


def copy_project(projects, tmp_path, variant="projected"):
    return shutil.copytree(projects[variant], tmp_path / "project")


def edit_reconstruction(project, edit, name="reconstruction.json"):
    path = project / "opensfm" / name
    recs = json.loads(path.read_text())
    edit(recs[0])
    path.write_text(json.dumps(recs))


def run(capsys, *argv):
    code = main(["map", "import-odm", *map(str, argv)])
    return code, capsys.readouterr()


def _error(capsys, *argv):
    code, cap = run(capsys, *argv)
    assert code == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    return lines[0]


@pytest.mark.parametrize("variant", ["projected", "topocentric"])
def test_round_trip_poses(scene, projects, tmp_path, capsys, variant):
    project = projects[variant]
    code, cap = run(capsys, project, "--out", tmp_path / "out", "--json")
    assert code == 0, cap.err
    report = json.loads(cap.out)
    assert report["world_frame"].startswith("offsets in" if variant == "projected" else "topocentric")
    assert report["reconstruction"].endswith("opensfm/reconstruction.json")
    imported = load_scene(tmp_path / "out")
    assert imported.info.crs == "EPSG:32632"
    assert len(imported.frames) == len(scene.frames)
    for got, want in zip(imported.frames, scene.frames):
        np.testing.assert_allclose(got.position_crs, want.position_crs, atol=1e-6, rtol=0)
        np.testing.assert_allclose(got.R_wc, want.R_wc, atol=1e-6, rtol=0)
        local = np.asarray(want.position_crs) - [imported.info.origin_easting, imported.info.origin_northing,
                                                 imported.info.origin_height]
        np.testing.assert_allclose(got.position_enu, local, atol=1e-6, rtol=0)
        assert got.intrinsics == want.intrinsics
        # the shots' GNSS position (EXIF) was 100 m off: not what the truth is, nor a prior unless asked
        assert np.hypot(*(gnss_crs(want)[:2] - got.position_crs[:2])) == pytest.approx(GNSS_ERROR_M)
        assert got.prior is None
        # the photo as OpenSfM reads it, no EXIF, lossless
        photo = cv2.imread(str(project / "images" / photo_name(got.id)),
                           cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        np.testing.assert_array_equal(got.load_image(), photo[..., ::-1])
    assert not any("prior" in json.loads(line) for line in (tmp_path / "out/frames.jsonl").read_text().splitlines())
    assert report["gnss_priors"] == 0 and "gnss_prior" not in imported.info.generator
    # stamps from the capture times, 2 s apart
    assert [f.stamp_ns for f in imported.frames] == [2_000_000_000 * i for i in range(len(scene.frames))]
    assert imported.info.frame_rate_hz == pytest.approx(0.5)
    # the bench's map of it: the DSM under each camera as in the original scene
    refmap = scene_reference_map(imported, LocalizerConfig())
    original = scene_reference_map(scene, LocalizerConfig())
    xy = np.array([f.position_enu[:2] for f in imported.frames])
    shift = np.array([imported.info.origin_easting - scene.info.origin_easting,
                      imported.info.origin_northing - scene.info.origin_northing])
    dz = imported.info.origin_height - scene.info.origin_height
    np.testing.assert_allclose(refmap.dsm_height(xy) + dz, original.dsm_height(xy + shift), atol=1e-4)


def test_both_frames_of_one_project_agree(projects, tmp_path, capsys):
    """A georeferenced project holds both files: each frame, when asked, gives the same poses."""
    project = projects["projected"]
    poses = {}
    for frame in ("projected", "topocentric"):
        code, cap = run(capsys, project, "--out", tmp_path / frame, "--world-frame", frame, "--json")
        assert code == 0, cap.err
        assert json.loads(cap.out)["reconstruction"].endswith(
            "reconstruction.json" if frame == "projected" else "reconstruction.topocentric.json")
        poses[frame] = load_scene(tmp_path / frame).frames
    for a, b in zip(poses["projected"], poses["topocentric"]):
        np.testing.assert_allclose(a.position_crs, b.position_crs, atol=1e-6, rtol=0)
        np.testing.assert_allclose(a.R_wc, b.R_wc, atol=1e-6, rtol=0)


def test_map_rasters_keep_alpha_and_nodata(projects, tmp_path, capsys):
    project = projects["projected"]
    code, cap = run(capsys, project, "--out", tmp_path / "out", "--json")
    assert code == 0, cap.err
    with rasterio.open(project / "odm_dem/dsm.tif") as src, rasterio.open(tmp_path / "out/reference/dsm.tif") as got:
        want, data = src.read(1), got.read(1)
        assert got.transform == src.transform and got.crs == src.crs and got.dtypes[0] == "float32"
        assert math.isnan(got.nodata)
    holes = want == -9999.0
    assert holes[10:20, 30:45].all()
    assert np.isnan(data[holes]).all() and np.array_equal(data[~holes], want[~holes])
    assert json.loads(cap.out)["dsm_nodata_cells"] == int(holes.sum())
    with rasterio.open(project / "odm_orthophoto/odm_orthophoto.tif") as src, \
            rasterio.open(tmp_path / "out/reference/ortho.tif") as got:
        assert got.count == 4 and np.array_equal(got.read(), src.read()) and got.transform == src.transform


def _opensfm_project(obj, X):
    """OpenSfM's projection of camera-frame points (N, 3) to pixels, from its C++
    functors (camera_instances.h: projection, distortion, Affine or UniformScale) and
    NormalizedToPixelCoordinates (camera.cc)."""
    w, h = obj["width"], obj["height"]
    size = max(w, h)
    x, y, z = X.T
    model = obj["projection_type"]
    if model.startswith("fisheye"):
        r = np.hypot(x, y)
        theta = np.arctan2(r, z)
        px, py = theta / r * x, theta / r * y
    else:
        px, py = x / z, y / z
    r2 = px**2 + py**2
    k = [obj.get(f"k{i}", 0.0) for i in range(1, 5)]
    radial = 1 + r2 * (k[0] + r2 * (k[1] + r2 * (k[2] + r2 * k[3])))
    p1, p2 = obj.get("p1", 0.0), obj.get("p2", 0.0)
    dx = px * radial + 2 * p1 * px * py + p2 * (r2 + 2 * px**2)
    dy = py * radial + 2 * p2 * px * py + p1 * (r2 + 2 * py**2)
    if "focal_x" in obj:
        nx, ny = obj["focal_x"] * dx + obj.get("c_x", 0.0), obj["focal_y"] * dy + obj.get("c_y", 0.0)
    else:
        nx, ny = obj["focal"] * dx, obj["focal"] * dy
    return np.column_stack([nx * size + (w - 1) / 2, ny * size + (h - 1) / 2])


def _points(n=40, seed=3):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.45, 0.45, (n, 2)), np.ones(n)]) * rng.uniform(5, 50, (n, 1))


@pytest.mark.parametrize("model", ["perspective", "brown", "radial", "simple_radial"])
def test_radial_tangential_models_project_as_opensfm(model):
    obj = CAMERAS[model] or {"projection_type": "perspective", "width": 640, "height": 480, "focal": 1.1,
                             "k1": -0.08, "k2": 0.02}
    cam = opensfm_camera("c", obj, 640, 480, "reconstruction.json")
    assert cam.rectifier is None
    X = _points()
    np.testing.assert_allclose(cam.intrinsics.project(X), _opensfm_project(obj, X), atol=1e-6)
    # the same camera on photos resized to half: the normalised coordinates scale
    half = opensfm_camera("c", obj, 320, 240, "reconstruction.json")
    np.testing.assert_allclose(half.intrinsics.project(X), _opensfm_project({**obj, "width": 320, "height": 240}, X),
                               atol=1e-6)


@pytest.mark.parametrize("model", ["fisheye", "fisheye_opencv"])
def test_fisheye_is_remapped_to_a_pinhole_with_the_same_camera_matrix(model):
    obj = CAMERAS[model]
    cam = opensfm_camera("c", obj, 640, 480, "reconstruction.json")
    K = cam.intrinsics
    assert not K.dist and K.fx == pytest.approx(obj.get("focal", obj.get("focal_x")) * 640)
    assert K.cx == pytest.approx(obj.get("c_x", 0.0) * 640 + 319.5)
    X = np.array([[3.0, -2.0, 10.0], [-4.0, 1.5, 9.0], [0.5, 3.0, 8.0]])
    raw_uv = _opensfm_project(obj, X)
    v, u = np.mgrid[0:480, 0:640]
    for (ru, rv), want in zip(raw_uv, K.project(X)):
        blob = np.exp(-((u - ru) ** 2 + (v - rv) ** 2) / (2 * 2.5**2))
        raw = np.repeat((blob * 250).astype(np.uint8)[..., None], 3, axis=2)
        out = cam.image(raw)[..., 0].astype(float)
        peak = out > 0.3 * out.max()
        centroid = np.array([(u * out)[peak].sum(), (v * out)[peak].sum()]) / out[peak].sum()
        np.testing.assert_allclose(centroid, want, atol=0.3)


@pytest.mark.parametrize("model", ["brown", "fisheye"])
def test_project_with_each_camera_model(scene, projects, tmp_path, capsys, model):
    project = copy_project(projects, tmp_path)
    edit_reconstruction(project, lambda rec: rec["cameras"].update({"v2 test camera": CAMERAS[model]}))
    code, cap = run(capsys, project, "--out", tmp_path / "out", "--json")
    assert code == 0, cap.err
    assert json.loads(cap.out)["cameras"] == {"v2 test camera": model}
    imported = load_scene(tmp_path / "out")
    want = opensfm_camera("c", CAMERAS[model], 640, 480, "r").intrinsics
    for got, truth in zip(imported.frames, scene.frames):
        assert got.intrinsics == want
        np.testing.assert_allclose(got.position_crs, truth.position_crs, atol=1e-6, rtol=0)
    photo = cv2.imread(str(project / "images/DJI_0001.JPG"), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    same = np.array_equal(imported.frames[0].load_image(), photo[..., ::-1])
    assert same == (model == "brown")            # the brown photo as flown; the fisheye one remapped


def test_unsupported_model_is_one_line(projects, tmp_path, capsys):
    dual = {"projection_type": "dual", "width": 640, "height": 480, "focal": 0.9, "transition": 0.5}
    project = copy_project(projects, tmp_path)
    edit_reconstruction(project, lambda rec: rec["cameras"].update({"v2 test camera": dual}))
    line = _error(capsys, project, "--out", tmp_path / "out")
    assert "reconstruction.json" in line and "cameras.v2 test camera.projection_type" in line and "'dual'" in line
    assert not (tmp_path / "out").exists()
    with pytest.raises(OdmError, match="spherical"):
        opensfm_camera("c", {"projection_type": "spherical", "width": 640, "height": 480}, 640, 480, "r")


def _compound_dsm(project):
    path = project / "odm_dem/dsm.tif"
    with rasterio.open(path) as src:
        data, profile = src.read(), src.profile
    profile.update(crs=CRS.from_user_input("EPSG:32632+5773").to_wkt())
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(data)


def _drop_translation(rec):
    del rec["shots"]["DJI_0002.JPG"]["translation"]


def _sink(rec):
    for shot in rec["shots"].values():
        R_cw = cv2.Rodrigues(np.array(shot["rotation"]))[0]
        shot["translation"] = (np.array(shot["translation"]) + R_cw @ [0.0, 0.0, 300.0]).tolist()


@pytest.mark.parametrize("break_it, expected", [
    (lambda p: (p / "odm_dem/dsm.tif").unlink(), "odm_dem/dsm.tif: missing"),
    (lambda p: (p / "odm_georeferencing/coords.txt").unlink(), "coords.txt: missing"),
    (lambda p: (p / "odm_georeferencing/coords.txt").write_text("WGS84 UTM 32N\n691000\n"), "coords.txt:2: offset"),
    (lambda p: (p / "opensfm/reconstruction.json").write_text("[{"), "reconstruction.json: not JSON"),
    (lambda p: edit_reconstruction(p, _drop_translation), "shots.DJI_0002.JPG.translation: must be 3 finite numbers"),
    (lambda p: edit_reconstruction(p, _sink),
     ("shots.DJI_0001.JPG: the camera is", "m below the DSM", "not in one vertical datum")),
    (_compound_dsm, ("odm_dem/dsm.tif: declares the vertical CRS", "EGM96", "reconstruction's altitudes")),
    (lambda p: (p / "images/DJI_0003.JPG").write_bytes(b"not a photo"), "images/DJI_0003.JPG: cannot read the photo"),
])
def test_bad_project_is_one_line(projects, tmp_path, capsys, break_it, expected):
    project = copy_project(projects, tmp_path)
    break_it(project)
    line = _error(capsys, project, "--out", tmp_path / "out")
    assert all(part in line for part in ((expected,) if isinstance(expected, str) else expected)), line
    assert not (tmp_path / "out").exists()


def test_dsm_all_nodata_is_refused(projects, tmp_path, capsys):
    project = copy_project(projects, tmp_path)
    with rasterio.open(project / "odm_dem/dsm.tif", "r+") as ds:
        ds.write(np.full((1, ds.height, ds.width), -9999.0, np.float32))
    assert "holds no valid height" in _error(capsys, project, "--out", tmp_path / "out")


def test_topocentric_without_reference_is_refused(projects, tmp_path, capsys):
    project = copy_project(projects, tmp_path, "topocentric")
    edit_reconstruction(project, lambda rec: rec.pop("reference_lla"))
    (project / "opensfm/reference_lla.json").unlink()
    assert "no reference_lla" in _error(capsys, project, "--out", tmp_path / "out")


def test_existing_output_is_kept_unless_forced(scene, projects, tmp_path, capsys):
    project = projects["projected"]
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    assert "not replacing" in _error(capsys, project, "--out", out)
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]
    assert run(capsys, project, "--out", out, "--force")[0] == 0
    assert (out / "mine.txt").read_text() == "keep" and len(load_scene(out).frames) == len(scene.frames)


def test_map_only_without_photos(scene, projects, tmp_path, capsys):
    project = copy_project(projects, tmp_path)
    for photo in (project / "images").iterdir():
        photo.unlink()
    code, cap = run(capsys, project, "--out", tmp_path / "out", "--json")
    assert code == 0, cap.err
    report = json.loads(cap.out)
    assert report["frames"] == 0 and len(report["shots_without_image"]) == len(scene.frames)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["reference"]


@pytest.mark.parametrize("variant, frame", [("projected", "auto"), ("projected", "topocentric"),
                                            ("topocentric", "auto")])
def test_gnss_prior_is_the_photos_gnss_in_the_scenes_frame(scene, projects, tmp_path, capsys, variant, frame):
    """--gnss-prior: the shots' topocentric gps_position, whichever frame the poses are
    read in, lands where the GNSS put the photo (gnss_crs, not the truth) in the scene's
    local frame, with gps_dop as the sigma."""
    code, cap = run(capsys, projects[variant], "--out", tmp_path / "out", "--world-frame", frame, "--gnss-prior",
                    "--json")
    assert code == 0, cap.err
    assert json.loads(cap.out)["gnss_priors"] == len(scene.frames)
    imported = load_scene(tmp_path / "out")
    origin = np.array([imported.info.origin_easting, imported.info.origin_northing, imported.info.origin_height])
    assert imported.info.generator["gnss_prior"] is True
    for got, want in zip(imported.frames, scene.frames):
        np.testing.assert_allclose(got.prior.position_enu, gnss_crs(want) - origin, atol=1e-6, rtol=0)
        assert got.prior.sigma_m == gnss_dop(want) and got.prior.source == "gnss"
        np.testing.assert_allclose(got.position_crs, want.position_crs, atol=1e-6, rtol=0)   # the truth unchanged


def _no_gnss(rec):
    del rec["shots"]["DJI_0003.JPG"]["gps_position"]


def _bad_dop(rec):
    rec["shots"]["DJI_0002.JPG"]["gps_dop"] = 0.0


def _short_gnss(rec):
    rec["shots"]["DJI_0004.JPG"]["gps_position"] = [1.0, 2.0]


@pytest.mark.parametrize("break_it, expected", [
    (lambda p: edit_reconstruction(p, _no_gnss), ("reconstruction.json: shots.DJI_0003.JPG: no gps_position",
                                                  "--gnss-prior")),
    (lambda p: edit_reconstruction(p, _bad_dop), "shots.DJI_0002.JPG.gps_dop: must be positive metres, got 0"),
    (lambda p: edit_reconstruction(p, _short_gnss), "shots.DJI_0004.JPG.gps_position: must be 3 finite numbers"),
    (lambda p: (p / "opensfm/config.yaml").write_text("use_altitude_tag: no\n"),
     ("opensfm/config.yaml: use_altitude_tag is not yes", "2 m above the ellipsoid")),
    (lambda p: (p / "opensfm/config.yaml").unlink(), "opensfm/config.yaml: missing"),
])
def test_gnss_prior_needs_every_photos_gnss(projects, tmp_path, capsys, break_it, expected):
    project = copy_project(projects, tmp_path)
    break_it(project)
    line = _error(capsys, project, "--out", tmp_path / "out", "--gnss-prior")
    assert all(part in line for part in ((expected,) if isinstance(expected, str) else expected)), line
    assert not (tmp_path / "out").exists()
    # without the flag the GNSS is not read at all
    code, cap = run(capsys, project, "--out", tmp_path / "plain")
    assert code == 0, cap.err


class _Recorder:
    """A localizer that keeps the frames it is given and fixes none."""

    detector = track_detector = None

    def __init__(self, seen):
        self.seen = seen

    def localize(self, frame):
        self.seen.append(frame)
        return LocalizationResult(False, Status.TOO_FEW_MATCHES, "recorder", stamp_ns=frame.stamp_ns)


@pytest.fixture(scope="module")
def gnss_scene(projects, tmp_path_factory):
    out = tmp_path_factory.mktemp("gnss") / "scene"
    assert main(["map", "import-odm", str(projects["projected"]), "--out", str(out), "--gnss-prior"]) == 0
    return out


@pytest.mark.parametrize("sequence", [False, True], ids=["frames", "sequence"])
def test_bench_with_the_scenes_priors_gives_the_localizer_the_gnss(gnss_scene, monkeypatch, capsys, sequence):
    seen = []
    monkeypatch.setattr(bench, "build_localizer", lambda *a, **k: _Recorder(seen))
    argv = ["bench", "--scene", str(gnss_scene), "--prior-source", "scene", "--prior-yaw-deg", "5", "--json"]
    assert main(argv + ["--sequence"] * sequence) == 0
    rows = json.loads(capsys.readouterr().out)["runs"]
    assert {r["prior_source"] for r in rows} == {"scene"} and len(rows) == 2
    records = load_scene(gnss_scene).frames
    assert len(seen) == 2 * len(records)                    # baseline and DECO, each frame
    for i, frame in enumerate(seen):
        record = records[i // 2]
        np.testing.assert_array_equal(frame.prior_position, record.prior.position_enu)
        assert frame.prior_sigma_m == record.prior.sigma_m
        assert abs(frame.attitude.yaw - record.attitude.yaw) == pytest.approx(5.0)
    # the truth's draw is still the default
    seen.clear()
    assert main(argv[:3] + ["--prior-offset-m", "7", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"][0]["prior_source"] == "truth"
    for i, frame in enumerate(seen):
        assert np.hypot(*(frame.prior_position - records[i // 2].position_enu)[:2]) == pytest.approx(7.0)
        assert frame.prior_sigma_m == 10.0


def test_bench_with_the_scenes_priors_refuses_a_scene_without_them(projects, gnss_scene, tmp_path, capsys):
    plain = tmp_path / "plain"
    assert run(capsys, projects["projected"], "--out", plain)[0] == 0
    code = main(["bench", "--scene", str(gnss_scene), "--scene", str(plain), "--prior-source", "scene"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1
    assert f"{plain.resolve() / 'frames.jsonl'}: frame(s) 0, 1, 2, 3, 4 and" in lines[0] and "no 'prior'" in lines[0]
    code = main(["bench", "--scene", str(gnss_scene), "--prior-source", "scene", "--prior-offset-m", "5"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--prior-offset-m applies to --prior-source truth" in lines[0]
