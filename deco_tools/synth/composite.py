"""Frames of a flight over a map of tiles, rendered one tile's world at a time.

Each tile's world holds the geometry of its own square only (its heightfield ends at
the square's edges, so a ray outside it hits nothing there). A frame is rendered in
every world whose square its footprint meets, with the camera moved into that world's
frame, and kept sample by sample in a z-buffer: a sample takes the colour of the
nearest hit over the worlds, which is the first hit in the map of all of them, and a
pixel's depth and surface class come from the same nearest hit of its centre ray.
The z-buffer lives in a scratch folder, so memory stays one world and one frame.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deco_core.camera import Intrinsics
from deco_tools.synth.mapsurface import TileGrid, terrain_at
from deco_tools.synth.render import FrameSamples, SceneRenderer
from deco_tools.synth.trajectory import border_pixels

_FOOTPRINT_MARGIN_M = 5.0


@dataclass(frozen=True)
class TileWorld:
    """What compositing needs of one tile's world (its own local frame)."""

    renderer: SceneRenderer
    terrain: np.ndarray      # (n, n) on the renderer's heightfield grid

    def terrain_at(self, x: float, y: float) -> float:
        return terrain_at(self.renderer.tracer.raster, self.terrain, x, y)


@dataclass(frozen=True)
class CompositeFrame:
    rgb: np.ndarray                 # (H, W, 3) uint8
    depth: np.ndarray               # (H, W) float32, NaN where nothing is hit
    surface_class: np.ndarray       # (H, W) uint8
    height_above_ground_m: float    # above the terrain of the tile under the camera
    render_s: float                 # summed over the worlds it was rendered in


def footprint_box(position: np.ndarray, R_wc: np.ndarray, intrinsics: Intrinsics, max_range: float,
                  floor_m: float) -> tuple[float, float, float, float]:
    """(west, east, south, north) bounding everything a frame can see: its rays run
    to the far range or down to the map's lowest surface, whichever comes first."""
    w, h = intrinsics.width, intrinsics.height
    grid = np.stack(np.meshgrid(np.linspace(0, w - 1, 16), np.linspace(0, h - 1, 12)), -1).reshape(-1, 2)
    d = intrinsics.rays(np.concatenate([border_pixels(intrinsics, 32), grid])) @ np.asarray(R_wc).T
    t = max_range / np.linalg.norm(d, axis=1)
    down = d[:, 2] < 0
    t[down] = np.minimum(t[down], (floor_m - position[2]) / d[down, 2])
    ends = position[:2] + np.maximum(t, 0.0)[:, None] * d[:, :2]
    xs, ys = np.append(ends[:, 0], position[0]), np.append(ends[:, 1], position[1])
    m = _FOOTPRINT_MARGIN_M
    return float(xs.min() - m), float(xs.max() + m), float(ys.min() - m), float(ys.max() + m)


def composite_frames(grid: TileGrid, positions: np.ndarray, R_wcs: list[np.ndarray], intrinsics: Intrinsics,
                     max_range: float, floor_m: float, world: Callable[[int, int], TileWorld],
                     first: tuple[tuple[int, int], TileWorld] | None = None, scratch_in: Path | None = None,
                     progress: Callable[[Iterator], Iterator] = iter) -> Iterator[CompositeFrame]:
    """The flight's frames, in order, composited over the tiles their footprints meet.
    ``world(row, col)`` builds a tile's world; ``first``, a tile whose world is already
    built, is rendered first (then dropped like the others). Every world is built once
    and dropped before the next; the frames come out after the last one."""
    boxes = [footprint_box(p, R, intrinsics, max_range, floor_m) for p, R in zip(positions, R_wcs)]
    frames_of: dict[tuple[int, int], list[int]] = {}
    for i, box in enumerate(boxes):
        for tile in grid.overlapping(*box):
            frames_of.setdefault(tile, []).append(i)
    order = sorted(frames_of)
    if first is not None and first[0] in frames_of:
        order.remove(first[0])
        order.insert(0, first[0])
    under = [grid.tile_of(p[0], p[1]) for p in positions]
    height = np.full(len(positions), np.nan)
    render_s = np.zeros(len(positions))
    held = first[1] if first is not None and first[0] == order[0] else None
    first = None  # a world handed in and not needed goes before another is built
    scratch = Path(tempfile.mkdtemp(prefix=".composite-", dir=scratch_in))
    try:
        for k, tile in enumerate(progress(order)):
            tw = held if k == 0 and held is not None else world(*tile)
            held = None
            off = grid.offset(*tile)
            for i in frames_of[tile]:
                t0 = time.perf_counter()
                samples = tw.renderer.render_samples(R_wcs[i], positions[i] - off, intrinsics)
                render_s[i] += time.perf_counter() - t0
                path = scratch / f"{i:06d}.npz"
                if path.exists():
                    samples = _load(path).nearest(samples)
                np.savez(path, rgb=samples.rgb, t=samples.t, depth=samples.depth,
                         surface_class=samples.surface_class)
                if under[i] == tile:
                    local = positions[i] - off
                    height[i] = positions[i][2] - tw.terrain_at(local[0], local[1])
            del tw
        for i in range(len(positions)):
            samples = _load(scratch / f"{i:06d}.npz")
            yield CompositeFrame(samples.image(), samples.depth, samples.surface_class, float(height[i]),
                                 float(render_s[i]))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _load(path: Path) -> FrameSamples:
    with np.load(path) as z:
        return FrameSamples(z["rgb"], z["t"], z["depth"], z["surface_class"])
