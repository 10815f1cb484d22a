"""Absolute pose from 2D-3D correspondences: P3P RANSAC, refinement on inliers,
and a first-order covariance of the solution.

PnP returns world->camera (R_cw, t): x_cam = R_cw X_world + t; the camera centre is
c = -R_cw^T t (README, "Conventions"). World points should be in a local metric frame
(ENU around the tile), never raw UTM, so that float precision is not lost.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from deco_core.camera import Intrinsics
from deco_core.config import PnPConfig


@dataclass(frozen=True)
class PnPResult:
    success: bool
    reason: str
    """Empty on success; otherwise why no pose was produced."""
    num_correspondences: int
    R_cw: np.ndarray | None = None
    t: np.ndarray | None = None
    inliers: np.ndarray | None = None
    """Indices of RANSAC inliers into the correspondence arrays."""
    reprojection_rmse_px: float = float("nan")
    """RMSE of the inlier residuals after refinement."""
    covariance: np.ndarray | None = None
    """6x6 covariance of (camera centre [m], camera rotation [rad]) in the world frame;
    the rotation part is a small-angle perturbation applied on the world side of R_wc."""

    @property
    def num_inliers(self) -> int:
        return 0 if self.inliers is None else int(len(self.inliers))

    @property
    def inlier_ratio(self) -> float:
        """r = n / m: RANSAC inliers over correspondences given to PnP (paper eq. 13)."""
        return self.num_inliers / self.num_correspondences if self.num_correspondences else 0.0

    @property
    def camera_centre(self) -> np.ndarray | None:
        if self.R_cw is None or self.t is None:
            return None
        return camera_centre(self.R_cw, self.t)


def camera_centre(R_cw: np.ndarray, t: np.ndarray) -> np.ndarray:
    """c = -R^T t."""
    return -np.asarray(R_cw).T @ np.asarray(t).reshape(3)


MIN_CORRESPONDENCES = 4



def solve_pnp(
    points_2d: np.ndarray,
    points_3d: np.ndarray,
    intrinsics: Intrinsics,
    params: PnPConfig = PnPConfig(),
) -> PnPResult:
    """P3P inside RANSAC, then Levenberg-Marquardt refinement on the inliers.


    Pixels are raw (distorted) image pixels; the intrinsics' distortion is applied.
    """
    p2 = np.ascontiguousarray(np.asarray(points_2d, dtype=np.float64).reshape(-1, 2))
    p3 = np.ascontiguousarray(np.asarray(points_3d, dtype=np.float64).reshape(-1, 3))
    if len(p2) != len(p3):
        raise ValueError(f"got {len(p2)} image points but {len(p3)} world points")
    finite = np.all(np.isfinite(p2), axis=1) & np.all(np.isfinite(p3), axis=1)
    if not np.all(finite):
        raise ValueError(f"correspondences contain non-finite values at {np.flatnonzero(~finite)[:5].tolist()}")
    m = len(p2)
    if m < MIN_CORRESPONDENCES:
        return PnPResult(False, f"too few correspondences for PnP: {m} < {MIN_CORRESPONDENCES}", m)

    K = intrinsics.K
    dist = intrinsics.dist_coeffs
    cv2.setRNGSeed(int(params.seed))
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        p3, p2, K, dist,
        iterationsCount=int(params.iterations),
        reprojectionError=float(params.reprojection_error_px),
        confidence=float(params.confidence),
        flags=cv2.SOLVEPNP_P3P,
    )
    if not ok or inliers is None or len(inliers) < MIN_CORRESPONDENCES:
        n = 0 if inliers is None else len(inliers)
        return PnPResult(False, f"RANSAC found no consensus ({n} inliers of {m})", m,
                         inliers=None if inliers is None else inliers.ravel())
    inliers = inliers.ravel()
    if params.refine:
        # The minimal-sample RANSAC pose misses some true inliers; alternate refining
        # and re-scoring until the inlier set is stable, so the final pose is the
        # least-squares one of its own inliers (which the covariance assumes).
        for _ in range(_MAX_RESCORE_ROUNDS):
            rvec, tvec = _refine(p3[inliers], p2[inliers], K, dist, rvec, tvec)
            residuals = _residuals(p3, p2, rvec, tvec, K, dist)
            rescored = np.flatnonzero(np.linalg.norm(residuals, axis=1) < params.reprojection_error_px)
            if len(rescored) < MIN_CORRESPONDENCES or np.array_equal(rescored, inliers):
                break
            inliers = rescored
    R_cw, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    res = _residuals(p3[inliers], p2[inliers], rvec, tvec, K, dist)
    rmse = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    cov = pose_covariance(p3[inliers], rvec, tvec, K, dist, res)
    return PnPResult(True, "", m, R_cw=R_cw, t=t, inliers=inliers, reprojection_rmse_px=rmse, covariance=cov)


def pose_covariance(
    points_3d: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray, dist: np.ndarray,
    residuals: np.ndarray,
) -> np.ndarray | None:
    """Inverse Gauss-Newton information of the inlier reprojection residuals, scaled
    by their variance, mapped from (rvec, tvec) to (camera centre, world-side rotation).

    Returns None when the information matrix is singular (degenerate geometry).
    """
    n = len(points_3d)
    dof = 2 * n - 6
    if dof <= 0:
        return None
    _, jac = cv2.projectPoints(points_3d, rvec, tvec, K, dist)
    J = jac[:, :6]  # d(pixels)/d(rvec, tvec)
    sigma2 = float(np.sum(residuals**2) / dof)
    info = J.T @ J
    if np.linalg.cond(info) > 1e12:
        return None
    cov_rt = sigma2 * np.linalg.inv(info)

    # Map (rvec, tvec) -> (c, theta_w) numerically: c = -R^T t, R_wc = R^T.
    def state(x: np.ndarray) -> np.ndarray:
        R, _ = cv2.Rodrigues(x[:3])
        return -R.T @ x[3:]

    x0 = np.r_[rvec.ravel(), tvec.ravel()]
    R0, _ = cv2.Rodrigues(rvec)
    A = np.zeros((6, 6))
    eps = 1e-6
    for i in range(6):
        dx = np.zeros(6)
        dx[i] = eps
        A[:3, i] = (state(x0 + dx) - state(x0 - dx)) / (2 * eps)
        Rp, _ = cv2.Rodrigues((x0 + dx)[:3])
        Rm, _ = cv2.Rodrigues((x0 - dx)[:3])
        # World-side perturbation: R_wc' = exp([w]) R_wc  =>  [w] = R_wc' R_wc^T.
        dW = (Rp.T @ R0 - Rm.T @ R0) / (2 * eps)
        A[3:, i] = [dW[2, 1], dW[0, 2], dW[1, 0]]
    cov = A @ cov_rt @ A.T
    return 0.5 * (cov + cov.T)


_LM_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-14)
_MAX_RESCORE_ROUNDS = 5


def _refine(p3, p2, K, dist, rvec, tvec):
    return cv2.solvePnPRefineLM(p3, p2, K, dist, rvec.copy(), tvec.copy(), criteria=_LM_CRITERIA)


def _residuals(p3, p2, rvec, tvec, K, dist) -> np.ndarray:
    proj, _ = cv2.projectPoints(p3, rvec, tvec, K, dist)
    return proj.reshape(-1, 2) - p2
