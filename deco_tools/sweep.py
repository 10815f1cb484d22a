"""The speed/accuracy sweep behind `deco bench --sweep SPEC.yaml`: many localizer
configurations on the same generated scenes, frames and displaced priors, one row each.

A spec names the scenes (generator options, cached by content), the prior noise, a
`base` that pins the options the rows vary, and the configurations as overrides of it. Everything expensive is
shared between rows: one detector session, one detection of each frame and one
reference-tile cache per detector identity, one matcher per matcher identity. Rows
that reuse a detection are charged the time it took when it ran (rows that resize
the camera image, `models.query_edge`, detect it again and are charged their own), and the reference
stage is charged without the tiles detected in flight (what a map feature database
serves, `deco map build`), so every row's timings are those of a node with a database.

Each (configuration, scene) result is cached in $XDG_CACHE_HOME/deco/sweep under a key
of the configuration, the scene, the noise and the models' sha256, so an interrupted
sweep resumes where it stopped (`--rerun` recomputes).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from deco_core.config import ConfigError, LocalizerConfig, from_dict, full_budget_config, load_config, to_dict
from deco_core.assembly import SharedSessions, build_localizer
from deco_core.localizer import LocalizationResult
from deco_core.mapdb import detector_identity
from deco_core.stages import Stage, stage_key
from deco_tools.dataset import load_scene
from deco_tools.provenance import run_provenance
from deco_tools.evaluate import MemoDetector, PriorNoise, frame_from_record, horizontal_error, scene_reference_map
from deco_tools.scene_cache import cached_scene
from deco_tools.synth.options import SynthOptions

TIMED_STAGES = tuple(stage_key(s) for s in (Stage.REFERENCE, Stage.DEPTH, Stage.COVIS, Stage.DETECT, Stage.SELECT,
                                             Stage.MATCH, Stage.LIFT, Stage.PNP, Stage.TOTAL))
"""The first pass's stages a sweep table reports."""
REFERENCE_TILES = "reference_tiles"
"""The sweep's own split of the reference stage: detecting the patch's missing tiles."""


class SweepSpecError(ValueError):
    """A sweep spec that cannot be run (names the file and the key)."""


@dataclass(frozen=True)
class SweepScene:
    name: str
    group: str
    """Rows are summarised per group (oblique, nadir) over its scenes."""
    options: SynthOptions


@dataclass(frozen=True)
class SweepConfig:
    name: str
    overrides: dict
    config: LocalizerConfig = field(repr=False)


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    scenes: tuple[SweepScene, ...]
    configs: tuple[SweepConfig, ...]
    noise: PriorNoise


INDEPENDENT_FRAMES = {"tracking": {"guided": False}}


def load_spec(path: str | Path, base: LocalizerConfig | None = None) -> SweepSpec:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SweepSpecError(f"{path}: cannot read the sweep spec ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("scenes"), list) or not isinstance(data.get("configurations"), list):
        raise SweepSpecError(f"{path}: a sweep spec is a mapping with the lists 'scenes' and 'configurations'")
    base = base or load_config()
    scenes = []
    for i, item in enumerate(data["scenes"]):
        item = dict(item or {})
        name, group = item.pop("name", None), item.pop("group", None)
        if not name or not group:
            raise SweepSpecError(f"{path}: scenes[{i}] needs a name and a group")
        if "altitude" in item:
            item["altitude_min_m"], item["altitude_max_m"] = item.pop("altitude")
        try:
            scenes.append(SweepScene(str(name), str(group), SynthOptions(**item)))
        except TypeError as exc:
            raise SweepSpecError(f"{path}: scenes[{i}] ({name}): {exc}") from None
    # `base` pins what the rows vary, so a later change of the defaults leaves their meaning (and cache) alone
    pinned = data.get("base") or {}
    if not isinstance(pinned, dict):
        raise SweepSpecError(f"{path}: base must be a mapping of localizer options")
    configs = []
    for i, item in enumerate(data["configurations"]):
        if not isinstance(item, dict) or "name" not in item:
            raise SweepSpecError(f"{path}: configurations[{i}] needs a name")
        overrides = item.get("config") or {}
        try:
            # a sweep's frames are independent trials: no frame-to-map tracking unless a spec asks
            config = from_dict(_merge(_merge(_merge(to_dict(base), INDEPENDENT_FRAMES), pinned), overrides))
        except (ConfigError, ValueError, TypeError) as exc:
            raise SweepSpecError(f"{path}: configurations[{i}] ({item['name']}): {exc}") from None
        configs.append(SweepConfig(str(item["name"]), overrides, config))
    names = [c.name for c in configs]
    if len(set(names)) != len(names):
        raise SweepSpecError(f"{path}: configuration names repeat: {sorted({n for n in names if names.count(n) > 1})}")
    noise = data.get("noise") or {}
    try:
        noise = PriorNoise(**noise)
    except (TypeError, ValueError) as exc:
        raise SweepSpecError(f"{path}: noise: {exc}") from None
    if noise.source != "truth":
        raise SweepSpecError(f"{path}: noise: source {noise.source!r}: a sweep's scenes are generated and record no "
                             "prior of their own (source truth only)")
    return SweepSpec(path, tuple(scenes), tuple(configs), noise)


def _merge(base: dict, overrides: dict) -> dict:
    out = dict(base)
    for key, value in overrides.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "deco" / "sweep"


# -- running ---------------------------------------------------------------------


def _model_digest(cfg: LocalizerConfig) -> str:
    """sha256 of the model files a configuration loads (a re-export invalidates rows)."""
    from deco_core.models import pipelines, registry

    reg = registry.ModelRegistry()
    m = cfg.models
    parts = [json.dumps(asdict(detector_identity(m, cfg.covis.num_candidates, reg)), sort_keys=True)]
    if pipelines.matcher(m.matcher_name).backend == "onnx":
        layers = sorted({m.matcher_layers, full_budget_config(cfg).models.matcher_layers})
        parts += [reg.resolve(m.matcher_name, layers=n, precision=m.matcher_precision,
                              verify=False).manifest["sha256_onnx"] for n in layers]
    if cfg.mode == "deco" and cfg.depth.source == "onnx":
        parts.append(registry.file_sha256(Path(cfg.depth.model_path)))
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def row_key(cfg: LocalizerConfig, scene: SweepScene, scene_dir: Path, noise: PriorNoise) -> str:
    payload = json.dumps({"config": to_dict(cfg), "scene": scene_dir.name, "options": asdict(scene.options),
                          "noise": asdict(noise), "models": _model_digest(cfg)}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def _frame_row(result: LocalizationResult, error: float | None, detect_s: float, tile_s: float) -> dict:
    t = dict(result.timings_ms)
    detect, reference, total = (stage_key(s) for s in (Stage.DETECT, Stage.REFERENCE, Stage.TOTAL))
    if detect in t:
        t[total] += detect_s * 1e3 - t[detect]
        t[detect] = detect_s * 1e3
    if reference in t:
        t[reference] -= tile_s * 1e3
        t[total] -= tile_s * 1e3
        t[REFERENCE_TILES] = tile_s * 1e3
    return {"stamp_ns": result.stamp_ns, "status": result.status.name, "error_m": error,
            "inlier_ratio": None if not result.reached_pnp else float(result.inlier_ratio),
            "num_inliers": result.num_inliers, "num_matches": result.num_matches, "timings_ms": t}


def run_scene_rows(spec: SweepSpec, scene: SweepScene, rerun: bool, progress: bool = True) -> dict[str, dict]:
    """{config name: cached row} for one scene, computing the missing ones."""
    scene_dir = cached_scene(scene.options, scene.name)
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    keys = {c.name: row_key(c.config, scene, scene_dir, spec.noise) for c in spec.configs}
    rows = {}
    todo = []
    for c in spec.configs:
        path = root / f"{keys[c.name]}.json"
        if path.is_file() and not rerun:
            rows[c.name] = json.loads(path.read_text())
        else:
            todo.append(c)
    if not todo:
        return rows
    data = load_scene(scene_dir)
    refmap = scene_reference_map(data, spec.configs[0].config)
    frames = [frame_from_record(r, spec.noise) for r in data.frames]
    records = {r.stamp_ns: r for r in data.frames}
    # every frame's detection is remembered for the rows after the first
    shared = SharedSessions(refmap, query_detector=partial(MemoDetector, keep=max(1, len(frames))))
    bar = tqdm(total=len(todo) * len(frames), desc=f"sweep {scene.name}", unit="frame", file=sys.stderr,
               disable=not progress)
    for c in todo:
        loc = build_localizer(c.config, refmap, shared)
        query, reference = loc.detector, loc.reference
        started = time.time()
        per_frame = []
        for frame in frames:
            tiles_before = reference.detect_seconds
            result = loc.localize(frame)
            error = horizontal_error(result, records[frame.stamp_ns]) if result.success else None
            per_frame.append(_frame_row(result, error, query.last_seconds, reference.detect_seconds - tiles_before))
            bar.update(1)
        row = {"config": c.name, "scene": scene.name, "group": scene.group, "scene_dir": str(scene_dir),
               "frames": per_frame, "overrides": c.overrides, "computed": _provenance(started)}
        _write_atomic(root / f"{keys[c.name]}.json", row)
        rows[c.name] = row
    bar.close()
    return rows


def _provenance(started: float) -> dict:
    return {**run_provenance(started), "seconds": round(time.time() - started, 1)}


def _write_atomic(path: Path, data: dict) -> None:
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data))
    tmp.replace(path)


# -- summaries -------------------------------------------------------------------


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarize_config(name: str, rows: list[dict]) -> dict:
    """One configuration over its scenes: timings pooled over every frame, accuracy per
    group (frames within 1 m / 3 m over all frames; failures count as misses)."""
    frames = [f for r in rows for f in r["frames"]]
    stages = {}
    for stage in TIMED_STAGES:
        values = [f["timings_ms"][stage] for f in frames if stage in f["timings_ms"]]
        if values:
            stages[stage] = {"median": _pct(values, 50), "p95": _pct(values, 95)}
    groups = {}
    for group in sorted({r["group"] for r in rows}):
        fs = [f for r in rows if r["group"] == group for f in r["frames"]]
        errors = [f["error_m"] for f in fs if f["error_m"] is not None]
        irs = [f["inlier_ratio"] for f in fs if f["inlier_ratio"] is not None]
        groups[group] = {
            "frames": len(fs), "localized": sum(f["status"] == "OK" for f in fs),
            "t1": 100.0 * sum(e <= 1.0 for e in errors) / len(fs), "t3": 100.0 * sum(e <= 3.0 for e in errors) / len(fs),
            "inlier_ratio": 100.0 * float(np.mean(irs)) if irs else None,
            "median_error_m": _pct(errors, 50),
        }
    return {"config": name, "overrides": rows[0]["overrides"], "stages_ms": stages, "groups": groups,
            "computed": [r["computed"] for r in rows]}


def run_sweep(spec: SweepSpec, rerun: bool = False, progress: bool = True) -> list[dict]:
    by_config: dict[str, list[dict]] = {c.name: [] for c in spec.configs}
    for scene in spec.scenes:
        for name, row in run_scene_rows(spec, scene, rerun, progress).items():
            by_config[name].append(row)
    return [summarize_config(name, rows) for name, rows in by_config.items()]


def format_table(summaries: list[dict]) -> str:
    groups = sorted({g for s in summaries for g in s["groups"]})
    head = f"{'configuration':26s} {'e2e med':>8s} {'p95':>6s} {'detect':>7s} {'match':>6s} {'ref':>5s} {'depth':>6s}"
    for g in groups:
        head += f" | {g[:7]:>7s} T@1  T@3   IR"
    lines = [head, "-" * len(head)]
    ms = lambda s, stage, q="median": "     -" if stage not in s["stages_ms"] else f"{s['stages_ms'][stage][q]:6.0f}"
    for s in summaries:
        line = (f"{s['config'][:26]:26s} {ms(s, 'total'):>8s} {ms(s, 'total', 'p95')} {ms(s, 'detect'):>7s} "
                f"{ms(s, 'match')} {ms(s, 'reference')[1:]} {ms(s, 'depth')}")
        for g in groups:
            r = s["groups"].get(g)
            ir = "  n/a" if not r or r["inlier_ratio"] is None else f"{r['inlier_ratio']:5.1f}"
            line += "|        n/a" if r is None else f" | {r['frames']:7d} {r['t1']:4.0f} {r['t3']:4.0f} {ir}"
        lines.append(line)
    lines.append("times in ms over every frame of every scene (median, p95 of end-to-end); reference without "
                 "tiles detected in flight (a map feature database serves them)")
    return "\n".join(lines)


def format_markdown(summaries: list[dict]) -> str:
    """The table of docs/performance.md: per-stage medians, end-to-end median / p95,
    and T@1 / T@3 / inlier ratio per group."""
    groups = sorted({g for s in summaries for g in s["groups"]})
    stages = [st for st in TIMED_STAGES if st != stage_key(Stage.TOTAL) and any(st in s["stages_ms"] for s in summaries)]
    head = ["configuration", "e2e median ms", "e2e p95 ms"] + [f"{st} ms" for st in stages]
    head += [f"{g} {m}" for g in groups for m in ("T@1", "T@3", "IR %")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summaries:
        st = s["stages_ms"]
        cells = [s["config"], f"{st['total']['median']:.0f}", f"{st['total']['p95']:.0f}"]
        cells += [f"{st[x]['median']:.0f}" if x in st else "-" for x in stages]
        for g in groups:
            r = s["groups"].get(g)
            ir = "-" if not r or r["inlier_ratio"] is None else f"{r['inlier_ratio']:.1f}"
            cells += ["-", "-", "-"] if r is None else [f"{r['t1']:.1f}", f"{r['t3']:.1f}", ir]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_frontier(summaries: list[dict], out: Path, groups: tuple[str, ...] = ()) -> Path:
    """End-to-end median time against T@3, one panel per group; points are numbered,
    the key beside the panels names them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    groups = groups or tuple(sorted({g for s in summaries for g in s["groups"]}))
    fig, axes = plt.subplots(1, len(groups) + 1, figsize=(5.2 * len(groups) + 3.6, 4.6), squeeze=False,
                             gridspec_kw={"width_ratios": [1.0] * len(groups) + [0.7]})
    numbered = [(i + 1, s) for i, s in enumerate(summaries) if "total" in s["stages_ms"]]
    for ax, group in zip(axes[0], groups):
        pts = [(s["stages_ms"]["total"]["median"], s["groups"][group]["t3"], n) for n, s in numbered
               if group in s["groups"]]
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=18, color="tab:blue", zorder=3)
        for t, acc, n in pts:
            ax.annotate(str(n), (t, acc), fontsize=7, xytext=(3, 2), textcoords="offset points")
        front, best = [], -math.inf
        for t, acc, _ in sorted(pts):
            if acc > best:
                front.append((t, acc))
                best = acc
        if len(front) > 1:
            ax.step(*zip(*front), where="post", color="grey", lw=1, label="frontier")
        ax.axvline(1000, color="red", lw=0.8, ls="--", label="1.0 s budget")
        ax.set_xscale("log")
        ticks = [t for t in (100, 200, 300, 500, 700, 1000, 1500, 2000, 3000, 5000)
                 if min(p[0] for p in pts) / 1.3 <= t <= max(p[0] for p in pts) * 1.3]
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.set_xlabel("end-to-end median, ms (log scale)")
        ax.set_ylabel("T@3, % of frames")
        ax.set_title(group)
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    key = axes[0][-1]
    key.axis("off")
    key.text(0.0, 1.0, "\n".join(f"{n:2d}  {s['config']}" for n, s in numbered), va="top", ha="left",
             fontsize=7, family="monospace", transform=key.transAxes)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
