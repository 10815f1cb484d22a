"""Parity checks between an exported ONNX graph and the wheel's PyTorch module."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KEYPOINT_TOLERANCE_PX = 1e-2
DESCRIPTOR_TOLERANCE = 1e-3
TIE_TOLERANCE = 1e-3


class ParityError(RuntimeError):
    """The ONNX graph disagrees with the PyTorch reference."""


@dataclass(frozen=True)
class DetectorParity:
    keypoints: int
    tie_swaps: int
    max_keypoint_error_px: float
    max_descriptor_error: float


def parity_images() -> tuple[np.ndarray, np.ndarray]:
    """A real photograph (scikit-image's astronaut, 640x480) and a homography warp of it."""
    import cv2
    from skimage import data

    image = cv2.resize(data.astronaut(), (640, 480), interpolation=cv2.INTER_AREA)
    homography = np.array([[0.95, 0.08, 20.0], [-0.06, 1.02, 10.0], [1e-5, 2e-5, 1.0]])
    return image, cv2.warpPerspective(image, homography, (640, 480))


def normalize_keypoints(kpts: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    size = np.asarray(size_wh, dtype=np.float32)
    return ((kpts - size / 2) / (size.max() / 2)).astype(np.float32)


def compare_detector(
    onnx_kpts: np.ndarray, onnx_scores: np.ndarray, onnx_desc: np.ndarray, onnx_valid: np.ndarray,
    ref_kpts: np.ndarray, ref_scores: np.ndarray, ref_desc: np.ndarray,
) -> DetectorParity:
    """Every valid ONNX keypoint has its own reference keypoint, with the same descriptor.

    Where two neighbouring pixels tie to within float noise, the maximum can flip
    between implementations; such a swap (a reference keypoint within 1.5 px whose
    score differs by at most TIE_TOLERANCE of the score range) is counted, not failed, up to 0.5 %.
    """
    kp, sc, desc = onnx_kpts[onnx_valid], onnx_scores[onnx_valid], onnx_desc[onnx_valid]
    if len(kp) == 0:
        raise ParityError("the ONNX detector returned no valid keypoint")
    if len(kp) < len(ref_kpts) and len(onnx_kpts) > len(kp):
        raise ParityError(f"the reference has {len(ref_kpts)} keypoints, the ONNX graph {len(kp)} valid ones")
    nearest = np.empty(len(kp), dtype=np.int64)
    dist = np.empty(len(kp))
    for start in range(0, len(kp), 1024):
        d2 = ((kp[start : start + 1024, None, :] - ref_kpts[None, :, :]) ** 2).sum(-1)
        nearest[start : start + 1024] = d2.argmin(1)
        dist[start : start + 1024] = np.sqrt(d2.min(1))
    exact = dist <= KEYPOINT_TOLERANCE_PX
    # float noise grows with the score range (DISK logits span hundreds)
    tie = TIE_TOLERANCE * max(1.0, float(np.abs(ref_scores).max()))
    swapped = ~exact & (dist <= 1.5) & (np.abs(sc - ref_scores[nearest]) <= tie)
    unexplained = ~exact & ~swapped
    if unexplained.any():
        bad = int(np.flatnonzero(unexplained)[0])
        raise ParityError(
            f"ONNX keypoint {kp[bad].tolist()} (score {sc[bad]:.6f}) is {dist[bad]:.4f} px from the nearest "
            f"reference keypoint (score {ref_scores[nearest[bad]]:.6f})"
        )
    if swapped.sum() > 0.005 * len(kp):
        raise ParityError(f"{int(swapped.sum())} of {len(kp)} keypoints moved to a tied neighbour")
    if len(np.unique(nearest[exact])) != int(exact.sum()):
        raise ParityError("two ONNX keypoints map to the same reference keypoint")
    desc_err = float(np.abs(desc[exact] - ref_desc[nearest[exact]]).max())
    if desc_err > DESCRIPTOR_TOLERANCE:
        raise ParityError(f"descriptor difference {desc_err:.2e} exceeds {DESCRIPTOR_TOLERANCE:.0e}")
    return DetectorParity(len(kp), int(swapped.sum()), float(dist[exact].max()), desc_err)


def compare_matches(onnx_matches: np.ndarray, ref_matches: np.ndarray) -> int:
    a = {tuple(m) for m in np.asarray(onnx_matches).tolist()}
    b = {tuple(m) for m in np.asarray(ref_matches).tolist()}
    if a != b:
        raise ParityError(f"matches differ: {len(a - b)} only in ONNX, {len(b - a)} only in PyTorch ({len(b)} total)")
    if not a:
        raise ParityError("no matches on the parity pair: the check would prove nothing")
    return len(a)
