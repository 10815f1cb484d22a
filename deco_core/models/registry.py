"""Model names -> exported ONNX files in the model cache, described by manifest.json.

`deco models export` (deco_tools) writes each file under a content-keyed name (the
key hashes the exporter's source, its pinned environment and the export options) and
records it in the manifest with its size and sha256; superseded files are dropped
then. This runtime side only looks files up by model name and export options and
checks them, so it needs neither the exporter nor torch.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from deco_core.models import pipelines

DEFAULT_NUM_KEYPOINTS = pipelines.EXPORTED_CANDIDATES
PRECISIONS = ("fp32", "int8")
"""fp32: the exported graph; int8: its dynamic quantisation (weights int8, activations
quantised per call), written beside it by `deco models export --quantize int8`."""
PARTS = ("keypoints", "descriptors")
"""The two graphs of a split detector (pipelines.DetectorSpec.split): image -> keypoints,
scores and the feature maps; feature maps + chosen keypoints -> their descriptors."""


class ModelNotFoundError(FileNotFoundError):
    """A model is not in the cache (or its file no longer matches the manifest)."""


@dataclass(frozen=True)
class ModelSpec:
    name: str
    kind: str  # "detector" | "matcher"
    features: str | None = None  # for a matcher: the detector it was trained on


MODELS: dict[str, ModelSpec] = {
    name: ModelSpec(name, "matcher" if trained_for else "detector", trained_for)
    for name, trained_for in pipelines.onnx_models().items()
}


@dataclass(frozen=True)
class ModelEntry:
    """A cached model: its file and its manifest entry (source, hashes, contract, licence)."""

    name: str
    path: Path
    manifest: dict = field(repr=False)


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "deco" / "models"


def spec(name: str) -> ModelSpec:
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"unknown model {name!r}; known: {', '.join(MODELS)}") from None


def export_options(name: str, num_keypoints: int = DEFAULT_NUM_KEYPOINTS, layers: int = 0,
                   precision: str = "fp32", part: str = "") -> dict:
    """The options an export of `name` is keyed on: detectors fix their top-K, a
    matcher may be truncated to its first `layers` layers (0: all), either may be
    quantised, a split detector has its two `part` graphs. Defaults are left out, so
    the plain exports keep their keys."""
    kind = spec(name).kind
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if layers and kind != "matcher":
        raise ValueError(f"{name!r} is a {kind}: only matchers can be truncated to fewer layers")
    if part:
        if part not in PARTS:
            raise ValueError(f"part must be one of {PARTS}, got {part!r}")
        if kind != "detector" or not pipelines.detector(name).split:
            raise ValueError(f"{name!r} has no split export (detectors with one: "
                             f"{', '.join(d.name for d in pipelines.DETECTORS.values() if d.split)})")
        if precision != "fp32":
            raise ValueError(f"the split graphs of {name!r} are exported in fp32 only")
    options: dict = {"num_keypoints": int(num_keypoints)} if kind == "detector" else {}
    if layers:
        options["layers"] = int(layers)
    if precision != "fp32":
        options["precision"] = precision
    if part:
        options["part"] = part
    return options


def variant_suffix(options: dict) -> str:
    """The part of a file name that tells the export options apart."""
    out = f"-k{options['num_keypoints']}" if "num_keypoints" in options else ""
    out += f"-l{options['layers']}" if "layers" in options else ""
    out += f"-{options['part']}" if "part" in options else ""
    return out + (f"-{options['precision']}" if "precision" in options else "")


def export_command(name: str, options: dict) -> str:
    """The command that puts this export into the cache."""
    args = f" --num-keypoints {options['num_keypoints']}" if "num_keypoints" in options else ""
    args += f" --layers {options['layers']}" if "layers" in options else ""
    args += f" --quantize {options['precision']}" if "precision" in options else ""
    args += " --split" if "part" in options else ""
    return f"deco models export {name}{args}"


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class ModelRegistry:
    """Resolves model names to files in one cache folder."""

    def __init__(self, cache_dir: Path | None = None) -> None:
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()

    @property
    def manifest_path(self) -> Path:
        return self.cache_dir / "manifest.json"

    def manifest(self) -> dict:
        if not self.manifest_path.is_file():
            return {"models": {}}
        try:
            data = json.loads(self.manifest_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ModelNotFoundError(f"{self.manifest_path} is not valid JSON ({exc}); "
                                     "run `deco models export --force`") from None
        if not isinstance(data, dict) or not isinstance(data.get("models"), dict):
            raise ModelNotFoundError(f"{self.manifest_path} does not hold a {{\"models\": {{...}}}} mapping; "
                                     "run `deco models export --force`")
        return data

    def write_manifest(self, manifest: dict) -> None:
        """Atomic, so a reader never sees half a manifest."""
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.manifest_path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True))
        tmp.replace(self.manifest_path)

    def find(self, name: str, num_keypoints: int = DEFAULT_NUM_KEYPOINTS, layers: int = 0,
             precision: str = "fp32", part: str = "") -> ModelEntry | None:
        """The cached export of `name` with these options, or None when there is none
        whose file is present at its recorded size."""
        options = export_options(name, num_keypoints, layers, precision, part)
        for fname, entry in sorted(self.manifest()["models"].items()):
            if entry.get("name") != name or entry.get("options", {}) != options:
                continue
            path = self.cache_dir / fname
            if path.is_file() and path.stat().st_size == entry.get("size_bytes"):
                return ModelEntry(name, path, entry)
        return None

    def resolve(self, name: str, num_keypoints: int = DEFAULT_NUM_KEYPOINTS, verify: bool = True, layers: int = 0,
                precision: str = "fp32", part: str = "") -> ModelEntry:
        """The cached model `name`, its sha256 checked against the manifest (a file
        changed in place at the same size is refused, naming it)."""
        entry = self.find(name, num_keypoints, layers, precision, part)
        if entry is None:
            options = export_options(name, num_keypoints, layers, precision, part)
            raise ModelNotFoundError(
                f"model {name!r} {options or ''} is not in {self.cache_dir}; run `{export_command(name, options)}` first"
            )
        if verify:
            actual = file_sha256(entry.path)
            if actual != entry.manifest.get("sha256_onnx"):
                raise ModelNotFoundError(
                    f"{entry.path} has sha256 {actual}, manifest says {entry.manifest['sha256_onnx']}; "
                    "run `deco models export --force`"
                )
        return entry

    def detector_export(self, name: str, num_keypoints: int, precision: str = "fp32",
                        verify: bool = True) -> ModelEntry:
        """The detector export to run with ``num_keypoints`` candidates: the default
        export, whose best ``num_keypoints`` are kept, or one for exactly that many when
        it is more. Never an export for fewer that happens to be cached: its keypoints
        are not always the best of the larger export's (OnnxDetector), so what the cache
        holds would change the features."""
        return self.resolve(name, max(num_keypoints, DEFAULT_NUM_KEYPOINTS), verify, precision=precision)

    def split_export(self, full: ModelEntry, verify: bool = True) -> tuple[ModelEntry, ModelEntry]:
        """The keypoints and descriptors graphs exported with the same candidates as
        ``full`` (a detector_export entry)."""
        k = full.manifest["options"]["num_keypoints"]
        return tuple(self.resolve(full.name, k, verify, part=part) for part in PARTS)
