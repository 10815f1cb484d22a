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
def test_deco_node_warns_that_a_parameter_file_for_another_node_is_ignored(tmp_path):
    f = _params(tmp_path, {"map.ortho": "o.tif"}, entry="other_node")
    run = _node("--ros-args", "--params-file", str(f))
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert lines[0].startswith(f"deco_node: warning: {f}: parameter file has no entry for /deco_node")
