"""What a real camera does to a frame after the optics: exposure errors, motion blur
and JPEG compression (the distortion is rendered with the frame itself). Each frame
draws its own errors from its own stream, so a frame's look does not depend on the
others."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class CameraErrors:
    exposure_ev: float = 0.0      # exposure error uniform in +-this, in EV
    motion_blur_px: float = 0.0   # blur length up to this, in a random direction
    jpeg_quality: int = 0         # 0: lossless

    @property
    def any(self) -> bool:
        return self.exposure_ev > 0 or self.motion_blur_px > 0 or self.jpeg_quality > 0


def motion_kernel(length_px: float, angle_rad: float) -> np.ndarray:
    """Normalised line kernel of ``length_px`` (antialiased by supersampling the line)."""
    size = int(np.ceil(length_px)) | 1
    size = max(size, 3)
    k = np.zeros((size, size), np.float32)
    c = (size - 1) / 2.0
    for s in np.linspace(-0.5, 0.5, 8 * size):
        x, y = c + s * length_px * np.cos(angle_rad), c + s * length_px * np.sin(angle_rad)
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        for dy, wy in ((0, 1 - fy), (1, fy)):
            for dx, wx in ((0, 1 - fx), (1, fx)):
                if 0 <= y0 + dy < size and 0 <= x0 + dx < size:
                    k[y0 + dy, x0 + dx] += wx * wy
    return k / k.sum()


def apply_camera_errors(rgb: np.ndarray, errors: CameraErrors, rng: np.random.Generator) -> np.ndarray:
    """The frame as the camera delivers it (uint8 RGB, same size)."""
    out = rgb.astype(np.float32)
    if errors.exposure_ev > 0:
        out *= np.float32(2.0 ** rng.uniform(-errors.exposure_ev, errors.exposure_ev))
    if errors.motion_blur_px > 0:
        length = rng.uniform(0.25, 1.0) * errors.motion_blur_px
        if length > 1.0:
            out = cv2.filter2D(out, -1, motion_kernel(length, rng.uniform(0.0, np.pi)), borderType=cv2.BORDER_REFLECT)
    img = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    if errors.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(errors.jpeg_quality)])
        if not ok:
            raise RuntimeError("JPEG encoding of a frame failed")
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return img
