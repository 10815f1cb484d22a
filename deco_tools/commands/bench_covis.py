"""`deco bench-covis`: time the dense co-visibility prior (normals + a + morphology)."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from deco_core.attitude import Attitude, gravity_from_attitude
from deco_core.camera import Intrinsics
from deco_core.covis import CovisConfig, covisibility_map


def synthetic_depth(size: int, seed: int = 0) -> tuple[np.ndarray, Intrinsics]:
    """Ground plane seen at 45 degrees with box-shaped buildings and noise: a depth
    map with edges and creases, so every branch of the prior is exercised."""
    rng = np.random.default_rng(seed)
    intr = Intrinsics(fx=size * 0.8, fy=size * 0.8, cx=(size - 1) / 2, cy=(size - 1) / 2, width=size, height=size)
    v = (np.arange(size) - intr.cy) / intr.fy
    s = np.sin(np.radians(45.0))
    c = np.cos(np.radians(45.0))
    # Ground at height -100 for a camera pitched 45 deg: depth = h / (s + v c).
    depth = np.broadcast_to((100.0 / (s + v * c))[:, None], (size, size)).astype(np.float32).copy()
    for _ in range(20):
        x0, y0 = rng.integers(0, size - 40, 2)
        w, h = rng.integers(10, 40, 2)
        depth[y0:y0 + h, x0:x0 + w] *= np.float32(rng.uniform(0.6, 0.95))
    depth *= (1 + 0.002 * rng.standard_normal(depth.shape)).astype(np.float32)
    return depth, intr


def run(size: int, runs: int) -> dict:
    depth, intr = synthetic_depth(size)
    g = gravity_from_attitude(Attitude(0.0, 45.0, 0.0))
    params = CovisConfig()
    covisibility_map(depth, intr, g, params)  # warm-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        covisibility_map(depth, intr, g, params)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"size": size, "runs": runs, "median_ms": float(np.median(times)), "min_ms": float(np.min(times))}


def _main(args: argparse.Namespace) -> int:
    result = run(args.size, args.runs)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"co-visibility prior {args.size}x{args.size}: median {result['median_ms']:.1f} ms "
              f"(min {result['min_ms']:.1f} ms) over {args.runs} runs")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bench-covis", help="time the co-visibility prior on a synthetic depth map")
    p.add_argument("--size", type=int, default=518, help="depth map side in pixels (default 518)")
    p.add_argument("--runs", type=int, default=20, help="timed runs (default 20)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_main)
