"""`deco bench --sequence`: the frames of a 5 Hz flight in order, each row tracking
frame to frame from its own last fixes, with its tracked / relocalized / full counts
and the tracked frames' stage times apart; without it, no frame is tracked."""

import json
import subprocess
import sys

import pytest

from deco_core.config import DEFAULT_CONFIG_PATH, load_config
from deco_tools.bench import BenchRun, format_table, run_scene
from deco_tools.evaluate import PriorNoise
from deco_tools.scene_cache import cached_scene
from scenes import SMALL_SEQUENCE, SMALL_SEQUENCE_NAME

pytestmark = [pytest.mark.models, pytest.mark.slow]
NOISE = PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0, yaw_mode="constant")   # an IMU heading bias
FRAMES = 8


@pytest.fixture(scope="module")
def flight():
    return cached_scene(SMALL_SEQUENCE, SMALL_SEQUENCE_NAME)


def _run(flight, sequence: bool) -> list[dict]:
    return run_scene(flight, BenchRun(load_config(DEFAULT_CONFIG_PATH), noise=NOISE, frames=FRAMES, sequence=sequence))


def test_a_sequence_row_counts_its_frames_tracked_relocalized_and_full(flight):
    out = subprocess.run([sys.executable, "-m", "deco_tools.cli", "bench", "--scene", str(flight), "--sequence",
                          "--frames", str(FRAMES), "--prior-offset-m", "10", "--prior-yaw-deg", "5",
                          "--prior-yaw-mode", "constant", "--json"], capture_output=True, text=True, check=True)
    rows = json.loads(out.stdout)["runs"]
    assert [(r["mode"], r["frames"]) for r in rows] == [("baseline", FRAMES), ("deco", FRAMES)]
    for r in rows:
        assert r["tracked"] + r["relocalized"] + r["full"] == FRAMES
        assert r["full"] >= 1, "the first frame has no track to try"
        assert r["tracked"] > 0, r["track_lost"]
        assert len(r["track_lost"]) == r["relocalized"] and all(r["track_lost"])
        ms = r["stage_ms"]
        assert "track.total" in ms and "track.detect" in ms and "total" in ms, ms
    table = format_table(rows)
    assert f"tracked {rows[1]['tracked']}, relocalized {rows[1]['relocalized']}, full {rows[1]['full']}" in table


def test_without_sequence_no_frame_is_tracked(flight):
    """The default configuration tracks; the bench turns it off so that each frame is
    localized from its own prior draw."""
    assert load_config(DEFAULT_CONFIG_PATH).tracking.guided
    for r in _run(flight, sequence=False):
        assert "tracked" not in r and "track_lost" not in r
        assert not [k for k in r["stage_ms"] if k.startswith("track.")], r["stage_ms"]


def test_sequence_is_refused_with_a_sweep():
    proc = subprocess.run([sys.executable, "-m", "deco_tools.cli", "bench", "--sweep", "x.yaml", "--sequence"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "--sequence" in proc.stderr and "Traceback" not in proc.stderr
