"""`deco models bench`: onnxruntime timings, median of N runs after one warm-up."""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

from . import registry
from .detectors import OnnxDetector
from .features import Features
from .matchers import LightGlueMatcher
from .session import SessionConfig

IMAGE_SIZES = ((640, 480), (1024, 768))
POINT_COUNTS = ((1024, 1024), (1024, 2048))


def _median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _textured_image(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    # smooth noise at several scales: a realistic keypoint density, no data needed
    import cv2

    image = np.zeros((height, width), np.float32)
    for cell in (4, 16, 64):
        small = rng.random((height // cell + 1, width // cell + 1)).astype(np.float32)
        image += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    image = (image - image.min()) / (image.max() - image.min()) * 255
    return np.repeat(image.astype(np.uint8)[:, :, None], 3, axis=2)


def _random_features(n: int, size: tuple[int, int], rng: np.random.Generator) -> Features:
    desc = rng.standard_normal((n, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    xy = (rng.random((n, 2)) * np.array(size)).astype(np.float32)
    return Features(xy, rng.random(n).astype(np.float32), desc, size)


def run(reg: registry.ModelRegistry, num_keypoints: int, repeats: int, threads: int) -> list[dict]:
    config = SessionConfig(("cpu",), intra_op_threads=threads)
    rng = np.random.default_rng(0)
    rows = []
    for name in ("aliked-n16", "disk"):
        detector = OnnxDetector.from_registry(name, num_keypoints, config, reg)
        for w, h in IMAGE_SIZES:
            image = _textured_image(w, h, rng)
            seconds = _median_seconds(lambda: detector.detect(image), repeats)
            rows.append({"model": name, "input": f"{w}x{h} image, K={num_keypoints}", "median_s": round(seconds, 3)})
    for name in ("lightglue-aliked", "lightglue-disk"):
        matcher = LightGlueMatcher.from_registry(name, config=config, reg=reg)
        for n0, n1 in POINT_COUNTS:
            f0, f1 = _random_features(n0, (1024, 768), rng), _random_features(n1, (1024, 768), rng)
            seconds = _median_seconds(lambda: matcher.match(f0, f1), repeats)
            rows.append({"model": name, "input": f"{n0}x{n1} points", "median_s": round(seconds, 3)})
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    for row in rows:
        row.update({"repeats": repeats, "threads": threads or "default", "machine": machine})
    return rows


def format_table(rows: list[dict]) -> str:
    lines = [f"{'model':18s} {'input':28s} {'median (s)':>10s}"]
    lines += [f"{r['model']:18s} {r['input']:28s} {r['median_s']:10.3f}" for r in rows]
    lines.append(f"median of {rows[0]['repeats']} after one warm-up; {rows[0]['machine']}" if rows else "")
    return "\n".join(lines)
