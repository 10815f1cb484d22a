"""A conventional (not true) orthophoto: a mosaic of perspective photos, each
rectified onto the bare terrain, so that whatever stands above the ground leans away
from its photo's nadir (roofs displaced, facades showing) and the mosaic's cells meet
at seams where the lean and the exposure jump."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from deco_tools.synth.render import SceneRenderer


@dataclass(frozen=True)
class Mosaic:
    centres: np.ndarray      # (K, 2) local x, y of the photos' nadir points
    labels: np.ndarray       # (n, n) int32: the photo each ortho pixel comes from


def plan_mosaic(west: float, north: float, size_m: float, gsd: float, spacing_m: float,
                rng: np.random.Generator) -> Mosaic:
    """Photo nadirs on a jittered grid of ``spacing_m``; each ortho pixel is taken from
    the nearest (the mosaic's seams are the cells' borders)."""
    k = max(1, int(np.ceil(size_m / spacing_m - 1e-9)))
    step = size_m / k
    gx, gy = np.meshgrid((np.arange(k) + 0.5) * step, (np.arange(k) + 0.5) * step)
    centres = np.stack([west + gx.ravel(), north - gy.ravel()], 1) + rng.uniform(-0.15, 0.15, (k * k, 2)) * step
    n = int(round(size_m / gsd))
    xs = west + (np.arange(n) + 0.5) * gsd
    ys = north - (np.arange(n) + 0.5) * gsd
    best = np.full((n, n), np.inf)
    labels = np.zeros((n, n), np.int32)
    for i, (cx, cy) in enumerate(centres):
        d = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2
        closer = d < best
        best[closer] = d[closer]
        labels[closer] = i
    return Mosaic(centres, labels)


def conventional_ortho(renderer: SceneRenderer, ground: np.ndarray, west: float, north: float, gsd: float,
                       mosaic: Mosaic, height_m: float) -> np.ndarray:
    """(n, n, 3) float RGB: each pixel's ground point (``ground``: the bare terrain at
    the pixel centres) seen from its photo, ``height_m`` above the mean ground over
    the photo's nadir: the first surface on that ray (a roof, a facade, a crown) is
    what the pixel shows."""
    n = ground.shape[0]
    xs = west + (np.arange(n) + 0.5) * gsd
    ys = north - (np.arange(n) + 0.5) * gsd
    z_flight = float(np.mean(ground)) + height_m
    # no haze in an ortho, and no far clip within the photo
    shading = replace(renderer.shading, haze_distance_m=1e12, max_range_m=20.0 * height_m)
    out = np.empty((n * n, 3), np.float32)
    labels = mosaic.labels.ravel()
    gx = np.broadcast_to(xs[None, :], (n, n)).ravel()
    gy = np.broadcast_to(ys[:, None], (n, n)).ravel()
    gz = ground.ravel()
    for i, (cx, cy) in enumerate(mosaic.centres):
        idx = np.flatnonzero(labels == i)
        if idx.size == 0:
            continue
        origin = np.array([cx, cy, z_flight])
        rays = np.stack([gx[idx] - cx, gy[idx] - cy, gz[idx] - z_flight], 1)
        out[idx] = renderer.render_rays(origin, rays, height_m / gsd, shading)
    return out.reshape(n, n, 3)


def seam_gains(count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) per-photo colour gains: exposure and white balance differ per photo."""
    return (rng.uniform(0.88, 1.12, (count, 1)) * rng.uniform(0.95, 1.05, (count, 3))).astype(np.float32)
