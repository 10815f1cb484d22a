"""The DECO method proper (paper Section 3): depth -> normals -> geometric
co-visibility map (the paper's co-visibility prior) -> GS-CoVis keypoint score -> top-K
selection, and the dominant-plane gravity fallback (Section 5.3).

Everything here is invariant to a global scale of the depth map, so relative depth
from a monocular model is fine.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from deco_core.camera import Intrinsics
from deco_core.config import CovisConfig


@dataclass(frozen=True)
class CovisMap:
    """The dense co-visibility map of one image."""

    valid: np.ndarray
    """(H, W) bool: depth and its finite-difference stencil are usable."""
    raw: np.ndarray
    """(H, W) float32 a = |cos(n, g_c)| (eq. 6); 0 where invalid."""
    refined: np.ndarray
    """(H, W) float32 a_hat = closing(opening(a)) (eq. 7)."""


@dataclass(frozen=True)
class Selection:
    """Result of keypoint ranking: indices into the candidate list, best first."""

    indices: np.ndarray
    """(K',) int64, K' = min(K, N)."""
    covis: np.ndarray
    """(N,) a_i sampled at every candidate."""
    saliency: np.ndarray
    """(N,) rho_i of every candidate."""
    score: np.ndarray
    """(N,) the score used for ranking (w_i for DECO, s_i for the baseline)."""


def depth_valid_mask(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def surface_normals(
    depth: np.ndarray, intrinsics: Intrinsics, params: CovisConfig = CovisConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Normals by central differences of the back-projected cloud (eq. 2-4).

    Returns (normals (H, W, 3) float32 with NaN where invalid, valid (H, W) bool).
    Normals are oriented towards the camera. A pixel is invalid when its depth or
    any of its four stencil neighbours is invalid, when the stencil leaves the image,
    or when the stencil straddles a depth discontinuity.
    """
    depth = _as_depth(depth, intrinsics)
    normals = np.full(depth.shape + (3,), np.nan, dtype=np.float32)
    valid = np.zeros(depth.shape, dtype=bool)
    for rows, cols, (nx, ny, nz), norm, ok in _normal_blocks(depth, intrinsics, params):
        with np.errstate(invalid="ignore", divide="ignore"):
            # t_u x t_v points away from the camera for an image-aligned surface
            # (x right, y down, z forward); flip so normals face the viewer.
            n = np.stack([nx, ny, nz], axis=-1) / -norm[..., None]
        n[~ok] = np.nan
        normals[rows, cols] = n
        valid[rows, cols] = ok
    return normals, valid


def covisibility_map(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    gravity_cam: np.ndarray,
    params: CovisConfig = CovisConfig(),
) -> CovisMap:
    """Dense geometric co-visibility map a_hat (the paper's prior, eq. 6-7).

    Invalid pixels (sky, depth edges, image border) score 0: nothing there can be
    verified as visible from above. The morphology runs on the continuous map.
    """
    depth = _as_depth(depth, intrinsics)
    g = _unit_gravity(gravity_cam).astype(np.float32)
    raw = np.zeros(depth.shape, dtype=np.float32)
    valid = np.zeros(depth.shape, dtype=bool)
    for rows, cols, (nx, ny, nz), norm, ok in _normal_blocks(depth, intrinsics, params):
        with np.errstate(invalid="ignore", divide="ignore"):
            a = np.abs(nx * g[0] + ny * g[1] + nz * g[2]) / norm
        raw[rows, cols] = np.where(ok, np.minimum(a, 1.0), 0.0)
        valid[rows, cols] = ok
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (params.kernel_size, params.kernel_size))
    opened = cv2.morphologyEx(raw, cv2.MORPH_OPEN, kernel, borderType=cv2.BORDER_REPLICATE)
    refined = cv2.morphologyEx(opened, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE)
    return CovisMap(valid=valid, raw=raw, refined=refined)


def resize_covis_map(covis: CovisMap, width: int, height: int) -> CovisMap:
    """The co-visibility map of a depth map rendered at a reduced resolution, brought to the
    image's (bilinear for the continuous maps, nearest for the mask): a render at half
    resolution costs a quarter and the map it gives is smooth anyway."""
    if covis.refined.shape == (height, width):
        return covis
    size = (int(width), int(height))
    return CovisMap(
        valid=cv2.resize(covis.valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool),
        raw=cv2.resize(covis.raw, size, interpolation=cv2.INTER_LINEAR),
        refined=cv2.resize(covis.refined, size, interpolation=cv2.INTER_LINEAR),
    )


# Rows per block: keeps every temporary small enough to stay in cache and off the
# page-faulting large-allocation path, which otherwise dominates the run time.
_BLOCK_ROWS = 32


def _normal_blocks(depth: np.ndarray, intrinsics: Intrinsics, params: CovisConfig):
    """Yield (rows, cols, (nx, ny, nz), |n|, valid) for blocks of the inner region
    (the image minus a delta border), n = t_u x t_v un-normalised."""
    d = params.delta
    H, W = depth.shape
    if H <= 2 * d or W <= 2 * d:
        return
    with np.errstate(invalid="ignore"):
        Z = np.where(depth > 0, depth, np.float32(np.nan))  # NaN stays NaN
    # Eq. 2 factored: X = Z * ku(u), Y = Z * kv(v).
    ku = ((np.arange(W, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx))[None, :]
    kv = ((np.arange(H, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy))[:, None]
    cols = slice(d, W - d)
    ku_c, ku_l, ku_r = ku[:, cols], ku[:, : W - 2 * d], ku[:, 2 * d:]
    ratio = np.float32(params.discontinuity_ratio)
    floor_scale = np.float32(params.discontinuity_floor * d)
    for r0 in range(d, H - d, _BLOCK_ROWS):
        r1 = min(r0 + _BLOCK_ROWS, H - d)
        rows = slice(r0, r1)
        z_c = Z[rows, cols]
        z_l, z_r = Z[rows, : W - 2 * d], Z[rows, 2 * d:]
        z_u, z_b = Z[r0 - d:r1 - d, cols], Z[r0 + d:r1 + d, cols]
        kv_c, kv_u, kv_b = kv[rows], kv[r0 - d:r1 - d], kv[r0 + d:r1 + d]

        dz_u = z_r - z_l
        dz_v = z_b - z_u
        tu0, tu1 = z_r * ku_r - z_l * ku_l, dz_u * kv_c
        tv0, tv1 = dz_v * ku_c, z_b * kv_b - z_u * kv_u
        nx = tu1 * dz_v - dz_u * tv1
        ny = dz_u * tv0 - tu0 * dz_v
        nz = tu0 * tv1 - tu1 * tv0
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        with np.errstate(invalid="ignore"):
            floor = floor_scale * z_c
            # NaN depths make every comparison False, so the stencil check is implied.
            ok = (
                _smooth_steps(z_r - z_c, z_c - z_l, ratio, floor)
                & _smooth_steps(z_b - z_c, z_c - z_u, ratio, floor)
                & (norm > 0)
            )
        yield rows, cols, (nx, ny, nz), norm, ok


def sample_bilinear(field: np.ndarray, keypoints_xy: np.ndarray) -> np.ndarray:
    """Bilinear samples of a (H, W) map at sub-pixel keypoints (N, 2) in OpenCV pixel
    coordinates; positions outside the image clamp to the border (eq. 8: a_i)."""
    field = np.asarray(field, dtype=np.float32)
    kp = np.asarray(keypoints_xy, dtype=np.float64).reshape(-1, 2)
    if len(kp) == 0:
        return np.zeros(0, dtype=np.float32)
    H, W = field.shape
    x = np.clip(kp[:, 0], 0.0, W - 1.0)
    y = np.clip(kp[:, 1], 0.0, H - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2) if W > 1 else np.zeros(len(x), np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2) if H > 1 else np.zeros(len(y), np.int64)
    x1 = np.minimum(x0 + 1, W - 1)
    y1 = np.minimum(y0 + 1, H - 1)
    fx = x - x0
    fy = y - y0
    top = field[y0, x0] * (1 - fx) + field[y0, x1] * fx
    bottom = field[y1, x0] * (1 - fx) + field[y1, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def rank_normalize(scores: np.ndarray) -> np.ndarray:
    """rho_i = 1 - rank_desc(s_i) / (N - 1) (eq. 8).

    Ties share the best rank of their group ("competition" ranking), so equal scores
    always get equal saliency and the result does not depend on input order.
    N = 1 gives rho = 1.
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(s)):
        bad = np.flatnonzero(~np.isfinite(s))[:5]
        raise ValueError(f"detector scores must be finite; non-finite at indices {bad.tolist()}")
    N = len(s)
    if N == 0:
        return np.zeros(0, dtype=np.float64)
    if N == 1:
        return np.ones(1, dtype=np.float64)
    order = np.argsort(-s, kind="stable")
    sorted_s = s[order]
    first_of_group = np.r_[True, sorted_s[1:] != sorted_s[:-1]]
    group_rank = np.maximum.accumulate(np.where(first_of_group, np.arange(N), 0))
    ranks = np.empty(N, dtype=np.float64)
    ranks[order] = group_rank
    return 1.0 - ranks / (N - 1)


def gs_covis_score(covis: np.ndarray, saliency: np.ndarray, lam: float) -> np.ndarray:
    """w_i = a_i^lambda * rho_i (eq. 9); 0^0 counts as 1 so lambda = 0 is pure saliency."""
    a = np.clip(np.asarray(covis, dtype=np.float64), 0.0, 1.0)
    return np.power(a, lam) * np.asarray(saliency, dtype=np.float64)


def top_k(primary: np.ndarray, k: int, secondary: np.ndarray | None = None) -> np.ndarray:
    """Indices of the k largest ``primary`` values, best first; ties go to the larger
    ``secondary`` value, then to the lower index, so the selection is deterministic."""
    primary = np.asarray(primary, dtype=np.float64).reshape(-1)
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k!r}")
    secondary = np.zeros_like(primary) if secondary is None else np.asarray(secondary, np.float64).reshape(-1)
    order = np.lexsort((np.arange(len(primary)), -secondary, -primary))
    return order[: min(k, len(primary))]


def select_deco(
    keypoints_xy: np.ndarray, detector_scores: np.ndarray, covis: CovisMap, params: CovisConfig = CovisConfig(),
    covisible: np.ndarray | None = None, covisible_min: float = 0.0,
) -> Selection:
    """DECO selection: rank by GS-CoVis w_i, keep top K (eq. 9-10).
    ``covisible`` (candidate indices) are known co-visible by other evidence: a_i = 1,
    for those the map puts at ``covisible_min`` or more (the map still vetoes walls)."""
    a = sample_bilinear(covis.refined, keypoints_xy)
    if covisible is not None:
        vouched = np.asarray(covisible, dtype=np.int64)
        a[vouched[a[vouched] >= covisible_min]] = 1.0
    rho = rank_normalize(detector_scores)
    w = gs_covis_score(a, rho, params.lam)
    idx = top_k(w, params.top_k, secondary=detector_scores)
    return Selection(indices=idx, covis=a, saliency=rho, score=w)


def select_baseline(
    detector_scores: np.ndarray, params: CovisConfig = CovisConfig(), covis: CovisMap | None = None,
    keypoints_xy: np.ndarray | None = None,
) -> Selection:
    """The plain pipeline: top K by detector score. The co-visibility map, when given, is only
    sampled for reporting."""
    s = np.asarray(detector_scores, dtype=np.float64).reshape(-1)
    rho = rank_normalize(s)
    if covis is not None and keypoints_xy is not None:
        a = sample_bilinear(covis.refined, keypoints_xy)
    else:
        a = np.full(len(s), np.nan, dtype=np.float32)
    return Selection(indices=top_k(s, params.top_k), covis=a, saliency=rho, score=s)


@dataclass(frozen=True)
class PlaneGravity:
    """Dominant-plane gravity estimate (Sec. 5.3, eq. 10-11)."""

    gravity_cam: np.ndarray
    """Unit vector pointing from the camera towards the plane (down)."""
    confidence: float
    """(inliers of the dominant plane - inliers of the best other plane) / points,
    in [0, 1]: near 0 when two planes are equally supported (e.g. two walls)."""
    inlier_fraction: float
    threshold: float
    """Inlier distance used, in the depth map's own units."""


def dominant_plane_gravity(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    relative_threshold: float = 0.01,
    iterations: int = 500,
    max_points: int = 20000,
    seed: int = 0,
    second_plane_min_angle_deg: float = 20.0,
) -> PlaneGravity:
    """Gravity as the normal of the dominant plane of the back-projected cloud.

    The inlier threshold is ``relative_threshold`` x the median depth, so a depth map
    multiplied by a constant gives the same plane. The normal is oriented from the
    camera towards the plane, i.e. down for a camera looking at the ground.
    """
    depth = _as_depth(depth, intrinsics)
    if not relative_threshold > 0:
        raise ValueError(f"relative_threshold must be > 0, got {relative_threshold!r}")
    ok = depth_valid_mask(depth)
    if ok.sum() < 3:
        raise ValueError(f"dominant-plane fallback needs at least 3 valid depth pixels, got {int(ok.sum())}")
    points = intrinsics.backproject_depth_map(np.where(ok, depth, 0.0))[ok].astype(np.float64)
    rng = np.random.default_rng(seed)
    if len(points) > max_points:
        points = points[rng.choice(len(points), max_points, replace=False)]
    threshold = relative_threshold * float(np.median(points[:, 2]))

    n1, d1, in1 = _ransac_plane(points, threshold, iterations, rng)
    if n1 is None:
        raise ValueError("dominant-plane fallback found no plane: the valid depth points are degenerate")
    n1, d1 = _refine_plane(points[in1])
    in1 = np.abs(points @ n1 + d1) < threshold

    rest = points[~in1]
    second = 0
    if len(rest) >= 3:
        n2, _, in2 = _ransac_plane(rest, threshold, iterations, rng)
        if n2 is not None and _angle_deg(n1, n2) >= second_plane_min_angle_deg:
            second = int(in2.sum())

    # Orient from the camera centre (origin) towards the plane: n.X + d = 0 with d < 0.
    if d1 > 0:
        n1 = -n1
    count = len(points)
    return PlaneGravity(
        gravity_cam=n1,
        confidence=float(max(0, int(in1.sum()) - second) / count),
        inlier_fraction=float(in1.sum() / count),
        threshold=threshold,
    )


def _ransac_plane(points: np.ndarray, threshold: float, iterations: int, rng: np.random.Generator):
    best_n, best_d, best_in, best_count = None, None, None, -1
    n_pts = len(points)
    for _ in range(iterations):
        sample = points[rng.choice(n_pts, 3, replace=False)]
        n = np.cross(sample[1] - sample[0], sample[2] - sample[0])
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        d = -float(n @ sample[0])
        inliers = np.abs(points @ n + d) < threshold
        count = int(inliers.sum())
        if count > best_count:
            best_n, best_d, best_in, best_count = n, d, inliers, count
    return best_n, best_d, best_in


def _refine_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (smallest principal axis) through inliers."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    n = vt[-1]
    return n, -float(n @ centroid)


def _smooth_steps(forward: np.ndarray, backward: np.ndarray, ratio: np.float32, floor: np.ndarray) -> np.ndarray:
    """Neither step exceeds ``ratio`` times the other (plus the floor)."""
    f = np.abs(forward)
    b = np.abs(backward)
    return (f <= ratio * b + floor) & (b <= ratio * f + floor)


def _unit_gravity(g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, dtype=np.float64).reshape(-1)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"gravity must be a finite 3-vector, got {g.tolist()}")
    norm = np.linalg.norm(g)
    if norm < 1e-9:
        raise ValueError(f"gravity must be non-zero, got {g.tolist()}")
    return g / norm


def _as_depth(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2-D map, got shape {depth.shape}")
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth map shape {depth.shape} does not match the intrinsics' {intrinsics.height}x{intrinsics.width}"
        )
    return depth


def _angle_deg(n1: np.ndarray, n2: np.ndarray) -> float:
    c = abs(float(n1 @ n2))
    return float(np.degrees(np.arccos(min(1.0, c))))
