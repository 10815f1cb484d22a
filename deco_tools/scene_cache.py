"""Generated scenes cached by content: ``$XDG_CACHE_HOME/deco/scenes/<key>``, where
the key hashes the generator options and the generator's source code, so a change of
either produces a new scene and an unchanged one is never rendered twice."""

from __future__ import annotations

import ast
import fcntl
import hashlib
import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Callable

from deco_tools.synth.options import SynthOptions

_SYNTH_DIR = Path(__file__).resolve().parent / "synth"


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "deco" / "scenes"


def _generator_sources() -> list[Path]:
    """The generator's files and the deco_core modules they import (the ray caster,
    the camera model, ...): a change in any of them can change the rendered scene."""
    return with_core_imports(sorted(_SYNTH_DIR.glob("*.py")))


def with_core_imports(sources: list[Path]) -> list[Path]:
    """``sources`` and the deco_core modules they import."""
    core = set()
    for source in sources:
        for node in ast.walk(ast.parse(source.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("deco_core."):
                core.add(node.module)
    root = _SYNTH_DIR.parent.parent
    return list(sources) + sorted(root / (m.replace(".", "/") + ".py") for m in core)


def scene_key(options: SynthOptions) -> str:
    h = hashlib.sha256(json.dumps(asdict(options), sort_keys=True).encode())
    for source in _generator_sources():
        h.update(source.name.encode())
        h.update(source.read_bytes())
    return h.hexdigest()[:16]


def cached_build(path: Path, build: Callable[[Path], None]) -> Path:
    """``path`` once ``build(folder)`` has filled it; built in a temporary folder and
    renamed, so an interrupted build never looks complete. Builders of one path take
    turns (a lock file beside it): the second finds the first's result and uses it, so
    a finished folder another process may be reading is never replaced."""
    if (path / ".complete").exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (path / ".complete").exists():
            return path
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        build(tmp)
        (tmp / ".complete").write_text("ok\n")
        if path.exists():  # an interrupted build of an older version of this code: ours to replace
            shutil.rmtree(path)
        tmp.rename(path)
    return path


def cached_scene(options: SynthOptions, name: str = "scene") -> Path:
    """Path of the generated scene, generating it (atomically) when missing."""
    from deco_tools.synth.generate import generate_scene

    return cached_build(cache_root() / f"{name}-{scene_key(options)}", lambda tmp: generate_scene(options, tmp))
