"""The benchmark harness behind `deco bench` and `deco demo`: baseline and DECO on the
same frames in one run, side by side, each DECO row with its paired statistics
against the baseline (deco_tools.paired: frames won and lost, sign test, bootstrap
intervals).

Every frame is localized by the baseline first and then by DECO with each requested
depth source; rows that run the same models share them, one reference-feature cache
and the frame's detections (deco_core.assembly), so reference tiles and the image are
detected once, in the baseline row: compare the other stages across modes, and read
"reference" and "detect" from the baseline row.

Each frame is localized from its own prior draw (tracking.guided off) unless the run
is a sequence: then every row tracks frame to frame from the pose its own last fixes
predict (tracking.guided on), the prior draw serving when it relocalizes, and reports
how many frames were tracked, relocalized and fully localized.

``run_scenes`` fans the frames of many scenes out over a Dask cluster
(deco_tools.distributed): the same rows as the serial run, but for their times.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from deco_core.config import (DEPTH_SOURCES, ConfigError, LocalizerConfig, from_dict, merge_config, read_config_file,
                              to_dict)
from deco_core.assembly import SharedSessions, build_localizer
from deco_core.stages import Stage, stage_key
from deco_tools.dataset import load_scene
from deco_tools.distributed import ClusterSpec, dask_client, fan_out, on_worker, worker_config
from deco_tools.evaluate import (MemoDetector, PriorNoise, charge_reused_detections, frame_from_record, outcome,
                                 require_recorded_priors, scene_reference_map, stage_medians, tracked_stage_medians)
from deco_tools.metrics import FrameOutcome, Summary, summarize
from deco_tools.paired import compare, comparison_from_json, format_comparison


ROW_PARTS = ("check", "refine", "track")
TRACKING = ("tracked", "relocalized", "full")
"""LocalizationResult.tracking: the counts a sequence row reports."""
DETECTIONS_PER_FRAME = 4
"""The images a frame's rows detect (models.query_edge, the full-size first pass,
tracking.query_edge): all remembered until the next frame."""
FRAMES_PER_TASK = 4
"""Consecutive frames share reference tiles, which each worker detects once for itself."""
ROW_GRAMMAR = ("SOURCE[+check][+refine][+track] (SOURCE: onnx, onnx:MODEL.onnx, dsm_render, oracle), or refine, "
               "each optionally @CONFIG.yaml")


def row_overrides(spec: str) -> dict:
    """The configuration of a DECO bench row named ``spec``: SOURCE[+check][+refine]
    [+track] (the depth source, the do-no-harm depth check, the refined second pass, DSM
    renders from the last fixes carried to the frame) or ``refine`` alone (a
    baseline first pass, then the DSM rendered at its pose). Parts left out are off
    whatever the base configuration says, so a row's name is all of it. SOURCE
    ``onnx:FILE`` runs the depth network FILE (with the base's ``depth.onnx_preset``),
    so two networks meet on the same frames in one run. A suffix ``@FILE.yaml``
    overrides the row's configuration further with that file (applied last), so two
    settings of any option meet on the same frames and against one baseline."""
    spec, _, config_file = spec.partition("@")
    extra = read_config_file(Path(config_file)) if config_file else {}
    return merge_config(_part_overrides(spec), extra)


def _part_overrides(spec: str) -> dict:
    source, *parts = spec.split("+")
    model = {}
    if source.startswith("onnx:"):
        source, path = "onnx", source[len("onnx:"):]
        if not Path(path).is_file():
            raise ValueError(f"bench row {spec!r}: no depth model file {path!r}")
        model = {"onnx_model": path}
    if source == "refine" and not parts:
        return {"depth": {"source": "dsm_render"}, "depth_check": {"enabled": False},
                "refine": {"enabled": True, "first_pass": "baseline"}, "tracking": {"enabled": False}}
    if source not in DEPTH_SOURCES:
        raise ValueError(f"bench row {spec!r}: unknown depth source {source!r}; rows are {ROW_GRAMMAR}")
    unknown = [p for p in parts if p not in ROW_PARTS]
    if unknown or len(set(parts)) != len(parts):
        raise ValueError(f"bench row {spec!r}: unknown or repeated part {(unknown or parts)[0]!r}; rows are "
                         f"{ROW_GRAMMAR}")
    if "check" in parts and source != "onnx":
        raise ValueError(f"bench row {spec!r}: the depth check tests a learned co-visibility map; it applies to "
                         "onnx only")
    return {"depth": {"source": source, **model}, "depth_check": {"enabled": "check" in parts},
            "refine": {"enabled": "refine" in parts, "first_pass": "depth"}, "tracking": {"enabled": "track" in parts}}


def row_name(config: LocalizerConfig) -> str:
    """The bench row name of a DECO configuration (the inverse of ``row_overrides``)."""
    if config.refine.enabled and config.refine.first_pass == "baseline":
        return "refine"
    check = config.depth_check.enabled and config.depth.source == "onnx"
    source = f"onnx:{config.depth.onnx_model}" if config.depth.source == "onnx" and config.depth.onnx_model \
        else config.depth.source
    parts = [source] + ["check"] * check + ["refine"] * config.refine.enabled + \
        ["track"] * (config.tracking.enabled and config.depth.source == "dsm_render")
    return "+".join(parts)


def row_config(base: LocalizerConfig, spec: str) -> LocalizerConfig:
    try:
        return from_dict({**merge_config(to_dict(base), row_overrides(spec)), "mode": "deco"})
    except ConfigError as exc:
        raise ValueError(f"bench row {spec!r}: {exc}") from None


@dataclass(frozen=True)
class BenchRun:
    """One comparison: the baseline and DECO with each depth source, same frames."""

    config: LocalizerConfig
    rows: tuple[str, ...] = ()
    """The DECO rows (``row_overrides``); empty: one row, the configuration itself in
    DECO mode (named by ``row_name``)."""
    noise: PriorNoise = PriorNoise()
    frames: int = 0
    """Use only the first N frames (0: all)."""
    sequence: bool = False
    """Track frame to frame (tracking.enabled and tracking.guided on in every row);
    otherwise frames are independent (tracking.guided off)."""


def sequence_config(config: LocalizerConfig, sequence: bool) -> LocalizerConfig:
    """``config`` with the tracking a bench run needs: frame-to-map tracking in a
    sequence, none otherwise (tracking.enabled, the DSM renders from carried fixes, as
    the row says)."""
    tracking = {"enabled": True, "guided": True} if sequence else {"guided": False}
    return from_dict(merge_config(to_dict(config), {"tracking": tracking}))


def run_scene(scene_dir: str | Path, run: BenchRun) -> list[dict]:
    """The rows of one scene, its frames localized here, in order."""
    scene = load_scene(scene_dir)
    bench = _SceneBench(scene, run)
    results = _merge(part for _, part in fan_out(None, bench.localize, [(r,) for r in bench.records],
                                                 [1] * len(bench.records), f"bench {scene_dir}", "frame"))
    return _rows(str(scene_dir), scene, run, results)


def run_scenes(scene_dirs: list[str | Path], run: BenchRun, cluster: ClusterSpec | None = None,
               frames_per_task: int = FRAMES_PER_TASK) -> list[dict]:
    """The rows of every scene, in order. With a cluster the frames fan out over its
    workers, ``frames_per_task`` consecutive frames a task (a sequence's frames depend
    on each other: one task each), and the client puts the results back in frame order:
    the rows are those of ``run_scene``, their times excepted (each worker runs on one
    thread, beside the others)."""
    if cluster is None:
        if run.noise.source == "scene":   # every scene's priors before the first is run
            for scene_dir in scene_dirs:
                _records(load_scene(scene_dir), run)
        return [row for scene_dir in scene_dirs for row in run_scene(scene_dir, run)]
    scenes = [load_scene(d) for d in scene_dirs]
    tasks, owner = [], []
    for i, (scene_dir, scene) in enumerate(zip(scene_dirs, scenes)):
        n = len(_records(scene, run))
        size = n if run.sequence else frames_per_task
        for start in range(0, n, size):
            tasks.append((str(scene_dir), run, start, min(start + size, n)))
            owner.append(i)
    parts: list = [None] * len(tasks)
    with dask_client(cluster) as client:
        for i, part in fan_out(client, _localize_on_worker, tasks, [t[3] - t[2] for t in tasks], "bench", "frame"):
            parts[i] = part
    return [row for i, (scene_dir, scene) in enumerate(zip(scene_dirs, scenes))
            for row in _rows(str(scene_dir), scene, run, _merge(p for p, o in zip(parts, owner) if o == i))]


def _records(scene, run: BenchRun) -> list:
    records = scene.frames[: run.frames] if run.frames else scene.frames
    if run.noise.source == "scene":
        require_recorded_priors(scene, records)
    return records


class _SceneBench:
    """The baseline and DECO localizers of one scene's run, sharing models and caches,
    and the frames they run."""

    def __init__(self, scene, run: BenchRun):
        base_config = run.config
        own = base_config.with_mode("deco")
        self.specs = list(run.rows) or [row_name(own)]
        self.records = _records(scene, run)
        self.noise = run.noise
        refmap = scene_reference_map(scene, base_config)
        # every row of a frame runs before the next frame: the memo needs only that frame
        shared = SharedSessions(refmap, query_detector=partial(MemoDetector, keep=DETECTIONS_PER_FRAME))
        self.baseline = build_localizer(sequence_config(base_config.with_mode("baseline"), run.sequence), refmap,
                                        shared)
        self.decos = {spec: build_localizer(sequence_config(row_config(base_config, spec) if run.rows else own,
                                                            run.sequence), refmap, shared)
                      for spec in self.specs}

    def localize(self, *records) -> dict[tuple[str, str], list]:
        """Each row's results of ``records``, frame by frame."""
        results: dict[tuple[str, str], list] = {("baseline", "none"): []}
        results.update({("deco", d): [] for d in self.specs})
        with_depth = any(s.split("+")[0] == "oracle" for s in self.specs)
        for record in records:
            frame = frame_from_record(record, self.noise, with_depth=with_depth)
            results[("baseline", "none")].append(charge_reused_detections(self.baseline.localize(frame),
                                                                         self.baseline.detector))
            for spec, loc in self.decos.items():
                results[("deco", spec)].append(charge_reused_detections(loc.localize(frame), loc.detector,
                                                                         loc.track_detector))
        return results


def _localize_on_worker(scene_dir: str, run: BenchRun, start: int, stop: int) -> dict[tuple[str, str], list]:
    """Frames [start, stop) of a scene's run, on a worker that keeps its localizers for the next task."""
    def make() -> _SceneBench:
        return _SceneBench(load_scene(scene_dir), replace(run, config=worker_config(run.config)))

    return on_worker(("bench", scene_dir, run), make, lambda bench: bench.localize(*bench.records[start:stop]))


def _merge(parts) -> dict[tuple[str, str], list]:
    """Consecutive frames' results, row by row."""
    results: dict[tuple[str, str], list] = {}
    for part in parts:
        for key, res in part.items():
            results.setdefault(key, []).extend(res)
    return results


def _rows(scene_name: str, scene, run: BenchRun, results: dict[tuple[str, str], list]) -> list[dict]:
    rows = []
    by_stamp = {r.stamp_ns: r for r in scene.frames}
    outcomes = {key: [outcome(r, by_stamp[r.stamp_ns]) for r in res] for key, res in results.items()}
    for (mode, depth), res in results.items():
        row = {
            "scene": scene_name, "mode": mode, "depth": depth, "prior_source": run.noise.source,
            **_summary_json(summarize(outcomes[(mode, depth)])),
            "stage_ms": tracked_stage_medians(res) if run.sequence else stage_medians(res),
            "mean_inliers": _nan_to_none(_mean([r.num_inliers for r in res if r.reached_pnp])),
            "per_frame": [frame_json(o) for o in outcomes[(mode, depth)]],
        }
        if run.sequence:
            row.update({t: sum(r.tracking == t for r in res) for t in TRACKING})
            row["track_lost"] = [r.track_lost for r in res if r.tracking == "relocalized"]
        if mode != "baseline":
            checks = [r.depth_check for r in res if r.depth_check is not None]
            row["depth_check"] = {"checked": len(checks), "fired": sum(c.fired for c in checks)}
            grounds = [r.ground_prior for r in res if r.ground_prior is not None]
            row["ground_prior"] = {"ran": len(grounds), "applied": sum(g.applied for g in grounds)}
            row["refined_fixes"] = sum(r.success and r.fix_pass == "refined" for r in res)
            row["paired"] = _json_safe(compare(outcomes[("baseline", "none")], outcomes[(mode, depth)]).to_json())
        rows.append(row)
    return rows


def _summary_json(s: Summary) -> dict:
    """The accuracy fields of a bench row."""
    return {"frames": s.frames, "localized": s.localized, "t1": s.t1, "t3": s.t3,
            "inlier_ratio": _nan_to_none(s.inlier_ratio), "median_error_m": _nan_to_none(s.median_error_m),
            "within_1sigma": _nan_to_none(s.within_1sigma), "within_2sigma": _nan_to_none(s.within_2sigma)}


def frame_json(o: FrameOutcome) -> dict:
    """What the paired statistics need of one frame, for pooling rows across scenes and runs."""
    return {"success": o.success, "estimate_xy": None if o.estimate_xy is None else [float(v) for v in o.estimate_xy],
            "truth_xy": None if o.truth_xy is None else [float(v) for v in o.truth_xy], "reached_pnp": o.reached_pnp,
            "inlier_ratio": _nan_to_none(o.inlier_ratio),
            "covariance_xy": None if o.covariance_xy is None else np.asarray(o.covariance_xy, float).tolist()}


def frame_from_json(d: dict) -> FrameOutcome:
    ratio = d["inlier_ratio"]
    cov = d.get("covariance_xy")
    return FrameOutcome(bool(d["success"]), None if d["estimate_xy"] is None else tuple(d["estimate_xy"]),
                        None if d["truth_xy"] is None else tuple(d["truth_xy"]), bool(d["reached_pnp"]),
                        float("nan") if ratio is None else float(ratio), None if cov is None else np.asarray(cov))


def pooled_rows(rows: list[dict]) -> list[dict]:
    """Each row of several scenes' runs pooled over all their frames, with the paired
    comparison against the pooled baseline (more frames: narrower intervals). Empty for
    one scene; a row missing from any scene is not pooled."""
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    if len(scenes) < 2:
        return []
    keys = list(dict.fromkeys((r["mode"], r["depth"]) for r in rows))
    by_key = {k: [r for r in rows if (r["mode"], r["depth"]) == k] for k in keys}
    keys = [k for k in keys if len(by_key[k]) == len(scenes)]
    frames = {k: [frame_from_json(f) for r in by_key[k] for f in r["per_frame"]] for k in keys}
    pooled = []
    for key in keys:
        row = {"scene": f"pooled ({len(scenes)} scenes)", "scenes": scenes, "mode": key[0], "depth": key[1],
               "prior_source": by_key[key][0].get("prior_source"), **_summary_json(summarize(frames[key])),
               "stage_ms": {}, "mean_inliers": None}
        if all(TRACKING[0] in r for r in by_key[key]):
            row.update({t: sum(r[t] for r in by_key[key]) for t in TRACKING})
        if key[0] != "baseline" and ("baseline", "none") in frames:
            row["paired"] = _json_safe(compare(frames[("baseline", "none")], frames[key]).to_json())
        pooled.append(row)
    return pooled


def format_table(rows: list[dict]) -> str:
    head = f"{'scene':28s} {'mode':9s} {'depth':17s} {'frames':>6s} {'loc':>4s} {'T@1':>6s} {'T@3':>6s} " \
           f"{'IR %':>6s} {'inl':>5s} {'med m':>6s} {'1sig':>5s} {'2sig':>5s} {'ms/frame':>8s}"
    lines = [head, "-" * len(head)]
    fmt = lambda v, spec: "   n/a" if v is None else format(v, spec)
    for r in rows:
        lines.append(
            f"{r['scene'][-28:]:28s} {r['mode']:9s} {r['depth']:17s} {r['frames']:6d} {r['localized']:4d} "
            f"{r['t1']:6.1f} {r['t3']:6.1f} {fmt(r['inlier_ratio'], '6.1f')} {fmt(r.get('mean_inliers'), '5.0f')} "
            f"{fmt(r['median_error_m'], '6.2f')} "
            f"{fmt(r['within_1sigma'], '5.0f')} {fmt(r['within_2sigma'], '5.0f')} {r['stage_ms'].get('total', 0):8.0f}"
        )
    paired = [r for r in rows if "paired" in r]
    if paired:
        lines.append("")
        lines.append("against the baseline on the same frames: frames won/lost within 1 m and 3 m (exact sign test), "
                     "differences in points with bootstrap 95 % intervals (* : excludes 0)")
        for r in paired:
            lines.append("  " + format_comparison(f"{r['scene'][-28:]} {r['mode']} {r['depth']}",
                                                  comparison_from_json(r["paired"])))
    checked = [r for r in rows if r.get("depth_check", {}).get("checked") or r.get("refined_fixes")]
    if checked:
        lines.append("")
        lines.append("do-no-harm depth check (frames checked / fired: baseline ranking) and fixes from the refined pass")
        for r in checked:
            g = r["depth_check"]
            ground = r.get("ground_prior", {})
            terrain = f", ground prior applied {ground['applied']}/{ground['ran']}" if ground.get("ran") else ""
            lines.append(f"  {r['scene'][-28:]} {r['mode']} {r['depth']}: depth check fired {g['fired']}/{g['checked']}, "
                         f"refined fixes {r['refined_fixes']}/{r['localized']}{terrain}")
    sequence = [r for r in rows if TRACKING[0] in r]
    if sequence:
        lines.append("")
        lines.append("sequence (frames in order, tracked from the row's own last fixes): frames tracked / relocalized "
                     "(track lost, full pipeline) / full (no track to try), median ms of a tracked frame and of the others")
        for r in sequence:
            ms = r["stage_ms"]
            lines.append(f"  {r['scene'][-28:]} {r['mode']} {r['depth']}: tracked {r['tracked']}, relocalized "
                         f"{r['relocalized']}, full {r['full']}; ms tracked {fmt(ms.get('track.total'), '.0f').strip()}, "
                         f"others {fmt(ms.get('total'), '.0f').strip()}")
    stages = sorted({k for r in rows for k in r["stage_ms"]} - {stage_key(Stage.TOTAL)})
    lines.append("")
    lines.append("median stage times (ms): " + ", ".join(stages))
    for r in rows:
        if not r["stage_ms"]:
            continue
        lines.append(f"  {r['mode']:9s} {r['depth']:17s} " + " ".join(f"{k}={r['stage_ms'][k]:.0f}" for k in stages if k in r["stage_ms"]))
    return "\n".join(lines)


def _mean(values: list) -> float:
    return float(sum(values) / len(values)) if values else float("nan")


def _json_safe(value):
    """NaN -> None throughout (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return _nan_to_none(value)


def _nan_to_none(x: float):
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else x
