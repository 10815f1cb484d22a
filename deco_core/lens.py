"""Lens models a camera driver reports (the names of sensor_msgs/CameraInfo's
``distortion_model``) and the image the localizer gets from each.

plumb_bob (k1 k2 p1 p2 k3) and rational_polynomial (k1 k2 p1 p2 k3 k4 k5 k6) are
OpenCV's radial-tangential model, which the localizer applies to pixel coordinates
itself (``Intrinsics.dist``), so the image is used as it comes. equidistant (the
Kannala-Brandt fisheye model, k1..k4) is not: such an image is remapped to a pinhole
image with the same K before it reaches the localizer. A rectified stream (image_proc's
``image_rect``) is already a pinhole image whose camera matrix is the left 3x3 of P;
its D describes the raw image and must not be applied again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from deco_core.camera import Intrinsics

RADTAN_LENGTHS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}
EQUIDISTANT_LENGTH = 4
LENS_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")


class LensError(ValueError):
    """A lens description the localizer cannot use; the text names the value."""


@dataclass(frozen=True)
class Rectifier:
    """Remaps a fisheye (equidistant) image to the pinhole image of ``intrinsics``."""

    intrinsics: Intrinsics
    map1: np.ndarray = field(repr=False)
    map2: np.ndarray = field(repr=False)

    def apply(self, image: np.ndarray) -> np.ndarray:
        if image.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            raise LensError(f"image is {image.shape[1]}x{image.shape[0]}, the lens model is for "
                            f"{self.intrinsics.width}x{self.intrinsics.height}")
        return cv2.remap(image, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


@dataclass(frozen=True)
class CameraInput:
    """What the localizer is given for a camera: pinhole (+ radial-tangential)
    intrinsics, and the remap to apply to each image first (None: none)."""

    intrinsics: Intrinsics
    rectifier: Rectifier | None = None

    def image(self, raw: np.ndarray) -> np.ndarray:
        return raw if self.rectifier is None else self.rectifier.apply(raw)


def camera_input(K: np.ndarray, width: int, height: int, model: str, D, P: np.ndarray | None = None,
                 rectified: bool = False) -> CameraInput:
    """The localizer's camera from a CameraInfo-like description.

    ``model`` is the distortion_model name; an empty name with no (or all-zero)
    coefficients is a pinhole camera. ``rectified``: the image is already undistorted
    and ``P`` (3x4) holds its camera matrix."""
    D = np.asarray(D if D is not None else (), float).ravel()
    if rectified:
        if P is None:
            raise LensError("a rectified stream needs the projection matrix P")
        P = np.asarray(P, float).reshape(3, 4)
        if P[0, 0] <= 0 or P[1, 1] <= 0:
            raise LensError(f"rectified stream: P has no focal length (P[0,0]={P[0, 0]:g}, P[1,1]={P[1, 1]:g})")
        return CameraInput(_intrinsics(P[:, :3], width, height, ()))
    if not np.any(D):
        return CameraInput(_intrinsics(K, width, height, ()))
    if model in RADTAN_LENGTHS:
        if D.size > 8 and not np.any(D[8:]):
            D = D[:8]
        if D.size not in RADTAN_LENGTHS[model]:
            raise LensError(f"distortion_model {model} takes {' or '.join(map(str, RADTAN_LENGTHS[model]))} "
                            f"coefficients, got {D.size}: {D.tolist()}")
        return CameraInput(_intrinsics(K, width, height, tuple(D)))
    if model == "equidistant":
        if D.size != EQUIDISTANT_LENGTH:
            raise LensError(f"distortion_model equidistant takes 4 coefficients (k1..k4), got {D.size}: {D.tolist()}")
        pinhole = _intrinsics(K, width, height, ())
        map1, map2 = cv2.fisheye.initUndistortRectifyMap(pinhole.K, D.reshape(4, 1), np.eye(3), pinhole.K,
                                                         (pinhole.width, pinhole.height), cv2.CV_16SC2)
        return CameraInput(pinhole, Rectifier(pinhole, map1, map2))
    raise LensError(f"distortion_model {model!r} is not supported; expected one of {list(LENS_MODELS)} "
                    "(or a rectified stream)")


def _intrinsics(K: np.ndarray, width: int, height: int, dist: tuple) -> Intrinsics:
    try:
        return Intrinsics.from_matrix(K, int(width), int(height), dist=dist)
    except ValueError as exc:
        raise LensError(str(exc)) from None
