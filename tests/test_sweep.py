"""The speed/accuracy sweep (`deco bench --sweep`): rows share detections and are
cached per configuration and scene; SIFT + MNN on the small cached scene."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict
from pathlib import Path

import pytest
import yaml

from deco_core.config import LocalizerConfig, from_dict
from deco_core.localizer import Localizer
from deco_core.models import registry
from deco_tools import sweep
from scenes import SMALL_OBLIQUE, SMALL_OBLIQUE_NAME

SIFT = {"mode": "baseline", "models": {"pipeline": "sift+mnn", "query_edge": 0}, "reference": {"max_keypoints": 2048}}


@pytest.fixture
def spec_file(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "cache_root", lambda: tmp_path / "rows")
    options = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(SMALL_OBLIQUE).items()}
    spec = {
        "noise": {"offset_m": 10.0, "yaw_deg": 5.0, "sigma_m": 10.0},
        "scenes": [{"name": SMALL_OBLIQUE_NAME, "group": "oblique", **options}],
        "configurations": [
            {"name": "sift-k1024", "config": {**SIFT, "covis": {"top_k": 1024}}},
            {"name": "sift-k256-ref512", "config": {**SIFT, "covis": {"top_k": 256}, "reference": {"max_keypoints": 512}}},
        ],
    }
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_sweep_rows_share_detections_and_resume_from_the_cache(spec_file, monkeypatch, scene):
    spec = sweep.load_spec(spec_file)
    first = sweep.run_sweep(spec, progress=False)
    assert [s["config"] for s in first] == ["sift-k1024", "sift-k256-ref512"]
    for s in first:
        assert s["groups"]["oblique"]["frames"] == len(scene.frames)
        assert 0 < s["stages_ms"]["match"]["median"] and s["stages_ms"]["total"]["p95"] >= s["stages_ms"]["total"]["median"]
    # SIFT + MNN at the paper's K: half the small scene's frames from 10 m / 5 deg priors
    assert first[0]["groups"]["oblique"]["t3"] >= 50.0, first[0]
    rows = [json.loads(p.read_text()) for p in sorted((spec_file.parent / "rows").glob("*.json"))]
    assert len(rows) == 2
    assert all(f["timings_ms"]["detect"] > 0 for r in rows for f in r["frames"])
    assert all("reference_tiles" in f["timings_ms"] for r in rows for f in r["frames"])

    def boom(*args, **kwargs):
        raise AssertionError("cached rows must not be localized again")

    monkeypatch.setattr(Localizer, "localize", boom)
    again = sweep.run_sweep(spec, progress=False)
    assert again == first
    table = sweep.format_table(again)
    assert "sift-k1024" in table and "oblique" in table


def test_rerun_recomputes(spec_file, monkeypatch):
    spec = sweep.load_spec(spec_file)
    sweep.run_sweep(spec, progress=False)
    calls = []
    original = Localizer.localize
    monkeypatch.setattr(Localizer, "localize", lambda self, frame, **kw: calls.append(1) or original(self, frame, **kw))
    sweep.run_sweep(spec, rerun=True, progress=False)
    assert len(calls) == 2 * 8


def test_shared_detection_is_charged_to_every_row(spec_file):
    text = spec_file.read_text().replace("top_k: 256", "top_k: 1024")
    spec_file.write_text(text)
    spec = sweep.load_spec(spec_file)
    sweep.run_sweep(spec, progress=False)
    rows = {json.loads(p.read_text())["config"]: json.loads(p.read_text()) for p in (spec_file.parent / "rows").glob("*.json")}
    a, b = rows["sift-k1024"]["frames"], rows["sift-k256-ref512"]["frames"]
    # same detector and candidates: the second row reused the first's detections and their time
    assert [f["timings_ms"]["detect"] for f in a] == [f["timings_ms"]["detect"] for f in b]


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.update(configurations=[{"config": {}}]), "configurations[0] needs a name"),
    (lambda s: s["configurations"].append(dict(s["configurations"][0])), "names repeat"),
    (lambda s: s["configurations"][0]["config"].update(covis={"top_k": 0}), "configurations[0] (sift-k1024)"),
    (lambda s: s["scenes"][0].update(colour="red"), "scenes[0] (test-oblique)"),
    (lambda s: s.update(noise={"offset_m": -1}), "noise"),
    (lambda s: s.update(noise={"source": "scene"}), "noise: source 'scene'"),
])
def test_a_bad_spec_names_the_key(spec_file, edit, needle):
    data = yaml.safe_load(spec_file.read_text())
    edit(data)
    spec_file.write_text(yaml.safe_dump(data))
    with pytest.raises(sweep.SweepSpecError, match=__import__("re").escape(needle)) as err:
        sweep.load_spec(spec_file)
    assert str(spec_file) in str(err.value)


def test_sweep_frames_are_independent_unless_a_configuration_tracks():
    spec = sweep.load_spec(Path(__file__).resolve().parents[1] / "config" / "sweeps" / "realtime.yaml")
    assert spec.configs and not any(c.config.tracking.guided for c in spec.configs)


def test_a_row_is_keyed_by_every_matcher_export_its_configuration_loads(monkeypatch):
    """The frames that spend the full budget load their own LightGlue export
    (tracking.full_matcher_layers): re-exporting it invalidates the rows, as the
    pipeline's own export does."""
    shas = {3: "a" * 64, 5: "b" * 64}

    @dataclasses.dataclass
    class _Identity:
        detector: str = "fixed"

    class Entry:
        def __init__(self, layers):
            self.manifest = {"sha256_onnx": shas[layers]}

    monkeypatch.setattr(registry.ModelRegistry, "resolve",
                        lambda self, name, *a, layers=0, **k: Entry(layers))
    monkeypatch.setattr(sweep, "detector_identity", lambda *a: _Identity())
    cfg = LocalizerConfig()
    assert (cfg.models.matcher_layers, cfg.tracking.full_matcher_layers) == (3, 5)
    before = sweep._model_digest(cfg)
    shas[5] = "c" * 64
    assert sweep._model_digest(cfg) != before
    untracked = from_dict({"tracking": {"guided": False}})
    before = sweep._model_digest(untracked)
    shas[5] = "d" * 64
    assert sweep._model_digest(untracked) == before
