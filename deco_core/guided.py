"""Guided matching: query keypoints matched only against the reference keypoints that
a predicted pose projects near them (frame-to-map tracking).

A global matcher must tell every reference keypoint of the patch apart from every
other; under a tight prediction a query keypoint has a handful of candidates within a
few pixels, so plain descriptor similarity with a ratio test among them, kept only
when mutual, separates what LightGlue would need its attention layers for, at the
cost of a few descriptor products per keypoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core.camera import Intrinsics
from deco_core.models.features import Features, Matches


@dataclass(frozen=True)
class ProjectedReference:
    """Where the predicted pose puts each reference keypoint in the image."""

    uv: np.ndarray
    """(N, 2) predicted pixels; NaN for keypoints behind the camera or outside the
    image by more than their search radius."""
    radius_px: np.ndarray
    """(N,) search radius around each prediction, pixels."""

    @property
    def num_visible(self) -> int:
        return int(np.all(np.isfinite(self.uv), axis=1).sum())


def project_reference(points_world: np.ndarray, R_wc: np.ndarray, centre: np.ndarray, intrinsics: Intrinsics,
                      position_sigma_m: float, attitude_sigma_rad: float, sigmas: float,
                      floor_px: float) -> ProjectedReference:
    """Reference keypoints (N, 3) in the map's local ENU seen from a predicted camera
    (``R_wc`` camera to world, ``centre``): their pixels and a search radius of
    ``sigmas`` standard deviations of the predicted pixel plus ``floor_px``. The
    deviation combines the position's (``position_sigma_m`` at the point's depth) and
    the attitude's (``attitude_sigma_rad`` at the focal length)."""
    pts = np.asarray(points_world, float).reshape(-1, 3)
    cam = (pts - np.asarray(centre, float).reshape(1, 3)) @ np.asarray(R_wc, float)
    uv = intrinsics.project(cam)
    focal = 0.5 * (intrinsics.fx + intrinsics.fy)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_px = np.hypot(position_sigma_m * focal / cam[:, 2], attitude_sigma_rad * focal)
    radius = sigmas * sigma_px + floor_px
    w, h = intrinsics.width, intrinsics.height
    inside = (np.isfinite(uv).all(axis=1) & (cam[:, 2] > 0) & (uv[:, 0] >= -radius) & (uv[:, 1] >= -radius)
              & (uv[:, 0] <= w - 1 + radius) & (uv[:, 1] <= h - 1 + radius))
    uv[~inside] = np.nan
    return ProjectedReference(uv, np.where(inside, radius, 0.0))


class GuidedMatcher:
    """Matches each query keypoint to the most similar reference descriptor within the
    reference keypoint's search radius; kept when it passes the ratio test among
    those candidates (``ratio`` < 1) and is mutual (the reference keypoint's best query
    keypoint within its radius is this one). Descriptors are compared as unit vectors."""

    name = "guided"

    def __init__(self, projected: ProjectedReference, ratio: float):
        if not 0.0 < ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {ratio}")
        self.projected = projected
        self.ratio = ratio

    def match(self, query: Features, reference: Features) -> Matches:
        uv = self.projected.uv
        if len(uv) != len(reference):
            raise ValueError(f"{len(uv)} projected reference keypoints for {len(reference)} reference features")
        visible = np.flatnonzero(np.isfinite(uv).all(axis=1))
        if len(query) == 0 or len(visible) == 0:
            return Matches.empty()
        # only the pairs within a radius are compared: a few per query keypoint, where the
        # dense query x reference similarity cost most of a tracked frame's match
        q, r = _pairs_within(query.keypoints_xy.astype(np.float64), uv[visible], self.projected.radius_px[visible])
        if len(q) == 0:
            return Matches.empty()
        sim = np.einsum("pd,pd->p", _unit(query.descriptors)[q], _unit(reference.descriptors[visible])[r])
        best, second = _best_two(q, r, sim, len(query))
        candidate = np.flatnonzero(best >= 0)
        best_sim = sim[best[candidate]]
        runner_up = np.where(second[candidate] >= 0, sim[np.maximum(second[candidate], 0)], -np.inf)
        keep = ~np.isfinite(runner_up) | (_distance(best_sim) <= self.ratio * _distance(runner_up))
        # mutual: the reference keypoint's most similar query keypoint within its radius
        back, _ = _best_two(r, q, sim, len(visible))
        pair = best[candidate]
        keep &= q[back[r[pair]]] == candidate
        pair = pair[keep]
        indices = np.column_stack([q[pair], visible[r[pair]]]).astype(np.int64)
        return Matches(indices, np.clip(sim[pair], 0.0, 1.0).astype(np.float32))


def _pairs_within(xy: np.ndarray, uv: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(query, reference) index pairs whose query keypoint ``xy`` lies within the
    reference's ``radius`` of its prediction ``uv``: the references sorted by column,
    each query compared only with those in its band of the widest radius."""
    order = np.argsort(uv[:, 0], kind="stable")
    column = uv[order, 0]
    widest = float(radius.max())
    lo = np.searchsorted(column, xy[:, 0] - widest, side="left")
    hi = np.searchsorted(column, xy[:, 0] + widest, side="right")
    counts = hi - lo
    q = np.repeat(np.arange(len(xy)), counts)
    offsets = np.arange(len(q)) - np.repeat(np.cumsum(counts) - counts, counts)
    r = order[np.repeat(lo, counts) + offsets]
    d = xy[q] - uv[r]
    near = np.einsum("pk,pk->p", d, d) <= radius[r] ** 2
    return q[near], r[near]


def _best_two(owner: np.ndarray, other: np.ndarray, sim: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``n`` owners, the pair (index into ``sim``) of its most similar and
    second most similar ``other`` (-1: none), ties to the lowest ``other`` index."""
    order = np.lexsort((other, -sim, owner))
    owners = owner[order]
    first = np.ones(len(order), bool)
    first[1:] = owners[1:] != owners[:-1]
    best = np.full(n, -1, np.int64)
    best[owners[first]] = order[first]
    later = ~first
    next_first = np.zeros(len(order), bool)
    next_first[1:] = first[:-1] & later[1:]
    second = np.full(n, -1, np.int64)
    second[owners[next_first]] = order[next_first]
    return best, second


def _unit(descriptors: np.ndarray) -> np.ndarray:
    d = np.asarray(descriptors, np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def _distance(sim: np.ndarray) -> np.ndarray:
    """Euclidean distance between unit vectors of cosine similarity ``sim``."""
    return np.sqrt(np.maximum(2.0 - 2.0 * sim, 0.0))
