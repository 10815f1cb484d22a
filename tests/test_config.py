import pytest

from deco_core.config import ConfigError, LocalizerConfig, from_dict, load_config, to_dict


def test_default_file_loads_and_equals_the_dataclass_defaults():
    cfg = load_config()
    assert cfg == LocalizerConfig()
    assert cfg.covis.top_k == 1024 and cfg.covis.num_candidates == 4096
    assert cfg.pnp.reprojection_error_px == 4.0 and cfg.pnp.iterations == 2000 and cfg.pnp.confidence == 0.999


def test_user_file_overrides_a_subset(tmp_path):
    f = tmp_path / "user.yaml"
    f.write_text("mode: baseline\ncovis:\n  top_k: 512\n")
    cfg = load_config(f)
    assert cfg.mode == "baseline" and cfg.covis.top_k == 512 and cfg.covis.lam == 1.0


@pytest.mark.parametrize(
    "data, message",
    [
        ({"mode": "fast"}, "mode must be one of"),
        ({"covis": {"top_k": 0}}, "covis: top_k must be >= 1, got 0"),
        ({"covis": {"top_k": "many"}}, "covis.top_k: expected an integer, got 'many'"),
        ({"covis": {"lamda": 1.0}}, r"covis: unknown key\(s\) \['lamda'\]"),
        ({"pnp": {"confidence": 2.0}}, "confidence must be in"),
        ({"gates": {"min_inliers": 2}}, "min_inliers must be >= 4"),
        ({"models": {"providers": "cuda"}}, "models.providers: expected a list"),
        ({"depth": {"source": "lidar"}}, "source must be one of"),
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
