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


def export_options(name: str, num_keypoints: int = DEFAULT_NUM_KEYPOINTS) -> dict:
    """The options an export of `name` is keyed on (detectors fix their top-K)."""
    return {"num_keypoints": int(num_keypoints)} if spec(name).kind == "detector" else {}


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

    def find(self, name: str, num_keypoints: int = DEFAULT_NUM_KEYPOINTS) -> ModelEntry | None:
        """The cached export of `name` with these options, or None when there is none
        whose file is present at its recorded size."""
        options = export_options(name, num_keypoints)
        for fname, entry in sorted(self.manifest()["models"].items()):
            if entry.get("name") != name or entry.get("options", {}) != options:
                continue
            path = self.cache_dir / fname
            if path.is_file() and path.stat().st_size == entry.get("size_bytes"):
                return ModelEntry(name, path, entry)
        return None

    def resolve(self, name: str, num_keypoints: int = DEFAULT_NUM_KEYPOINTS, verify: bool = True) -> ModelEntry:
        """The cached model `name`, its sha256 checked against the manifest (a file
        changed in place at the same size is refused, naming it)."""
        entry = self.find(name, num_keypoints)
        if entry is None:
            options = f" --num-keypoints {num_keypoints}" if spec(name).kind == "detector" else ""
            raise ModelNotFoundError(
                f"model {name!r} {export_options(name, num_keypoints) or ''} is not in {self.cache_dir}; "
                f"run `deco models export{options}` first"
            )
        if verify:
            actual = file_sha256(entry.path)
            if actual != entry.manifest.get("sha256_onnx"):
                raise ModelNotFoundError(
                    f"{entry.path} has sha256 {actual}, manifest says {entry.manifest['sha256_onnx']}; "
                    "run `deco models export --force`"
                )
        return entry
