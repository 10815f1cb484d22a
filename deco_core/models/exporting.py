"""`deco models export`: build the export environment and fill the model cache.

The exporter imports torch, so it runs as a subprocess in its own virtual
environment (`.venv-export` beside the package by default); this module only
starts processes and reads what they wrote.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from . import registry

LOG = logging.getLogger(__name__)
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding deco_core/
DEFAULT_EXPORT_VENV = PACKAGE_ROOT / ".venv-export"


class ExportError(RuntimeError):
    """The export environment could not be built or the exporter refused a model."""


def _run(cmd: list[str], **kwargs) -> None:
    LOG.info("running %s", " ".join(cmd))
    result = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)
    if result.returncode != 0:
        raise ExportError(f"{' '.join(cmd)} exited with {result.returncode}:\n{result.stdout[-4000:]}")


@contextlib.contextmanager
def _file_lock(path: Path):
    """Exclusive lock: parallel `make test` runs share the cache and the export venv."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def export_python(venv: Path = DEFAULT_EXPORT_VENV) -> Path:
    """The export environment's interpreter, creating and installing it when absent or stale."""
    with _file_lock(venv.with_name(venv.name + ".lock")):
        return _build_export_venv(venv)


def _build_export_venv(venv: Path) -> Path:
    python = venv / "bin" / "python"
    pins = hashlib.sha256(repr(registry.EXPORT_REQUIREMENTS).encode()).hexdigest()[:16]
    stamp = venv / f".deco-export-{pins}"
    if stamp.is_file() and python.is_file():
        return python
    if not python.is_file():
        _run([sys.executable, "-m", "venv", str(venv)])
    pip = [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    with_deps = [r for r, no_deps in registry.EXPORT_REQUIREMENTS if not no_deps]
    without_deps = [r for r, no_deps in registry.EXPORT_REQUIREMENTS if no_deps]
    # torch first and alone: it comes from local disk, and nothing later may replace it
    _run(pip + [with_deps[0]])
    _run(pip + with_deps[1:])
    _run(pip + ["--no-deps"] + without_deps)
    for old in venv.glob(".deco-export-*"):
        old.unlink()
    stamp.touch()
    return python


def _export_one(python: Path, name: str, num_keypoints: int, reg: registry.ModelRegistry, features: Path | None) -> registry.ModelEntry:
    out = reg.cache_dir / registry.file_name(name, num_keypoints)
    with tempfile.TemporaryDirectory() as tmp:
        entry_path = Path(tmp) / "entry.json"
        cmd = [str(python), "-m", "deco_core.models.export", "export", "--model", name,
               "--num-keypoints", str(num_keypoints), "--output", str(out), "--entry", str(entry_path)]
        if features is not None:
            cmd += ["--features", str(features)]
        env = {**os.environ, "PYTHONPATH": str(PACKAGE_ROOT)}
        _run(cmd, env=env, cwd=str(PACKAGE_ROOT))
        entry = json.loads(entry_path.read_text())
    entry["file"] = out.name
    entry["size_bytes"] = out.stat().st_size
    reg.record(entry)
    return registry.ModelEntry(name, out, entry)


def ensure_exported(
    names: list[str] | None = None,
    num_keypoints: int = registry.DEFAULT_NUM_KEYPOINTS,
    reg: registry.ModelRegistry | None = None,
    venv: Path = DEFAULT_EXPORT_VENV,
    force: bool = False,
) -> list[registry.ModelEntry]:
    """Export what is missing from the cache (all known models by default); a no-op when current."""
    reg = reg or registry.ModelRegistry()
    names = list(names or registry.MODELS)
    for name in names:
        registry.spec(name)
    # a matcher's parity check describes its images with its own detector
    order = [n for n in names if registry.spec(n).kind == "detector"]
    order += [registry.spec(n).features for n in names if registry.spec(n).kind == "matcher"]
    order = list(dict.fromkeys(order + names))
    with _file_lock(reg.cache_dir / ".export.lock"):
        entries = _export_missing(order, num_keypoints, reg, venv, force)
    return [entries[n] for n in names]


def _export_missing(
    order: list[str], num_keypoints: int, reg: registry.ModelRegistry, venv: Path, force: bool
) -> dict[str, registry.ModelEntry]:
    entries: dict[str, registry.ModelEntry] = {}
    python = None
    for name in order:
        current = None if force else reg.find(name, num_keypoints)
        if current is not None:
            LOG.info("%s: cached at %s", name, current.path)
            entries[name] = current
            continue
        python = python or export_python(venv)
        model = registry.spec(name)
        features = entries[model.features].path if model.kind == "matcher" else None
        LOG.info("%s: exporting (this takes up to a minute)", name)
        entries[name] = _export_one(python, name, num_keypoints, reg, features)
    return entries
