"""Analytic scenes for the core tests: depth maps ray-cast in closed form against
planes, with the project's attitude convention."""

from __future__ import annotations

import numpy as np

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics


def make_intrinsics(width: int = 320, height: int = 240, f: float = 300.0) -> Intrinsics:
    return Intrinsics(fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)


def world_rays(intr: Intrinsics, attitude: Attitude) -> np.ndarray:
    """(H, W, 3) world directions of the pixel rays with camera z = 1, so the ray
    parameter of a hit equals its z-depth."""
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays_c = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], axis=-1)
    return rays_c @ camera_to_world(attitude).T


def cast_planes(intr: Intrinsics, attitude: Attitude, centre, planes) -> tuple[np.ndarray, np.ndarray]:
    """Depth of the nearest hit among ``planes`` = [(normal, offset, accept(points)->bool mask)],
    plane n.X = offset. Returns (depth with NaN on miss, index of the plane hit or -1)."""
    d = world_rays(intr, attitude)
    c = np.asarray(centre, float)
    depth = np.full(d.shape[:2], np.inf)
    label = np.full(d.shape[:2], -1)
    for i, (n, offset, accept) in enumerate(planes):
        n = np.asarray(n, float)
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (offset - c @ n) / denom
        hit = c + t[..., None] * d
        good = (t > 0) & np.isfinite(t) & accept(hit) & (t < depth)
        depth[good] = t[good]
        label[good] = i
    depth[~np.isfinite(depth)] = np.nan
    return depth.astype(np.float32), label


def ground_and_wall(intr: Intrinsics, pitch: float = 45.0, altitude: float = 100.0, wall_y: float = 100.0,
                    wall_height: float = 1000.0):
    """Camera looking North at ``pitch``; ground z = 0 and a wall facing the camera
    at y = wall_y. Returns (depth, label: 0 ground, 1 wall, -1 sky)."""
    planes = [
        ((0, 0, 1), 0.0, lambda p: p[..., 1] <= wall_y),
        ((0, 1, 0), wall_y, lambda p: (p[..., 2] >= 0) & (p[..., 2] <= wall_height)),
    ]
    return cast_planes(intr, Attitude(0.0, pitch, 0.0), (0.0, 0.0, altitude), planes)
