"""The do-no-harm gate of a learned co-visibility prior (issue 13).

A monocular network trained on dense synthetic cities calls open flat ground (sports
fields, roads, lawns) "wall", and DECO then drops the keypoints that would have
matched best. The DSM knows where the ground is flat. The gate renders the DSM at the
prior pose (coarsely: only area statistics are used), keeps what it calls flat with a
margin that absorbs the prior's pose error, and measures how much of that surely-flat
surface the network's prior calls wall. Above a threshold the frame falls back to the
baseline ranking: the learned prior can only be ignored where it is demonstrably
wrong, never trusted where the map contradicts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from deco_core.covis import CovisPrior
from deco_core.options import check_options, option


@dataclass(frozen=True)
class DepthGateParams:
    enabled: bool = option(True, "check every learned-depth prior (depth.source onnx) against the DSM rendered at "
                                 "the prior pose; a frame whose prior invents walls on ground the DSM says is flat "
                                 "uses the baseline ranking (~/status depth_gate_fired)")
    max_invented_walls: float = option(0.2, "the gate fires when more than this fraction of the surely-flat "
                                            "surface is wall in the learned prior", range=(0.0, 1.0))
    wall_below: float = option(0.5, "a learned prior below this is wall (or unusable depth)", range=(0.0, 1.0))
    flat_above: float = option(0.9, "a rendered prior above this is flat (ground or roof)", range=(0.0, 1.0))
    margin_px: int = option(32, "the rendered flat surface is eroded by this many image pixels: the prior pose's "
                                "error moves the render against the image by about this much (10 m / 5 deg at "
                                "100-300 m and 640 px: 20-50 px)", range=(0, 512))
    min_flat_fraction: float = option(0.05, "below this much surely-flat image the check has no evidence and "
                                            "passes", range=(0.0, 1.0))
    render_scale: float = option(0.25, "the DSM is rendered at this fraction of the image resolution",
                                 range=(0.05, 1.0))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class GateCheck:
    """The gate's verdict on one frame."""

    invented_walls: float
    """Fraction of the surely-flat surface the learned prior calls wall (NaN: no evidence)."""
    flat_fraction: float
    """Fraction of the image the render calls flat after the margin."""
    fired: bool

    def to_json(self) -> dict:
        nan_free = lambda x: None if math.isnan(x) else round(float(x), 4)
        return {"invented_walls": nan_free(self.invented_walls), "flat_fraction": round(float(self.flat_fraction), 4),
                "fired": self.fired}


def check_learned_prior(learned: CovisPrior, rendered: CovisPrior, params: DepthGateParams) -> GateCheck:
    """Compare a learned prior (image resolution) with the DSM-rendered one (any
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
        return GateCheck(float("nan"), flat_fraction, False)
    # Area averaging: a thin wall band the network draws at a real kerb does not count
    # as a wall over the whole coarse cell.
    coarse = cv2.resize(learned.refined, (w, h), interpolation=cv2.INTER_AREA)
    invented = float(np.mean(coarse[surely_flat] < params.wall_below))
    return GateCheck(invented, flat_fraction, invented > params.max_invented_walls)
