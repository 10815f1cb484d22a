"""Depth accuracy as DECO needs it, on scene folders with ground truth.

Per frame: AbsRel and delta < 1.25 after median scaling (the prediction is relative),
the median angle between the normals DECO computes from the prediction and from the
true depth, and how well the co-visibility prior a_hat built from the prediction
splits the generator's surface classes (1 top surface, 2 wall) at a_hat = 0.5.
Frames are pooled by pixel for the split and by frame for the other metrics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core import covis
from deco_core.attitude import gravity_from_attitude
from deco_core.models.depth import DepthQuery
from deco_tools.dataset import FrameRecord
from deco_tools.evaluate import PriorNoise, frame_from_record

SPLIT_THRESHOLD = 0.5   # a_hat above it reads as "visible from above" (surface within 60 deg of level)
TOP_CLASS, WALL_CLASS = 1, 2


@dataclass(frozen=True)
class FrameDepthErrors:
    abs_rel: float
    delta1: float
    normal_median_deg: float
    coverage: float              # share of ground-truth surface pixels the prediction covers
    split_counts: np.ndarray     # (2, 2): rows true top/wall, columns predicted top/wall


@dataclass(frozen=True)
class DepthMetrics:
    frames: int
    abs_rel: float
    delta1: float
    normal_median_deg: float
    coverage: float
    split_accuracy: float
    top_recall: float
    wall_recall: float

    def to_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def median_scaled(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """`pred` scaled so that its median matches the ground truth's (both on the same pixels)."""
    return pred * (np.median(gt) / np.median(pred))


def frame_errors(pred_depth: np.ndarray, gt_depth: np.ndarray, classes: np.ndarray, record: FrameRecord,
                 params: covis.CovisConfig = covis.CovisConfig()) -> FrameDepthErrors:
    """pred_depth: (H, W) with NaN or 0 where the source gives nothing."""
    K = record.intrinsics
    gt_ok = covis.depth_valid_mask(gt_depth)
    both = gt_ok & covis.depth_valid_mask(pred_depth)
    if not both.any():
        return FrameDepthErrors(float("nan"), float("nan"), float("nan"), 0.0, np.zeros((2, 2), int))
    scaled = median_scaled(pred_depth[both], gt_depth[both])
    ratio = np.maximum(scaled / gt_depth[both], gt_depth[both] / scaled)
    n_pred, ok_pred = covis.surface_normals(pred_depth, K, params)
    n_true, ok_true = covis.surface_normals(gt_depth, K, params)
    ok = ok_pred & ok_true
    cos = np.clip(np.abs(np.sum(n_pred[ok] * n_true[ok], axis=1)), 0.0, 1.0)
    a_hat = covis.covisibility_map(pred_depth, K, gravity_from_attitude(record.attitude), params).refined
    predicted_top = a_hat > SPLIT_THRESHOLD
    counts = np.array([[np.sum((classes == c) & gt_ok & predicted_top), np.sum((classes == c) & gt_ok & ~predicted_top)]
                       for c in (TOP_CLASS, WALL_CLASS)])
    return FrameDepthErrors(
        abs_rel=float(np.mean(np.abs(scaled - gt_depth[both]) / gt_depth[both])),
        delta1=float(np.mean(ratio < 1.25)),
        normal_median_deg=float(np.degrees(np.median(np.arccos(cos)))) if ok.any() else float("nan"),
        coverage=float(both.sum() / gt_ok.sum()),
        split_counts=counts,
    )


def pool(errors: list[FrameDepthErrors]) -> DepthMetrics:
    counts = sum((e.split_counts for e in errors), np.zeros((2, 2), int))
    recall = counts[:, 0] / np.maximum(counts.sum(1), 1)
    return DepthMetrics(
        frames=len(errors),
        abs_rel=float(np.nanmean([e.abs_rel for e in errors])),
        delta1=float(np.nanmean([e.delta1 for e in errors])),
        normal_median_deg=float(np.nanmedian([e.normal_median_deg for e in errors])),
        coverage=float(np.mean([e.coverage for e in errors])),
        split_accuracy=float((counts[0, 0] + counts[1, 1]) / max(counts.sum(), 1)),
        top_recall=float(recall[0]),
        wall_recall=float(1.0 - recall[1]),
    )


def predict(source, record: FrameRecord, noise: PriorNoise) -> np.ndarray:
    """The source's depth for one frame as (H, W) float32, NaN where invalid; the
    oracle is the ground truth itself (the ceiling of the split metrics)."""
    frame = frame_from_record(record, noise, with_depth=source.name == "oracle")
    image = frame.image if frame.image.ndim == 3 else np.repeat(frame.image[..., None], 3, axis=2)
    pred = source.estimate(DepthQuery(image, frame.intrinsics, frame.attitude, frame.prior_position, frame.depth))
    return np.where(pred.valid, pred.values, np.nan).astype(np.float32)
