"""Scene folder reader: typed records from a real generated scene, precise errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from deco_core.attitude import camera_to_world
from deco_tools.dataset import load_scene
from deco_tools.synth.generate import generate_scene
from deco_tools.synth.options import SynthOptions

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny") / "scene"
    generate_scene(SynthOptions(tile_m=160.0, cell_m=0.4, tex_factor=1, max_range_m=150.0, frames=2,
                                camera="160x120", altitude_min_m=60.0, dsm_gsd_m=0.8, seed=2), root)
    return root


@pytest.fixture
def scene_copy(tiny_scene, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(tiny_scene, dst)
    return dst


def test_reads_typed_frames_and_rasters(tiny_scene):
    scene = load_scene(tiny_scene)
    assert scene.info.crs == "EPSG:32632" and len(scene.frames) == 2
    f = scene.frames[0]
    assert f.image_path.is_absolute() and f.image_path.is_file()
    np.testing.assert_allclose(f.R_wc, camera_to_world(f.attitude), atol=1e-9)
    np.testing.assert_allclose(f.position_crs[:2], f.position_enu[:2] + [scene.info.origin_easting,
                                                                        scene.info.origin_northing])
    assert 40 < f.position_wgs84[0] < 60 and 5 < f.position_wgs84[1] < 15
    img, depth, cls = f.load_image(), f.load_depth(), f.load_classes()
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert depth.dtype == np.float32 and depth.shape == (120, 160)
    assert set(np.unique(cls)) <= {0, 1, 2}
    assert np.all(np.isnan(depth[cls == 0])) and np.all(np.isfinite(depth[cls > 0]))
    assert scene.ortho_path.is_file() and scene.dsm_path.is_file()
    imu = scene.load_imu()
    assert imu.quaternion.shape[1] == 4 and len(imu.stamp_ns) == len(imu.gyro)


def test_missing_field_names_file_line_and_field(scene_copy):
    path = scene_copy / "frames.jsonl"
    lines = path.read_text().splitlines()
    rec = json.loads(lines[1])
    del rec["pose"]["R_wc"]
    lines[1] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"frames\.jsonl:2: field 'pose\.R_wc' is missing"):
        load_scene(scene_copy)


def test_wrong_format_and_attitude_mismatch_are_rejected(scene_copy):
    yaml_path = scene_copy / "scene.yaml"
    text = yaml_path.read_text()
    yaml_path.write_text(text.replace("format: deco-scene/1", "format: other/9"))
    with pytest.raises(ValueError, match=r"scene\.yaml: field 'format'.*'other/9'"):
        load_scene(scene_copy)
    yaml_path.write_text(text)
    path = scene_copy / "frames.jsonl"
    rec = json.loads(path.read_text().splitlines()[0])
    rec["attitude"]["yaw"] += 10.0
    path.write_text(json.dumps(rec) + "\n")
    with pytest.raises(ValueError, match="disagrees with 'attitude'"):
        load_scene(scene_copy)


def test_missing_files_are_named(scene_copy):
    (scene_copy / "reference" / "dsm.tif").unlink()
    with pytest.raises(ValueError, match=r"dsm\.tif: reference raster is missing"):
        load_scene(scene_copy)
    with pytest.raises(ValueError, match="scene folder does not exist"):
        load_scene(scene_copy / "nope")


def _edit_first_frame(scene_copy, edit):
    path = scene_copy / "frames.jsonl"
    lines = path.read_text().splitlines()
    rec = json.loads(lines[0])
    edit(rec)
    lines[0] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")


def test_a_recorded_position_prior_is_read(tiny_scene, scene_copy):
    assert all(f.prior is None for f in load_scene(tiny_scene).frames)
    _edit_first_frame(scene_copy, lambda rec: rec.update(prior={"position_enu": [12.5, -3.25, 101.0], "sigma_m": 2.5,
                                                                "source": "gnss"}))
    first, second = load_scene(scene_copy).frames
    np.testing.assert_array_equal(first.prior.position_enu, [12.5, -3.25, 101.0])
    assert first.prior.sigma_m == 2.5 and first.prior.source == "gnss" and second.prior is None


@pytest.mark.parametrize("prior, expected", [
    ({"position_enu": [1.0, 2.0], "sigma_m": 2.0, "source": "gnss"},
     r"frames\.jsonl:1: field 'prior\.position_enu' must be finite with shape \(3,\)"),
    ({"position_enu": [1.0, 2.0, "x"], "sigma_m": 2.0, "source": "gnss"},
     r"frames\.jsonl:1: field 'prior\.position_enu' is not numeric"),
    ({"position_enu": [1.0, 2.0, 3.0], "sigma_m": 0, "source": "gnss"},
     r"frames\.jsonl:1: field 'prior\.sigma_m' must be positive, got 0"),
    ({"position_enu": [1.0, 2.0, 3.0], "sigma_m": 2.0},
     r"frames\.jsonl:1: field 'prior\.source' is missing"),
    ({"position_enu": [1.0, 2.0, 3.0], "sigma_m": 2.0, "source": " "},
     r"frames\.jsonl:1: field 'prior\.source' must name what measured the prior"),
    ([1.0, 2.0, 3.0], r"frames\.jsonl:1: field 'prior' has the wrong type list"),
])
def test_a_bad_position_prior_names_the_line_and_field(scene_copy, prior, expected):
    _edit_first_frame(scene_copy, lambda rec: rec.update(prior=prior))
    with pytest.raises(ValueError, match=expected):
        load_scene(scene_copy)
