"""The do-no-harm check of a learned co-visibility map.

A monocular network trained on dense synthetic cities calls open flat ground (sports
fields, roads, lawns) "wall", and DECO then drops the keypoints that would have
matched best. The DSM knows where the ground is flat. The check renders the DSM at the
prior pose (coarsely: only area statistics are used), keeps what it calls flat with a
margin that absorbs the prior's pose error, and measures how much of that surely-flat
surface the network's co-visibility map calls wall. Above a threshold the frame falls
back to the baseline ranking: the learned map can only be ignored where it is
demonstrably wrong, never trusted where the DSM contradicts it.

("Gate" is kept for the fix gates, ``gates.*``: this is the depth check.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from deco_core.covis import CovisMap
from deco_core.config import DepthCheckConfig


@dataclass(frozen=True)
class DepthCheck:
    """The check's verdict on one frame."""

    invented_walls: float
    """Fraction of the surely-flat surface the learned map calls wall (NaN: no evidence)."""
    flat_fraction: float
    """Fraction of the image the render calls flat after the margin."""
    fired: bool

    def to_json(self) -> dict:
        nan_free = lambda x: None if math.isnan(x) else round(float(x), 4)
        return {"invented_walls": nan_free(self.invented_walls), "flat_fraction": round(float(self.flat_fraction), 4),
                "fired": self.fired}


def check_learned_map(learned: CovisMap, rendered: CovisMap, params: DepthCheckConfig) -> DepthCheck:
    """Compare a learned co-visibility map (image resolution) with the DSM-rendered one (any
    resolution of the same camera), on the rendered grid."""
    h, w = rendered.refined.shape
    scale = w / learned.refined.shape[1]
    flat = (rendered.valid & (rendered.refined >= params.flat_above)).astype(np.uint8)
    radius = int(math.ceil(params.margin_px * scale))
    if radius > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        flat = cv2.erode(flat, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    surely_flat = flat.astype(bool)
    flat_fraction = float(surely_flat.mean())
    if flat_fraction < params.min_flat_fraction or not surely_flat.any():
        return DepthCheck(float("nan"), flat_fraction, False)
    # Area averaging: a thin wall band the network draws at a real kerb does not count
    # as a wall over the whole coarse cell.
    coarse = cv2.resize(learned.refined, (w, h), interpolation=cv2.INTER_AREA)
    invented = float(np.mean(coarse[surely_flat] < params.wall_below))
    return DepthCheck(invented, flat_fraction, invented > params.max_invented_walls)
