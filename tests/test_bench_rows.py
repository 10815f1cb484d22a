"""Bench rows name their whole DECO configuration: SOURCE[+gate][+refine] or refine."""

import subprocess
import sys

import pytest

from deco_core.config import LocalizerConfig, from_dict, to_dict
from deco_tools.bench import row_config, row_name


def base_with_everything_on() -> LocalizerConfig:
    data = to_dict(LocalizerConfig())
    data["depth_gate"]["enabled"] = True
    data["refine"]["enabled"] = True
    data["tracking"]["enabled"] = True
    return from_dict(data)


@pytest.mark.parametrize("spec, source, gate, refine, first_pass, track", [
    ("onnx", "onnx", False, False, "prior", False),
    ("onnx+gate", "onnx", True, False, "prior", False),
    ("onnx+gate+refine", "onnx", True, True, "prior", False),
    ("dsm_render+refine", "dsm_render", False, True, "prior", False),
    ("dsm_render+track", "dsm_render", False, False, "prior", True),
    ("oracle", "oracle", False, False, "prior", False),
    ("refine", "dsm_render", False, True, "baseline", False),
])
def test_a_row_is_its_name_whatever_the_base_says(spec, source, gate, refine, first_pass, track):
    cfg = row_config(base_with_everything_on(), spec)
    assert cfg.mode == "deco" and cfg.depth.source == source
    assert (cfg.depth_gate.enabled, cfg.refine.enabled, cfg.refine.first_pass) == (gate, refine, first_pass)
    assert cfg.tracking.enabled == track


@pytest.mark.parametrize("spec, words", [
    ("sonar", "unknown depth source 'sonar'"), ("onnx+fast", "'fast'"), ("onnx+gate+gate", "'gate'"),
    ("oracle+gate", "onnx only"), ("refine+track", "unknown depth source 'refine'"),
])
def test_bad_rows_are_refused_by_name(spec, words):
    with pytest.raises(ValueError, match=words):
        row_config(LocalizerConfig(), spec)


def test_the_bench_command_refuses_a_bad_row_with_exit_code_2():
    proc = subprocess.run([sys.executable, "-m", "deco_tools.cli", "bench", "--scene", "x", "--depth", "onnx+fast"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "onnx+fast" in proc.stderr and "Traceback" not in proc.stderr


def test_a_row_can_name_its_depth_network_so_two_meet_on_the_same_frames(tmp_path):
    model = tmp_path / "v1.onnx"
    model.write_bytes(b"onnx")   # the row only names it; the bench loads it
    cfg = row_config(LocalizerConfig(), f"onnx:{model}+gate")
    assert (cfg.depth.source, cfg.depth.onnx_model, cfg.depth_gate.enabled) == ("onnx", str(model), True)
    assert row_config(LocalizerConfig(), "onnx").depth.onnx_model == ""   # the shipped network
    assert row_name(cfg) == f"onnx:{model}+gate"
    with pytest.raises(ValueError, match="no depth model file .*missing.onnx"):
        row_config(LocalizerConfig(), f"onnx:{tmp_path / 'missing.onnx'}")
