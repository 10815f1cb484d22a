"""Conventional orthophotos: what the ortho is, and the reference points that stand on
something the ortho has leaned.

A conventional (not true) orthophoto is rectified onto the bare terrain: whatever stands
above the ground (a roof, a tree crown) is displaced radially from its survey photo's
nadir by its height times that distance over the survey's flying height (photos 600 m
up: a 20 m roof 2-6 m). Lifted with the DSM's height at its displaced ortho position,
such a reference keypoint is metres from its true place, and PnP is pulled by as much;
a keypoint on the ground is exact. On a conventional ortho the lift therefore keeps only
the reference points at most ``map.lean_max_height_m`` above the local terrain: the DSM's
morphological opening over ``map.lean_terrain_window_m``, which removes what is
narrower than the window (buildings, trees) and keeps slopes.

What the ortho is comes from ``map.ortho_kind`` when it is not auto (the user knows:
a national ortho is conventional unless sold as a true ortho), else the ortho GeoTIFF's
``ORTHO_KIND`` tag (``deco synth`` writes it for a conventional one), else true (an
OpenDroneMap orthophoto is made from its own surface model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from deco_core.config import LocalizerConfig, MapConfig
from deco_core.rasterlayout import kind_tag
from deco_core.refmap import ReferenceMap

ORTHO_KIND_TAG = "ORTHO_KIND"
ORTHO_KINDS = ("true", "conventional")
TERRAIN_CELL_M = 0.5
"""The opening runs on the DSM at this cell or the DSM's own, whichever is coarser: a
roof's height needs no finer grid, and a 50 m window stays a small kernel."""


@dataclass(frozen=True)
class OrthoKind:
    kind: str
    """true | conventional."""
    source: str
    """config | tag | default: what decided."""


def ortho_kind(ortho_path: str | Path, params: MapConfig) -> OrthoKind:
    """What the orthophoto at ``ortho_path`` is (see the module)."""
    if params.ortho_kind != "auto":
        return OrthoKind(params.ortho_kind, "config")
    tag = kind_tag(ortho_path, ORTHO_KIND_TAG, ORTHO_KINDS)
    if tag is not None:
        return OrthoKind(tag, "tag")
    return OrthoKind("true", "default")


def configure_for_ortho(config: LocalizerConfig, kind: OrthoKind) -> LocalizerConfig:
    """The configuration with ``map.ortho_kind`` resolved to ``kind``."""
    return replace(config, map=replace(config.map, ortho_kind=kind.kind))


def checks_lean(config: LocalizerConfig) -> bool:
    """The lift drops reference points above the terrain (a resolved conventional ortho)."""
    return config.map.ortho_kind == "conventional" and config.map.lean_max_height_m > 0


def height_above_terrain(refmap: ReferenceMap, xy: np.ndarray, z: np.ndarray, window_m: float,
                         buffer_m: float = 0.0) -> np.ndarray:
    """Height of the DSM heights ``z`` at local points ``xy`` (N, 2) above the local
    terrain, the DSM's opening over a square of ``window_m``, or of the highest DSM
    within ``buffer_m`` of the point where that is more (a roof's image leans out over
    the ground beside it by up to its lean); NaN where either is unknown."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    out = np.full(len(xy), np.nan)
    known = np.isfinite(z) & np.all(np.isfinite(xy), axis=1)
    if not known.any():
        return out
    lo, hi = xy[known].min(axis=0) - window_m - buffer_m, xy[known].max(axis=0) + window_m + buffer_m
    cell = max(TERRAIN_CELL_M, refmap.dsm_cell_m)
    cells = int(math.ceil((hi[0] - lo[0]) / cell) * math.ceil((hi[1] - lo[1]) / cell))
    heights, west, north, gsd = refmap.dsm_heightfield(max_cells=max(cells, 1), bounds=(lo[0], hi[0], lo[1], hi[1]))
    terrain = _opening(heights, window_m / gsd)
    if terrain is None:
        return out
    col = (xy[known, 0] - west) / gsd - 0.5
    row = (north - xy[known, 1]) / gsd - 0.5

    def at(grid: np.ndarray) -> np.ndarray:
        return cv2.remap(grid, col.astype(np.float32)[None], row.astype(np.float32)[None], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)[0]

    out[known] = z[known] - at(terrain)
    if buffer_m > 0:
        standing = np.where(np.isfinite(heights), heights - terrain, 0.0).astype(np.float32)
        k = 2 * int(round(buffer_m / gsd)) + 1
        near = cv2.dilate(standing, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)),
                          borderType=cv2.BORDER_REPLICATE)
        out[known] = np.maximum(out[known], at(near))
    return out


def _opening(heights: np.ndarray, size_px: float) -> np.ndarray | None:
    """Grey opening (erosion, then dilation) of a height grid by a square of about
    ``size_px`` cells; holes (NaN) neither lower nor raise it, and beyond the grid's edge
    the surface continues as it leaves it (an odd reflection: a slope stays a slope
    there), so no edge takes its ground for higher than it is (None: no height)."""
    if not np.isfinite(heights).any():
        return None
    k = max(1, int(round(size_px)) | 1)
    pad = min(k, *heights.shape) if min(heights.shape) > 1 else 0
    padded = np.pad(heights, pad, mode="reflect", reflect_type="odd") if pad else heights
    filled = np.where(np.isfinite(padded), padded, np.nanmax(heights)).astype(np.float32)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    opened = cv2.dilate(cv2.erode(filled, kernel, borderType=cv2.BORDER_REPLICATE), kernel,
                        borderType=cv2.BORDER_REPLICATE)
    return opened[pad:pad + heights.shape[0], pad:pad + heights.shape[1]]
