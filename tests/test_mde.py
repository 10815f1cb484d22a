"""DECO-MDE: the metrics, the training set, the shipped model and its training.

The shipped model is judged on the small test scene (seed 11), which no training
scene shares (training seeds start at 1000)."""

import hashlib
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scenes import SMALL_OBLIQUE

from deco_core import covis
from deco_core.attitude import gravity_from_attitude
from deco_core.config import DEFAULT_CONFIG_PATH, ConfigError, load_config
from deco_tools.evaluate import PriorNoise, frame_from_record, summarize_results
from deco_core.assembly import session_config
from deco_core.models.depth_factory import create_depth_source
from deco_tools.mde import evaluate, trainset
from deco_core.models.depth import SHIPPED_MODEL, resize_for_network
from deco_tools.model_export import PACKAGE_ROOT, export_python

PAPER = DEFAULT_CONFIG_PATH.parent / "paper.yaml"  # DECO as the paper runs it


# the shipped model (v2) measured AbsRel 0.215, delta 0.578, normals 43.7 deg, split 0.732
# (top 0.779, wall 0.612) on the test scene (`deco mde eval --scene <test-oblique>`; v1:
# 0.169, 0.697, 42.7, 0.715, 0.750, 0.627: v2 trades depth accuracy for the split DECO
# uses); a flat depth gets wall 0
ABS_REL_MAX, DELTA1_MIN, NORMAL_DEG_MAX = 0.26, 0.5, 50.0
SPLIT_MIN, WALL_MIN, TOP_MIN = 0.65, 0.5, 0.65


@pytest.fixture(scope="module")
def shipped_errors(scene, refmap):
    config = load_config(overrides={"depth": {"source": "onnx"}})
    source = create_depth_source(config.depth, refmap, session_config(config))
    return [evaluate.frame_errors(evaluate.predict(source, r, PriorNoise()), r.load_depth(), r.load_classes(), r)
            for r in scene.frames]


def _errors(scene, depth_of):
    return [evaluate.frame_errors(depth_of(r), r.load_depth(), r.load_classes(), r) for r in scene.frames]


def test_metrics_are_blind_to_scale_and_see_the_true_split(scene):
    m = evaluate.pool(_errors(scene, lambda r: 3.7 * r.load_depth()))
    assert m.abs_rel < 1e-6 and m.delta1 == 1.0 and m.normal_median_deg < 0.01 and m.coverage == 1.0
    # the true depth's prior splits top surfaces from walls almost perfectly
    assert m.top_recall > 0.85 and m.wall_recall > 0.85


def test_metrics_catch_a_depth_without_geometry(scene):
    """A fronto-parallel plane at the median depth: every normal is the optical axis,
    so the prior calls everything top surface on an oblique view."""
    flat = evaluate.pool(_errors(scene, lambda r: np.full_like(r.load_depth(), np.nanmedian(r.load_depth()))))
    assert flat.normal_median_deg > 20.0
    assert flat.wall_recall < 0.05
    assert flat.abs_rel > 0.1


def test_shipped_model_gives_decos_geometry_on_an_unseen_scene(scene, shipped_errors):
    """Thresholds sit below what the shipped model measures here (docs/models.md) and
    far above what a depth without geometry gets (the flat test above)."""
    m = evaluate.pool(shipped_errors)
    assert m.coverage > 0.95
    assert m.abs_rel < ABS_REL_MAX and m.delta1 > DELTA1_MIN
    assert m.normal_median_deg < NORMAL_DEG_MAX
    assert m.split_accuracy > SPLIT_MIN and m.wall_recall > WALL_MIN and m.top_recall > TOP_MIN


@pytest.mark.models
def test_deco_with_the_shipped_model_localizes_an_unseen_scene(scene, localizers):
    localizer = localizers(load_config(PAPER))
    noise = PriorNoise(offset_m=10.0, yaw_deg=5.0)
    results = [localizer.localize(frame_from_record(r, noise)) for r in scene.frames]
    summary = summarize_results(results, scene)
    assert summary.t3 >= 80.0, [r.reason for r in results if not r.success]
    assert all(r.gravity_source == "attitude" for r in results if r.reached_pnp)


def test_shard_holds_the_network_view_of_a_scene(scene):
    arrays = trainset.shard_from_scene(scene.info.root)
    h, w = trainset.NETWORK_SIZE
    n = len(scene.frames)
    assert arrays["images"].shape == (n, h, w, 3) and arrays["depth"].shape == (n, h, w)
    record = scene.frames[3]
    np.testing.assert_array_equal(arrays["images"][3], resize_for_network(record.load_image(), h, w))
    np.testing.assert_allclose(arrays["K"][3], record.intrinsics.scaled(w, h).K, rtol=1e-6)
    np.testing.assert_allclose(arrays["gravity"][3], gravity_from_attitude(record.attitude), atol=1e-6)
    normals = arrays["normals"][3].astype(np.float32)
    ok = np.isfinite(normals).all(axis=2)
    assert ok.mean() > 0.8
    np.testing.assert_allclose(np.linalg.norm(normals[ok], axis=1), 1.0, atol=2e-3)
    full, _ = covis.surface_normals(record.load_depth(), record.intrinsics)
    r, c = h // 2, w // 3   # the shard samples the pixel whose centre is nearest its own
    R, C = int((r + 0.5) * record.intrinsics.height / h), int((c + 0.5) * record.intrinsics.width / w)
    np.testing.assert_allclose(normals[r, c], full[R, C], atol=2e-3)


def test_training_specs_are_deterministic_and_never_held_out():
    specs = trainset.training_specs(40)
    assert specs == trainset.training_specs(40)
    assert len({s.seed for s in specs}) == 40
    held = {s.seed for s in trainset.HELD_OUT.values()} | {SMALL_OBLIQUE.seed}
    assert not held & {s.seed for s in specs}
    assert {s.preset for s in specs} == {"oblique", "nadir", "mixed"} and any(s.cross_domain for s in specs)
    # open ground in half of every preset's views: the suburbs are where a city-only model invents walls
    for preset in ("oblique", "nadir", "mixed"):
        districts = [s.options().layout for s in specs if s.preset == preset]
        assert districts.count("suburban") == districts.count("city")


def test_the_onnx_source_defaults_to_the_shipped_model():
    config = load_config(overrides={"depth": {"source": "onnx"}})
    assert config.depth.onnx_preset == "deco-mde"
    assert Path(config.depth.model_path) == SHIPPED_MODEL and SHIPPED_MODEL.is_file()
    assert SHIPPED_MODEL.stat().st_size <= 8 * 1024 * 1024
    card = json.loads(SHIPPED_MODEL.with_suffix(".json").read_text())
    assert card["parameters"] <= 3_000_000
    assert card["onnx_sha256"] == hashlib.sha256(SHIPPED_MODEL.read_bytes()).hexdigest()


def test_a_user_preset_needs_a_model_path():
    with pytest.raises(ConfigError, match="midas"):
        load_config(overrides={"depth": {"source": "onnx", "onnx_preset": "midas"}})
    with pytest.raises(ConfigError, match="onnx_preset"):
        load_config(overrides={"depth": {"onnx_preset": "zoe"}})
    assert load_config(overrides={"depth": {"source": "dsm_render", "onnx_preset": "midas"}}).depth.source == "dsm_render"


@pytest.fixture(scope="module")
def torch_python():
    """The export environment (torch): training never runs in the runtime venv."""
    return str(export_python())


@pytest.fixture(scope="module")
def shard_dir(scene, tmp_path_factory):
    folder = tmp_path_factory.mktemp("mde-shards")
    np.savez(folder / f"scene-{SMALL_OBLIQUE.seed}.npz", **trainset.shard_from_scene(scene.info.root))
    return folder


def _in_torch_env(python: str, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([python, *args], cwd=str(PACKAGE_ROOT), env={**os.environ, "PYTHONPATH": str(PACKAGE_ROOT)},
                          capture_output=True, text=True, timeout=timeout, check=True)


@pytest.mark.slow
def test_training_normals_are_decos_normals(torch_python, shard_dir, tmp_path):
    """The normal loss must compare like with like: its normals from the true depth
    agree with the shard's (covis.surface_normals), signs included."""
    code = ("import sys, numpy as np, torch; from deco_tools.mde.training.losses import normals_from_log_depth; "
            "a = np.load(sys.argv[1]); d = a['depth']; "
            "n, ok = normals_from_log_depth(torch.from_numpy(np.log(np.where(np.isfinite(d), d, 1.0)))[:, None], "
            "torch.from_numpy(a['K'])); np.savez(sys.argv[2], n=n.numpy(), ok=ok.numpy())")
    shard = shard_dir / f"scene-{SMALL_OBLIQUE.seed}.npz"
    _in_torch_env(torch_python, "-c", code, str(shard), str(tmp_path / "n.npz"))
    got = np.load(tmp_path / "n.npz")
    truth = np.load(shard)["normals"].astype(np.float32)
    ok = got["ok"][:, 0] & np.isfinite(truth).all(axis=3)
    cos = np.sum(got["n"].transpose(0, 2, 3, 1)[ok] * truth[ok], axis=1)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    assert ok.mean() > 0.8
    assert np.median(angle) < 6.0 and np.mean(angle > 90.0) < 0.01


@pytest.mark.slow
def test_the_covisibility_term_sees_decos_split(torch_python, shard_dir, tmp_path):
    """The co-visibility term is near 0 for the true depth and large for a depth that
    turns the scene into one plane facing the camera (every roof and road a wall)."""
    code = ("import sys, numpy as np, torch; "
            "from deco_tools.mde.training.losses import covisibility, normals_from_log_depth as normals; "
            "a = np.load(sys.argv[1]); d = a['depth']; hit = np.isfinite(d); "
            "true = torch.from_numpy(np.log(np.where(hit, d, 1.0)))[:, None]; "
            "n = torch.from_numpy(np.nan_to_num(a['normals'].astype(np.float32)).transpose(0, 3, 1, 2).copy()); "
            "ok = torch.from_numpy(np.isfinite(a['normals']).all(axis=3))[:, None]; "
            "K, g = torch.from_numpy(a['K']), torch.from_numpy(a['gravity']); "
            "print(float(covisibility(normals(true, K), n, ok, g)), "
            "float(covisibility(normals(torch.zeros_like(true), K), n, ok, g)))")
    out = _in_torch_env(torch_python, "-c", code, str(shard_dir / f"scene-{SMALL_OBLIQUE.seed}.npz"))
    on_truth, on_plane = map(float, out.stdout.split())
    assert on_truth < 0.05
    assert on_plane > 0.25   # 0.36 on the test scene; truth 0.03


@pytest.mark.slow
def test_training_is_deterministic_given_its_seed(torch_python, shard_dir, tmp_path):
    cards = []
    for run in ("a", "b"):
        out = tmp_path / run / "m.onnx"
        _in_torch_env(torch_python, "-m", "deco_tools.mde.training", "--data", str(shard_dir), "--out", str(out),
                      "--steps", "3", "--batch", "2", "--log-every", "1", "--seed", "5")
        cards.append(json.loads(out.with_suffix(".json").read_text()))
    assert cards[0]["history"] == cards[1]["history"]
    assert cards[0]["onnx_sha256"] == cards[1]["onnx_sha256"]
    assert cards[0]["parameters"] <= 3_000_000


@pytest.mark.slow
def test_an_interrupted_training_resumes_from_its_checkpoint_to_the_same_model(torch_python, shard_dir, tmp_path):
    """The checkpoint is written whole (temporary file, then renamed) and loaded as data
    only (weights_only): killed after its first checkpoint, a run resumes there and ends
    where an uninterrupted run ends."""
    import signal
    import time

    args = ["-m", "deco_tools.mde.training", "--data", str(shard_dir), "--steps", "4", "--batch", "2",
            "--log-every", "1", "--seed", "5", "--checkpoint-every", "2"]
    whole = tmp_path / "whole" / "m.onnx"
    _in_torch_env(torch_python, *args, "--out", str(whole))
    out = tmp_path / "resumed" / "m.onnx"
    env = {**os.environ, "PYTHONPATH": str(PACKAGE_ROOT)}
    proc = subprocess.Popen([torch_python, *args, "--out", str(out)], cwd=str(PACKAGE_ROOT), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    checkpoint = out.with_suffix(".ckpt")
    deadline = time.monotonic() + 600
    while not checkpoint.exists():
        assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read() if proc.stdout else ""
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not checkpoint.with_name(checkpoint.name + ".tmp").exists() or checkpoint.exists()
    resumed = _in_torch_env(torch_python, *args, "--out", str(out))
    assert "resuming run" in resumed.stdout and "at step 2" in resumed.stdout
    a, b = (json.loads(p.with_suffix(".json").read_text()) for p in (whole, out))
    assert a["history"] == b["history"] and a["onnx_sha256"] == b["onnx_sha256"]
    assert not checkpoint.exists()
