"""The one configuration schema: defaults, validation with the key and value named,
the generated config/deco.yaml, named pipelines and the precedence the node uses."""

import dataclasses
import subprocess
import sys

import pytest
import yaml

from deco_core.config import (DEFAULT_CONFIG_PATH, ConfigError, LocalizerConfig, effective_config, from_dict,
                              load_config, node_parameter_overrides, options, schema_yaml, to_dict)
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
    assert paper.depth.source == "onnx" and not paper.refine.enabled and not paper.depth_gate.enabled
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
        ({"covis": {"lamda": 1.0}}, r"covis: unknown key\(s\) \['lamda'\]"),
        ({"covis": {"kernel_size": 4}}, "covis.kernel_size must be odd, got 4"),
        ({"pnp": {"confidence": 2.0}}, r"pnp.confidence must be in \[0.5, 0.999999\], got 2.0"),
        ({"pnp": {"iterations": 1e11}}, "pnp.iterations: expected an integer, got 100000000000.0"),
        ({"pnp": {"iterations": 10**11}}, r"pnp.iterations must be in \[1, 100000\]"),
        ({"gates": {"min_inliers": 2}}, r"gates.min_inliers must be in \[4, 100000\], got 2"),
        ({"patch": {"footprint_scale": 1e300}}, r"patch.footprint_scale must be in \[1, 10\]"),
        ({"covariance": {"scale": float("inf")}}, "covariance.scale must be in"),
        ({"map": {"geoid_height_m": float("nan")}}, "map.geoid_height_m must be in"),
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


def test_node_parameter_file_overrides(tmp_path):
    f = tmp_path / "node.yaml"
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "config_file": "/x/user.yaml", "topics.image": "/cam", "map.ortho": "o.tif", "covis.top_k": 256,
        "map.geoid_height_m": 47.0}}}))
    config_file, overrides = node_parameter_overrides(f)
    assert config_file == "/x/user.yaml"
    assert overrides == {"covis.top_k": 256, "map.geoid_height_m": 47.0}
    f.write_text(yaml.safe_dump({"deco_node": {"ros__parameters": {"covis.topk": 256}}}))
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['covis.topk'\]"):
        node_parameter_overrides(f)


def _deco(*args):
    return subprocess.run([sys.executable, "-m", "deco_tools.cli", *args], capture_output=True, text=True, timeout=120)


def test_config_show_prints_the_effective_configuration(tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text("covis:\n  top_k: 512\nmodels:\n  pipeline: sift+mnn\n")
    params = tmp_path / "node.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"config_file": str(user), "covis.lam": 3.0}}}))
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
