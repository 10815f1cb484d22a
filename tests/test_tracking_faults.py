"""The tracker's faults through the live node (`deco replay --fault`): a 3 s camera
blackout, a wrong prediction injected into the tracker and a 30 degree yaw jump each
end in a relocalization, and no tracked fix is farther than 3 m from the truth."""

import json
import subprocess
import sys

import pytest

from deco_tools.synth.options import SynthOptions

pytestmark = [pytest.mark.ros, pytest.mark.models, pytest.mark.slow]

# 8 s at 5 Hz along a lawnmower line: the blackout, then time to track again before each next fault.
FLIGHT = SynthOptions(preset="oblique", trajectory="lawnmower", frames=40, frame_rate_hz=5.0, seed=13, tile_m=400.0,
                      max_range_m=250.0, altitude_min_m=80.0, altitude_max_m=160.0)
BLACKOUT = "blank-image@1:count=15"  # 3 s of black frames at 5 Hz
WRONG_PREDICTION = "wrong-prediction@5:metres=20,yaw=10"
YAW_JUMP = "yaw-jump@7:degrees=30"


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    from deco_ros.ground.bag import BagOptions, build_bag
    from deco_tools.evaluate import PriorNoise
    from deco_tools.scene_cache import cached_scene

    path = tmp_path_factory.mktemp("tracking-faults") / "in"
    build_bag(cached_scene(FLIGHT, "test-tracking-faults"), path,
              BagOptions(noise=PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0, yaw_mode="constant")))
    return path


def test_a_blackout_a_wrong_prediction_and_a_yaw_jump_each_end_in_a_relocalization(bag, tmp_path):
    args = [sys.executable, "-m", "deco_tools.cli", "replay", "--bag", str(bag), "--out", str(tmp_path / "out"),
            "--lockstep", "--json"]
    for spec in (BLACKOUT, WRONG_PREDICTION, YAW_JUMP):
        args += ["--fault", spec]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout)
    faults = {f["fault"]: f for f in report["faults"]}
    tracking = report["tracking"]
    assert sum(tracking.values()) == report["frames"] == 40
    assert tracking["tracked"] >= 10, tracking  # the faults hit a running track
    assert report["tracked_wrong"] == 0 and report["tracked_max_error_m"] <= 3.0, report
    # the first black frame loses the track; the wrong prediction and the yaw jump the frame they reach
    assert faults[BLACKOUT]["frames_to_relocalization"] == 1, faults[BLACKOUT]
    assert faults[BLACKOUT]["fixes_during"] == 0
    for spec in (WRONG_PREDICTION, YAW_JUMP):
        assert faults[spec]["frames_to_relocalization"] in (1, 2), faults[spec]
    assert faults[WRONG_PREDICTION]["recovered"], faults[WRONG_PREDICTION]
