"""Every input kind has one boundary that turns what is wrong with the file into one
line ``FILE[:LINE]: [KEY: ]what`` (exit 2 for commands): the localizer config, the
node's parameter file (in `deco config show` and in deco_node before rclpy parses it),
the scene folder (scene.yaml, frames.jsonl, imu.csv), the DSM, and the bag `deco
report` reads. The reproductions of issue 32."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from deco_core.config import ConfigError, load_config
from deco_tools.cli import main as deco

RANDOM = bytes((i * 97 + 13) % 256 for i in range(3000))
"""Deterministic bytes that are neither UTF-8 nor YAML (what `head -c3000 /dev/urandom` gives)."""


def _one_line(err: str, *needles: str) -> str:
    line = err.strip()
    assert line.count("\n") == 0, err
    assert "Traceback" not in line
    for needle in needles:
        assert needle in line, line
    return line


def _run(capsys, *argv: str) -> tuple[int, str]:
    code = deco(list(argv))
    return code, capsys.readouterr().err


def _params(tmp_path: Path, params: dict, entry: str = "deco_node", name: str = "node.yaml") -> Path:
    f = tmp_path / name
    f.write_text(yaml.safe_dump({entry: {"ros__parameters": {"prior.frame": "map", **params}}}))
    return f


# -- the localizer config -------------------------------------------------------------

@pytest.mark.parametrize("content, needle", [
    (RANDOM, "config file is not UTF-8 text (byte 2)"),
    (b"covis:\n  top_k: [1,\n  lam: 2\n", "config file is not valid YAML"),
    (b"covis: !!python/object:os.system x\n", "config file is not valid YAML"),
    (b"- 1\n- 2\n", "config file must hold a mapping of options, got list"),
    (b"covis:\n  lam: 1.0\n  top_kk: 5\n", ":3: covis.top_kk: unknown key (did you mean covis.top_k?)"),
    (b"covis:\n  lam: .nan\n", ":2: covis.lam: expected a finite number, got nan"),
    (b"covis:\n  top_k: 0\n", ":2: covis.top_k must be in [1, 4096], got 0"),
])
def test_config_show_on_a_bad_config_file_is_one_line_naming_it(tmp_path, capsys, content, needle):
    f = tmp_path / "x.yaml"
    f.write_bytes(content)
    code, err = _run(capsys, "config", "show", "--config", str(f))
    assert code == 2
    assert _one_line(err, needle).startswith(f"deco config show: {f}")


def test_a_config_path_that_is_a_directory_says_so(tmp_path, capsys):
    code, err = _run(capsys, "config", "show", "--config", str(tmp_path))
    assert code == 2 and _one_line(err, f"{tmp_path}: config file is a directory")


def test_a_yaml_syntax_error_names_the_file_and_line(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("mode: deco\ncovis:\n  top_k: 5\n   lam: 2\n")
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert str(err.value).startswith(f"{f}:4: config file is not valid YAML") and "\n" not in str(err.value)


def test_an_override_error_is_not_blamed_on_the_file(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("mode: baseline\n")
    with pytest.raises(ConfigError, match=r"^covis.top_k must be in"):
        load_config(f, {"covis": {"top_k": 0}})


def test_localize_on_a_random_bytes_config_is_one_line(tmp_path, capsys):
    f = tmp_path / "x.yaml"
    f.write_bytes(RANDOM)
    code, err = _run(capsys, "localize", "--scene", str(tmp_path / "none"), "--config", str(f), "--out",
                     str(tmp_path / "r.jsonl"))
    assert code == 2 and _one_line(err, f"{f}: config file is not UTF-8 text")
    assert not (tmp_path / "r.jsonl").exists()


# -- the node's parameter file ----------------------------------------------------------

@pytest.mark.parametrize("content, needle", [
    (RANDOM, "parameter file is not UTF-8 text"),
    (b"deco_node:\n  ros__parameters:\n    a: [1,\n", ":4: parameter file is not valid YAML"),
    (b"deco_node: 3\n", ":1: deco_node: a node entry must be a mapping with ros__parameters"),
    (b"deco_node:\n  ros__parameters:\n    camera.intrinsics: [1, 2.5, 3, 4]\n",
     ":3: camera.intrinsics: an array's items must share one type"),
    (b"deco_node:\n  ros__parameters:\n    topics:\n      imagee: /x\n",
     ":4: unknown parameter topics.imagee (did you mean topics.image?)"),
    (b"deco_node:\n  ros__parameters:\n    prior.frame: map\n    covis:\n      top_k: 0\n",
     ":5: covis.top_k must be in [1, 4096]"),
])
def test_config_show_on_a_bad_parameter_file_is_one_line_naming_it(tmp_path, capsys, content, needle):
    f = tmp_path / "node.yaml"
    f.write_bytes(content)
    code, err = _run(capsys, "config", "show", "--params", str(f))
    assert code == 2
    assert _one_line(err, needle).startswith(f"deco config show: {f}")


def test_a_parameter_files_config_file_of_random_bytes_names_both_files(tmp_path, capsys):
    cfg = tmp_path / "x.yaml"
    cfg.write_bytes(RANDOM)
    f = _params(tmp_path, {"config_file": str(cfg)})
    code, err = _run(capsys, "config", "show", "--params", str(f))
    assert code == 2 and _one_line(err, f"{f}:", f"{cfg}: config file is not UTF-8 text")


def test_a_parameter_file_for_another_node_is_refused_not_shown_as_applied(tmp_path, capsys):
    f = _params(tmp_path, {"covis.top_k": 100}, entry="other_node")
    code, err = _run(capsys, "config", "show", "--params", str(f))
    assert code == 2
    _one_line(err, str(f), "no entry for /deco_node", "other_node", "ignores its parameters")


@pytest.mark.parametrize("entry", ["deco_node", "/deco_node", "/**", "/**/deco_node", "/*", "deco_*"])
def test_a_parameter_file_entry_applies_as_rcl_matches_it(tmp_path, capsys, entry):
    f = _params(tmp_path, {"covis.top_k": 100}, entry=entry)
    code, out = deco(["config", "show", "--params", str(f), "--json"]), capsys.readouterr().out
    assert code == 0 and '"top_k": 100' in out


def test_the_node_checks_its_parameter_files_before_rclpy_parses_them(tmp_path):
    from deco_ros.params import ParameterError, check_parameter_files

    bad = tmp_path / "bad.yaml"
    bad.write_bytes(RANDOM)
    with pytest.raises(ParameterError, match=f"^{bad}: parameter file is not UTF-8 text"):
        check_parameter_files(["deco_node", "--ros-args", "--params-file", str(bad)])
    with pytest.raises(ParameterError, match=f"^{tmp_path}: parameter file is a directory"):
        check_parameter_files(["deco_node", "--ros-args", "--params-file", str(tmp_path)])
    other = _params(tmp_path, {}, entry="other_node", name="other.yaml")
    (warning,) = check_parameter_files(["deco_node", "--ros-args", "--params-file", str(other)])
    assert warning.startswith(f"{other}: parameter file has no entry for /deco_node (it has other_node)")
    # the node's name and namespace as remapped on the command line
    assert check_parameter_files(["x", "--ros-args", "-r", "__node:=other_node", "--params-file", str(other)]) == []
    ns = _params(tmp_path, {}, entry="/uav/deco_node", name="ns.yaml")
    assert check_parameter_files(["x", "--ros-args", "-r", "__ns:=/uav", "--params-file", str(ns)]) == []
    assert len(check_parameter_files(["x", "--ros-args", "--params-file", str(ns)])) == 1


def _node(*argv: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("deco_node")
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    return subprocess.run([str(exe), *argv], capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.ros
@pytest.mark.parametrize("content, needle", [
    (RANDOM, "parameter file is not UTF-8 text"),
    (b"deco_node:\n  ros__parameters:\n    a: [1,\n", ":4: parameter file is not valid YAML"),
    (b"deco_node:\n  ros__parameters:\n    a: [1, x]\n", ":3: a: an array's items must share one type"),
    (None, "parameter file is a directory"),
])
def test_deco_node_on_an_unreadable_parameter_file_exits_2_with_one_line(tmp_path, content, needle):
    f = tmp_path / "node.yaml"
    if content is None:
        f.mkdir()
    else:
        f.write_bytes(content)
    run = _node("--ros-args", "--params-file", str(f))
    assert run.returncode == 2, run.stderr
    assert _one_line(run.stderr, needle).startswith(f"deco_node: cannot start: {f}")


@pytest.mark.ros
def test_deco_node_on_a_config_file_of_random_bytes_exits_2_naming_it(tmp_path):
    cfg = tmp_path / "x.yaml"
    cfg.write_bytes(RANDOM)
    run = _node("--ros-args", "--params-file", str(_params(tmp_path, {"config_file": str(cfg)})))
    assert run.returncode == 2
    _one_line(run.stderr, "deco_node: cannot start: ", f"{cfg}: config file is not UTF-8 text")


@pytest.mark.ros
def test_deco_node_warns_that_a_parameter_file_for_another_node_is_ignored(tmp_path):
    f = _params(tmp_path, {"map.ortho": "o.tif"}, entry="other_node")
    run = _node("--ros-args", "--params-file", str(f))
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert lines[0].startswith(f"deco_node: warning: {f}: parameter file has no entry for /deco_node")


# -- the scene folder ---------------------------------------------------------------------

@pytest.fixture
def scene_copy(scene, tmp_path):
    """The small cached scene with its own scene.yaml, frames.jsonl, imu.csv and
    reference rasters (the frames, depth and classes linked)."""
    import shutil

    src, dst = scene.info.root, tmp_path / "scene"
    dst.mkdir()
    for name in ("frames", "depth", "classes"):
        (dst / name).symlink_to(src / name)
    for name in ("scene.yaml", "frames.jsonl", "imu.csv"):
        shutil.copy(src / name, dst / name)
    shutil.copytree(src / "reference", dst / "reference")
    return dst


def _edit_frame(scene_copy: Path, index: int, edit) -> None:
    import json

    path = scene_copy / "frames.jsonl"
    lines = path.read_text().splitlines()
    rec = json.loads(lines[index])
    edit(rec)
    lines[index] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")


def _load_error(scene_copy: Path) -> str:
    from deco_tools.dataset import load_scene

    with pytest.raises(ValueError) as err:
        load_scene(scene_copy).load_imu()
    return _one_line(str(err.value))


def test_an_empty_frames_file_is_refused_by_every_command_that_reads_it(scene_copy, tmp_path, capsys):
    (scene_copy / "frames.jsonl").write_text("\n")
    needle = f"{scene_copy / 'frames.jsonl'}: frames.jsonl holds no frames"
    out = tmp_path / "bag"
    code, err = _run(capsys, "bag", "build", "--scene", str(scene_copy), "--out", str(out))
    assert code == 2 and _one_line(err, needle) and not out.exists()
    code, err = _run(capsys, "localize", "--scene", str(scene_copy), "--out", str(tmp_path / "r.jsonl"))
    assert code == 2 and _one_line(err, needle) and not (tmp_path / "r.jsonl").exists()
    code, err = _run(capsys, "bench", "--scene", str(scene_copy))
    assert code == 2 and _one_line(err, needle)


@pytest.mark.parametrize("stamp", [-1, 2**64])
def test_a_stamp_out_of_int64_nanoseconds_is_refused(scene_copy, stamp):
    _edit_frame(scene_copy, 1, lambda rec: rec.update(stamp_ns=stamp))
    assert _load_error(scene_copy) == (f"{scene_copy / 'frames.jsonl'}:2: field 'stamp_ns' must be in [0, 2^62) "
                                       f"nanoseconds, got {stamp}")


def test_a_repeated_frame_id_names_both_lines(scene_copy):
    _edit_frame(scene_copy, 5, lambda rec: rec.update(id=2))
    assert _load_error(scene_copy) == f"{scene_copy / 'frames.jsonl'}:6: frame id 2 repeats line 3's"


@pytest.mark.parametrize("intrinsics, needle", [
    ({"fx": 1e308}, "fx = 1e+308 px is implausible for a 640x480 image"),
    ({"fy": 0.5}, "fy = 0.5 px is implausible"),
    ({"fy": 2000.0}, "fx / fy = 0.384 is implausible"),
    ({"cx": -300.0}, "principal point (-300, 239.5) lies outside the 640x480 image"),
    ({"width": 10**9}, "image size 1000000000x480 is not whole pixels up to 100000"),
    ({"fx": "768"}, "field 'intrinsics'"),
])
def test_implausible_intrinsics_are_refused_naming_the_line(scene_copy, intrinsics, needle):
    _edit_frame(scene_copy, 3, lambda rec: rec["intrinsics"].update(intrinsics))
    assert _load_error(scene_copy).startswith(f"{scene_copy / 'frames.jsonl'}:4: field 'intrinsics': ")
    assert needle in _load_error(scene_copy)


@pytest.mark.parametrize("content, needle", [
    (RANDOM, "scene.yaml: scene metadata is not UTF-8 text"),
    (b"format: deco-scene/1\ncrs: [EPSG\n", "scene.yaml:3: scene metadata is not valid YAML"),
    (b"- format\n", "scene.yaml: top level must be a mapping, got list"),
])
def test_a_garbage_scene_yaml_is_one_line_naming_it(scene_copy, content, needle):
    (scene_copy / "scene.yaml").write_bytes(content)
    assert _load_error(scene_copy).startswith(f"{scene_copy}/{needle}")


@pytest.mark.parametrize("old, new, needle", [
    ("crs: EPSG:32632", "crs: EPSG:99999", "field 'crs' is not a coordinate reference system: 'EPSG:99999'"),
    ("frame_rate_hz: 1.0", "frame_rate_hz: -1.0", "field 'frame_rate_hz' must be positive, got -1.0"),
    ("height: 560.0", "height: .nan", "field 'local_origin.height' must be finite, got nan"),
    ("  - [0.0, 0.0, 1.0]", "  - [0.0, 0.0, 2.0]", "field 'imu.camera_mount_R_bc' is not a rotation"),
    ("generator:", "generator: 3\nold_generator:", "field 'generator' must be a mapping, got int"),
])
def test_a_wrong_scene_yaml_field_is_named(scene_copy, old, new, needle):
    path = scene_copy / "scene.yaml"
    assert old in path.read_text()
    path.write_text(path.read_text().replace(old, new, 1))
    assert _load_error(scene_copy) == f"{path}: {needle}" or _load_error(scene_copy).startswith(f"{path}: {needle}")


def _edit_imu(scene_copy: Path, line: int, column: int, value: str) -> Path:
    path = scene_copy / "imu.csv"
    lines = path.read_text().splitlines()
    fields = lines[line - 1].split(",")
    fields[column] = value
    lines[line - 1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("line, column, value, needle", [
    (7, 2, "nan", ":7: qy is nan, not a finite number"),
    (9, 4, "0.2", ":9: quaternion qx qy qz qw has norm"),
    (5, 6, "fast", ":5: wy is 'fast', not a number"),
    (4, 0, "1.5e7", ":4: stamp_ns is '1.5e7', not an integer (nanoseconds)"),
    (6, 0, "0", ":6: stamp_ns 0 does not follow 15000000 (stamps must increase)"),
    (1, 0, "time", ":1: header must be stamp_ns,qx"),
])
def test_a_bad_imu_sample_names_the_file_and_line(scene_copy, line, column, value, needle):
    path = _edit_imu(scene_copy, line, column, value)
    assert _load_error(scene_copy).startswith(f"{path}{needle}")


def test_an_imu_file_of_random_bytes_fails_bag_build_in_one_line(scene_copy, tmp_path, capsys):
    (scene_copy / "imu.csv").write_bytes(RANDOM)
    code, err = _run(capsys, "bag", "build", "--scene", str(scene_copy), "--out", str(tmp_path / "bag"))
    assert code == 2 and _one_line(err, f"{scene_copy / 'imu.csv'}: not UTF-8 text")


# -- the DSM ----------------------------------------------------------------------------------

def test_an_undeclared_nodata_value_in_the_dsm_is_named_not_localized_around(scene_copy, tmp_path, capsys):
    import rasterio

    dsm = scene_copy / "reference" / "dsm.tif"
    with rasterio.open(dsm) as ds:
        profile, data = ds.profile, ds.read()
    data[:, 100:130, 200:260] = -9999.0
    profile.update(nodata=None)
    with rasterio.open(dsm, "w", **profile) as ds:
        ds.write(data)
    code, err = _run(capsys, "localize", "--scene", str(scene_copy), "--out", str(tmp_path / "r.jsonl"))
    assert code == 2
    _one_line(err, f"DSM {dsm}: ", "implausible", "most often -9999", "undeclared nodata")


# -- deco report's bags ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def input_bag(scene, tmp_path_factory):
    bag = tmp_path_factory.mktemp("bags") / "bag"
    assert deco(["bag", "build", "--scene", str(scene.info.root), "--out", str(bag), "--frames", "2"]) == 0
    return bag


def test_report_on_an_input_bag_says_it_holds_no_node_output(input_bag, tmp_path, capsys):
    out = tmp_path / "report"
    code, err = _run(capsys, "report", "--replay", str(input_bag), "--bag", str(input_bag), "--out", str(out))
    assert code == 2 and not out.exists()
    _one_line(err, f"{input_bag}: holds no output of deco_node", "pass the output bag of `deco replay` as --replay")


@pytest.mark.parametrize("edit, needle", [
    (lambda text: RANDOM, "metadata.yaml: bag metadata is not UTF-8 text"),
    (lambda text: text[:200].encode(), ""),
    (lambda text: b"- 1\n", "metadata.yaml: bag metadata has no rosbag2_bagfile_information mapping"),
    (lambda text: text.replace("serialization_format: cdr", "serialization_format: nan", 1).encode(),
     "not a readable rosbag2"),
])
def test_report_on_a_bag_with_garbage_metadata_is_one_line(input_bag, tmp_path, capsys, edit, needle):
    import shutil

    bag, out = tmp_path / "bag", tmp_path / "report"
    shutil.copytree(input_bag, bag)
    meta = bag / "metadata.yaml"
    meta.write_bytes(edit(meta.read_text()))
    code, err = _run(capsys, "report", "--replay", str(bag), "--out", str(out))
    assert code == 2 and not out.exists()
    _one_line(err, str(bag), needle)


# -- deco synth's output ----------------------------------------------------------------------------

@pytest.mark.parametrize("where", ["under-a-file", "proc"])
def test_synth_refuses_an_unwritable_out_before_rendering(tmp_path, capsys, where):
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "scene" if where == "under-a-file" else Path("/proc/deco-synth-test/scene")
    code, err = _run(capsys, "synth", "--out", str(out), "--frames", "1", "--camera", "160x120", "--tile-m", "160",
                     "--cell-m", "0.4", "--tex-factor", "1", "--max-range", "150", "--dsm-gsd", "0.8")
    assert code == 2 and _one_line(err, f"--out {out}")
