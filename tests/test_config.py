"""The one configuration schema: defaults, validation with the key and value named,
the generated config/deco.yaml, named pipelines and the precedence the node uses."""

import dataclasses
import json
import re
import subprocess
import sys

import pytest
import yaml

from deco_core.config import (DEFAULT_CONFIG_PATH, ConfigError, LocalizerConfig, effective_config, from_dict,
                              inert_options, inert_summary, load_config, options, schema_yaml, to_dict)
from deco_core.models import pipelines


def test_accurate_yaml_is_the_default_with_the_larger_matching_budget():
    accurate = load_config(DEFAULT_CONFIG_PATH.parent / "accurate.yaml")
    default = LocalizerConfig()
    assert (accurate.covis.top_k, accurate.covis.num_candidates, accurate.reference.max_keypoints) == (768, 3072, 1536)
    # the same detector export (3072 candidates): the map databases of the default serve it
    assert accurate.covis.num_candidates == default.covis.num_candidates
    assert dataclasses.replace(accurate, covis=default.covis, reference=default.reference) == default


def test_paper_yaml_is_the_papers_configuration_and_the_default_its_real_time_cut():
    paper = load_config(DEFAULT_CONFIG_PATH.parent / "paper.yaml")
    assert paper.mode == "deco" and paper.depth.source == "onnx"
    assert paper.covis.top_k == 1024 and paper.covis.num_candidates == 4096 and paper.covis.lam == 1.0
    assert paper.covis.kernel_size == 5 and paper.reference.max_keypoints == 2048
    assert paper.depth.source == "onnx" and not paper.refine.enabled and not paper.depth_check.enabled
    assert paper.models.matcher_layers == 0 and paper.models.query_edge == 0
    assert paper.pnp.reprojection_error_px == 4.0 and paper.pnp.iterations == 2000 and paper.pnp.confidence == 0.999
    assert paper.models.detector_name == "aliked-n16" and paper.models.matcher_name == "lightglue-aliked"
    cfg = load_config()
    assert cfg == LocalizerConfig()
    # the default of docs/benchmark.md: DECO in two passes, cut to the live node's 1 s budget
    assert (cfg.mode, cfg.covis.top_k, cfg.covis.num_candidates, cfg.reference.max_keypoints) == ("deco", 512, 3072, 1024)
    assert cfg.refine.enabled and cfg.refine.first_pass == "baseline" and cfg.depth.source == "dsm_render"
    assert (cfg.models.matcher_layers, cfg.models.query_edge) == (3, 512)
    assert cfg.covis.kernel_size == paper.covis.kernel_size and cfg.pnp == paper.pnp and cfg.gates == paper.gates


def test_config_yaml_is_generated_from_the_schema():
    assert DEFAULT_CONFIG_PATH.read_text() == schema_yaml(), "run: python -m deco_core.config > config/deco.yaml"
    assert load_config(DEFAULT_CONFIG_PATH) == LocalizerConfig()


def test_every_option_has_a_description_and_numbers_have_finite_ranges():
    opts = options()
    assert len(opts) > 40
    for o in opts:
        assert o.meta.help, o.key
        if o.type in (int, float):
            assert o.meta.range is not None, f"{o.key} has no range"


def test_user_file_overrides_a_subset(tmp_path):
    f = tmp_path / "user.yaml"
    f.write_text("mode: baseline\ncovis:\n  top_k: 512\n")
    cfg = load_config(f)
    assert cfg.mode == "baseline" and cfg.covis.top_k == 512 and cfg.covis.lam == 1.0


@pytest.mark.parametrize(
    "data, message",
    [
        ({"mode": "fast"}, r"mode must be one of \['deco', 'baseline'\], got 'fast'"),
        ({"covis": {"top_k": 0}}, r"covis.top_k must be in \[1, 4096\], got 0"),
        ({"covis": {"top_k": "many"}}, "covis.top_k: expected an integer, got 'many'"),
        ({"covis": {"lamda": 1.0}}, r"covis.lamda: unknown key \(did you mean covis.lam\?\)"),
        ({"tracking": {"zzz": 1}}, r"tracking.zzz: unknown key \(valid keys are \['acceleration_mps2'"),
        ({"covis": {"kernel_size": 4}}, "covis.kernel_size must be odd, got 4"),
        ({"pnp": {"confidence": 2.0}}, r"pnp.confidence must be in \[0.5, 0.999999\], got 2.0"),
        ({"pnp": {"iterations": 1e11}}, "pnp.iterations: expected an integer, got 100000000000.0"),
        ({"pnp": {"iterations": 10**11}}, r"pnp.iterations must be in \[1, 100000\]"),
        ({"gates": {"min_inliers": 2}}, r"gates.min_inliers must be in \[4, 100000\], got 2"),
        ({"patch": {"footprint_scale": 1e300}}, r"patch.footprint_scale must be in \[1, 10\]"),
        ({"covariance": {"scale": float("inf")}}, "covariance.scale: expected a finite number, got inf"),
        ({"map": {"geoid_height_m": float("nan")}}, "map.geoid_height_m: expected a finite number, got nan"),
        ({"models": {"intra_op_threads": 100000}}, r"models.intra_op_threads must be in \[0, 256\]"),
        ({"models": {"providers": "cuda"}}, "models.providers: expected a list"),
        ({"models": {"providers": ["gpu"]}}, "models.providers must be one of"),
        ({"depth": {"source": "lidar"}}, "depth.source must be one of"),
        ({"reference": {"cache_features": "yes"}}, "expected true or false"),
    ],
)
def test_invalid_values_name_the_key_and_value(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(data)


def test_round_trip_and_with_mode():
    cfg = LocalizerConfig()
    assert from_dict(to_dict(cfg)) == cfg
    assert cfg.with_mode("baseline").mode == "baseline"


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("mode: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


# -- named pipelines ----------------------------------------------------------------

@pytest.mark.parametrize("name", list(pipelines.PIPELINES))
def test_every_pipeline_is_a_valid_configuration(name):
    cfg = from_dict({"models": {"pipeline": name}})
    p = pipelines.PIPELINES[name]
    assert (cfg.models.detector_name, cfg.models.matcher_name) == (p.detector, p.matcher)


def test_a_matcher_trained_for_another_detector_is_an_error_naming_both():
    with pytest.raises(ConfigError, match="matcher 'lightglue-aliked' was trained for 'aliked-n16' features, "
                                          "not for detector 'disk'"):
        from_dict({"models": {"detector": "disk"}})
    with pytest.raises(ConfigError, match="'lightglue-disk'.*'aliked-n16'"):
        from_dict({"models": {"pipeline": "", "detector": "aliked-n16", "matcher": "lightglue-disk"}})


def test_an_explicit_pair_replaces_the_pipeline_and_mnn_goes_with_any_detector():
    cfg = from_dict({"models": {"detector": "disk", "matcher": "lightglue-disk"}})
    assert (cfg.models.detector_name, cfg.models.matcher_name) == ("disk", "lightglue-disk")
    cfg = from_dict({"models": {"detector": "xfeat", "matcher": "mnn"}})
    assert cfg.models.detector_name == "xfeat"


def test_the_tracked_frames_detector_is_the_pipelines_tracker_unless_named(tmp_path):
    from deco_core.config import tracking_config, tracking_detector_name

    assert tracking_detector_name(LocalizerConfig()) == "aliked-t16"  # the ALIKED pipelines' tracker
    assert tracking_detector_name(from_dict({"models": {"pipeline": "aliked+mnn"}})) == "aliked-t16"
    assert tracking_detector_name(from_dict({"tracking": {"detector": "aliked-n16"}})) == "aliked-n16"
    assert tracking_detector_name(from_dict({"tracking": {"detector": "xfeat"}})) == "xfeat"
    # a pipeline without a tracker, another detector in the ALIKED pipeline's place, no tracking
    assert tracking_detector_name(from_dict({"models": {"pipeline": "sift+mnn"}})) == "sift"
    assert tracking_detector_name(from_dict({"models": {"detector": "disk", "matcher": "mnn"}})) == "disk"
    assert tracking_detector_name(from_dict({"tracking": {"guided": False}})) == "aliked-n16"
    # the pipeline's tracker runs where its database is at hand, the pipeline's own elsewhere
    database = tmp_path / "db"
    (database / "tracking-aliked-t16").mkdir(parents=True)
    tracked = tracking_config(from_dict({"map": {"features": str(database)}}))
    assert (tracked.models.detector_name, tracked.models.matcher_name) == ("aliked-t16", "mnn")
    assert tracked.map.features == str(database / "tracking-aliked-t16")
    given = tracking_config(from_dict({"tracking": {"features": str(tmp_path / "t16")}}))
    assert given.models.detector_name == "aliked-t16" and given.map.features == str(tmp_path / "t16")
    for without in (from_dict({"map": {"features": str(tmp_path)}}), LocalizerConfig()):
        assert tracking_config(without) is without
        planned = tracking_config(without, planned=True)  # what `deco map build` writes
        assert planned.models.detector_name == "aliked-t16" and planned.map.features == ""
    # a detector named without a database has its tiles detected in flight
    named = tracking_config(from_dict({"tracking": {"detector": "xfeat"}, "map": {"features": str(tmp_path)}}))
    assert named.models.detector_name == "xfeat" and named.map.features == ""
    untracked = from_dict({"tracking": {"detector": "aliked-n16"}})
    assert tracking_config(untracked) is untracked and tracking_config(untracked, planned=True) is untracked


def test_k_is_bounded_by_the_exported_candidates():
    x4 = {"candidate_multiplier": 4}
    assert from_dict({"covis": {"top_k": 1024, **x4}}).covis.num_candidates == pipelines.EXPORTED_CANDIDATES
    with pytest.raises(ConfigError, match="4100 candidates, but detector 'aliked-n16' gives at most 4096"):
        from_dict({"covis": {"top_k": 1025, **x4}})
    with pytest.raises(ConfigError, match=r"4098 candidates, .* \(top_k <= 682\)"):
        from_dict({"covis": {"top_k": 683}})   # the default multiplier, 6
    assert from_dict({"models": {"pipeline": "sift+mnn"}, "covis": {"top_k": 4096, **x4}}).covis.num_candidates == 16384


def test_registry_names_are_the_pipeline_components():
    from deco_core.models import registry

    onnx = {n for n, d in pipelines.DETECTORS.items() if d.backend == "onnx"}
    onnx |= {n for n, m in pipelines.MATCHERS.items() if m.backend == "onnx"}
    assert set(registry.MODELS) == onnx
    for name, spec in registry.MODELS.items():
        if spec.kind == "matcher":
            assert pipelines.MATCHERS[name].trained_for == spec.features


# -- precedence: defaults < config_file < parameters the user set ---------------------

def test_precedence_defaults_file_then_set_parameters(tmp_path):
    f = tmp_path / "user.yaml"
    f.write_text("mode: baseline\ncovis:\n  top_k: 512\n  lam: 2.0\n")
    cfg = effective_config(f, {"covis.lam": 0.5})
    assert cfg.mode == "baseline" and cfg.covis.top_k == 512 and cfg.covis.lam == 0.5
    assert effective_config(None, {}) == LocalizerConfig()
    with pytest.raises(ConfigError, match=r"unknown localizer parameter\(s\) \['covis.lamda'\]"):
        effective_config(f, {"covis.lamda": 1.0})


def _deco(*args):
    return subprocess.run([sys.executable, "-m", "deco_tools.cli", *args], capture_output=True, text=True, timeout=120)


def test_config_show_prints_the_effective_configuration(tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text("covis:\n  top_k: 512\nmodels:\n  pipeline: sift+mnn\n")
    params = tmp_path / "node.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"config_file": str(user), "covis.lam": 3.0, "prior.frame": "map"}}}))
    run = _deco("config", "show", "--params", str(params))
    assert run.returncode == 0, run.stderr
    shown = yaml.safe_load(run.stdout)
    assert shown["covis"]["top_k"] == 512 and shown["covis"]["lam"] == 3.0 and shown["models"]["pipeline"] == "sift+mnn"
    assert from_dict(shown) == effective_config(user, {"covis.lam": 3.0})


def test_config_show_rejects_an_invalid_value_with_one_line(tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text("gates:\n  min_inliers: 2\n")
    run = _deco("config", "show", "--config", str(user))
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "gates.min_inliers must be in [4, 100000], got 2" in run.stderr
    assert "Traceback" not in run.stderr


def test_option_fields_are_frozen_dataclasses():
    for cls in {type(getattr(LocalizerConfig(), f.name)) for f in dataclasses.fields(LocalizerConfig)} - {str}:
        assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen


# -- options that change nothing, names that changed -------------------------------


def test_the_default_marks_what_its_baseline_first_pass_never_runs():
    inert = inert_options(LocalizerConfig())
    never = [o.key for o in options() if o.key.split(".")[0] in ("depth", "depth_check", "gravity")]
    assert len(never) == 12 and all("refine.first_pass is baseline" in inert[k] for k in never)
    # frame-to-map tracking runs under the default, depth source or not
    assert not any(k.startswith(("covis.", "refine.", "gates.", "pnp.", "tracking.")) for k in inert)
    assert "depth.*, depth_check.*, gravity.* (refine.first_pass is baseline: no depth source runs)" \
        in inert_summary(inert)


@pytest.mark.parametrize("overrides, inert_key, live_key", [
    ({"mode": "baseline"}, "covis.lam", "covis.top_k"),
    ({"refine": {"first_pass": "depth"}, "depth": {"source": "dsm_render"}}, "depth_check.enabled", "depth.source"),
    ({"refine": {"first_pass": "depth"}, "depth": {"source": "onnx"}}, "gravity.plane_min_confidence",
     "depth_check.margin_px"),
    ({"refine": {"enabled": False}}, "refine.render_scale", "depth.source"),
    ({"refine": {"trust_first_inliers": False}}, "refine.trust_min_covis", "refine.first_matcher"),
    ({"models": {"pipeline": "sift+mnn"}}, "models.matcher_layers", "models.detector_max_edge"),
    ({"tracking": {"guided": False}}, "tracking.query_edge", "tracking.search_sigmas"),  # a guided second pass
    ({"tracking": {"guided": False}, "refine": {"first_pass": "depth"}}, "tracking.top_k", "tracking.max_age_s"),
    ({"mode": "baseline"}, "tracking.render_scale", "tracking.top_k"),
    ({}, "map.detect_missing_tiles", "map.memory_budget_mb"),  # without a database every tile is detected
    ({"map": {"features": "map.db"}, "reference": {"cache_features": False}}, "map.detect_missing_tiles",
     "map.memory_budget_mb"),
    ({"map": {"features": "map.db"}}, "models.gpu_fp16", "map.detect_missing_tiles"),
])
def test_inert_options_follow_the_configuration(overrides, inert_key, live_key):
    inert = inert_options(from_dict(overrides))
    assert inert_key in inert and live_key not in inert


def test_config_show_marks_inert_options(tmp_path):
    run = _deco("config", "show")
    assert run.returncode == 0, run.stderr
    lines = {line.split(":")[0].strip(): line for line in run.stdout.splitlines()}
    assert "# inert: refine.first_pass is baseline" in lines["onnx_preset"]
    assert "inert" not in lines["top_k"]
    assert from_dict(yaml.safe_load(run.stdout)) == LocalizerConfig()
    shown = json.loads(_deco("config", "show", "--json").stdout)
    assert from_dict(shown["config"]) == LocalizerConfig() and shown["inert"] == inert_options(LocalizerConfig())


@pytest.mark.parametrize("data, message", [
    ({"depth_gate": {"enabled": False}}, "depth_gate was renamed to depth_check"),
    ({"covis": {"min_covis": 0.5}}, "covis.min_covis was removed"),
    ({"refine": {"first_pass": "prior"}}, "refine.first_pass 'prior' was renamed to 'depth'"),
])
def test_old_names_are_refused_with_the_new_one(data, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        from_dict(data)
    with pytest.raises(ConfigError, match="depth_gate.enabled was renamed to depth_check.enabled"):
        effective_config(None, {"depth_gate.enabled": True})


HISTORY = re.compile(r"\b(run \d+|issue \d+|20\d\d-\d\d-\d\d)\b", re.I)


def test_option_help_is_a_reference_not_a_history():
    from deco_ros.node_parameters import NodeParameters

    dated = [o.key for o in options() + options(NodeParameters) if HISTORY.search(o.meta.help)]
    assert not dated, f"help texts that tell history: {dated}"


def test_a_config_file_that_is_not_text_is_one_line_naming_it(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ConfigError, match=f"^{re.escape(str(f))}: config file is not UTF-8 text"):
        load_config(f)
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)
    f.write_text("covis:\n  top_k: [1\n  lam: 2\n")
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert "\n" not in str(err.value) and str(err.value).startswith(f"{f}:3: ")
