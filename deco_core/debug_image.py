"""The node's debug image: the GS-CoVis heatmap with kept keypoints in green and
filtered ones in red (the paper's Figure 5, third column)."""

from __future__ import annotations

import cv2
import numpy as np

from deco_core.localizer import LocalizationResult

GREEN = (40, 200, 40)
RED = (220, 40, 40)


def covis_heatmap(image: np.ndarray, result: LocalizationResult) -> np.ndarray:
    dbg = result.debug
    base = cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    if dbg is None or dbg.covis is None:
        return base
    heat = cv2.applyColorMap((np.clip(dbg.covis.refined, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET)
    heat = np.ascontiguousarray(heat[..., ::-1])
    out = cv2.addWeighted(base, 0.45, heat, 0.55, 0)
    kept = np.zeros(len(dbg.candidates), bool)
    kept[dbg.selection.indices] = True
    for (x, y), k in zip(dbg.candidates.keypoints_xy, kept):
        cv2.circle(out, (int(round(x)), int(round(y))), 2, GREEN if k else RED, -1, cv2.LINE_AA)
    return out
