"""Frame-to-map tracking through the localizer on a small 5 Hz flight (the exported
models, reference tiles detected as first needed): frames after the first two are
tracked from the predicted pose, and every way a prediction goes wrong (a wrong
prediction injected, a heading that jumps, a gap in the frames) ends in a
relocalization, never in a wrong fix accepted as tracked."""

import dataclasses
import threading

import numpy as np
import pytest

from deco_core.assembly import SharedSessions, build_localizer
from deco_core.attitude import Attitude
from deco_core.config import LocalizerConfig, from_dict, full_budget_config
from deco_tools.dataset import load_scene
from deco_tools.evaluate import PriorNoise, frame_from_record, horizontal_error, scene_reference_map
from deco_tools.scene_cache import cached_scene
from scenes import SMALL_SEQUENCE, SMALL_SEQUENCE_NAME

pytestmark = pytest.mark.models
NOISE = PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0, yaw_mode="constant")
MAX_TRACKED_ERROR_M = 3.0


@pytest.fixture(scope="module")
def flight():
    scene = load_scene(cached_scene(SMALL_SEQUENCE, SMALL_SEQUENCE_NAME))
    refmap = scene_reference_map(scene, LocalizerConfig())
    return scene, refmap, SharedSessions(refmap)


def _fly(flight, config=LocalizerConfig(), frames=None, change=None):
    """The frames in order through one localizer; ``change(i, localizer, frame)`` may
    alter the frame (or the localizer) before frame i. Pairs (result, record)."""
    scene, refmap, shared = flight
    loc = build_localizer(config, refmap, shared)
    out = []
    for i, record in enumerate(scene.frames[:frames]):
        frame = frame_from_record(record, NOISE)
        if change is not None:
            frame = change(i, loc, frame)
        out.append((loc.localize(frame), record))
    return out


def _assert_no_wrong_tracked_fix(results):
    for r, rec in results:
        if r.tracking == "tracked":
            assert r.success and horizontal_error(r, rec) <= MAX_TRACKED_ERROR_M, (rec.id, horizontal_error(r, rec))


@pytest.fixture(scope="module")
def tracked_flight(flight):
    return _fly(flight)


def test_frames_after_the_first_two_are_tracked_and_accurate(tracked_flight):
    states = [r.tracking for r, _ in tracked_flight]
    # the first has no track; the second has one fix only (no velocity yet)
    assert states[:2] == ["full", "relocalized"], [r.track_lost for r, _ in tracked_flight[:2]]
    assert "one fix: no velocity yet" in tracked_flight[1][0].track_lost
    assert states[2:].count("tracked") >= len(states[2:]) - 1, [(r.tracking, r.track_lost) for r, _ in tracked_flight]
    for r, rec in tracked_flight:
        assert r.success and horizontal_error(r, rec) < 1.5, (rec.id, r.reason, horizontal_error(r, rec))
    _assert_no_wrong_tracked_fix(tracked_flight)
    tracked = [r for r, _ in tracked_flight if r.tracking == "tracked"]
    assert all(r.fix_pass == "track" and r.track_lost == "" for r in tracked)
    assert all({"track.detect", "track.match", "track.pnp"} <= set(r.timings_ms) for r in tracked)
    assert all(not any(k.startswith("refined.") for k in r.timings_ms) for r in tracked)
    assert all(r.to_json()["tracking"] == "tracked" for r in tracked)


def test_without_guided_tracking_every_frame_runs_the_full_pipeline(flight):
    lightglue = {"guided_below_period_s": 0.0}  # a tracker's first frame is refined guided
    results = _fly(flight, from_dict({"tracking": {"guided": False}, "refine": lightglue}), frames=4)
    assert [r.tracking for r, _ in results] == ["full"] * 4
    # the full pipeline's fixes do not depend on tracking having run before (at the
    # budget of the frames not tracked, tracking.full_top_k, set to the configuration's)
    same_budget = _fly(flight, from_dict({"tracking": {"full_top_k": 0, "full_reference_keypoints": 0},
                                          "refine": lightglue}), frames=2)
    for (r, _), (t, _) in zip(results[:2], same_budget):
        np.testing.assert_allclose(r.position_enu, t.position_enu)


@pytest.mark.parametrize("offset, yaw", [((20.0, 0.0, 0.0), 0.0), ((0.0, 0.0, 0.0), 30.0), ((6.0, -6.0, 0.0), 10.0)])
def test_a_wrong_prediction_is_lost_and_relocalized(flight, offset, yaw):
    inject_at = 4

    def displace(i, loc, frame):
        if i == inject_at:
            loc.track.displace(np.array(offset), yaw)
        return frame

    results = _fly(flight, change=displace, frames=8)
    r, rec = results[inject_at]
    assert r.tracking == "relocalized" and r.track_lost, (r.tracking, r.track_lost)
    assert r.success and horizontal_error(r, rec) < 1.5
    _assert_no_wrong_tracked_fix(results)
    assert results[-1][0].tracking == "tracked"


def test_a_heading_that_jumps_30_degrees_never_gives_a_wrong_tracked_fix(flight):
    """The attitude the localizer receives turns by 30 degrees from frame 4 on (an EKF
    yaw reset): the prediction is 30 degrees off, so the track is lost."""
    def jump(i, loc, frame):
        if i < 4:
            return frame
        a = frame.attitude
        return dataclasses.replace(frame, attitude=Attitude(a.yaw + 30.0, a.pitch, a.roll))

    results = _fly(flight, change=jump, frames=7)
    assert results[4][0].tracking == "relocalized"
    _assert_no_wrong_tracked_fix(results)


def test_a_gap_longer_than_the_track_keeps_is_relocalized(flight):
    """3 s without frames (a camera blackout): the next frame's prediction is too old."""
    def gap(i, loc, frame):
        return dataclasses.replace(frame, stamp_ns=frame.stamp_ns + (3_200_000_000 if i >= 4 else 0))

    results = _fly(flight, change=gap, frames=6)
    r = results[4][0]
    assert r.tracking == "relocalized" and "s old (tracking.max_age_s 3.0)" in r.track_lost
    assert r.success
    _assert_no_wrong_tracked_fix(results)


def test_a_prior_that_contradicts_the_prediction_decides(flight):
    """The estimator's prior 200 m from the prediction (beyond 3 sigmas of both): the
    frame is not tracked but localized from its prior."""
    def far(i, loc, frame):
        if i != 4:
            return frame
        return dataclasses.replace(frame, prior_position=frame.prior_position + np.array([200.0, 0.0, 0.0]))

    results = _fly(flight, change=far, frames=5)
    r = results[4][0]
    assert r.tracking == "relocalized" and "m from the frame's prior" in r.track_lost, r.track_lost



@pytest.mark.parametrize("offset, yaw, relocalized_from", [((6.0, -6.0, 0.0), 10.0, "prediction"),
                                                           ((0.0, 0.0, 200.0), 0.0, "prior")])
def test_a_lost_track_relocalizes_from_the_prediction_first_and_from_the_prior_when_that_fails(
        flight, offset, yaw, relocalized_from):
    """tracking.relocalize_sigma_m: the full pipeline runs from the prediction (a patch
    of 8 m sigma around it) before the frame's prior; from a prediction 200 m too high
    the fix fails the height gate, and the prior decides."""
    config = from_dict({"tracking": {"relocalize_sigma_m": 8.0}})
    inject_at = 4

    def displace(i, loc, frame):
        if i == inject_at:
            loc.track.displace(np.array(offset), yaw)
        return frame

    results = _fly(flight, config, change=displace, frames=8)
    r, rec = results[inject_at]
    assert r.tracking == "relocalized" and r.relocalized_from.startswith(relocalized_from), r.relocalized_from
    assert r.success and horizontal_error(r, rec) < 1.5, (r.reason, horizontal_error(r, rec))
    assert r.to_json()["relocalized_from"] == r.relocalized_from
    _assert_no_wrong_tracked_fix(results)
    assert results[-1][0].tracking == "tracked"
    untouched = _fly(flight, config, frames=3)
    assert all(r.relocalized_from == "" for r, _ in untouched if r.tracking != "relocalized")


def test_a_tracking_detector_of_its_own_tracks_with_its_own_reference_features(flight, tracked_flight):
    """tracking.detector xfeat: tracked frames are detected by XFeat and matched against
    XFeat reference tiles; the full pipeline (the first frames) keeps the pipeline's."""
    config = from_dict({"tracking": {"detector": "xfeat", "top_k": 512}})
    scene, refmap, shared = flight
    loc = build_localizer(config, refmap, shared)
    assert loc.track_detector is not loc.detector and loc.track_reference is not loc.reference
    assert loc.track_detector.name == "xfeat" and loc.detector.name == "aliked-n16"
    results = _fly(flight, config, frames=10)
    for (r, rec), (aliked, _) in zip(results[:2], tracked_flight[:2]):
        np.testing.assert_allclose(r.position_enu, aliked.position_enu)
    states = [r.tracking for r, _ in results]
    assert states[2:].count("tracked") >= 6, [(r.tracking, r.track_lost) for r, _ in results]
    _assert_no_wrong_tracked_fix(results)
    assert all(r.success and horizontal_error(r, rec) < 1.5 for r, rec in results)


def test_a_caller_that_dropped_a_frame_tracks_the_next_five_with_fewer_keypoints(flight):
    """tracking.behind_top_k: a frame noted but never localized (the node's latest-frame
    queue replaced it) makes the frames tracked within the next five match
    tracking.behind_top_k keypoints instead of tracking.top_k, so a slow computer catches
    up; a caller that drops nothing (the bench) always gets tracking.top_k."""
    t = LocalizerConfig().tracking
    assert t.top_k > t.behind_top_k > 0

    def drop_before_frame_4(i, loc, frame):
        if i == 4:
            loc.note_frame_stamp(int(frame.stamp_ns) - 100_000_000)
        return frame

    results = _fly(flight, frames=11, change=drop_before_frame_4)
    kept = {i: r.num_selected for i, (r, _) in enumerate(results) if r.tracking == "tracked" and r.fix_pass == "track"}
    assert {2, 3, 9, 10} <= set(kept) and len(set(kept) & set(range(4, 9))) >= 4, kept
    assert all(kept[i] == (t.behind_top_k if 4 <= i <= 8 else t.top_k) for i in kept), kept
    _assert_no_wrong_tracked_fix(results)
    never = _fly(flight, from_dict({"tracking": {"behind_top_k": 0}}), frames=6, change=drop_before_frame_4)
    assert [r.num_selected for r, _ in never[4:] if r.fix_pass == "track"] == [t.top_k] * 2


def test_a_tracked_fix_is_matched_again_from_itself_and_keeps_the_solve_with_more_inliers(flight):
    """tracking.rematch_radius_px: the tracked frame's keypoints matched again within a
    few pixels of where its own fix projects the reference keypoints find the matches
    the prediction's wider radius lost to the ratio test and fewer wrong ones; PnP on
    them replaces the fix when it has more inliers. Frames 0-1 are not tracked, so frame 2's prediction is the same
    with and without it."""
    once = _fly(flight, from_dict({"tracking": {"rematch_radius_px": 0.0}}), frames=5)
    again = _fly(flight, from_dict({"tracking": {"rematch_radius_px": 6.0}}), frames=5)
    assert [r.tracking for r, _ in again[2:]] == ["tracked"] * 3
    first_once, first_again = once[2][0], again[2][0]
    assert first_again.num_inliers > first_once.num_inliers, (first_once.num_inliers, first_again.num_inliers)
    assert first_again.inlier_ratio > first_once.inlier_ratio
    for r, rec in again:
        assert r.success and horizontal_error(r, rec) < 1.5, (rec.id, horizontal_error(r, rec))
    # both matches and solves are timed
    assert first_again.timings_ms["track.match"] > 0 and first_again.timings_ms["track.pnp"] > 0
    # the track is held on the prediction's matches: a frame whose first solve is short of
    # tracking.min_inliers is lost though its second one would have enough (not tried with
    # more keypoints, which would hold it on their own first match)
    short = from_dict({"tracking": {"rematch_radius_px": 6.0, "min_inliers": first_once.num_inliers + 1,
                                    "escalate_top_k": 0}})
    lost = _fly(flight, short, frames=3)[2][0]
    assert lost.tracking == "relocalized" and "tracking.min_inliers" in lost.track_lost, lost.track_lost
    # a rematched pose farther from the first fix than tracking.rematch_max_shift_sigmas of
    # that fix's position covariance is not kept: the first solve stands (0.28 sigma apart
    # in the reported covariance, whose sigmas are covariance.scale 2.2 times the solve's)
    shift = first_again.position_enu - first_once.position_enu
    assert float(np.sqrt(shift @ np.linalg.solve(first_once.covariance[:3, :3], shift))) > 0.2
    for limit, kept in ((0.1, first_once), (1000.0, first_again)):
        held = _fly(flight, from_dict({"tracking": {"rematch_radius_px": 6.0, "rematch_max_shift_sigmas": limit}}),
                    frames=3)[2][0]
        assert held.num_inliers == kept.num_inliers, (limit, held.num_inliers, kept.num_inliers)
        np.testing.assert_allclose(held.position_enu, kept.position_enu, atol=1e-9)


@pytest.mark.parametrize("full_size", [False, True])
def test_a_track_short_of_support_is_tried_with_more_keypoints_before_relocalizing(flight, full_size):
    """tracking.top_k 16 leaves the 320-px attempt short of inliers: the frame is tracked
    again with tracking.escalate_top_k keypoints of the same detection, or of a detection
    at models.query_edge (escalate_full_size), the one a relocalization would have run;
    with escalate_top_k 0 it relocalizes."""
    results = _fly(flight, from_dict({"tracking": {"top_k": 16, "escalate_full_size": full_size}}), frames=6)
    escalated = [r for r, _ in results[2:] if r.fix_pass == "escalate"]
    assert len(escalated) >= 3, [(r.tracking, r.fix_pass, r.track_lost) for r, _ in results]
    for r in escalated:
        assert r.tracking == "tracked" and r.track_lost == ""
        assert {"track.detect", "escalate.match", "escalate.pnp"} <= set(r.timings_ms)
        assert ("escalate.detect" in r.timings_ms) == full_size
        assert "detect" not in r.timings_ms and r.num_selected > 16
    _assert_no_wrong_tracked_fix(results)
    plain = _fly(flight, from_dict({"tracking": {"top_k": 16, "escalate_top_k": 0}}), frames=4)
    assert [r.tracking for r, _ in plain[2:]] == ["relocalized"] * 2, [r.track_lost for r, _ in plain]
    assert all("escalate" not in r.track_lost for r, _ in plain)


def test_the_frames_not_tracked_spend_the_full_budget_where_the_camera_period_allows(flight):
    """tracking.full_top_k / full_reference_keypoints at a 1 Hz camera, the configuration's
    own at 5 Hz (a relocalization at K 768 outlasts several 0.2 s periods); never less than
    the configuration's, never more keypoints than it detects."""
    scene, refmap, shared = flight

    def budget(config, stamps_s):
        loc = build_localizer(config, refmap, shared)
        for t in stamps_s:
            loc.note_frame_stamp(int(t * 1e9))
        return loc._full_budget()

    one_hz, five_hz = (10.0, 11.0, 12.0), (10.0, 10.2, 11.0, 12.0)  # 5 Hz with frames dropped
    assert budget(LocalizerConfig(), ()) == (512, 1024)  # the first frame: no period yet
    assert budget(LocalizerConfig(), one_hz) == (768, 1536)
    assert budget(LocalizerConfig(), five_hz) == (512, 1024)
    assert budget(from_dict({"tracking": {"guided": False}}), one_hz) == (512, 1024)
    larger = from_dict({"covis": {"top_k": 1024, "candidate_multiplier": 4}, "reference": {"max_keypoints": 2048}})
    assert budget(larger, one_hz) == (1024, 2048)
    few = from_dict({"covis": {"top_k": 64, "candidate_multiplier": 4}})
    assert budget(few, one_hz)[0] == 256


def test_a_frame_that_waited_for_the_localizer_runs_at_the_pipelines_budget(flight):
    """tracking.catch_up_wait_periods: at a 1 Hz camera a frame that waited for the
    localizer longer than 0.2 periods (the frame before overran the period) runs the full
    pipeline in one pass at the configuration's own K instead of tracking.full_top_k, says
    so (caught_up) and carries its wait (stage "wait", not in total)."""
    scene, refmap, shared = flight
    first = frame_from_record(scene.frames[0], NOISE)

    calls = {}

    def run(waited_s, config=LocalizerConfig()):
        loc = build_localizer(config, refmap, shared)
        for back_s in (2, 1):
            loc.note_frame_stamp(int(first.stamp_ns) - back_s * 1_000_000_000)
        calls[waited_s] = []
        loc.matcher = _Spy(loc.matcher, calls[waited_s])
        loc._full_matcher = _Spy(loc.full_matcher, calls[waited_s], "full ")
        return loc.localize(dataclasses.replace(first, waited_s=waited_s))

    prompt, short_wait, late = run(0.0), run(0.15), run(0.5)
    assert all(r.success and r.tracking == "full" for r in (prompt, short_wait, late))
    assert (prompt.num_selected, short_wait.num_selected, late.num_selected) == (768, 768, 512)
    assert (prompt.caught_up, short_wait.caught_up, late.caught_up) == (False, False, True)
    assert late.to_json()["caught_up"] is True
    # the prompt frame's cheap first pass is mutual nearest neighbours, then the full
    # budget's LightGlue; the late frame's one pass is the pipeline's LightGlue at K 512
    assert calls[0.0] == [("full match", 768)] and calls[0.5][0] == ("match", 512), calls
    assert not any(k.startswith("full.") for k in late.timings_ms), late.timings_ms
    assert "wait" not in prompt.timings_ms and late.timings_ms["wait"] == pytest.approx(500.0)
    never = run(0.5, from_dict({"tracking": {"catch_up_wait_periods": 0}}))
    assert never.num_selected == 768 and not never.caught_up


class _Spy:
    """A detector or matcher that records what it is given."""

    def __init__(self, inner, calls, tag=""):
        self._inner, self._calls, self._tag = inner, calls, tag
        self.name = inner.name

    def detect_candidates(self, image):
        self._calls.append(("detect", image.shape[:2]))
        return self._inner.detect_candidates(image)

    def match(self, features0, features1):
        self._calls.append((self._tag + "match", len(features0)))
        return self._inner.match(features0, features1)


def test_warm_up_runs_each_detection_size_and_the_matcher_and_leaves_no_track(flight):
    """Before the first live frame the node runs the models at the sizes frames are
    detected at (models.query_edge, tracking.query_edge), and that changes no frame's
    result: the first frame after a warm-up is the one without."""
    from deco_core.localizer import WARM_UP_RUNS

    scene, refmap, shared = flight
    cold = build_localizer(LocalizerConfig(), refmap, shared)
    first = frame_from_record(scene.frames[0], NOISE)
    expected = cold.localize(first)
    loc = build_localizer(LocalizerConfig(), refmap, shared)
    calls = []
    loc.detector = loc.track_detector = _Spy(loc.detector, calls)
    loc.matcher = _Spy(loc.matcher, calls)
    loc._full_matcher = _Spy(loc.full_matcher, calls, "full ")
    loc.warm_up(640, 480)
    assert calls == ([("detect", (384, 512)), ("match", 512)] * WARM_UP_RUNS + [("detect", (288, 384))] * WARM_UP_RUNS
                     + [("full match", 768)] * WARM_UP_RUNS)
    assert loc._renderer is not None
    assert loc.track.predict(int(first.stamp_ns), first.attitude) is None
    got = loc.localize(first)
    assert got.success and got.tracking == expected.tracking == "full"
    np.testing.assert_allclose(got.position_enu, expected.position_enu, atol=1e-6)
    baseline = build_localizer(LocalizerConfig().with_mode("baseline"), refmap, shared)
    baseline.warm_up(640, 480)
    assert baseline._renderer is None  # the plain pipeline renders nothing


@pytest.mark.parametrize("stamps_s, guided_below, lightglue_runs", [
    ((), 0.5, []),                          # the first frame: no period known yet
    ((9.6, 9.8), 0.5, []),                  # a 5 Hz camera
    ((8.0, 9.0), 0.5, ["full match"]),      # a 1 Hz camera: the full budget's matcher
    ((9.6, 9.8), 0.0, ["match"]),           # guided second passes turned off: the pipeline's
])
def test_a_fast_camera_s_second_pass_is_guided_from_the_first_pass_pose(flight, stamps_s, guided_below,
                                                                         lightglue_runs):
    """refine.guided_below_period_s: below that camera period a frame that runs the full
    pipeline refines with the tracker's guided matcher at the first pass's pose (a
    relocalization within a few 0.2 s periods), at or above it with LightGlue; the
    refined fix is as accurate either way."""
    scene, refmap, shared = flight
    loc = build_localizer(from_dict({"refine": {"guided_below_period_s": guided_below}}), refmap, shared)
    calls = []
    loc.matcher = _Spy(loc.matcher, calls)
    loc._full_matcher = _Spy(loc.full_matcher, calls, "full ")
    record = scene.frames[0]
    frame = frame_from_record(record, NOISE)
    for t in stamps_s:
        loc.note_frame_stamp(int(frame.stamp_ns - (10.0 - t) * 1e9))
    result = loc.localize(frame)
    assert result.success and result.tracking == "full"
    assert result.fix_pass == "refined", result.refine_detail
    assert [c[0] for c in calls if c[0].endswith("match")] == lightglue_runs
    assert ("refined.match" in result.timings_ms) and horizontal_error(result, record) < 1.0


@pytest.mark.parametrize("guided_after_full, lightglue_runs", [(True, 1), (False, 2)])
def test_a_frame_whose_cheap_first_pass_failed_runs_lightglue_once(flight, guided_after_full, lightglue_runs):
    """refine.guided_after_full_pass: where the cheap first pass fails (here 8 keypoints,
    fewer than the gates' inliers) the full pipeline's LightGlue pass gives the first pose
    and the second pass is guided from it, at a 1 Hz camera too; off, LightGlue runs twice."""
    scene, refmap, shared = flight
    loc = build_localizer(from_dict({"refine": {"first_top_k": 8, "guided_after_full_pass": guided_after_full}}),
                          refmap, shared)
    calls = []
    loc.matcher = _Spy(loc.matcher, calls)
    loc._full_matcher = _Spy(loc.full_matcher, calls, "full ")
    record = scene.frames[0]
    frame = frame_from_record(record, NOISE)
    for t in (8.0, 9.0):
        loc.note_frame_stamp(int(frame.stamp_ns - (10.0 - t) * 1e9))
    result = loc.localize(frame)
    assert result.success and "cheap first pass failed" in result.refine_detail
    assert "full.match" in result.timings_ms and "refined.match" in result.timings_ms
    assert [c[0] for c in calls if c[0].endswith("match")] == ["full match"] * lightglue_runs
    assert horizontal_error(result, record) < 1.0


def test_the_guided_second_pass_keeps_the_tracker_s_matching_options_live_without_tracking():
    """With tracking off a fast camera's second pass still matches by tracking.ratio,
    search_* and the tracking gates, so `deco config show` and the node do not call them
    inert; with refine.guided_below_period_s 0 and guided_after_full_pass off they are."""
    from deco_core.config import GUIDED_PASS_KEYS, inert_options

    off = inert_options(from_dict({"tracking": {"enabled": False}}))
    assert not set(GUIDED_PASS_KEYS) & set(off) and "tracking.top_k" in off
    after_full = inert_options(from_dict({"tracking": {"enabled": False}, "refine": {"guided_below_period_s": 0.0}}))
    assert not set(GUIDED_PASS_KEYS) & set(after_full)
    never = inert_options(from_dict({"tracking": {"enabled": False},
                                     "refine": {"guided_below_period_s": 0.0, "guided_after_full_pass": False}}))
    assert set(GUIDED_PASS_KEYS) <= set(never)
    unguided = inert_options(from_dict({"tracking": {"guided": False}}))
    assert not set(GUIDED_PASS_KEYS) & set(unguided) and "tracking.query_edge" in unguided


def test_the_patch_and_render_at_the_prediction_are_made_once_beside_the_detection(flight):
    """tracking.prepare_beside_detection: the reference patch and the DSM render at the
    predicted pose are made on another thread while the frame is detected, once for all
    of a frame's attempts (an escalation reuses them), and the fixes are the ones of one
    thread doing all."""
    renders = []  # (frame, thread) of each DSM render

    def spy_render(i, loc, frame):
        if i == 0:
            inner = loc._rendered_covis

            def rendered(*args, **kwargs):
                renders.append((current[0], threading.current_thread().name))
                return inner(*args, **kwargs)

            loc._rendered_covis = rendered
        current[0] = i
        return frame

    current = [0]
    few = {"top_k": 16}  # short of inliers: every tracked frame escalates
    beside = _fly(flight, from_dict({"tracking": few}), frames=6, change=spy_render)
    renders_beside, renders[:] = list(renders), []
    alone = _fly(flight, from_dict({"tracking": {**few, "prepare_beside_detection": False}}), frames=6,
                 change=spy_render)
    escalated = [i for i, (r, _) in enumerate(beside) if r.fix_pass == "escalate"]
    assert len(escalated) >= 3, [(r.tracking, r.fix_pass, r.track_lost) for r, _ in beside]
    for i in escalated:
        r = beside[i][0]
        assert {"track.reference", "track.render", "escalate.match"} <= set(r.timings_ms)
        assert not {"escalate.reference", "escalate.render"} & set(r.timings_ms)
        assert renders_beside.count((i, "deco-prepare_0")) == 1 and (i, "MainThread") not in renders_beside
        assert renders.count((i, "MainThread")) == 1
    assert not any(name == "deco-prepare_0" for _, name in renders)
    for (a, _), (b, _) in zip(beside, alone):
        assert (a.tracking, a.fix_pass, a.success) == (b.tracking, b.fix_pass, b.success)
        if a.success:
            np.testing.assert_array_equal(a.position_enu, b.position_enu)


def test_the_full_budget_s_matcher_keeps_more_lightglue_layers_never_fewer():
    """tracking.full_matcher_layers: the frames that spend the full budget match with a
    LightGlue export of their own (5 layers by default against the pipeline's 3); a
    configuration with more layers keeps its own; 0 is all nine."""
    layers = lambda cfg: full_budget_config(cfg).models.matcher_layers
    assert (LocalizerConfig().models.matcher_layers, layers(LocalizerConfig())) == (3, 5)
    assert layers(from_dict({"models": {"matcher_layers": 7}})) == 7
    assert layers(from_dict({"models": {"matcher_layers": 0}})) == 0
    assert layers(from_dict({"tracking": {"full_matcher_layers": 0}})) == 0
    same = from_dict({"tracking": {"full_matcher_layers": 3}})
    assert full_budget_config(same) is same
    mnn = from_dict({"models": {"pipeline": "aliked+mnn"}})  # no layers: no second matcher to load and warm up
    assert full_budget_config(mnn) is mnn
    untracked = from_dict({"tracking": {"enabled": False}})  # `deco models export --for-config` exports no 5 layers
    assert full_budget_config(untracked) is untracked


@pytest.mark.parametrize("overrides, inert", [
    ({}, False),
    ({"models": {"pipeline": "aliked+mnn"}}, True),  # no LightGlue to truncate
    ({"models": {"matcher_layers": 0}}, True),  # all nine already
    ({"tracking": {"full_matcher_layers": 3}}, True),  # the pipeline's own 3
    ({"tracking": {"enabled": False}}, True),
])
def test_the_full_budget_s_matcher_layers_are_inert_where_they_change_no_matcher(overrides, inert):
    """`deco config show` and the node call tracking.full_matcher_layers inert exactly
    where full_budget_config leaves the pipeline's LightGlue (or there is none)."""
    from deco_core.config import inert_options

    assert ("tracking.full_matcher_layers" in inert_options(from_dict(overrides))) is inert


def test_the_second_pass_guided_after_the_full_pass_needs_a_cheap_first_pass():
    """refine.guided_after_full_pass acts only where a cheap first pass can fail and be
    redone at full size; without one it is inert and keeps no tracking option live."""
    from deco_core.config import GUIDED_PASS_KEYS, inert_options

    no_cheap = {"first_matcher": "", "first_top_k": 0, "first_reference_keypoints": 0}
    inert = inert_options(from_dict({"refine": no_cheap}))
    assert "refine.guided_after_full_pass" in inert
    assert "refine.guided_after_full_pass" not in inert_options(LocalizerConfig())
    off = inert_options(from_dict({"tracking": {"enabled": False},
                                   "refine": {**no_cheap, "guided_below_period_s": 0.0}}))
    assert set(GUIDED_PASS_KEYS) <= set(off)


def test_a_run_s_provenance_lists_the_full_budget_s_matcher_export(tmp_path, monkeypatch):
    """A replay's record names every ONNX file the node loads: with guided tracking the
    full-budget frames' LightGlue export beside the pipeline's (missing ones with why)."""
    from deco_tools.provenance import model_files

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # an empty cache: each listed as missing
    listed = lambda cfg: [(e["role"], "--layers 5" in e["missing"]) for e in model_files(cfg) if "matcher" in e["role"]]
    assert listed(LocalizerConfig()) == [("matcher", False), ("full-budget matcher", True)]
    assert listed(from_dict({"tracking": {"enabled": False}})) == [("matcher", False)]
