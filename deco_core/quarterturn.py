"""Quarter turns of the camera image onto a reference sheet: the one convention for
turning an image and its keypoints by multiples of 90 degrees.

A reference database over a quarter of the compass (``reference.yaw_span_deg: 90``)
holds the sheets of yaw bins in [0, 90) only. A camera whose heading is a sheet's yaw
plus ``turns`` x 90 degrees sees that sheet's ground turned: its image is turned
``turns`` quarter turns clockwise on screen (the view at heading 90, east up, turned
once is the north-up view), which is exact (no resampling), and detected there. The
keypoints go back to the camera image's own pixels for everything but a matcher that
compares positions between the two images (LightGlue), which gets them turned.
Pixel convention as everywhere: the centre of the top-left pixel is (0, 0).
"""

from __future__ import annotations

import numpy as np

from deco_core.models.features import Features


def turn_image(image: np.ndarray, turns: int) -> np.ndarray:
    """``image`` turned ``turns`` quarter turns clockwise on screen (contiguous)."""
    return np.ascontiguousarray(np.rot90(image, -(turns % 4)))


def turned_size(size: tuple[int, int], turns: int) -> tuple[int, int]:
    """(width, height) of an image of ``size`` after ``turns`` quarter turns."""
    w, h = size
    return (h, w) if turns % 2 else (w, h)


def turned_xy(xy: np.ndarray, turns: int, size: tuple[int, int]) -> np.ndarray:
    """Pixels ``xy`` of an image of ``size`` (width, height) in that image turned
    ``turns`` quarter turns clockwise: one turn takes (x, y) to (h - 1 - y, x)."""
    out = np.asarray(xy, np.float32).reshape(-1, 2)
    w, h = size
    for _ in range(turns % 4):
        out = np.column_stack([(h - 1) - out[:, 1], out[:, 0]]).astype(np.float32)
        w, h = h, w
    return out


def unturned_xy(xy: np.ndarray, turns: int, size: tuple[int, int]) -> np.ndarray:
    """The inverse of ``turned_xy``: pixels of the turned image back in the image of
    ``size`` (the image before turning)."""
    return turned_xy(xy, (4 - turns % 4) % 4, turned_size(size, turns))


def turned_features(features: Features, turns: int) -> Features:
    """``features`` with their keypoints in their image turned ``turns`` times."""
    if turns % 4 == 0:
        return features
    size = features.image_size
    return features.relocated(turned_xy(features.keypoints_xy, turns, size), turned_size(size, turns))
