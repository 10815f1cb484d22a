"""Where the tiles of a map of tiles lie, and a coarse surface of the whole map for
planning a flight across it, gathered while each tile's world is in memory (a world
of the whole map would not fit)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_tools.synth.raycast import FastHeightfieldTracer, HeightRaster

# Cell of the planning surface, at most: checking a footprint or the clearance needs no
# finer one, and a 10 km map at 2 m is 200 MB.
PLAN_CELL_M = 2.0


@dataclass(frozen=True)
class TileGrid:
    """``tiles`` x ``tiles`` squares of ``tile_m``, the middle one centred on the
    map's local origin (local ENU metres, tile (0, 0) in the north-west)."""

    tiles: int
    tile_m: float

    @property
    def half_m(self) -> float:
        return 0.5 * self.tiles * self.tile_m

    def offset(self, row: int, col: int) -> np.ndarray:
        """Tile (row, col)'s centre, the origin of its own world, in the map's frame."""
        c = self.tiles // 2
        return np.array([(col - c) * self.tile_m, -(row - c) * self.tile_m, 0.0])

    def tile_of(self, x: float, y: float) -> tuple[int, int]:
        """The tile holding local point (x, y) (the nearest at the map's border)."""
        col = int(np.clip(np.floor((x + self.half_m) / self.tile_m), 0, self.tiles - 1))
        row = int(np.clip(np.floor((self.half_m - y) / self.tile_m), 0, self.tiles - 1))
        return row, col

    def overlapping(self, west: float, east: float, south: float, north: float) -> list[tuple[int, int]]:
        """Tiles whose squares meet the box, row-major."""
        h, m = self.half_m, self.tile_m
        c0, c1 = (int(np.clip(np.floor((v + h) / m), 0, self.tiles - 1)) for v in (west, east))
        r0, r1 = (int(np.clip(np.floor((h - v) / m), 0, self.tiles - 1)) for v in (north, south))
        return [(r, c) for r in range(r0, r1 + 1) for c in range(c0, c1 + 1)]


@dataclass(frozen=True)
class MapSurface:
    """The whole map, coarse: the highest surface of each cell (so a footprint or a
    clearance checked on it holds on the true surface) and the terrain's mean."""

    tracer: FastHeightfieldTracer
    terrain: np.ndarray      # (n, n) float32, on the tracer's grid
    floor_m: float           # the lowest surface of the map

    def terrain_at(self, x: float, y: float) -> float:
        return terrain_at(self.tracer.raster, self.terrain, x, y)


def terrain_at(raster: HeightRaster, terrain: np.ndarray, x: float, y: float) -> float:
    """The terrain height of ``terrain`` (on ``raster``'s grid) at the cell of (x, y),
    the nearest cell off the grid."""
    r, c = raster.cell_of(x, y)
    n = terrain.shape
    return float(terrain[int(np.clip(r, 0, n[0] - 1)), int(np.clip(c, 0, n[1] - 1))])


class MapSurfaceBuilder:
    """Collects each tile's coarse surface (:meth:`add`, while its world exists)."""

    def __init__(self, grid: TileGrid, tile_cells: int, cell_m: float) -> None:
        self.grid = grid
        self.pool = max(k for k in range(1, tile_cells + 1)
                        if tile_cells % k == 0 and k * cell_m <= max(PLAN_CELL_M, cell_m))
        self.cells = tile_cells // self.pool
        side = grid.tiles * self.cells
        self.gsd = self.pool * cell_m
        self.top = np.full((side, side), np.nan, np.float32)
        self.terrain = np.zeros((side, side), np.float32)
        self.floor_m = np.inf
        self._added: set[tuple[int, int]] = set()

    def add(self, row: int, col: int, heights: np.ndarray, terrain: np.ndarray) -> None:
        """Tile (row, col)'s top-surface heights and terrain, both its world's full grid."""
        n, k = self.cells, self.pool
        if heights.shape != (n * k, n * k) or terrain.shape != heights.shape:
            raise ValueError(f"tile ({row}, {col}): heights {heights.shape} and terrain {terrain.shape}, "
                             f"expected {(n * k, n * k)}")
        win = np.s_[row * n:(row + 1) * n, col * n:(col + 1) * n]
        self.top[win] = heights.reshape(n, k, n, k).max(axis=(1, 3))
        self.terrain[win] = terrain.reshape(n, k, n, k).mean(axis=(1, 3))
        self.floor_m = min(self.floor_m, float(np.nanmin(heights)))
        self._added.add((row, col))

    def finish(self) -> MapSurface:
        missing = self.grid.tiles ** 2 - len(self._added)
        if missing:
            raise ValueError(f"{missing} of the map's {self.grid.tiles ** 2} tiles were never added")
        h = self.grid.half_m
        raster = HeightRaster(self.top, -h, h, self.gsd)
        return MapSurface(FastHeightfieldTracer(raster), self.terrain, self.floor_m)
