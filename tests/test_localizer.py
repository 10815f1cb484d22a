"""End-to-end localization on a small generated scene with the exported ONNX models
(ALIKED-n16 + LightGlue), plus every bad input the pipeline must survive."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from deco_core.attitude import angle_between_deg, camera_to_world, gravity_from_attitude
from deco_core.config import DEFAULT_CONFIG_PATH, load_config
from deco_core.covis import dominant_plane_gravity
from deco_core.localizer import Frame, FrameError, Status
from deco_core.pose import PnPResult
from deco_core.models.depth import DepthQuery
from deco_tools.evaluate import PriorNoise, frame_from_record, summarize_results

pytestmark = pytest.mark.models
PAPER = DEFAULT_CONFIG_PATH.parent / "paper.yaml"  # DECO as the paper runs it


@pytest.fixture(scope="module")
def localizer(localizers):
    return localizers(load_config(PAPER, overrides={"depth": {"source": "oracle"}}))


@pytest.fixture(scope="module")
def deco_results(scene, localizer):
    noise = PriorNoise(offset_m=10.0, yaw_deg=5.0)
    return [localizer.localize(frame_from_record(r, noise, with_depth=True)) for r in scene.frames]


def test_deco_localizes_most_frames_within_3m(scene, deco_results):
    summary = summarize_results(deco_results, scene)
    reasons = [r.reason for r in deco_results if not r.success]
    assert summary.t3 >= 80.0, f"T@3 {summary.t3:.1f}% ({reasons})"
    for res, rec in zip(deco_results, scene.frames):
        if res.success:
            assert res.status == Status.OK and res.reason == ""
            assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
            # WGS84 and ENU agree through the scene CRS.
            np.testing.assert_allclose(res.position_wgs84[:2], rec.position_wgs84[:2], atol=1e-4)
            assert res.num_selected <= 1024 and res.num_candidates <= 4096
            assert res.mean_covis_selected > res.mean_covis_all
            assert {"reference", "depth", "covis", "detect", "select", "match", "lift", "pnp", "total"} <= set(res.timings_ms)


def test_baseline_uses_no_depth_and_same_k(scene, localizer):
    rec = scene.frames[0]
    res = localizer.localize(frame_from_record(rec, PriorNoise()), mode="baseline")
    assert "depth" not in res.timings_ms and res.gravity_source == "none"
    assert res.num_selected == min(1024, res.num_candidates)


def test_plane_gravity_fallback_is_used_and_finds_the_vertical(scene, localizers):
    config = load_config(PAPER, overrides={"depth": {"source": "oracle"}, "gravity": {"source": "plane"}})
    rec = scene.frames[1]
    frame = frame_from_record(rec, PriorNoise(), with_depth=True)
    res = localizers(config).localize(frame)
    assert res.gravity_source == "plane", res.gravity_source
    assert res.success, res.reason
    assert np.isfinite(res.mean_covis_selected) and res.mean_covis_selected > res.mean_covis_all
    plane = dominant_plane_gravity(frame.depth, rec.intrinsics)
    angle = angle_between_deg(plane.gravity_cam, gravity_from_attitude(rec.attitude))
    assert min(angle, 180.0 - angle) < 5.0, angle  # the prior uses |cos|: the sign is irrelevant


def test_untrusted_plane_falls_back_to_the_baseline_ranking(scene, localizers):
    config = load_config(PAPER, overrides={"depth": {"source": "oracle"},
                                    "gravity": {"source": "plane", "plane_min_confidence": 1.0}})
    res = localizers(config).localize(frame_from_record(scene.frames[1], PriorNoise(), with_depth=True))
    assert res.gravity_source == "none" and np.isnan(res.mean_covis_selected)
    assert res.num_selected == min(1024, res.num_candidates)


def _frame(scene, **changes):
    rec = scene.frames[0]
    base = frame_from_record(rec, PriorNoise(), with_depth=True)
    fields = {k: getattr(base, k) for k in Frame.__dataclass_fields__}
    fields.update(changes)
    return Frame(**fields)


def test_prior_outside_the_tile(scene, localizer):
    res = localizer.localize(_frame(scene, prior_position=np.array([5000.0, 0.0, 150.0])))
    assert res.status == Status.OUTSIDE_MAP and "outside the map" in res.reason


def test_missing_prior_and_bad_images(scene, localizer):
    assert localizer.localize(_frame(scene, attitude=None)).status == Status.NO_PRIOR
    res = localizer.localize(_frame(scene, image=np.zeros((10, 10, 3), np.uint8)))
    assert res.status == Status.BAD_INPUT and "intrinsics" in res.reason
    res = localizer.localize(_frame(scene, image=np.zeros((480, 640, 3), np.float32)))
    assert res.status == Status.BAD_INPUT and "uint8" in res.reason
    res = localizer.localize(_frame(scene, prior_position=np.array([np.nan, 0.0, 100.0])))
    assert res.status == Status.BAD_INPUT


def test_textureless_image_is_refused_before_pnp(scene, localizer, localizers):
    blank = np.full((480, 640, 3), 128, np.uint8)
    # SIFT finds nothing on it: the keypoint check names the image
    sift = localizers(load_config(PAPER, overrides={"depth": {"source": "oracle"}, "models": {"pipeline": "sift+mnn"}}))
    res = sift.localize(_frame(scene, image=blank))
    assert res.status == Status.TOO_FEW_KEYPOINTS and res.num_candidates == 0, res.reason
    assert res.reason == "only 0 keypoints detected in the image (textureless or blank frame?)"
    # ALIKED returns faint keypoints on it (scores near 0.01), and none of them matches the map
    res = localizer.localize(_frame(scene, image=blank))
    assert res.status == Status.TOO_FEW_MATCHES and res.num_matches == 0 and not res.reached_pnp, res.reason
    assert res.reason == "0 matches, 0 with DSM heights: fewer than 8 (gates.min_inliers 12 less gates.weak_inlier_margin 4)"


def test_too_few_matches_for_an_unrelated_image(scene, localizer):
    noise = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    res = localizer.localize(_frame(scene, image=noise))
    assert res.status == Status.TOO_FEW_MATCHES and not res.success and not res.reached_pnp, res.reason
    # the detector's full 4096 candidates, next to none of which match the map
    assert res.num_candidates == 4096 and res.num_matches < 8
    assert res.reason.endswith("fewer than 8 (gates.min_inliers 12 less gates.weak_inlier_margin 4)")


def test_a_fix_with_few_inliers_is_kept_only_where_the_attitude_prior_vouches_for_its_tilt(scene, localizer,
                                                                                            localizers):
    rec = scene.frames[0]
    centre = np.asarray(rec.position_enu, float)

    def pnp(attitude, inliers):
        R_cw = camera_to_world(attitude).T
        return PnPResult(True, "", 20, R_cw, -R_cw @ centre, np.arange(inliers), 1.0, np.eye(6) * 1e-4)

    def gate(fix, prior_attitude):
        try:
            localizer._gate(fix, centre, 10.0, prior_attitude)
        except FrameError as exc:
            return exc.status, str(exc)
        return Status.OK, ""

    truth = rec.attitude
    tilted = replace(truth, pitch=truth.pitch + 4.0)
    turned = replace(truth, yaw=truth.yaw + 20.0)
    assert gate(pnp(truth, 9), truth) == (Status.OK, "")
    # the IMU's heading drifts and is not asked; its pitch and roll are
    assert gate(pnp(turned, 9), truth) == (Status.OK, "")
    status, reason = gate(pnp(tilted, 9), truth)
    assert status == Status.REJECTED_INLIERS and "4.0 deg from the attitude prior's" in reason, reason
    assert "gates.weak_max_tilt_deg 2.5" in reason
    assert gate(pnp(tilted, 12), truth) == (Status.OK, "")   # enough inliers: no tilt asked
    far = pnp(truth, 9)
    status, reason = gate(replace(far, t=-far.R_cw @ (centre + [31.0, 0.0, 0.0])), truth)
    assert status == Status.REJECTED_INLIERS and "31.0 m from the prior" in reason, reason
    assert gate(replace(far, t=-far.R_cw @ (centre + [29.0, 0.0, 0.0])), truth) == (Status.OK, "")
    assert gate(pnp(truth, 9), None) == (Status.REJECTED_INLIERS, "9 inliers < min_inliers=12")
    assert gate(pnp(truth, 7), truth) == (Status.REJECTED_INLIERS,
                                          "7 inliers < 8 (gates.min_inliers 12 less gates.weak_inlier_margin 4)")
    # a stricter min_inliers moves the weak fixes' floor with it
    strict = localizers(load_config(PAPER, overrides={"depth": {"source": "oracle"}, "gates": {"min_inliers": 40}}))
    with pytest.raises(FrameError, match=r"^9 inliers < 36 \(gates.min_inliers 40 less"):
        strict._gate(pnp(truth, 9), centre, 10.0, truth)


def test_missing_oracle_depth_is_a_depth_failure(scene, localizer):
    res = localizer.localize(_frame(scene, depth=None))
    assert res.status == Status.DEPTH_FAILED and "oracle" in res.reason


def test_dsm_render_depth_matches_oracle_on_top_surfaces(scene, localizers):
    loc = localizers(load_config(overrides={"depth": {"source": "dsm_render"}}))
    rec = scene.frames[2]
    frame = frame_from_record(rec, PriorNoise())
    pred = loc.depth_source.estimate(DepthQuery(frame.image, rec.intrinsics, rec.attitude, rec.position_enu))
    oracle = rec.load_depth()
    top = (rec.load_classes() == 1) & pred.valid & np.isfinite(oracle)
    rel = np.abs(pred.values[top] - oracle[top]) / oracle[top]
    assert top.mean() > 0.3
    assert np.median(rel) < 0.02


def test_bench_json_schema(scene):
    out = subprocess.run(
        [sys.executable, "-m", "deco_tools.cli", "bench", "--scene", str(scene.info.root), "--depth", "oracle",
         "--frames", "2", "--json"], capture_output=True, text=True, check=True)
    data = json.loads(out.stdout)
    assert set(data) == {"runs"} and len(data["runs"]) == 2
    for run in data["runs"]:
        assert run["scene"] == str(scene.info.root) and run["mode"] in ("baseline", "deco")
        assert run["depth"] == ("oracle" if run["mode"] == "deco" else "none")
        assert run["frames"] == 2 and 0 <= run["localized"] <= 2
        for key in ("t1", "t3"):
            assert isinstance(run[key], float) and 0.0 <= run[key] <= 100.0
        assert run["inlier_ratio"] is None or 0.0 <= run["inlier_ratio"] <= 100.0
        assert run["median_error_m"] is None or run["median_error_m"] >= 0
        assert isinstance(run["stage_ms"], dict) and "total" in run["stage_ms"]
        assert run["mean_inliers"] is None or run["mean_inliers"] >= 0
        if run["mode"] == "deco":
            assert run["depth_check"] == {"checked": 0, "fired": 0} and 0 <= run["refined_fixes"] <= 2
            paired = run["paired"]
            assert paired["frames"] == 2 and [k["threshold_m"] for k in paired["counts"]] == [1.0, 3.0]
            assert all(0.0 <= k["p_value"] <= 1.0 for k in paired["counts"])
            assert {"estimate", "low", "high"} <= set(paired["t3_diff"])
        else:
            assert "paired" not in run


def test_cli_reports_bad_config_without_traceback(scene, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("covis:\n  top_k: -5\n")
    out = subprocess.run([sys.executable, "-m", "deco_tools.cli", "localize", "--scene", str(scene.info.root),
                          "--config", str(bad), "--out", str(tmp_path / "r.jsonl")], capture_output=True, text=True)
    assert out.returncode == 2
    assert "covis.top_k must be in [1, 4096], got -5" in out.stderr and "Traceback" not in out.stderr
    out = subprocess.run([sys.executable, "-m", "deco_tools.cli", "localize", "--scene", str(tmp_path / "nope"),
                          "--out", str(tmp_path / "r.jsonl")], capture_output=True, text=True)
    assert out.returncode == 2 and "does not exist" in out.stderr and "Traceback" not in out.stderr


def test_localize_cli_writes_one_line_per_frame(scene, tmp_path):
    out_file = tmp_path / "results.jsonl"
    subprocess.run([sys.executable, "-m", "deco_tools.cli", "localize", "--scene", str(scene.info.root), "--mode",
                    "baseline", "--frames", "2", "--out", str(out_file)], capture_output=True, text=True, check=True)
    rows = [json.loads(line) for line in out_file.read_text().splitlines()]
    assert [r["frame_id"] for r in rows] == [f.id for f in scene.frames[:2]]
    assert all("status" in r and "timings_ms" in r for r in rows)


def test_describing_only_the_selected_keypoints_gives_the_same_fixes(scene, localizers):
    """The default (split detector: both passes describe only what they select) against
    the single graph describing every candidate, on every frame: same fixes, and the
    split one described at most the two passes' K."""
    split_config = load_config(DEFAULT_CONFIG_PATH)
    single_config = load_config(DEFAULT_CONFIG_PATH, overrides={"models": {"describe_selected": False}})
    assert split_config.models.splits_detector and not single_config.models.splits_detector
    split, single = localizers(split_config), localizers(single_config)
    noise = PriorNoise(offset_m=10.0, yaw_deg=5.0)
    fixes = 0
    for rec in scene.frames:
        a, b = (loc.localize(frame_from_record(rec, noise), debug=True) for loc in (split, single))
        assert (a.success, a.status, a.fix_pass, a.num_matches, a.num_inliers) == \
               (b.success, b.status, b.fix_pass, b.num_matches, b.num_inliers)
        if a.success:
            fixes += 1
            np.testing.assert_allclose(a.position_enu, b.position_enu, atol=0.01)
        assert a.debug.candidates.num_described <= 2 * split._full_budget()[0]  # a frame not tracked spends more
        assert "describe" in a.timings_ms
    assert fixes >= 6
