"""One typed configuration for the localizer, validated at load.

``config/deco.yaml`` is the documented default; a user file overrides any subset of
it. Unknown keys, wrong types and out-of-range values raise ConfigError naming the
key path and the offending value.
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from deco_core.covis import CovisParams
from deco_core.pose import PnPParams
from deco_core.refpatch import PatchParams

MODES = ("deco", "baseline")
DEPTH_SOURCES = ("onnx", "dsm_render", "oracle")
GRAVITY_SOURCES = ("attitude", "plane")


def _default_config_path() -> Path:
    """The source tree's config/deco.yaml, or the installed share/deco_ros copy."""
    in_tree = Path(__file__).resolve().parent.parent / "config" / "deco.yaml"
    if in_tree.exists():
        return in_tree
    return Path(sys.prefix) / "share" / "deco_ros" / "config" / "deco.yaml"


DEFAULT_CONFIG_PATH = _default_config_path()


class ConfigError(ValueError):
    """A configuration value that cannot be used."""


@dataclass(frozen=True)
class ModelsConfig:
    detector: str = "aliked-n16"
    """aliked-n16 | disk | sift (OpenCV, needs no weights)."""
    matcher: str = "lightglue-aliked"
    """lightglue-aliked | lightglue-disk | mnn."""
    match_threshold: float = 0.1
    providers: tuple[str, ...] = ("cpu",)
    intra_op_threads: int = 0
    detector_max_edge: int = 1024
    """Images with a longer side are downscaled before detection."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.match_threshold <= 1.0:
            raise ValueError(f"match_threshold must be in [0, 1], got {self.match_threshold!r}")
        if self.detector_max_edge < 64:
            raise ValueError(f"detector_max_edge must be >= 64, got {self.detector_max_edge!r}")


@dataclass(frozen=True)
class DepthConfig:
    source: str = "onnx"
    onnx_model: str = ""
    """Path of an ONNX monocular depth model (source: onnx); empty: the shipped DECO-MDE."""
    onnx_preset: str = "deco-mde"
    """Pre/post-processing preset of that model (see docs/models.md)."""

    def __post_init__(self) -> None:
        from deco_core.models.depth import PRESETS, SHIPPED_PRESET

        if self.source not in DEPTH_SOURCES:
            raise ValueError(f"source must be one of {DEPTH_SOURCES}, got {self.source!r}")
        if self.onnx_preset not in PRESETS:
            raise ValueError(f"onnx_preset must be one of {sorted(PRESETS)}, got {self.onnx_preset!r}")
        if self.source == "onnx" and not self.onnx_model and self.onnx_preset != SHIPPED_PRESET:
            raise ValueError(f"onnx_model is empty, which means the shipped DECO-MDE, but onnx_preset is "
                             f"{self.onnx_preset!r}: give the path of your {self.onnx_preset} model")

    @property
    def model_path(self) -> str:
        """The ONNX file to load: onnx_model, or the shipped DECO-MDE when it is empty."""
        from deco_core.models.depth import SHIPPED_MODEL

        return self.onnx_model or str(SHIPPED_MODEL)


@dataclass(frozen=True)
class GravityConfig:
    source: str = "attitude"
    """attitude: from the IMU / attitude prior (paper default); plane: dominant-plane
    fallback (Sec. 5.3). The fallback is also used when a frame has no attitude."""
    plane_min_confidence: float = 0.15
    """Below this the plane estimate is not trusted and DECO falls back to the baseline ranking."""

    def __post_init__(self) -> None:
        if self.source not in GRAVITY_SOURCES:
            raise ValueError(f"source must be one of {GRAVITY_SOURCES}, got {self.source!r}")
        if not 0.0 <= self.plane_min_confidence <= 1.0:
            raise ValueError(f"plane_min_confidence must be in [0, 1], got {self.plane_min_confidence!r}")


@dataclass(frozen=True)
class ReferenceConfig:
    yaw_bin_deg: float = 15.0
    """Reference features are detected once per yaw bin and cached."""
    cache_features: bool = True
    memory_budget_mb: float = 1024.0
    crs_override: str = ""
    geoid_height_m: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.yaw_bin_deg <= 90.0:
            raise ValueError(f"yaw_bin_deg must be in (0, 90], got {self.yaw_bin_deg!r}")
        if not self.memory_budget_mb > 0:
            raise ValueError(f"memory_budget_mb must be > 0, got {self.memory_budget_mb!r}")


@dataclass(frozen=True)
class GateParams:
    min_inliers: int = 12
    min_inlier_ratio: float = 0.08
    max_prior_distance_m: float = 150.0
    """A fix farther than this (horizontally) from the prior is implausible."""
    max_height_error_m: float = 150.0
    """... or whose height differs from the prior's by more than this."""
    max_reprojection_rmse_px: float = 3.0

    def __post_init__(self) -> None:
        if self.min_inliers < 4:
            raise ValueError(f"min_inliers must be >= 4 (P3P + 1), got {self.min_inliers!r}")
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise ValueError(f"min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio!r}")
        for name in ("max_prior_distance_m", "max_height_error_m", "max_reprojection_rmse_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class CovarianceConfig:
    """The PnP covariance assumes independent pixel noise; the real error also has
    parts shared by all correspondences (map registration, DSM sampling at building
    edges). ``scale`` inflates its standard deviations and ``floor_ref_px`` adds a
    horizontal position floor of that many reference-patch pixels. The defaults were
    calibrated on the demo scene (seed 7), not on the benchmark scenes they are
    reported on (docs/benchmark.md)."""

    scale: float = 2.2
    floor_ref_px: float = 0.5

    def __post_init__(self) -> None:
        if not self.scale >= 1.0:
            raise ValueError(f"scale must be >= 1 (the PnP covariance is a lower bound), got {self.scale!r}")
        if not self.floor_ref_px >= 0.0:
            raise ValueError(f"floor_ref_px must be >= 0, got {self.floor_ref_px!r}")


@dataclass(frozen=True)
class LocalizerConfig:
    mode: str = "deco"
    models: ModelsConfig = field(default_factory=ModelsConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    covis: CovisParams = field(default_factory=CovisParams)
    gravity: GravityConfig = field(default_factory=GravityConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    patch: PatchParams = field(default_factory=PatchParams)
    pnp: PnPParams = field(default_factory=PnPParams)
    gates: GateParams = field(default_factory=GateParams)
    covariance: CovarianceConfig = field(default_factory=CovarianceConfig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")

    def with_mode(self, mode: str) -> "LocalizerConfig":
        return from_dict({**to_dict(self), "mode": mode})


def to_dict(config) -> dict:
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            value = to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def from_dict(data: dict, cls=LocalizerConfig, path: str = ""):
    """Build ``cls`` from a (partial) mapping, checking keys and types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: expected a mapping, got {type(data).__name__} {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{path or 'config'}: unknown key(s) {unknown}; valid keys are {sorted(names)}")
    kwargs = {}
    for name, value in data.items():
        key = f"{path}.{name}" if path else name
        kwargs[name] = _coerce(value, hints[name], key)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{path or 'config'}: {exc}") from None


def _coerce(value, hint, key: str):
    if dataclasses.is_dataclass(hint):
        return from_dict(value, hint, key)
    origin = typing.get_origin(hint)
    if origin is tuple:
        (item,) = set(typing.get_args(hint)) - {Ellipsis}
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        return tuple(_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if value is None:
            return ""
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported configuration type {hint!r}")


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> LocalizerConfig:
    """The default config file, updated by ``path`` (if any) and then ``overrides``."""
    merged = _read_yaml(DEFAULT_CONFIG_PATH) if DEFAULT_CONFIG_PATH.exists() else {}
    if path is not None:
        merged = _merge(merged, _read_yaml(Path(path)))
    if overrides:
        merged = _merge(merged, overrides)
    return from_dict(merged)


def _read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for k, v in update.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
