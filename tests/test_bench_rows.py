"""Bench rows name their whole DECO configuration: SOURCE[+check][+refine] or refine;
the rows' shared detection memo, pooling and sequence summaries."""

import json
import subprocess
import sys

import time

import numpy as np
import pytest

from deco_core.config import LocalizerConfig, from_dict, to_dict
from deco_core.localizer import LocalizationResult, Status
from deco_core.models.features import Features
from deco_tools.bench import frame_from_json, frame_json, pooled_rows, row_config, row_name
from deco_tools.evaluate import MemoDetector, charge_reused_detections, tracked_stage_medians
from deco_tools.metrics import FrameOutcome


def base_with_everything_on() -> LocalizerConfig:
    data = to_dict(LocalizerConfig())
    data["depth_check"]["enabled"] = True
    data["refine"]["enabled"] = True
    data["tracking"]["enabled"] = True
    return from_dict(data)


@pytest.mark.parametrize("spec, source, check, refine, first_pass, track", [
    ("onnx", "onnx", False, False, "depth", False),
    ("onnx+check", "onnx", True, False, "depth", False),
    ("onnx+check+refine", "onnx", True, True, "depth", False),
    ("dsm_render+refine", "dsm_render", False, True, "depth", False),
    ("dsm_render+track", "dsm_render", False, False, "depth", True),
    ("oracle", "oracle", False, False, "depth", False),
    ("refine", "dsm_render", False, True, "baseline", False),
])
def test_a_row_is_its_name_whatever_the_base_says(spec, source, check, refine, first_pass, track):
    cfg = row_config(base_with_everything_on(), spec)
    assert cfg.mode == "deco" and cfg.depth.source == source
    assert (cfg.depth_check.enabled, cfg.refine.enabled, cfg.refine.first_pass) == (check, refine, first_pass)
    assert cfg.tracking.enabled == track


@pytest.mark.parametrize("spec, words", [
    ("sonar", "unknown depth source 'sonar'"), ("onnx+fast", "'fast'"), ("onnx+check+check", "'check'"),
    ("oracle+check", "onnx only"), ("refine+track", "unknown depth source 'refine'"),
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
    cfg = row_config(LocalizerConfig(), f"onnx:{model}+check")
    assert (cfg.depth.source, cfg.depth.onnx_model, cfg.depth_check.enabled) == ("onnx", str(model), True)
    assert row_config(LocalizerConfig(), "onnx").depth.onnx_model == ""   # the shipped network
    assert row_name(cfg) == f"onnx:{model}+check"
    with pytest.raises(ValueError, match="no depth model file .*missing.onnx"):
        row_config(LocalizerConfig(), f"onnx:{tmp_path / 'missing.onnx'}")


def test_a_row_can_carry_a_config_file_applied_last(tmp_path):
    extra = tmp_path / "lam.yaml"
    extra.write_text("covis: {lam: 0.5}\nrefine: {patch_sigma_m: 4.0}\n")
    cfg = row_config(base_with_everything_on(), f"refine@{extra}")
    assert (cfg.covis.lam, cfg.refine.patch_sigma_m, cfg.refine.first_pass, cfg.depth.source) == \
        (0.5, 4.0, "baseline", "dsm_render")
    assert cfg.covis.top_k == LocalizerConfig().covis.top_k   # the rest of the section stays the base's
    bad = tmp_path / "bad.yaml"
    bad.write_text("covis: {lamda: 0.5}\n")
    with pytest.raises(ValueError, match=r"refine@.*bad.yaml.*lamda"):
        row_config(LocalizerConfig(), f"refine@{bad}")
    with pytest.raises(ValueError, match="missing.yaml: config file does not exist"):
        row_config(LocalizerConfig(), f"refine@{tmp_path / 'missing.yaml'}")


def _rows(scene: str, depth: str, errors: list[float | None]) -> dict:
    """A bench row whose frames sit ``errors`` metres east of the truth (None: no fix)."""
    frames = [frame_json(FrameOutcome(e is not None, None if e is None else (10.0 + e, 5.0), (10.0, 5.0),
                                      e is not None, 0.5 if e is not None else float("nan")))
              for e in errors]
    mode = "baseline" if depth == "none" else "deco"
    return {"scene": scene, "mode": mode, "depth": depth, "per_frame": frames}


def test_pooled_rows_pair_every_frame_of_every_scene():
    rows = [_rows("a", "none", [0.5, 2.0, None]), _rows("a", "refine", [0.5, 0.5, 2.0]),
            _rows("b", "none", [0.2, 0.2]), _rows("b", "refine", [0.2, None]),
            _rows("b", "oracle", [0.1, 0.1])]
    pooled = {r["depth"]: r for r in pooled_rows(rows)}
    assert set(pooled) == {"none", "refine"}, "a row that one scene lacks is not pooled"
    base, refine = pooled["none"], pooled["refine"]
    assert base["frames"] == refine["frames"] == 5 and base["scenes"] == ["a", "b"]
    assert base["t1"] == pytest.approx(60.0) and refine["t1"] == pytest.approx(60.0)
    counts = {c["threshold_m"]: (c["wins"], c["losses"]) for c in refine["paired"]["counts"]}
    assert counts == {1.0: (1, 1), 3.0: (1, 1)}
    assert "paired" not in base
    assert pooled_rows([r for r in rows if r["scene"] == "a"]) == [], "one scene has nothing to pool"


def test_a_frame_survives_its_json():
    o = FrameOutcome(True, (1.5, -2.0), (1.0, -2.0), True, 0.625, np.array([[4.0, 0.5], [0.5, 9.0]]))
    back = frame_from_json(json.loads(json.dumps(frame_json(o))))
    assert (back.success, back.estimate_xy, back.truth_xy, back.reached_pnp, back.inlier_ratio) == \
        (True, (1.5, -2.0), (1.0, -2.0), True, 0.625)
    np.testing.assert_array_equal(back.covariance_xy, o.covariance_xy)
    missing = frame_from_json(frame_json(FrameOutcome(False, truth_xy=(0.0, 0.0))))
    assert not missing.success and missing.estimate_xy is None and np.isnan(missing.inlier_ratio)


def test_the_memo_knows_an_image_by_its_pixels():
    class Counting:
        name = "counting"
        calls = 0

        def detect_candidates(self, image):
            Counting.calls += 1
            return Features(np.array([[float(image[0, 0, 0]), 0.0]], np.float32), np.ones(1, np.float32),
                            np.ones((1, 4), np.float32), (image.shape[1], image.shape[0]))

    memo = MemoDetector(Counting(), keep=2)
    image = np.zeros((8, 8, 3), np.uint8)
    memo.detect_candidates(image)
    memo.detect_candidates(image.copy())   # each row resizes the camera image into an array of its own
    assert Counting.calls == 1
    other = image.copy()
    other[0, 0, 0] = 7
    assert memo.detect_candidates(other).keypoints_xy[0, 0] == 7.0 and Counting.calls == 2
    memo.detect_candidates(np.zeros((4, 4, 3), np.uint8))   # a third image: the oldest is forgotten
    memo.detect_candidates(image)
    assert Counting.calls == 4


def test_a_row_that_reuses_a_detection_is_charged_what_it_took():
    class Slow:
        name = "slow"

        def detect_candidates(self, image):
            time.sleep(0.05)
            return Features(np.zeros((1, 2), np.float32), np.ones(1, np.float32), np.ones((1, 4), np.float32),
                            (image.shape[1], image.shape[0]))

    memo = MemoDetector(Slow())
    image = np.zeros((8, 8, 3), np.uint8)
    memo.detect_candidates(image)
    first = charge_reused_detections(LocalizationResult(True, Status.OK, "", timings_ms={"detect": 51.0,
                                                                                         "total": 80.0}), memo)
    assert first.timings_ms == {"detect": 51.0, "total": 80.0}          # it ran: its own time stands
    memo.detect_candidates(image.copy())
    tracked = charge_reused_detections(LocalizationResult(True, Status.OK, "", timings_ms={"track.detect": 0.5,
                                                                                           "total": 20.0}), memo)
    took = memo.last_seconds * 1e3
    assert took >= 50.0
    assert tracked.timings_ms == pytest.approx({"track.detect": 0.5 + took, "total": 20.0 + took})
    assert memo.pop_reused() == []


def test_sequence_stage_times_keep_the_tracked_frames_apart():
    def result(tracking, **timings):
        return LocalizationResult(True, Status.OK, "", tracking=tracking, timings_ms=timings)

    tracked = [result("tracked", **{"track.detect": 50.0 + i, "total": 90.0}) for i in range(3)]
    lost = result("relocalized", **{"track.detect": 999.0, "detect": 300.0, "total": 1500.0})
    full = result("full", detect=310.0, total=600.0)
    assert tracked_stage_medians(tracked + [lost, full]) == \
        {"track.detect": 51.0, "track.total": 90.0, "detect": 305.0, "total": 1050.0}


def test_pooled_sequence_rows_sum_their_counts():
    rows = [{**_rows(s, d, [0.5, 0.5]), "tracked": 1, "relocalized": 1, "full": 0}
            for s in ("a", "b") for d in ("none", "refine")]
    for row in pooled_rows(rows):
        assert (row["tracked"], row["relocalized"], row["full"]) == (2, 2, 0)
    assert all("tracked" not in r for r in pooled_rows([_rows(s, "none", [0.5]) for s in ("a", "b")]))
