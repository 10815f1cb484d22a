"""`deco bench` fanned out over Dask (deco_tools.bench.run_scenes): several scenes'
frames split over a 2-worker LocalCluster give the serial run's rows, number for
number, but for their times. OpenCV SIFT and the oracle / DSM-render depth keep it
weight-free."""

import json
import shutil
import subprocess
import sys

import pytest

from deco_core.config import load_config
from deco_tools.bench import BenchRun, pooled_rows, run_scene, run_scenes
from deco_tools.distributed import ClusterSpec
from deco_tools.evaluate import PriorNoise

# as tests/test_mapdb.py: native size and the paper's K, which SIFT + MNN needs here
SIFT = load_config(overrides={"models": {"pipeline": "sift+mnn", "query_edge": 0}, "covis": {"top_k": 1024},
                              "reference": {"max_keypoints": 2048}})
NOISE = PriorNoise(offset_m=10.0, yaw_deg=5.0)
TIMES = ("stage_ms",)
FRAMES = 4


def _without_times(rows):
    return [{k: v for k, v in r.items() if k not in TIMES} for r in rows]


@pytest.fixture(scope="module")
def two_scenes(scene, tmp_path_factory):
    """The small scene and a copy of it elsewhere: two scenes, pooled."""
    copy = tmp_path_factory.mktemp("scenes") / "copy"
    shutil.copytree(scene.info.root, copy)
    return [str(scene.info.root), str(copy)]


@pytest.mark.parametrize("sequence", [False, pytest.param(True, marks=pytest.mark.slow)],
                         ids=["frames", "sequence"])
def test_fanned_out_rows_are_the_serial_rows(two_scenes, sequence):
    run = BenchRun(SIFT, ("oracle",), NOISE, frames=FRAMES, sequence=sequence)
    serial = [row for s in two_scenes for row in run_scene(s, run)]
    # tasks of 3 frames: 2 tasks a scene, the last one short (a sequence: one task a scene)
    fanned = run_scenes(two_scenes, run, ClusterSpec(workers=2), frames_per_task=3)
    assert [(r["scene"], r["mode"], r["depth"]) for r in fanned] == [(r["scene"], r["mode"], r["depth"]) for r in serial]
    assert all(r["frames"] == FRAMES for r in fanned) and sum(r["localized"] for r in serial) > 0
    assert _without_times(fanned) == _without_times(serial)
    assert _without_times(pooled_rows(fanned)) == _without_times(pooled_rows(serial))
    assert all(r["stage_ms"] for r in fanned)


def test_cli_fans_out_with_workers_and_refuses_them_with_a_sweep(two_scenes, tmp_path):
    config = tmp_path / "sift.yaml"
    config.write_text("models:\n  pipeline: sift+mnn\n  query_edge: 0\ncovis:\n  top_k: 1024\n"
                      "reference:\n  max_keypoints: 2048\n")
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "bench", "--scene", two_scenes[0], "--scene",
                          two_scenes[1], "--config", str(config), "--depth", "oracle", "--frames", "2",
                          "--prior-offset-m", "10", "--prior-yaw-deg", "5", "--workers", "2", "--json"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    rows = json.loads(run.stdout)["runs"]
    assert [(r["mode"], r["frames"]) for r in rows] == [("baseline", 2), ("deco", 2)] * 2 + [("baseline", 4),
                                                                                          ("deco", 4)]
    serial = run_scenes(two_scenes, BenchRun(SIFT, ("oracle",), NOISE, frames=2))
    assert _without_times(rows[:4]) == _without_times(serial)
    assert "bench" in run.stderr  # the progress bar
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "bench", "--sweep", "x.yaml", "--workers", "2"],
                         capture_output=True, text=True)
    assert run.returncode == 2 and "a sweep runs here" in run.stderr and len(run.stderr.strip().splitlines()) == 1
