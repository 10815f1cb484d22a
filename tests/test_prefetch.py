"""Prefetching reference tiles between frames (deco_core.prefetch) and the worker's idle
loop that runs it; SIFT + MNN on the small scene, so no exported model is needed."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from deco_core.assembly import SharedSessions, build_localizer
from deco_core.config import from_dict
from deco_core.localizer import Localizer, LocalizationResult, Status
from deco_core.models.detectors import SiftDetector
from deco_core.prefetch import Prefetcher, PrefetchParams
from deco_ros.worker import Worker
from deco_tools.evaluate import frame_from_record

# native size and the paper's K: SIFT + MNN needs them on the small scene
SIFT = {"mode": "baseline", "models": {"pipeline": "sift+mnn", "query_edge": 0}, "covis": {"top_k": 1024},
        "reference": {"max_keypoints": 2048}}


def _fresh_localizer(refmap) -> Localizer:
    """Its own tile cache: the counts below start from zero."""
    return build_localizer(from_dict(SIFT), refmap)


def _fix(frame, position) -> LocalizationResult:
    return LocalizationResult(True, Status.OK, "", stamp_ns=frame.stamp_ns, position_enu=np.asarray(position, float))


def test_prediction_carries_the_last_fix_forward_at_the_last_velocity(scene, refmap):
    pre = Prefetcher(_fresh_localizer(refmap))
    f0, f1 = (frame_from_record(r) for r in scene.frames[:2])
    assert pre.predicted_position() is None
    pre.observe(f0, _fix(f0, [0.0, 0.0, 100.0]))
    np.testing.assert_allclose(pre.predicted_position(), [0.0, 0.0, 100.0])
    dt = (f1.stamp_ns - f0.stamp_ns) / 1e9
    pre.observe(f1, _fix(f1, [12.0 * dt, 0.0, 101.0]))
    # one frame interval ahead at 12 m/s east; height is not extrapolated
    np.testing.assert_allclose(pre.predicted_position(), [24.0 * dt, 0.0, 101.0], atol=1e-9)


def test_an_implausible_velocity_is_not_extrapolated(scene, refmap):
    pre = Prefetcher(_fresh_localizer(refmap), PrefetchParams(max_speed_mps=40.0))
    f0, f1 = (frame_from_record(r) for r in scene.frames[:2])
    pre.observe(f0, _fix(f0, [0.0, 0.0, 100.0]))
    pre.observe(f1, _fix(f1, [500.0, 0.0, 100.0]))
    np.testing.assert_allclose(pre.predicted_position(), [500.0, 0.0, 100.0])


def test_prefetched_tiles_are_not_detected_again_by_the_next_frame(scene, refmap):
    loc = _fresh_localizer(refmap)
    pre = Prefetcher(loc)
    f0, f1 = (frame_from_record(r) for r in scene.frames[:2])
    loc.localize(f0)
    # two fixes where the frames were taken (frame 1 not localized: its tiles are not cached)
    pre.observe(f0, _fix(f0, scene.frames[0].position_enu))
    pre.observe(f1, _fix(f1, scene.frames[1].position_enu))
    steps = 0
    while pre.step():
        steps += 1
        assert steps < 100
    assert steps == pre.tiles_detected > 0
    assert not pre.step()  # nothing left for this prediction
    detected = loc.reference.tiles_detected
    # a frame at the predicted place, seen as frame 1 was, needs no new tile
    nxt = dataclasses.replace(f1, prior_position=pre.predicted_position())
    loc.localize(nxt)
    assert loc.reference.tiles_detected == detected


def test_worker_runs_idle_work_only_while_no_frame_waits():
    handled, idle_calls = [], []
    gate = threading.Event()

    def idle() -> bool:
        idle_calls.append(time.monotonic())
        gate.set()
        return len(idle_calls) < 3

    worker = Worker(handled.append, idle=idle)
    worker.start()
    worker.slot.put("a")
    assert gate.wait(5.0)
    time.sleep(0.1)
    assert handled == ["a"] and len(idle_calls) == 3  # stopped when idle said there was nothing left
    worker.slot.put("b")
    time.sleep(0.1)
    worker.stop(5.0)
    assert handled == ["a", "b"] and len(idle_calls) == 4  # idle still has nothing: one call


def test_idle_work_that_raises_does_not_stop_the_worker():
    handled = []

    def idle() -> bool:
        raise RuntimeError("boom")

    worker = Worker(handled.append, idle=idle)
    worker.start()
    worker.slot.put(1)
    time.sleep(0.1)
    worker.slot.put(2)
    time.sleep(0.1)
    worker.stop(5.0)
    assert handled == [1, 2]


@pytest.mark.parametrize("edge", [320, 960])
def test_query_edge_detects_at_that_size_and_maps_keypoints_back(scene, refmap, edge):
    cfg = from_dict({**SIFT, "models": {**SIFT["models"], "query_edge": edge}})
    seen = []

    class Recorder:
        def __init__(self, detector):
            self.detector, self.name = detector, detector.name

        def detect_candidates(self, image):
            seen.append(image.shape)
            return self.detector.detect_candidates(image)

    loc = build_localizer(cfg, refmap, SharedSessions(refmap, query_detector=Recorder))
    image = frame_from_record(scene.frames[0]).image
    h, w = image.shape[:2]
    features = loc._detect_query(image)
    assert seen[-1][:2] == (round(h * edge / w), edge)
    assert features.image_size == (w, h)
    native = SiftDetector(cfg.covis.num_candidates).detect(image).keypoints_xy
    # the resized detections land on the structures found at native size
    d = np.sqrt(((features.keypoints_xy[:200, None] - native[None]) ** 2).sum(-1)).min(1)
    assert np.median(d) < 1.5 * max(1.0, w / edge)
