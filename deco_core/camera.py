"""Pinhole intrinsics with OpenCV distortion, resize/crop bookkeeping, projection
and back-projection (paper eq. 2).

Pixel convention (OpenCV): the centre of the top-left pixel is (0, 0); u grows to
the right, v grows down. Resizing by s maps u to (u + 0.5) s - 0.5.
Distortion coefficients follow OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"intrinsics {name} must be finite, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx!r}, fy={self.fy!r}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be positive, got {self.width!r}x{self.height!r}")
        if len(self.dist) not in (0, 4, 5, 8):
            raise ValueError(f"distortion must have 0, 4, 5 or 8 coefficients, got {len(self.dist)}: {self.dist!r}")
        if not all(np.isfinite(self.dist)):
            raise ValueError(f"distortion coefficients must be finite, got {self.dist!r}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int, dist=()) -> "Intrinsics":
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise ValueError(f"camera matrix must be 3x3, got shape {K.shape}")
        if abs(K[0, 1]) > 1e-9:
            raise ValueError(f"camera matrix with skew is not supported, got K[0,1]={K[0, 1]!r}")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height, tuple(np.asarray(dist, float).ravel()))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion as the array OpenCV expects (zeros when undistorted)."""
        return np.asarray(self.dist if self.dist else (0.0, 0.0, 0.0, 0.0), dtype=float)

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.dist)

    def undistorted(self) -> "Intrinsics":
        return replace(self, dist=())

    def scaled(self, new_width: int, new_height: int) -> "Intrinsics":
        """Intrinsics of the image resized to new_width x new_height."""
        sx = new_width / self.width
        sy = new_height / self.height
        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=int(new_width),
            height=int(new_height),
        )

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the sub-image [y0:y0+height, x0:x0+width]."""
        if x0 < 0 or y0 < 0 or x0 + width > self.width or y0 + height > self.height:
            raise ValueError(
                f"crop ({x0}, {y0}, {width}x{height}) is outside the {self.width}x{self.height} image"
            )
        return replace(self, cx=self.cx - x0, cy=self.cy - y0, width=int(width), height=int(height))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) to pixels (N, 2), with distortion if any.
        Points at or behind the camera (z <= 0) give NaN."""
        P = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        out = np.full((len(P), 2), np.nan)
        front = P[:, 2] > 0
        if not np.any(front):
            return out
        if self.has_distortion:
            uv, _ = cv2.projectPoints(P[front], np.zeros(3), np.zeros(3), self.K, self.dist_coeffs)
            out[front] = uv.reshape(-1, 2)
        else:
            Q = P[front]
            out[front, 0] = self.fx * Q[:, 0] / Q[:, 2] + self.cx
            out[front, 1] = self.fy * Q[:, 1] / Q[:, 2] + self.cy
        return out

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) to the pixels an ideal pinhole with the same K sees."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if not self.has_distortion or len(uv) == 0:
            return uv.copy()
        return cv2.undistortPoints(uv[:, None, :], self.K, self.dist_coeffs, P=self.K).reshape(-1, 2)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Camera-frame rays (N, 3) with z = 1 through pixels (N, 2)."""
        und = self.undistort_pixels(uv)
        return np.column_stack(
            [(und[:, 0] - self.cx) / self.fx, (und[:, 1] - self.cy) / self.fy, np.ones(len(und))]
        )

    def backproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) with z-depth (N,) to camera-frame points (N, 3) (eq. 2)."""
        return self.rays(uv) * np.asarray(z, dtype=float).reshape(-1, 1)

    def backproject_depth_map(self, depth: np.ndarray) -> np.ndarray:
        """Dense eq. 2 on an undistorted z-depth map (H, W) -> points (H, W, 3) float32."""
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != (self.height, self.width):
            raise ValueError(
                f"depth map shape {depth.shape} does not match intrinsics {self.height}x{self.width}"
            )
        u = (np.arange(self.width, dtype=np.float32) - np.float32(self.cx)) / np.float32(self.fx)
        v = (np.arange(self.height, dtype=np.float32) - np.float32(self.cy)) / np.float32(self.fy)
        return np.stack([depth * u[None, :], depth * v[:, None], depth], axis=-1)

    def to_dict(self) -> dict:
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height, "dist": list(self.dist),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        try:
            return cls(d["fx"], d["fy"], d["cx"], d["cy"], d["width"], d["height"], tuple(d.get("dist", ())))
        except KeyError as exc:
            raise ValueError(f"intrinsics are missing the field {exc.args[0]!r}: {d!r}") from None
