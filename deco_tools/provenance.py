"""Where a figure came from: the date, the machine and its load, the commit, and the
model files a configuration loads (name, file, sha256)."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path

from deco_core.config import LocalizerConfig, full_budget_config


def commit() -> str:
    """The source checkout's short commit, with '+dirty' for uncommitted changes ('' outside git)."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=here,
                              timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=here, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return f"{head}+dirty" if head and dirty else head


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_provenance(started: float | None = None) -> dict:
    started = time.time() if started is None else started
    return {"utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(started)),
            "load_average": [round(x, 2) for x in os.getloadavg()], "commit": commit(),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {cpu_model()}"}


def model_files(cfg: LocalizerConfig) -> list[dict]:
    """The ONNX files ``cfg`` runs (role, name, file, sha256 from the manifest);
    a model that is not exported is listed with the reason instead of a file."""
    from deco_core.models import pipelines, registry

    reg = registry.ModelRegistry()
    m = cfg.models
    wanted = []
    if pipelines.detector(m.detector_name).backend == "onnx":
        wanted.append(("detector", m.detector_name,
                       lambda: reg.detector_export(m.detector_name, cfg.covis.num_candidates, m.detector_precision,
                                                   verify=False)))
    if pipelines.matcher(m.matcher_name).backend == "onnx":
        layers = {"matcher": m.matcher_layers}
        full = full_budget_config(cfg).models
        if full is not m:  # tracking.full_matcher_layers: an export of its own, loaded at warm-up
            layers["full-budget matcher"] = full.matcher_layers
        for role, n in layers.items():
            wanted.append((role, m.matcher_name,
                           lambda n=n: reg.resolve(m.matcher_name, layers=n, precision=m.matcher_precision,
                                                   verify=False)))
    out = []
    for role, name, find in wanted:
        try:
            entry = find()
            out.append({"role": role, "name": name, "file": str(entry.path), "sha256": entry.manifest["sha256_onnx"]})
        except (registry.ModelNotFoundError, KeyError) as exc:
            out.append({"role": role, "name": name, "file": "", "sha256": "", "missing": str(exc)})
    if cfg.mode == "deco" and cfg.depth.source == "onnx":
        path = Path(cfg.depth.model_path)
        out.append({"role": "depth", "name": path.stem, "file": str(path),
                    "sha256": registry.file_sha256(path) if path.is_file() else ""})
    return out
