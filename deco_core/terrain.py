"""Terrain-only maps: what the DSM is, and the ground prior of the refined pass.

Many maps have only a terrain DEM (a 30 m Copernicus GLO-30: no building, no tree).
PnP lifts every reference keypoint to the DEM's height, which is right on the ground
and wrong by the building's height on a roof, and the DEM rendered at the first pass's
pose is flat everywhere, so GS-CoVis cannot tell roofs from ground. A monocular depth
network sees the buildings: where its depth is much shorter than the terrain's along
the same ray, the keypoint is on something the DEM lacks. The ground prior multiplies
the rendered co-visibility by how well the learned depth agrees with the terrain, so
the K keypoints kept are on the ground.

What the DSM is comes from, in this order: ``terrain.dsm_kind`` when it is not auto
(the user knows), the DSM GeoTIFF's ``DSM_KIND`` tag (``deco synth`` writes it; the
map maker knows), else its cell size (a DEM's cells are 10 m or coarser, a surface
model's a metre or finer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from deco_core.config import LocalizerConfig, TerrainConfig, runs_ground_prior
from deco_core.rasterlayout import kind_tag

DSM_KIND_TAG = "DSM_KIND"
DSM_KINDS = ("surface", "terrain")
BANDS = 8
"""Image row bands of the learned depth's scale: a monocular network's depth ramp
(top to bottom of the image) errs by 20-50 %, far more than a roof's 5-15 %."""


@dataclass(frozen=True)
class DsmKind:
    kind: str
    """surface | terrain."""
    source: str
    """config | tag | cell size: what decided."""


def dsm_kind(dsm_path: str | Path, cell_m: float, params: TerrainConfig) -> DsmKind:
    """What the DSM at ``dsm_path`` (cells of ``cell_m``) is (see the module)."""
    if params.dsm_kind != "auto":
        return DsmKind(params.dsm_kind, "config")
    tag = kind_tag(dsm_path, DSM_KIND_TAG, DSM_KINDS)
    if tag is not None:
        return DsmKind(tag, "tag")
    return DsmKind("terrain" if cell_m >= params.min_cell_m else "surface", "cell size")


def configure_for_map(config: LocalizerConfig, kind: DsmKind) -> LocalizerConfig:
    """The configuration that runs on a map of ``kind``: ``terrain.dsm_kind`` resolved;
    where the ground prior is then the only user of the depth source (the refined pass
    of mode deco, a first pass ranked by score), a depth source that sees what the DEM
    lacks (the DEM's own render, depth.source dsm_render, becomes DECO-MDE)."""
    resolved = replace(config, terrain=replace(config.terrain, dsm_kind=kind.kind))
    only_user = config.refine.first_pass == "baseline"
    if only_user and config.depth.source == "dsm_render" and runs_ground_prior(
            replace(resolved, depth=replace(config.depth, source="onnx"))):
        return replace(resolved, depth=replace(config.depth, source="onnx"))
    return resolved


@dataclass(frozen=True)
class GroundPrior:
    """The ground prior of one frame."""

    ground: np.ndarray
    """(h, w) float32 in [0, 1]: 1 where the learned depth agrees with the terrain's, 0
    where it is shorter by twice the margin or more (1 where they cannot be compared)."""
    ground_fraction: float
    """Fraction of the comparable pixels on the ground (within the margin)."""
    comparable_fraction: float
    """Fraction of the image where both depths are valid."""
    applied: bool

    def to_json(self) -> dict:
        return {"ground_fraction": None if math.isnan(self.ground_fraction) else round(self.ground_fraction, 4),
                "comparable_fraction": round(self.comparable_fraction, 4), "applied": self.applied}


def ground_prior(learned: np.ndarray, terrain: np.ndarray, params: TerrainConfig) -> GroundPrior:
    """Compare a learned z-depth (any scale, any resolution of the image) with the
    terrain rendered at the same pose (NaN: no surface), on the terrain's grid.

    The learned depth's scale is set per row band by the upper envelope of its ratio to
    the terrain (a quantile: what stands on the DEM only ever shortens the depth), so
    neither its unknown scale nor its depth ramp counts as a building."""
    h, w = terrain.shape
    small = cv2.resize(np.nan_to_num(learned, nan=0.0).astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    ok = np.isfinite(terrain) & (terrain > 0) & (small > 0)
    comparable = float(ok.mean())
    ratio = np.where(ok, small / np.where(ok, terrain, 1.0), np.nan)
    centres, levels = [], []
    edges = np.linspace(0, h, BANDS + 1).astype(int)
    for r0, r1 in zip(edges[:-1], edges[1:]):
        band = ratio[r0:r1][ok[r0:r1]]
        if band.size >= params.min_band_pixels:
            centres.append(0.5 * (r0 + r1 - 1))
            levels.append(float(np.quantile(band, params.envelope_quantile)))
    if not levels or comparable < params.min_comparable_fraction:
        return GroundPrior(np.ones((h, w), np.float32), float("nan"), comparable, False)
    envelope = np.interp(np.arange(h), centres, levels)[:, None]
    shortfall = 1.0 - ratio / envelope
    m = params.margin
    ground = np.clip((2.0 * m - shortfall) / m, 0.0, 1.0)
    ground = np.where(ok, ground, 1.0).astype(np.float32)
    fraction = float(np.mean(shortfall[ok] <= m))
    return GroundPrior(ground, fraction, comparable, True)


def ground_weighted(refined: np.ndarray, prior: GroundPrior) -> np.ndarray:
    """The rendered co-visibility (image resolution) times the ground prior."""
    if not prior.applied:
        return refined
    height, width = refined.shape
    ground = cv2.resize(prior.ground, (width, height), interpolation=cv2.INTER_LINEAR)
    return (refined * ground).astype(np.float32)
