"""`deco models bench`: onnxruntime timings, median of N runs after one warm-up, on the
configured providers (CPU, CUDA, TensorRT; unavailable ones fall back to CPU, logged),
with the sessions the localizer makes by default (models.*: no spinning threads, one
shared arena)."""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time
from dataclasses import replace

import numpy as np

from deco_core.assembly import session_config
from deco_core.config import LocalizerConfig
from deco_core.models import pipelines, registry
from deco_core.models.detectors import OnnxDetector
from deco_core.models.features import Features
from deco_core.models.matchers import LightGlueMatcher
from deco_core.models.session import SessionConfig

IMAGE_SIZES = ((640, 480), (1024, 768))
POINT_COUNTS = ((1024, 1024), (1024, 2048))
SPLIT_DESCRIBED = 512
SPLIT_SIZES = ((384, 288),) + IMAGE_SIZES
"""A tracked frame (tracking.query_edge) and the camera sizes."""


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _median_seconds(fn, repeats: int) -> tuple[float, float]:
    """Median wall and process CPU seconds; CPU time shows the work when other
    processes share the cores (it includes onnxruntime's spin-waiting)."""
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), _cpu_seconds()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(_cpu_seconds() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def _textured_image(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    # smooth noise at several scales: a realistic keypoint density, no data needed
    import cv2

    image = np.zeros((height, width), np.float32)
    for cell in (4, 16, 64):
        small = rng.random((height // cell + 1, width // cell + 1)).astype(np.float32)
        image += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    image = (image - image.min()) / (image.max() - image.min()) * 255
    return np.repeat(image.astype(np.uint8)[:, :, None], 3, axis=2)


def _random_features(n: int, size: tuple[int, int], dim: int, rng: np.random.Generator) -> Features:
    desc = rng.standard_normal((n, dim)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    xy = (rng.random((n, 2)) * np.array(size)).astype(np.float32)
    return Features(xy, rng.random(n).astype(np.float32), desc, size)


def run(
    reg: registry.ModelRegistry, num_keypoints: int, repeats: int, threads: int, names: list[str] | None = None,
    providers: tuple[str, ...] = ("cpu",), layers: int = 0, precision: str = "fp32",
) -> list[dict]:
    """Time `names` (default: every exported model) on the first usable of
    ``providers`` (CPU fallback, logged); ``layers`` / ``precision`` pick the
    truncated / quantised variants (layers applies to matchers)."""
    for name in names or ():
        registry.spec(name)
    names = list(names or registry.MODELS)
    config = replace(session_config(LocalizerConfig()), providers=tuple(providers), intra_op_threads=threads)
    rng = np.random.default_rng(0)
    rows = []
    for name in (n for n in names if registry.spec(n).kind == "detector"):
        detector = OnnxDetector.from_registry(name, num_keypoints, config, reg, precision=precision)
        for w, h in IMAGE_SIZES:
            image = _textured_image(w, h, rng)
            wall, cpu = _median_seconds(lambda: detector.detect(image), repeats)
            rows.append({"model": name, "variant": precision, "input": f"{w}x{h} image, K={num_keypoints}",
                         "providers": detector.session.get_providers()[0], "median_s": round(wall, 3),
                         "median_cpu_s": round(cpu, 3)})
        rows += _split_rows(name, num_keypoints, config, reg, repeats, rng) if precision == "fp32" else []
    for name in (n for n in names if registry.spec(n).kind == "matcher"):
        matcher = LightGlueMatcher.from_registry(name, config=config, reg=reg, layers=layers, precision=precision)
        for n0, n1 in POINT_COUNTS:
            dim = matcher.descriptor_dim
            f0, f1 = (_random_features(n, (1024, 768), dim, rng) for n in (n0, n1))
            wall, cpu = _median_seconds(lambda: matcher.match(f0, f1), repeats)
            variant = f"{precision}, {layers} layers" if layers else precision
            rows.append({"model": name, "variant": variant, "input": f"{n0}x{n1} points",
                         "providers": matcher.session.get_providers()[0], "median_s": round(wall, 3),
                         "median_cpu_s": round(cpu, 3)})
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    for row in rows:
        row.update({"repeats": repeats, "threads": threads or "default", "machine": machine, "load_average": load})
    return rows


def _split_rows(name: str, num_keypoints: int, config: SessionConfig, reg: registry.ModelRegistry, repeats: int,
                rng: np.random.Generator) -> list[dict]:
    """The split export, when cached (`deco models export NAME --split`): candidates and
    SPLIT_DESCRIBED of them described, as one localizer pass asks."""
    if not pipelines.detector(name).split:
        return []
    try:
        detector = OnnxDetector.from_registry(name, num_keypoints, config, reg, split=True)
    except registry.ModelNotFoundError:
        return []
    rows = []
    for w, h in SPLIT_SIZES:
        image = _textured_image(w, h, rng)

        def one_pass():
            candidates = detector.detect_candidates(image)
            candidates.subset(np.arange(min(SPLIT_DESCRIBED, len(candidates))))

        wall, cpu = _median_seconds(one_pass, repeats)
        rows.append({"model": name, "variant": f"split, {SPLIT_DESCRIBED} described",
                     "input": f"{w}x{h} image, K={num_keypoints}", "providers": detector.providers[0],
                     "median_s": round(wall, 3), "median_cpu_s": round(cpu, 3)})
    return rows


def format_table(rows: list[dict]) -> str:
    lines = [f"{'model':18s} {'variant':20s} {'input':28s} {'provider':26s} {'wall (s)':>9s} {'cpu (s)':>8s}"]
    lines += [f"{r['model']:18s} {r['variant']:20s} {r['input']:28s} {r['providers']:26s} {r['median_s']:9.3f} "
              f"{r['median_cpu_s']:8.3f}" for r in rows]
    if rows:
        lines.append(f"medians of {rows[0]['repeats']} after one warm-up; {rows[0]['machine']}; "
                     f"load average at the end {rows[0]['load_average']}")
    return "\n".join(lines)
