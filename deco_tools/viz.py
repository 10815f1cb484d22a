"""The paper's Figure 5 panel: image, depth, GS-CoVis heatmap with kept keypoints
in green and filtered ones in red, and baseline vs DECO matches with inlier counts
and errors."""

from __future__ import annotations

import cv2
import numpy as np

from deco_core.debug_image import GREEN, RED, covis_heatmap
from deco_core.localizer import LocalizationResult
from deco_core.refcache import ReferenceFeatureCache

_TILE_H = 360


def depth_image(depth: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    if depth is None:
        return np.zeros(shape + (3,), np.uint8)
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros(depth.shape + (3,), np.uint8)
    if valid.any():
        inv = np.zeros(depth.shape, np.float32)
        inv[valid] = 1.0 / depth[valid]
        lo, hi = np.percentile(inv[valid], [2, 98])
        norm = np.clip((inv - lo) / max(hi - lo, 1e-9), 0, 1)
        out = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)[..., ::-1].copy()
        out[~valid] = 0
    return out


def match_panel(image: np.ndarray, result: LocalizationResult, cache: ReferenceFeatureCache, title: str) -> np.ndarray:
    dbg = result.debug
    if dbg is None:
        return _label(image.copy(), f"{title}: {result.status.name}")
    ref = cache.resample(dbg.reference).image
    scale = image.shape[0] / ref.shape[0]
    ref = cv2.resize(ref, (max(1, int(ref.shape[1] * scale)), image.shape[0]), interpolation=cv2.INTER_AREA)
    canvas = np.hstack([image, ref])
    selected = dbg.candidates.keypoints_xy[dbg.selection.indices]
    for (i, j), inlier in zip(dbg.matches.indices, dbg.inlier_mask):
        p = selected[i]
        q = dbg.reference.features.keypoints_xy[j] * scale + [image.shape[1], 0]
        cv2.line(canvas, tuple(np.round(p).astype(int)), tuple(np.round(q).astype(int)),
                 GREEN if inlier else RED, 1, cv2.LINE_AA)
    text = f"{title}: {result.num_inliers} inliers / {result.num_correspondences}"
    return _label(canvas, text)


def panel(image: np.ndarray, baseline: LocalizationResult, deco: LocalizationResult, cache: ReferenceFeatureCache,
          errors: tuple[float | None, float | None]) -> np.ndarray:
    """RGB uint8 panel; both results must come from ``localize(..., debug=True)``."""
    h, w = image.shape[:2]
    depth = deco.debug.depth if deco.debug is not None else None
    row1 = [_label(image.copy(), "UAV image"), _label(depth_image(depth, (h, w)), "depth"),
            _label(covis_heatmap(image, deco), "GS-CoVis prior, kept green / filtered red")]
    fmt = lambda e: "failed" if e is None else f"error {e:.2f} m"
    row2 = [match_panel(image, baseline, cache, f"baseline, {fmt(errors[0])}"),
            match_panel(image, deco, cache, f"DECO, {fmt(errors[1])}")]
    rows = [_hstack_to_height(row1), _hstack_to_height(row2)]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    return np.vstack(rows)


def _hstack_to_height(images: list[np.ndarray]) -> np.ndarray:
    out = []
    for im in images:
        s = _TILE_H / im.shape[0]
        out.append(cv2.resize(im, (int(im.shape[1] * s), _TILE_H), interpolation=cv2.INTER_AREA))
    return np.hstack(out)


def _label(image: np.ndarray, text: str) -> np.ndarray:
    scale = max(0.5, image.shape[0] / 700)
    cv2.rectangle(image, (0, 0), (image.shape[1], int(28 * scale)), (0, 0, 0), -1)
    cv2.putText(image, text, (6, int(20 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, (255, 255, 255), 1, cv2.LINE_AA)
    return image
