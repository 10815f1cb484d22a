"""Runtime pieces that need no exported model: sessions, registry, MNN, SIFT, types."""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from deco_core.config import ModelsConfig
from deco_core.models import registry
from deco_tools import model_export as exporting
from deco_core.models.detectors import SiftDetector
from deco_core.models.features import Features, Matches
from deco_core.models.matchers import MutualNearestNeighbourMatcher
from deco_core.models.session import SessionConfig, create_session


def _identity_model(path) -> str:
    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])], "identity",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 19)])
    onnx.save(model, str(path))
    return str(path)


def _features(desc: np.ndarray) -> Features:
    n = len(desc)
    return Features(np.zeros((n, 2), np.float32), np.ones(n, np.float32), desc.astype(np.float32), (10, 10))


def test_cuda_provider_falls_back_to_cpu_with_a_warning(tmp_path, caplog):
    path = _identity_model(tmp_path / "id.onnx")
    with caplog.at_level(logging.WARNING, logger="deco_core.models.session"):
        session = create_session(path, SessionConfig(providers=("cuda", "tensorrt", "cpu"), intra_op_threads=1))
    assert session.get_providers() == ["CPUExecutionProvider"]
    assert "CUDAExecutionProvider" in caplog.text and "falling back" in caplog.text
    assert session.run(None, {"x": np.array([3.0], np.float32)})[0][0] == 3.0


def test_session_config_rejects_unknown_provider_and_negative_threads():
    with pytest.raises(ValueError, match="'gpu'"):
        SessionConfig(providers=("gpu",))
    with pytest.raises(ValueError, match="intra=-1"):
        SessionConfig(intra_op_threads=-1)


def test_missing_model_tells_the_user_to_export(tmp_path):
    reg = registry.ModelRegistry(tmp_path)
    with pytest.raises(registry.ModelNotFoundError, match="deco models export aliked-n16 --num-keypoints 2048"):
        reg.resolve("aliked-n16", num_keypoints=2048)
    with pytest.raises(KeyError, match="'superpoint'"):
        reg.resolve("superpoint")


def test_cache_key_changes_with_options_only_for_detectors():
    assert exporting.file_name("aliked-n16", 4096) != exporting.file_name("aliked-n16", 2048)
    assert exporting.file_name("lightglue-aliked", 4096) == exporting.file_name("lightglue-aliked", 2048)
    assert exporting.file_name("disk").startswith("disk-k4096-")


def test_runtime_finds_a_model_by_name_and_options_at_its_recorded_size(tmp_path):
    reg = registry.ModelRegistry(tmp_path)
    for fname, k in (("aliked-n16-k4096-00000000000000aa.onnx", 4096), ("aliked-n16-k2048-00000000000000bb.onnx", 2048)):
        (tmp_path / fname).write_bytes(b"xy")
        exporting.record(reg, {"file": fname, "name": "aliked-n16", "options": {"num_keypoints": k}, "size_bytes": 2})
    assert reg.find("aliked-n16", 2048).path.name == "aliked-n16-k2048-00000000000000bb.onnx"
    assert reg.find("aliked-n16", 4096).path.name == "aliked-n16-k4096-00000000000000aa.onnx"
    assert reg.find("aliked-n16", 1024) is None and reg.find("disk") is None
    (tmp_path / "aliked-n16-k2048-00000000000000bb.onnx").write_bytes(b"x")  # truncated: not that file any more
    assert reg.find("aliked-n16", 2048) is None


def test_a_model_changed_in_place_at_the_same_size_is_refused_naming_it(tmp_path):
    reg = registry.ModelRegistry(tmp_path)
    path = tmp_path / "aliked-n16-k4096-00000000000000aa.onnx"
    path.write_bytes(b"a" * 8192)
    exporting.record(reg, {"file": path.name, "name": "aliked-n16", "options": {"num_keypoints": 4096},
                           "size_bytes": 8192, "sha256_onnx": registry.file_sha256(path)})
    assert reg.resolve("aliked-n16").path == path
    data = bytearray(path.read_bytes())
    data[100:4196] = b"b" * 4096                                  # 4 KiB flipped, same size
    path.write_bytes(bytes(data))
    with pytest.raises(registry.ModelNotFoundError, match=f"{path.name} has sha256 .*deco models export --force"):
        reg.resolve("aliked-n16")


@pytest.mark.parametrize("text, needle", [('{"models": {', "is not valid JSON"), ("[]", "does not hold")])
def test_a_broken_manifest_is_named_in_one_line(tmp_path, text, needle):
    (tmp_path / "manifest.json").write_text(text)
    with pytest.raises(registry.ModelNotFoundError, match=f"manifest.json {needle}"):
        registry.ModelRegistry(tmp_path).resolve("aliked-n16")


def test_the_shipped_depth_model_is_checked_against_its_card(tmp_path, monkeypatch):
    from deco_core.models import depth

    depth.check_shipped_model()
    damaged = tmp_path / "deco-mde.onnx"
    data = bytearray(depth.SHIPPED_MODEL.read_bytes())
    data[-10:] = b"0123456789"
    damaged.write_bytes(bytes(data))
    monkeypatch.setattr(depth, "SHIPPED_MODEL", damaged)
    with pytest.raises(ValueError, match="deco-mde.onnx has sha256 .* the shipped model is damaged"):
        depth.check_shipped_model()


def test_default_cache_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert registry.default_cache_dir() == tmp_path / "deco" / "models"


def test_mnn_returns_only_mutual_matches():
    rng = np.random.default_rng(1)
    d1 = rng.standard_normal((50, 16)).astype(np.float32)
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    # rows 0..29 are noisy copies of d1[perm]; rows 30..39 all sit next to d1[0] (many-to-one)
    perm = rng.permutation(50)[:30]
    d0 = np.concatenate([d1[perm] + 0.01 * rng.standard_normal((30, 16)), d1[[0] * 10] + 0.05], axis=0)
    matches = MutualNearestNeighbourMatcher().match(_features(d0), _features(d1))
    dist = ((d0[:, None] - d1[None]) ** 2).sum(-1)
    for i, j in matches.indices:
        assert dist[i].argmin() == j and dist[:, j].argmin() == i
    assert len(set(matches.indices[:, 1].tolist())) == len(matches)  # one-to-one
    # exactly the mutual pairs of the brute force, nothing left out
    mutual = {(i, int(dist[i].argmin())) for i in range(len(d0)) if dist[:, dist[i].argmin()].argmin() == i}
    assert {tuple(m) for m in matches.indices.tolist()} == mutual
    assert np.all((matches.scores >= 0) & (matches.scores <= 1))


def test_mnn_max_distance_and_empty_inputs():
    d = np.eye(4, dtype=np.float32)
    far = MutualNearestNeighbourMatcher(max_distance=0.5).match(_features(d), _features(-d))
    assert len(far) == 0
    assert len(MutualNearestNeighbourMatcher().match(_features(d[:0]), _features(d))) == 0


def test_sift_detects_on_a_photograph_without_weights():
    from skimage import data

    image = data.astronaut()
    features = SiftDetector(num_features=500).detect(image)
    assert 100 < len(features) <= 500
    assert features.image_size == (image.shape[1], image.shape[0])
    assert np.allclose(np.linalg.norm(features.descriptors, axis=1), 1.0, atol=1e-5)
    assert np.all(np.diff(features.scores) <= 0)


def test_value_types_name_the_offending_shape():
    with pytest.raises(ValueError, match=r"got \(3, 3\)"):
        Features(np.zeros((3, 3), np.float32), np.zeros(3, np.float32), np.zeros((3, 8), np.float32), (4, 4))
    with pytest.raises(TypeError, match="float64"):
        Features(np.zeros((3, 2)), np.zeros(3, np.float32), np.zeros((3, 8), np.float32), (4, 4))
    with pytest.raises(ValueError, match="int32"):
        Matches(np.zeros((2, 2), np.int32), np.zeros(2, np.float32))


def test_runtime_modules_never_import_torch():
    code = (
        "import sys\n"
        "import deco_core.models.detectors, deco_core.models.matchers, deco_core.models.depth\n"
        "import deco_core.models.registry, deco_tools.model_export, deco_tools.commands.models\n"
        "import deco_tools.model_bench, deco_tools.export.parity\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_record_replaces_superseded_files_only(tmp_path):
    reg = registry.ModelRegistry(tmp_path)
    for name in ("aliked-n16-k4096-00000000000000aa.onnx", "aliked-n16-k2048-00000000000000bb.onnx", "aliked-n16-k4096-00000000000000cc.onnx"):
        (tmp_path / name).write_bytes(b"x")  # as an export writes the file, then records it
        exporting.record(reg, {"file": name, "size_bytes": 1})
    (tmp_path / "aliked-n16-k4096-00000000000000dd.partial.onnx").write_bytes(b"x")  # another export's
    exporting.record(reg, {"file": "aliked-n16-k4096-00000000000000cc.onnx", "size_bytes": 1})
    kept = ["aliked-n16-k2048-00000000000000bb.onnx", "aliked-n16-k4096-00000000000000cc.onnx"]
    assert sorted(p.name for p in tmp_path.glob("*.onnx")) == sorted(kept + ["aliked-n16-k4096-00000000000000dd.partial.onnx"])
    assert sorted(reg.manifest()["models"]) == kept


def test_a_missing_variant_names_the_export_command(tmp_path):
    with pytest.raises(registry.ModelNotFoundError, match="deco models export lightglue-disk --layers 3"):
        registry.ModelRegistry(tmp_path).resolve("lightglue-disk", layers=3)
    with pytest.raises(registry.ModelNotFoundError, match="deco models export xfeat --num-keypoints 4096 --quantize int8"):
        registry.ModelRegistry(tmp_path).resolve("xfeat", precision="int8")


def test_variant_options_are_checked():
    with pytest.raises(ValueError, match="only matchers"):
        registry.export_options("aliked-n16", layers=3)
    with pytest.raises(ValueError, match="precision"):
        registry.export_options("aliked-n16", precision="fp16")
    assert ModelsConfig(pipeline="aliked+mnn", matcher_layers=3).matcher_name == "mnn"  # no layers: ignored
    with pytest.raises(ValueError, match="applies to the ONNX detectors"):
        ModelsConfig(pipeline="sift+mnn", detector_precision="int8")


def test_tensorrt_gets_an_engine_cache_and_fp16_and_the_others_their_defaults(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    trt = SessionConfig(providers=("tensorrt", "cuda")).provider_options("TensorrtExecutionProvider")
    assert trt == {"trt_engine_cache_enable": "True", "trt_engine_cache_path": str(tmp_path / "deco" / "trt"),
                   "trt_fp16_enable": "True"}
    mine = SessionConfig(gpu_fp16=False, engine_cache_dir=str(tmp_path / "engines"))
    assert mine.provider_options("TensorrtExecutionProvider")["trt_fp16_enable"] == "False"
    assert mine.provider_options("TensorrtExecutionProvider")["trt_engine_cache_path"] == str(tmp_path / "engines")
    assert SessionConfig().provider_options("CUDAExecutionProvider") == {}
    with pytest.raises(ValueError, match="graph_optimization"):
        SessionConfig(graph_optimization="max")


def test_export_for_a_bad_config_is_one_line_and_exit_code_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("models: {pipeline: sift+mnn, detector_precision: int8}\n")
    run = subprocess.run([sys.executable, "-m", "deco_tools.cli", "models", "export", "--for-config", str(bad),
                          "--cache-dir", str(tmp_path / "models")], capture_output=True, text=True)
    assert run.returncode == 2, run.stderr
    assert "applies to the ONNX detectors" in run.stderr and "Traceback" not in run.stderr


def test_export_for_a_config_takes_the_tracked_frames_detector_too(tmp_path, monkeypatch):
    """The tracked frames' detector (the ALIKED pipelines' tracker, aliked-t16, unless
    tracking.detector names another) is exported beside the pipeline's, each split where
    it splits, with the matcher's layers; none where no frame is tracked."""
    import argparse

    from deco_tools.commands import models as command

    exported = []
    monkeypatch.setattr(exporting, "ensure_exported",
                        lambda names, *args, **kwargs: exported.append((*names, kwargs.get("split"), args[4:])) or [])
    config = tmp_path / "config.yaml"
    args = argparse.Namespace(for_config=str(config), num_keypoints=4096, venv=str(tmp_path / "venv"), force=False)

    def export(text: str) -> list:
        exported.clear()
        config.write_text(text)
        command._export_for_config(args, registry.ModelRegistry(tmp_path / "models"))
        return list(exported)

    default = export("tracking: {detector: ''}\n")
    assert [e[:2] for e in default if registry.spec(e[0]).kind == "detector"] == [("aliked-n16", True),
                                                                                  ("aliked-t16", True)]
    assert sorted(e[2][0] for e in default if e[0] == "lightglue-aliked") == [3, 5]
    assert [e[0] for e in export("tracking: {detector: aliked-n16}\n")] == ["aliked-n16"] + ["lightglue-aliked"] * 2
    assert [e[0] for e in export("tracking: {enabled: false}\n")] == ["aliked-n16", "lightglue-aliked"]
    assert [e[0] for e in export("models: {pipeline: sift+mnn}\n")] == []


def test_split_parts_are_options_of_their_own_only_for_split_detectors():
    assert registry.export_options("aliked-n16", 4096, part="keypoints") == {"num_keypoints": 4096, "part": "keypoints"}
    names = {exporting.file_name("aliked-n16", 4096, part=p) for p in ("", "keypoints", "descriptors")}
    assert len(names) == 3 and exporting.file_name("aliked-n16", part="descriptors").startswith(
        "aliked-n16-k4096-descriptors-")
    with pytest.raises(ValueError, match="'disk' has no split export"):
        registry.export_options("disk", part="keypoints")
    with pytest.raises(ValueError, match="part must be one of"):
        registry.export_options("aliked-n16", part="head")
    with pytest.raises(ValueError, match="fp32 only"):
        registry.export_options("aliked-n16", precision="int8", part="keypoints")
    assert registry.export_command("aliked-n16", {"num_keypoints": 4096, "part": "keypoints"}) == \
        "deco models export aliked-n16 --num-keypoints 4096 --split"
    assert ModelsConfig().splits_detector and not ModelsConfig(describe_selected=False).splits_detector
    assert not ModelsConfig(pipeline="disk+lightglue").splits_detector


def test_the_detector_export_does_not_depend_on_what_else_is_cached(tmp_path):
    """An export for fewer candidates in the cache is not used in place of the best K
    of the default export (their keypoints differ on some images)."""
    reg = registry.ModelRegistry(tmp_path)
    for fname, k in (("aliked-n16-k4096-00000000000000aa.onnx", 4096), ("aliked-n16-k3072-00000000000000bb.onnx", 3072),
                     ("aliked-n16-k8192-00000000000000cc.onnx", 8192)):
        (tmp_path / fname).write_bytes(b"xy")
        exporting.record(reg, {"file": fname, "name": "aliked-n16", "options": {"num_keypoints": k}, "size_bytes": 2})
    assert reg.detector_export("aliked-n16", 3072, verify=False).path.name.startswith("aliked-n16-k4096-")
    assert reg.detector_export("aliked-n16", 8192, verify=False).path.name.startswith("aliked-n16-k8192-")
