"""A bounded least-recently-used cache of raster tiles: the windows a map reads from a
raster too large to hold whole are assembled from fixed, aligned tiles kept here, so
that neighbouring and repeated windows (a flight's successive patches) decode each
tile once, and the memory held never exceeds the budget."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np


class TileCache:
    """Tiles keyed by (tile row, tile col), evicted oldest-used first once their bytes
    exceed ``budget_bytes``. ``load(row, col)`` makes a tile the cache lacks."""

    def __init__(self, budget_bytes: int, load: Callable[[int, int], np.ndarray]):
        self.budget_bytes = int(budget_bytes)
        self._load = load
        self._tiles: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self.nbytes = 0
        self.loads = 0

    def get(self, row: int, col: int) -> np.ndarray:
        key = (row, col)
        tile = self._tiles.get(key)
        if tile is not None:
            self._tiles.move_to_end(key)
            return tile
        tile = self._load(row, col)
        self.loads += 1
        if tile.nbytes > self.budget_bytes:
            return tile  # larger than the whole budget: used once, never held
        self._tiles[key] = tile
        self.nbytes += tile.nbytes
        while self.nbytes > self.budget_bytes:
            _, old = self._tiles.popitem(last=False)
            self.nbytes -= old.nbytes
        return tile

    def __len__(self) -> int:
        return len(self._tiles)
