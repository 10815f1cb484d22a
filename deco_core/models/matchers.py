"""Matchers: two Features -> Matches."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from . import registry, session
from .features import Features, Matches


class Matcher(Protocol):
    name: str

    def match(self, features0: Features, features1: Features) -> Matches: ...


def normalize_keypoints(keypoints_xy: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """LightGlue's normalisation: centre on the image, divide by half the longer side."""
    size = np.asarray(image_size, np.float32)
    return ((keypoints_xy - size / 2) / (size.max() / 2)).astype(np.float32)


class LightGlueMatcher:
    """LightGlue-ONNX (no pruning; all layers or a truncated export). A match is a mutual best pair whose
    probability exceeds `threshold` (LightGlue's filter_threshold, 0.1 upstream)."""

    MIN_KEYPOINTS = 2

    def __init__(
        self, model_path: str, name: str = "lightglue", threshold: float = 0.1,
        config: session.SessionConfig = session.SessionConfig(),
    ) -> None:
        if not 0.0 <= threshold < 1.0:
            raise ValueError(f"threshold must be in [0, 1), got {threshold}")
        self.name = name
        self.threshold = threshold
        self.session = session.create_session(model_path, config)
        self.descriptor_dim = int(self.session.get_inputs()[1].shape[1])

    @classmethod
    def from_registry(
        cls, name: str = "lightglue-aliked", threshold: float = 0.1,
        config: session.SessionConfig = session.SessionConfig(), reg: registry.ModelRegistry | None = None,
        layers: int = 0, precision: str = "fp32",
    ) -> LightGlueMatcher:
        """``layers``: the export truncated to that many layers (0: all)."""
        if registry.spec(name).kind != "matcher":
            raise ValueError(f"{name!r} is a {registry.spec(name).kind}, not a matcher")
        entry = (reg or registry.ModelRegistry()).resolve(name, layers=layers, precision=precision)
        return cls(str(entry.path), name, threshold, config)

    def match(self, features0: Features, features1: Features) -> Matches:
        for f in (features0, features1):
            if f.descriptors.shape[1] != self.descriptor_dim:
                raise ValueError(
                    f"{self.name} expects {self.descriptor_dim}-D descriptors, got {f.descriptors.shape[1]}-D"
                )
        if min(len(features0), len(features1)) < self.MIN_KEYPOINTS:
            return Matches.empty()
        feeds = {
            "kpts0": normalize_keypoints(features0.keypoints_xy, features0.image_size),
            "desc0": features0.descriptors,
            "kpts1": normalize_keypoints(features1.keypoints_xy, features1.image_size),
            "desc1": features1.descriptors,
        }
        matches0, mscores0 = self.session.run(None, feeds)
        rows = np.flatnonzero(mscores0 > self.threshold)
        return Matches(np.stack([rows, matches0[rows]], axis=1).astype(np.int64), mscores0[rows].astype(np.float32))


class MutualNearestNeighbourMatcher:
    """Pairs that are each other's nearest neighbour in descriptor L2 distance.
    Scores are (1 + cosine) / 2 for unit descriptors; `max_distance` rejects far pairs."""

    name = "mnn"

    def __init__(self, max_distance: float | None = None) -> None:
        if max_distance is not None and max_distance <= 0:
            raise ValueError(f"max_distance must be > 0, got {max_distance}")
        self.max_distance = max_distance

    def match(self, features0: Features, features1: Features) -> Matches:
        d0, d1 = features0.descriptors, features1.descriptors
        if d0.shape[1] != d1.shape[1]:
            raise ValueError(f"descriptor sizes differ: {d0.shape[1]} vs {d1.shape[1]}")
        if len(d0) == 0 or len(d1) == 0:
            return Matches.empty()
        dist2 = (d0**2).sum(1)[:, None] + (d1**2).sum(1)[None, :] - 2.0 * d0 @ d1.T
        nn01 = dist2.argmin(1)
        nn10 = dist2.argmin(0)
        rows = np.flatnonzero(nn10[nn01] == np.arange(len(d0)))
        cols = nn01[rows]
        dist = np.sqrt(np.maximum(dist2[rows, cols], 0.0))
        if self.max_distance is not None:
            keep = dist <= self.max_distance
            rows, cols, dist = rows[keep], cols[keep], dist[keep]
        scores = np.clip(1.0 - dist**2 / 4.0, 0.0, 1.0).astype(np.float32)
        return Matches(np.stack([rows, cols], axis=1).astype(np.int64), scores)


def create_matcher(
    name: str = "lightglue-aliked", threshold: float = 0.1,
    config: session.SessionConfig = session.SessionConfig(), reg: registry.ModelRegistry | None = None,
    layers: int = 0, precision: str = "fp32",
) -> Matcher:
    """A matcher by name: "lightglue-aliked", "lightglue-disk", "lighterglue-xfeat" (ONNX, from the
    cache, optionally truncated or int8) or "mnn"."""
    if name == "mnn":
        return MutualNearestNeighbourMatcher()
    return LightGlueMatcher.from_registry(name, threshold, config, reg, layers, precision)
