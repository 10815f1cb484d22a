"""`deco report` on real replays through the live node: the page opens in headless
Chromium without console messages and is not blank, the exported trajectories parse
back into the published fixes, the CSV has every frame's status, the run record holds
the effective configuration and the models, and a replay whose frames all fail lists
their reasons (through `deco replay --report`)."""

import csv
import html
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader, Writer

from browser import chromium_console
from deco_core.config import load_config, to_dict
from deco_core.localizer import Status
from deco_core.models.registry import file_sha256
from deco_ros import convert
from deco_ros.ground.bag import BagOptions, BagTopics, build_bag
from deco_ros.ground.bag_eval import read_outputs
from deco_ros.ground.commands.report import build_report
from deco_ros.ground.flight_record import read_flight
from deco_ros.ground.replay import ReplayOptions, replay
from deco_tools.evaluate import PriorNoise
from deco_tools.report import FIGURES
from deco_tools.trajectory_io import read_kitti, read_tum

pytestmark = [pytest.mark.ros, pytest.mark.models]

NOISE = PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0)
FRAMES = 4


@pytest.fixture(scope="module")
def replayed(scene, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    bag = tmp / "in"
    build_bag(scene.info.root, bag, BagOptions(noise=NOISE, frames=FRAMES))
    run = replay(bag, tmp / "out", ReplayOptions(lockstep=True))
    files, flight = build_report(run.out, tmp / "report", tum=True, kitti=True)
    outputs, _ = read_outputs(bag, run.out)
    return files, flight, outputs, bag, run.out


@pytest.mark.browser
def test_the_report_of_a_replay_opens_in_chromium_without_console_messages(replayed, tmp_path):
    files, flight, *_ = replayed
    assert len(flight.frames) == FRAMES and flight.reference_kind == "ground truth"
    assert all(files.figures[name].stat().st_size > 10_000 for name in FIGURES)
    console, image = chromium_console(files.html, tmp_path)
    assert console == [], console
    assert image.std() > 20.0, "blank screenshot"
    page = files.html.read_text()
    assert "no orthophoto" not in page, "the map background is missing"


def test_the_tum_and_kitti_files_are_the_published_fixes_and_the_truth(replayed):
    files, flight, outputs, *_ = replayed
    folder = files.html.parent
    published = sorted((s, f.pose.pose.position) for s, f in outputs.items() if f.pose is not None)
    assert len(published) >= FRAMES - 1
    fixes = read_tum(folder / "fixes.tum")
    assert fixes.stamps_ns.tolist() == [s for s, _ in published]
    np.testing.assert_allclose(fixes.positions, [[p.x, p.y, p.z] for _, p in published], atol=1e-3)
    truth = sorted((s, f.truth.pose.position) for s, f in outputs.items() if f.truth is not None)
    reference = read_tum(folder / "reference.tum")
    assert reference.stamps_ns.tolist() == [s for s, _ in truth]
    np.testing.assert_allclose(reference.positions, [[p.x, p.y, p.z] for _, p in truth], atol=1e-3)
    kitti = read_kitti(folder / "fixes.kitti")
    np.testing.assert_allclose(kitti[:, :, 3], fixes.positions, atol=1e-3)


def test_the_csv_has_a_row_per_frame_with_the_published_status(replayed):
    files, _, outputs, *_ = replayed
    with open(files.csv) as handle:
        rows = list(csv.DictReader(handle))
    statuses = {s: Status(int(f.status.status)).name for s, f in outputs.items() if f.status is not None}
    assert len(rows) == FRAMES == len(statuses)
    for row, (stamp, status) in zip(rows, sorted(statuses.items())):
        sec, frac = row["stamp_s"].split(".")
        assert int(sec) * 10**9 + int(frac) == stamp
        assert row["status"] == status


def test_the_run_record_holds_the_effective_configuration_and_the_models(replayed):
    _, flight, *_ = replayed
    assert flight.config == to_dict(load_config())  # the bag sets no localizer option
    prov = flight.provenance
    assert prov["commit"] and "cores" in prov["machine"] and len(prov["load_average"]) == 3
    roles = {m["role"]: m for m in prov["models"]}
    assert {"detector", "matcher"} <= set(roles)
    for m in roles.values():
        assert file_sha256(m["file"]) == m["sha256"]


def _without_topic(bag, out, topic: str):
    """A copy of ``bag`` without ``topic`` (what a flight recorded without ground truth looks like)."""
    with Reader(bag) as reader, Writer(out, version=9) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest)
                 for c in reader.connections if c.topic != topic}
        for conn, log_ns, raw in reader.messages():
            if conn.id in conns:
                writer.write(conns[conn.id], log_ns, raw)
    return out


def test_a_flight_without_ground_truth_is_judged_against_the_estimator_prior(replayed, tmp_path):
    _, _, outputs, bag, out = replayed
    no_truth = _without_topic(bag, tmp_path / "no-truth", BagTopics().truth_pose)
    flight = read_flight(out, no_truth)
    assert flight.reference_kind == "estimator prior"
    priors = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == BagTopics().prior]
        for conn, _, raw in reader.messages(connections=conns):
            msg = deserialize_message(bytes(raw), Odometry)
            priors.append((convert.stamp_to_ns(msg.header.stamp), msg.pose.pose.position))
    for frame in flight.frames:
        stamp, p = max((item for item in priors if item[0] <= frame.stamp_ns), key=lambda item: item[0])
        np.testing.assert_allclose(frame.reference.position, [p.x, p.y, p.z])
    # the prior is displaced by 10 m: the report's errors are against it, not the truth
    errors = [f.error_m for f in flight.fixes]
    assert all(5.0 < e < 15.0 for e in errors), errors


def test_report_command_prints_json_and_refuses_a_missing_bag_in_one_line(replayed, tmp_path):
    _, _, _, _, out = replayed
    proc = subprocess.run([sys.executable, "-m", "deco_tools.cli", "report", "--replay", str(out), "--out",
                           str(tmp_path / "r"), "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["summary"]["frames"] == FRAMES and data["files"]["html"].endswith("report.html")
    missing = tmp_path / "nope"
    proc = subprocess.run([sys.executable, "-m", "deco_tools.cli", "report", "--replay", str(missing), "--out",
                           str(tmp_path / "r2")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and str(missing) in proc.stderr
    assert not (tmp_path / "r2").exists()


def test_replay_report_of_a_flight_whose_frames_fail_lists_their_reasons(scene, tmp_path):
    bag = tmp_path / "in"
    build_bag(scene.info.root, bag, BagOptions(noise=NOISE, frames=2))
    params = tmp_path / "strict.yaml"
    params.write_text(yaml.safe_dump({"deco_node": {"ros__parameters": {"gates": {"min_inliers": 100000}}}}))
    proc = subprocess.run([sys.executable, "-m", "deco_tools.cli", "replay", "--bag", str(bag), "--out",
                           str(tmp_path / "out"), "--params", str(params), "--lockstep", "--report",
                           str(tmp_path / "report"), "--json"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    page = (tmp_path / "report" / "report.html").read_text()
    assert summary["report"] == str(tmp_path / "report" / "report.html") and summary["fixes"] == 0
    outputs, _ = read_outputs(bag, tmp_path / "out")
    statuses = sorted((convert.stamp_to_ns(f.status.header.stamp), Status(int(f.status.status)).name,
                       f.status.reason) for f in outputs.values() if f.status is not None)
    assert len(statuses) == 2 and all(name != "OK" and reason for _, name, reason in statuses)
    for _, name, reason in statuses:
        assert name in page and html.escape(reason) in page
    assert "min_inliers: 100000" in page, "the effective configuration is not the one the node ran"
    with open(tmp_path / "report" / "frames.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["status"], r["reason"]) for r in rows] == [(name, reason) for _, name, reason in statuses]
