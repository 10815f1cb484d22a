"""`deco map build` on Dask (deco_tools.distributed): the database is the same bytes
whatever the number of workers, equals the in-process build, and a worker killed in
the middle of the build loses nothing (its tasks are redone, none is counted twice).
OpenCV SIFT keeps the tests weight-free; a 2-worker LocalCluster, a few tiles."""

import hashlib
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from deco_core.config import load_config
from deco_tools.distributed import ClusterSpec
from deco_tools.mapbuild import BuildRequest, build_database

SIFT = load_config(overrides={"models": {"pipeline": "sift+mnn"}})
LEVEL, YAW_BINS = 3, (0, 1)


def _origin(scene):
    i = scene.info
    return (i.origin_easting, i.origin_northing, i.origin_height)


def _request(scene, out, cluster):
    return BuildRequest(scene.ortho_path, scene.dsm_path, out, SIFT, _origin(scene), levels=(LEVEL,),
                        yaw_bins=YAW_BINS, progress=False, cluster=cluster, tiles_per_task=1)


def _hashes(path):
    """sha256 of every file of a database folder, by relative path."""
    return {str(f.relative_to(path)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(path.rglob("*")) if f.is_file()}


@pytest.fixture(scope="module")
def one_worker(scene, tmp_path_factory):
    """The serial distributed build: one worker, one task at a time."""
    out = tmp_path_factory.mktemp("w1") / "db"
    report = build_database(_request(scene, out, ClusterSpec(workers=1)))
    return out, report


def test_one_and_two_workers_write_the_same_bytes_as_the_build_here(scene, one_worker, tmp_path):
    path, report = one_worker
    assert report.workers == 1 and report.tasks == report.tiles_detected + 1 == report.tiles + 1
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "map", "build", "--scene", str(scene.info.root),
                          "--out", str(tmp_path / "w2"), "--pipeline", "sift+mnn", "--levels", str(LEVEL),
                          "--yaw-bins", *map(str, YAW_BINS), "--workers", "2", "--tiles-per-task", "1", "--json"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["workers"] == 2 and summary["tasks"] == report.tasks and summary["features"] == report.features
    assert "map features" in run.stderr  # the progress bar, counted from the futures
    hashes = _hashes(path)
    # the manifest, and a sheet.json and 5 arrays a sheet (the default int8 descriptors come with their scales)
    assert len(hashes) == 1 + 6 * len(YAW_BINS)
    assert _hashes(tmp_path / "w2") == hashes
    # the same arrays as detected in this process (the manifest differs there only by
    # the parity check's largest confidence change: numpy's BLAS runs multi-threaded here)
    here = tmp_path / "here"
    build_database(_request(scene, here, None))
    assert {k: v for k, v in _hashes(here).items() if k != "manifest.json"} == \
        {k: v for k, v in hashes.items() if k != "manifest.json"}
    manifests = [json.loads((p / "manifest.json").read_text()) for p in (here, path)]
    for m in manifests:
        m["descriptors"]["parity"].pop("max_score_change")
    assert manifests[0] == manifests[1]


def _kill_on_second_task():
    """Run on one worker: its second tile task kills its own process (SIGKILL) midway."""
    from deco_tools import mapbuild

    detect = mapbuild._detect_on_worker
    calls = []

    def dying(*task):
        calls.append(task)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        return detect(*task)

    mapbuild._detect_on_worker = dying


def test_a_killed_worker_loses_nothing_and_duplicates_nothing(scene, one_worker, tmp_path):
    import cloudpickle
    from distributed import Client, LocalCluster

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        pids = client.run(os.getpid)
        victim = sorted(pids)[0]
        client.run(_kill_on_second_task, workers=[victim])
        report = build_database(_request(scene, tmp_path / "db", ClusterSpec(scheduler=cluster.scheduler_address)))
        client.wait_for_workers(2)
        after = set(client.run(os.getpid).values())
    assert pids[victim] not in after and len(after) == 2  # it died, and its nanny started it again
    assert report.tiles_detected == report.tiles == one_worker[1].tiles
    assert report.tasks >= one_worker[1].tasks  # its second task ran again elsewhere (and its first, if lost)
    assert _hashes(tmp_path / "db") == _hashes(one_worker[0])
    tiles = np.load(tmp_path / "db" / "sheets" / "y000-l3" / "tiles.npy")
    assert (tiles[..., 1] > 0).all()


def test_a_partial_build_made_here_resumes_on_a_cluster(scene, one_worker, tmp_path, monkeypatch):
    from deco_tools import mapbuild

    write_sheet = mapbuild._write_sheet

    def stop_after_the_first_sheet(cache, key, *rest):
        if key != (YAW_BINS[0], LEVEL):
            raise KeyboardInterrupt
        write_sheet(cache, key, *rest)

    monkeypatch.setattr(mapbuild, "_write_sheet", stop_after_the_first_sheet)
    with pytest.raises(KeyboardInterrupt):
        build_database(_request(scene, tmp_path / "db", None))
    monkeypatch.setattr(mapbuild, "_write_sheet", write_sheet)
    report = build_database(_request(scene, tmp_path / "db", ClusterSpec(workers=1)))
    assert report.sheets_resumed == 1 and report.tiles_detected < one_worker[1].tiles_detected
    assert {k: v for k, v in _hashes(tmp_path / "db").items() if k != "manifest.json"} == \
        {k: v for k, v in _hashes(one_worker[0]).items() if k != "manifest.json"}


@pytest.mark.parametrize("args, message", [
    (["--workers", "0"], "expected an integer >= 1, got '0'"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], "--workers sizes a local cluster"),
])
def test_cluster_options_bad_input_is_one_line_and_exit_code_2(scene, tmp_path, args, message):
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "map", "build", "--scene", str(scene.info.root),
                          "--out", str(tmp_path / "db"), "--pipeline", "sift+mnn"] + args,
                         capture_output=True, text=True)
    assert run.returncode == 2 and message in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 or "usage:" in run.stderr
    assert not (tmp_path / "db").exists()
