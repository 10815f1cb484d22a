"""Keypoint features of one image and matches between two feature sets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Features:
    """Keypoints of one image.

    keypoints_xy: (N, 2) float32, original-image pixels, OpenCV convention (the
    centre of the top-left pixel is (0, 0)); scores: (N,) float32, the detector's
    own score (higher is better, scale depends on the detector); descriptors:
    (N, D) float32; image_size: (width, height) of the image they came from; turns:
    the quarter turns that image was detected turned by (deco_core.quarterturn), the
    keypoints being in its own pixels all the same.
    """

    keypoints_xy: np.ndarray
    scores: np.ndarray
    descriptors: np.ndarray
    image_size: tuple[int, int]
    turns: int = 0

    def __post_init__(self) -> None:
        n = self.keypoints_xy.shape[0]
        if self.keypoints_xy.ndim != 2 or self.keypoints_xy.shape[1] != 2:
            raise ValueError(f"keypoints_xy must be (N, 2), got {self.keypoints_xy.shape}")
        if self.scores.shape != (n,):
            raise ValueError(f"scores must be ({n},), got {self.scores.shape}")
        if self.descriptors.ndim != 2 or self.descriptors.shape[0] != n:
            raise ValueError(f"descriptors must be ({n}, D), got {self.descriptors.shape}")
        for field in ("keypoints_xy", "scores", "descriptors"):
            if getattr(self, field).dtype != np.float32:
                raise TypeError(f"{field} must be float32, got {getattr(self, field).dtype}")
        if len(self.image_size) != 2 or min(self.image_size) <= 0:
            raise ValueError(f"image_size must be (width, height) > 0, got {self.image_size}")

    def __len__(self) -> int:
        return int(self.keypoints_xy.shape[0])

    def subset(self, index: np.ndarray) -> Features:
        """The features at `index` (integer indices or a boolean mask), same image."""
        return Features(self.keypoints_xy[index], self.scores[index], self.descriptors[index], self.image_size,
                        self.turns)

    def relocated(self, keypoints_xy: np.ndarray, image_size: tuple[int, int], turns: int | None = None) -> Features:
        """The same features with their keypoints in another image's pixels (a resize;
        ``turns``: detected turned by that many, default as before)."""
        return Features(keypoints_xy, self.scores, self.descriptors, image_size,
                        self.turns if turns is None else turns)


@dataclass(frozen=True)
class Matches:
    """indices: (M, 2) int64 rows (index into features 0, index into features 1);
    scores: (M,) float32 match confidence in [0, 1]."""

    indices: np.ndarray
    scores: np.ndarray

    def __post_init__(self) -> None:
        if self.indices.ndim != 2 or self.indices.shape[1] != 2 or self.indices.dtype != np.int64:
            raise ValueError(f"indices must be (M, 2) int64, got {self.indices.shape} {self.indices.dtype}")
        if self.scores.shape != (self.indices.shape[0],) or self.scores.dtype != np.float32:
            raise ValueError(f"scores must be ({self.indices.shape[0]},) float32, got {self.scores.shape} {self.scores.dtype}")

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    @staticmethod
    def empty() -> Matches:
        return Matches(np.zeros((0, 2), np.int64), np.zeros((0,), np.float32))


class LazyFeatures:
    """Candidates of one image whose descriptors are computed when a subset of them is
    first asked for: a frame matches a few hundred of its thousands of candidates, and
    describing them all costs more than detecting them (ALIKED's descriptor head).

    keypoints_xy, scores, image_size: as in Features; describe(indices) -> (n, D) float32,
    the descriptors of the candidates at those (sorted, unique) indices. Each candidate is
    described at most once per view; ``view()`` shares the detection, not the descriptors
    (so that consumers sharing one detection each pay for their own descriptions).
    """

    def __init__(self, keypoints_xy: np.ndarray, scores: np.ndarray, image_size: tuple[int, int],
                 describe, descriptor_dim: int, turns: int = 0) -> None:
        Features(keypoints_xy, scores, np.zeros((len(keypoints_xy), 0), np.float32), image_size)  # validates
        self.keypoints_xy = keypoints_xy
        self.scores = scores
        self.image_size = image_size
        self.turns = int(turns)
        self.descriptor_dim = int(descriptor_dim)
        self._describe = describe
        self._descriptors = np.zeros((len(keypoints_xy), self.descriptor_dim), np.float32)
        self._described = np.zeros(len(keypoints_xy), bool)

    def __len__(self) -> int:
        return int(self.keypoints_xy.shape[0])

    @property
    def num_described(self) -> int:
        return int(self._described.sum())

    def subset(self, index: np.ndarray) -> Features:
        """The features at ``index`` (integer indices or a boolean mask), described now
        where they were not yet."""
        idx = np.arange(len(self))[index]
        todo = np.unique(idx[~self._described[idx]])
        if len(todo):
            desc = np.asarray(self._describe(todo), np.float32)
            if desc.shape != (len(todo), self.descriptor_dim):
                raise ValueError(f"describe returned {desc.shape}, expected ({len(todo)}, {self.descriptor_dim})")
            self._descriptors[todo] = desc
            self._described[todo] = True
        return Features(self.keypoints_xy[idx], self.scores[idx], self._descriptors[idx], self.image_size, self.turns)

    @property
    def descriptors(self) -> np.ndarray:
        """Every candidate's descriptor (describes the rest)."""
        return self.subset(np.arange(len(self))).descriptors

    def view(self) -> LazyFeatures:
        return self.relocated(self.keypoints_xy, self.image_size)

    def relocated(self, keypoints_xy: np.ndarray, image_size: tuple[int, int],
                  turns: int | None = None) -> LazyFeatures:
        """The same candidates with their keypoints in another image's pixels (a resize;
        ``turns`` as in Features.relocated); a descriptor memo of its own."""
        return LazyFeatures(keypoints_xy, self.scores, image_size, self._describe, self.descriptor_dim,
                            self.turns if turns is None else turns)


def fresh_view(features: Features | LazyFeatures) -> Features | LazyFeatures:
    """What a consumer of a shared detection gets: lazy candidates with a descriptor
    memo of its own, or the same (fully described) Features."""
    return features.view() if isinstance(features, LazyFeatures) else features
