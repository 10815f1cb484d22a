"""The bad-input catalogue of the reliability issue, one test per case: every command
ends with exit code 2 and one line naming the file, key or value (never a traceback),
the node refuses the same inputs at start-up the same way, values that used to be
accepted and silently wrong are refused, and a bug still shows its traceback."""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rasterio.transform import from_origin
from sensor_msgs.msg import NavSatFix, NavSatStatus

from deco_core.refmap import MapError, ReferenceMap
from deco_ros import convert
from deco_tools.commands.common import run_guarded
from geotiffs import E0, N0, UTM32, height_function, utm_tile, write_raster

DECO = [sys.executable, "-m", "deco_tools.cli"]


def _deco(*args, timeout=300):
    return subprocess.run([*DECO, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def _assert_one_line_error(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    for needle in needles:
        assert needle in last, (needle, last)


@pytest.fixture
def scene_copy(scene, tmp_path):
    """A private copy of the small scene (only its metadata files are copied; the
    rasters and images are linked), for the cases that damage it."""
    root = tmp_path / "scene"
    shutil.copytree(scene.info.root, root, copy_function=lambda s, d: Path(d).symlink_to(s))
    for name in ("frames.jsonl", "scene.yaml"):
        (root / name).unlink()
        shutil.copy(scene.info.root / name, root / name)
    return root


# -- configuration values, through `deco localize` ---------------------------------

@pytest.mark.parametrize("yaml_text, needles", [
    ("models: {detector: foo}", ("models.detector", "'foo'")),
    ("map: {crs_override: 'EPSG:99999'}", ("map.crs_override", "EPSG:99999")),
    ("map: {memory_budget_mb: .inf}", ("map.memory_budget_mb", "inf")),
    ("map: {geoid_height_m: .nan}", ("map.geoid_height_m", "nan")),
    ("covariance: {scale: .inf}", ("covariance.scale", "inf")),
    ("pnp: {iterations: 1e11}", ("pnp.iterations", "1e11")),
    ("patch: {footprint_scale: 1e300}", ("patch.footprint_scale", "1e300")),
    ("models: {intra_op_threads: 100000}", ("models.intra_op_threads", "100000")),
], ids=["unknown-detector", "unknown-crs", "inf-budget", "nan-geoid", "inf-covariance-scale", "huge-iterations",
        "huge-footprint", "huge-threads"])
def test_a_bad_config_value_is_one_line_and_exit_2(scene, tmp_path, yaml_text, needles):
    config = tmp_path / "c.yaml"
    config.write_text(yaml_text + "\n")
    proc = _deco("localize", "--scene", scene.info.root, "--config", config, "--out", tmp_path / "r.jsonl",
                 "--frames", 1)
    _assert_one_line_error(proc, *needles)
    assert not (tmp_path / "r.jsonl").exists()


def test_negative_frames_is_refused(scene, tmp_path):
    proc = _deco("localize", "--scene", scene.info.root, "--out", tmp_path / "r.jsonl", "--frames", -1)
    _assert_one_line_error(proc, "--frames", "-1")


def test_out_naming_a_folder_is_refused(scene, tmp_path):
    proc = _deco("localize", "--scene", scene.info.root, "--mode", "baseline", "--out", tmp_path, "--frames", 1)
    _assert_one_line_error(proc, str(tmp_path), "folder")


def test_a_wrongly_typed_frames_jsonl_field_names_file_line_and_field(scene_copy, tmp_path):
    path = scene_copy / "frames.jsonl"
    lines = path.read_text().splitlines()
    rec = json.loads(lines[2])
    rec["depth"] = 5
    lines[2] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")
    proc = _deco("localize", "--scene", scene_copy, "--mode", "baseline", "--out", tmp_path / "r.jsonl")
    _assert_one_line_error(proc, "frames.jsonl:3", "'depth'", "5")


# -- model files -------------------------------------------------------------------

@pytest.mark.models
def test_a_random_bytes_onnx_model_is_named_in_one_line(scene, tmp_path):
    model = tmp_path / "random.onnx"
    model.write_bytes(np.random.default_rng(0).bytes(5000))
    config = tmp_path / "c.yaml"
    # a first pass ranked by depth runs the model (the default's baseline first pass never loads it)
    config.write_text(f"mode: deco\nrefine: {{first_pass: depth}}\n"
                      f"depth: {{source: onnx, onnx_model: {model}, onnx_preset: depth-anything-v2}}\n")
    proc = _deco("localize", "--scene", scene.info.root, "--config", config, "--out", tmp_path / "r.jsonl",
                 "--frames", 1)
    _assert_one_line_error(proc, str(model), "cannot load")


# -- data loss and interrupted runs ------------------------------------------------

@pytest.mark.models
def test_an_unreadable_frame_is_a_failed_frame_not_a_failed_run(scene_copy, tmp_path):
    image = scene_copy / "frames" / "000001.png"
    image.unlink()
    image.write_bytes(b"not a png")
    out = tmp_path / "r.jsonl"
    proc = _deco("localize", "--scene", scene_copy, "--mode", "baseline", "--out", out, "--frames", 3,
                 "--pipeline", "sift+mnn")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["frame_id"] for r in rows] == [0, 1, 2]
    assert rows[1]["status"] == "BAD_INPUT" and "000001.png" in rows[1]["reason"]
    assert rows[0]["status"] != "BAD_INPUT" and rows[2]["status"] != "BAD_INPUT"  # the run went on


@pytest.mark.models
def test_sigint_during_localize_keeps_the_frames_done_and_exits_2_in_one_line(scene, tmp_path):
    out = tmp_path / "r.jsonl"
    # A shell's background job inherits SIGINT ignored (POSIX), and Python then never
    # raises KeyboardInterrupt: give the command the terminal's default, as a user's Ctrl-C has.
    proc = subprocess.Popen([*DECO, "localize", "--scene", str(scene.info.root), "--mode", "baseline", "--out",
                             str(out), "--pipeline", "sift+mnn"], stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    partial = out.with_name(out.name + ".partial")
    deadline = time.monotonic() + 240
    while not (partial.exists() and partial.read_text().count("\n") >= 1):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    proc.stderr = err
    _assert_one_line_error(proc, "interrupted after", str(partial))
    assert not out.exists(), "an interrupted run must not leave a results file that looks complete"
    rows = [json.loads(line) for line in partial.read_text().splitlines()]
    assert rows and all("status" in r for r in rows)


# -- inputs accepted and silently wrong before -------------------------------------

def _navsat(lat: float, lon: float) -> NavSatFix:
    msg = NavSatFix()
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.latitude, msg.longitude, msg.altitude = lat, lon, 500.0
    return msg


def test_a_navsatfix_prior_at_latitude_91_is_refused(tmp_path):
    refmap = ReferenceMap(*utm_tile(tmp_path))
    with pytest.raises(convert.ConversionError, match="latitude 91"):
        convert.navsat_prior(_navsat(91.0, 11.5), refmap.wgs84_to_local, 10.0)
    far = refmap.local_to_wgs84(np.array([[0.0, 500_000.0, 0.0]]))[0]
    with pytest.raises(convert.ConversionError, match="km from the map origin"):
        convert.navsat_prior(_navsat(far[0], far[1]), refmap.wgs84_to_local, 10.0)
    near = refmap.local_to_wgs84(np.array([[10.0, 20.0, 30.0]]))[0]
    prior = convert.navsat_prior(_navsat(near[0], near[1]), refmap.wgs84_to_local, 10.0)
    np.testing.assert_allclose(prior.position[:2], [10.0, 20.0], atol=1e-6)


def test_a_pose_prior_in_another_frame_is_refused():
    from geometry_msgs.msg import Point

    cov = np.eye(6).ravel()
    with pytest.raises(convert.ConversionError, match="frame 'odom'"):
        convert.pose_prior(1, Point(x=1.0, y=2.0, z=3.0), cov, 10.0, frame_id="odom", expected_frame="map")
    assert convert.pose_prior(1, Point(x=1.0, y=2.0, z=3.0), cov, 10.0, "map", "map").sigma_m == 1.0


def _dsm(path: Path, west: float, north: float, crs: str) -> Path:
    cols, rows = np.meshgrid(np.arange(60), np.arange(60))
    heights = height_function(E0 + cols * 2.0, N0 - rows * 2.0).astype(np.float32)
    return write_raster(path, heights, from_origin(west, north, 2.0, 2.0), crs)


def test_a_dsm_10_km_away_is_refused_at_load(tmp_path):
    ortho, _ = utm_tile(tmp_path)
    far = _dsm(tmp_path / "far.tif", E0 + 10_000.0, N0 + 100.0, UTM32)
    with pytest.raises(MapError, match=r"does not overlap the orthophoto .* 10\.0 km apart"):
        ReferenceMap(ortho, far)


def test_a_dsm_labelled_with_another_utm_zone_is_refused_at_load(tmp_path):
    ortho, _ = utm_tile(tmp_path)
    other_zone = _dsm(tmp_path / "zone33.tif", E0 - 2.0, N0 + 102.0, "EPSG:32633")
    with pytest.raises(MapError, match="EPSG:32633.*does not overlap"):
        ReferenceMap(ortho, other_zone)


def test_a_truncated_raster_read_in_windows_fails_at_load_naming_it(tmp_path):
    ortho, dsm = utm_tile(tmp_path, size=400)
    data = ortho.read_bytes()
    ortho.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(MapError, match="ortho.tif"):
        ReferenceMap(ortho, dsm, memory_budget_mb=0.01)


def test_a_scene_whose_rasters_disagree_with_its_crs_is_refused(scene_copy):
    from deco_core.config import load_config
    from deco_tools.dataset import load_scene
    from deco_tools.evaluate import scene_reference_map

    meta = (scene_copy / "scene.yaml").read_text()
    (scene_copy / "scene.yaml").write_text(meta.replace("EPSG:32632", "EPSG:32633"))
    with pytest.raises(MapError, match="scene.yaml says crs EPSG:32633"):
        scene_reference_map(load_scene(scene_copy), load_config())


# -- a bug is not an input error ----------------------------------------------------

class _Args:
    command = "test"


def test_input_errors_exit_2_but_a_bug_keeps_its_traceback(capsys):
    def bad_value(args):
        raise ValueError("key x: bad value 3")

    def missing(args):
        open("/nonexistent/file.tif")

    def bug(args):
        return {}["missing key"]

    assert run_guarded(bad_value, _Args()) == 2
    assert run_guarded(missing, _Args()) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["deco test: error: key x: bad value 3",
                   "deco test: error: /nonexistent/file.tif: No such file or directory"]
    with pytest.raises(KeyError):
        run_guarded(bug, _Args())


# -- the node at start-up -----------------------------------------------------------

@pytest.mark.ros
@pytest.mark.models
@pytest.mark.parametrize("yaml_text, needle", [
    ("models: {detector: foo}", "models.detector"),
    ("map: {crs_override: 'EPSG:99999'}", "EPSG:99999"),
    ("map: {memory_budget_mb: .inf}", "memory_budget_mb"),
    ("mode: deco\nrefine: {first_pass: depth}\ndepth: {source: onnx, onnx_model: RANDOM, onnx_preset: depth-anything-v2}",
     "random.onnx"),
], ids=["unknown-detector", "unknown-crs", "inf-budget", "random-onnx"])
def test_the_node_refuses_the_same_inputs_at_start_up_in_one_line(scene, tmp_path, yaml_text, needle):
    model = tmp_path / "random.onnx"
    model.write_bytes(np.random.default_rng(1).bytes(5000))
    config = tmp_path / "c.yaml"
    config.write_text(yaml_text.replace("RANDOM", str(model)) + "\n")
    proc = subprocess.run([sys.executable, "-m", "deco_ros.node", "--ros-args", "-p", f"config_file:={config}",
                           "-p", f"map.ortho:={scene.ortho_path}", "-p", f"map.dsm:={scene.dsm_path}",
                           "-p", "prior.frame:=map"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = [line for line in proc.stderr.splitlines() if "cannot start" in line]
    assert len(lines) == 1 and needle in lines[0], proc.stderr[-2000:]


@pytest.mark.ros
@pytest.mark.parametrize("yaml_line, needle", [
    ("camera_mount.translation: [0, 0, 0]",
     "camera_mount.translation is INTEGER_ARRAY [0, 0, 0], expected DOUBLE_ARRAY (YAML reads 0 as an integer"),
    ("pairing.max_age_s: fast", "pairing.max_age_s is STRING fast, expected DOUBLE"),
    ("covis.top_k: 1.5", "covis.top_k is DOUBLE 1.5, expected INTEGER"),
    ("image.max_pixels: -5", "image.max_pixels out of range"),
    ("camera.distortion_model: fov", "camera.distortion_model must be one of"),
    ("attitude.mode: head", "attitude.mode must be one of"),
], ids=["integer-list", "string-for-double", "double-for-integer", "out-of-range", "bad-lens", "bad-choice"])
def test_a_parameter_of_the_wrong_type_or_value_is_one_line_and_exit_2(tmp_path, yaml_line, needle):
    params = tmp_path / "p.yaml"
    params.write_text(f"/**:\n  ros__parameters:\n    map.ortho: o.tif\n    map.dsm: d.tif\n    {yaml_line}\n")
    proc = subprocess.run([sys.executable, "-m", "deco_ros.node", "--ros-args", "--params-file", str(params)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = [line for line in proc.stderr.splitlines() if "cannot start" in line]
    assert len(lines) == 1 and needle in lines[0], proc.stderr[-2000:]


@pytest.fixture(scope="module")
def one_frame_bag(scene, tmp_path_factory):
    from deco_ros.ground.bag import BagOptions, build_bag

    path = tmp_path_factory.mktemp("metadata") / "bag"
    build_bag(scene.info.root, path, BagOptions(frames=1))
    return path


@pytest.mark.parametrize("custom, needle", [
    ({"deco.topics": "{not json"}, "'deco.topics' is not JSON"),
    ({"deco.topics": '{"image": "/i"}'}, "'deco.topics' lacks"),
    ({"deco.topics": None}, "lacks 'deco.topics'"),
], ids=["bad-json", "missing-topics", "missing-key"])
def test_bad_bag_metadata_is_one_line_naming_the_key(one_frame_bag, tmp_path, custom, needle):
    """A readable bag whose deco custom_data is damaged (the bag itself checks out)."""
    import yaml

    bag = tmp_path / "bag"
    shutil.copytree(one_frame_bag, bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    data = meta["rosbag2_bagfile_information"]["custom_data"]
    for key, value in custom.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    proc = _deco("replay", "--bag", bag, "--out", tmp_path / "out")
    _assert_one_line_error(proc, "metadata.yaml", needle)
    assert not (tmp_path / "out").exists()


def test_synth_and_report_refuse_a_non_empty_foreign_out_folder(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "precious.txt").write_text("keep me")
    proc = _deco("synth", "--out", data, "--frames", 1)
    _assert_one_line_error(proc, str(data), "not empty", "--force")
    proc = _deco("report", "--replay", tmp_path / "no-bag", "--out", data)
    _assert_one_line_error(proc, str(data), "not empty")
    assert [p.name for p in data.iterdir()] == ["precious.txt"] and (data / "precious.txt").read_text() == "keep me"
