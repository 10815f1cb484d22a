"""The refined second pass and the depth gate inside the localizer, on the small
generated scene: the second pass renders the DSM at the first pass's pose, a failed
pass on either side falls back cleanly, and a fired gate gives the baseline ranking."""

from dataclasses import replace

import numpy as np
import pytest

from deco_core.config import LocalizerConfig, from_dict, to_dict
from deco_core.covis import select_deco
from deco_core.localizer import Status
from deco_core.models.depth import DepthPrediction
from deco_core.models.dsm_render import DsmRenderDepth
from deco_tools.evaluate import PriorNoise, frame_from_record, summarize_results

pytestmark = pytest.mark.models
NOISE = PriorNoise(offset_m=10.0, yaw_deg=5.0)


def configured(**sections) -> LocalizerConfig:
    data = to_dict(LocalizerConfig())
    for name, values in sections.items():
        data[name] = {**data[name], **values} if isinstance(values, dict) else values
    return from_dict(data)


class SpyRenderer:
    """A DSM renderer that records the poses it renders from (and can see nothing)."""

    def __init__(self, refmap, blind: bool = False):
        self.inner = DsmRenderDepth(refmap)
        self.blind = blind
        self.poses = []

    def render(self, R_wc, centre, intrinsics):
        self.poses.append((np.array(R_wc), np.array(centre)))
        depth = self.inner.render(R_wc, centre, intrinsics)
        return np.full_like(depth, np.nan) if self.blind else depth


# a full-size first pass: it is then exactly the baseline localizer's pass
REFINE = dict(mode="deco", refine={"enabled": True, "first_pass": "baseline", "first_top_k": 0,
                                   "first_reference_keypoints": 0, "first_matcher": ""})


def with_renderer(localizers, config, renderer):
    loc = localizers(config)
    loc._renderer = renderer
    return loc


def test_second_pass_renders_at_the_first_pass_pose(scene, refmap, localizers):
    spy = SpyRenderer(refmap)
    refined = with_renderer(localizers, configured(**REFINE), spy)
    baseline = localizers(configured(mode="baseline"))
    results = []
    for rec in scene.frames:
        frame = frame_from_record(rec, NOISE)
        first = baseline.localize(frame)
        n_before = len(spy.poses)
        res = refined.localize(frame)
        results.append(res)
        if not first.success:
            assert len(spy.poses) == n_before and res.fix_pass == "first"
            continue
        R_wc, centre = spy.poses[-1]
        # the same detections, selection and RANSAC seed: the first pass is the baseline
        np.testing.assert_allclose(centre, first.position_enu, atol=1e-9)
        np.testing.assert_allclose(R_wc, first.R_wc, atol=1e-9)
        assert {"refined.render", "refined.match", "refined.pnp"} <= set(res.timings_ms)
    refined_fixes = [r for r in results if r.success and r.fix_pass == "refined"]
    assert len(refined_fixes) >= len(scene.frames) // 2
    assert all(np.isfinite(r.mean_covis_selected) for r in refined_fixes)
    assert summarize_results(results, scene).t3 >= 80.0


def test_a_second_pass_that_fails_keeps_the_first_fix(scene, refmap, localizers):
    refined = with_renderer(localizers, configured(**REFINE), SpyRenderer(refmap, blind=True))
    baseline = localizers(configured(mode="baseline"))
    frame = frame_from_record(scene.frames[0], NOISE)
    first, res = baseline.localize(frame), refined.localize(frame)
    assert first.success and res.success and res.fix_pass == "first"
    assert "not kept" in res.refine_detail and "no surface" in res.refine_detail
    np.testing.assert_allclose(res.position_enu, first.position_enu)
    assert res.num_inliers == first.num_inliers


def test_a_failed_first_pass_is_reported_without_a_second(scene, refmap, localizers):
    spy = SpyRenderer(refmap)
    refined = with_renderer(localizers, configured(**REFINE, gates={"min_inlier_ratio": 1.0}), spy)
    res = refined.localize(frame_from_record(scene.frames[0], NOISE))
    assert not res.success and res.status == Status.REJECTED_INLIER_RATIO and res.fix_pass == "first"
    assert spy.poses == [] and res.reached_pnp and res.num_inliers > 0


def test_the_cheap_first_pass_seeds_the_refined_one_and_is_redone_when_it_fails(scene, refmap, localizers):
    frame = frame_from_record(scene.frames[0], NOISE)
    cheap = dict(mode="deco", refine={"enabled": True, "first_pass": "baseline", "first_top_k": 192,
                                      "first_reference_keypoints": 512, "first_matcher": ""})
    config = configured(**cheap)
    res = localizers(config).localize(frame)
    assert res.success and res.fix_pass == "refined" and "full.match" not in res.timings_ms
    assert res.num_selected == config.covis.top_k and res.refine_detail == ""   # the second pass at full K
    # a first pass with next to nothing to match fails, is redone at full size and refined
    starved = dict(mode="deco", refine={**cheap["refine"], "first_top_k": 12, "first_reference_keypoints": 16})
    res = localizers(configured(**starved)).localize(frame)
    assert "redone at full size" in res.refine_detail and "full.match" in res.timings_ms
    assert res.success and res.fix_pass == "refined"


def test_trusted_first_inliers_are_all_in_the_second_selection(scene, refmap, localizers, monkeypatch):
    import deco_core.localizer as localizer_module
    seen = []

    def spy(keypoints_xy, scores, prior, params, covisible=None, covisible_min=0.0):
        seen.append((covisible, covisible_min))
        return select_deco(keypoints_xy, scores, prior, params, covisible, covisible_min)

    monkeypatch.setattr(localizer_module, "select_deco", spy)
    frame = frame_from_record(scene.frames[0], NOISE)
    trusting = localizers(configured(mode="deco", refine={"trust_first_inliers": True, "trust_min_covis": 0.0}))
    res = trusting.localize(frame, debug=True)
    assert res.success and res.fix_pass == "refined" and len(seen) == 1
    verified, floor = seen[0]
    assert len(verified) >= trusting.config.gates.min_inliers and floor == 0.0
    # each was ranked as if the render had called it level ground, and made the cut
    assert set(verified.tolist()) <= set(res.debug.selection.indices.tolist())
    assert np.all(res.debug.selection.covis[verified] == 1.0)
    seen.clear()
    res = localizers(configured(mode="deco", refine={"trust_first_inliers": True, "trust_min_covis": 0.9})) \
        .localize(frame)
    assert res.success and seen[0][1] == 0.9
    seen.clear()
    res = localizers(configured(mode="deco", refine={"trust_first_inliers": False})).localize(frame)
    assert res.success and len(seen) == 1 and seen[0][0] is None


class NoiseDepth:
    """A learned depth source gone wrong: a random surface everywhere."""

    name = "noise"

    def estimate(self, query):
        rng = np.random.default_rng(0)
        h, w = query.image.shape[:2]
        values = rng.uniform(50.0, 150.0, (h, w)).astype(np.float32)
        return DepthPrediction(values, "depth", np.ones((h, w), bool))


def test_a_fired_gate_ranks_like_the_baseline(scene, refmap, localizers):
    gate = {"enabled": True, "min_flat_fraction": 0.0, "max_invented_walls": 0.0, "margin_px": 0}
    config = configured(mode="deco", depth={"source": "onnx"}, depth_check=gate, refine={"enabled": False})
    gated = localizers(config)
    gated._depth_source = NoiseDepth()
    baseline = localizers(configured(mode="baseline"))
    frame = frame_from_record(scene.frames[1], NOISE)
    res, ref = gated.localize(frame), baseline.localize(frame)
    assert res.depth_check is not None and res.depth_check.fired and res.depth_check.invented_walls > 0.5
    assert res.success == ref.success and res.num_inliers == ref.num_inliers
    assert np.isnan(res.mean_covis_selected)
    # the same source ungated would have ranked by its noise
    ungated = localizers(from_dict({**to_dict(config), "depth_check": {**gate, "enabled": False}}))
    ungated._depth_source = NoiseDepth()
    free = ungated.localize(frame)
    assert free.depth_check is None and np.isfinite(free.mean_covis_selected)


class SpyDepth:
    """The DSM render depth source, recording where each frame was rendered from."""

    name = "dsm_render"

    def __init__(self, inner):
        self.inner, self.positions = inner, []

    def estimate(self, query):
        self.positions.append(np.array(query.position))
        return self.inner.estimate(query)


def test_tracking_renders_from_the_last_fix_and_drops_a_track_the_prior_contradicts(scene, refmap, localizers):
    loc = localizers(configured(mode="deco", depth={"source": "dsm_render"}, tracking={"enabled": True, "guided": False},
                                refine={"enabled": False}))
    spy = SpyDepth(DsmRenderDepth(refmap))
    loc._depth_source = spy
    hover = scene.frames[2]
    frames = [frame_from_record(hover, NOISE) for _ in range(3)]
    frames = [replace(f, stamp_ns=f.stamp_ns + k * 1_000_000_000) for k, f in enumerate(frames)]
    results = [loc.localize(f) for f in frames]
    assert all(r.success for r in results), [r.reason for r in results]
    # one fix gives no velocity (its sigma grows by tracking.max_speed_mps: looser than the
    # prior's); two fixes carry the pose
    assert [r.render_from for r in results] == ["prior", "prior", "track"]
    truth = hover.position_enu
    for prior in spy.positions[:2]:
        assert np.hypot(*(prior[:2] - truth[:2])) == pytest.approx(10.0, abs=1e-6)
    assert np.hypot(*(spy.positions[2][:2] - truth[:2])) < 1.0
    # a frame elsewhere: its prior is far beyond both sigmas of the carried pose
    far = next(r for r in scene.frames if np.hypot(*(r.position_enu[:2] - truth[:2])) > 80.0)
    jump = frame_from_record(far, NOISE)
    jump = replace(jump, stamp_ns=frames[-1].stamp_ns + 1_000_000_000)
    assert loc.localize(jump).render_from == "prior"


@pytest.mark.parametrize("mode", ["baseline", "deco"])
def test_the_default_configuration_localizes_the_test_scene(scene, localizers, mode):
    """The default, and DECO's default (the refined pass), each on its own."""
    loc = localizers(LocalizerConfig().with_mode(mode))
    results = [loc.localize(frame_from_record(r, NOISE)) for r in scene.frames]
    summary = summarize_results(results, scene)
    assert summary.t3 >= 80.0, [r.reason for r in results if not r.success]
    if mode == "deco":
        assert sum(r.fix_pass == "refined" for r in results if r.success) >= summary.localized - 1


def test_two_passes_that_disagree_are_settled_by_their_inliers(localizers):
    from types import SimpleNamespace

    loc = localizers(configured(**REFINE))

    def solved(x, inliers):
        pnp = SimpleNamespace(camera_centre=np.array([x, 0.0, 100.0]), num_inliers=inliers,
                              covariance=np.diag([0.01] * 6))
        return SimpleNamespace(pnp=pnp)

    first = solved(0.0, 60)
    near, far_weak, far_strong = solved(2.5, 10), solved(8.0, 40), solved(8.0, 90)
    assert loc._arbitrate(first, near) == (near, "")
    assert loc._arbitrate(first, far_strong) == (far_strong, "")
    kept, detail = loc._arbitrate(first, far_weak)
    assert kept is first and "8.0 m from the first" in detail and "40 < 60" in detail
