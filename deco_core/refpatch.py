"""Where to look in the map: the camera's ground footprint from the prior pose and
the reference patch around it (the paper's protocol: footprint x 1.5, rotated so the
camera's yaw points up), enlarged by the prior's uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core.camera import Intrinsics
from deco_core.config import PatchConfig
from deco_core.refmap import grid_affine


@dataclass(frozen=True)
class PatchPlan:
    centre_xy: np.ndarray
    yaw_deg: float
    gsd: float
    width_px: int
    height_px: int
    footprint_xy: np.ndarray
    """(N, 2) local ground points of the image border rays (clipped)."""

    @property
    def local_from_pixel(self) -> np.ndarray:
        return grid_affine(self.centre_xy, self.yaw_deg, self.gsd, self.width_px, self.height_px)


def ground_footprint(
    centre_xyz: np.ndarray, R_wc: np.ndarray, intrinsics: Intrinsics, ground_z: float, max_range_m: float,
    samples_per_edge: int = 5,
) -> np.ndarray:
    """Ground points (N, 2) hit by rays along the image border, intersected with the
    plane z = ground_z; rays that miss it or hit beyond ``max_range_m`` (horizontal)
    are clipped at that range along their heading."""
    w, h = intrinsics.width - 1, intrinsics.height - 1
    t = np.linspace(0.0, 1.0, samples_per_edge, endpoint=False)
    border = np.concatenate([
        np.column_stack([t * w, np.zeros_like(t)]),
        np.column_stack([np.full_like(t, w), t * h]),
        np.column_stack([w - t * w, np.full_like(t, h)]),
        np.column_stack([np.zeros_like(t), h - t * h]),
    ])
    rays = intrinsics.rays(border) @ np.asarray(R_wc, float).T
    c = np.asarray(centre_xyz, float).reshape(3)
    horiz = np.linalg.norm(rays[:, :2], axis=1)
    depth_below = c[2] - ground_z
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hit = np.where(rays[:, 2] < -1e-9, -depth_below / rays[:, 2], np.inf)
    reach = t_hit * horiz
    clip = ~(reach <= max_range_m)
    points = c[:2] + t_hit[:, None] * rays[:, :2]
    # A ray pointing straight down never reaches max range, so horiz > 0 where clipped.
    heading = rays[clip, :2] / np.maximum(horiz[clip, None], 1e-12)
    points[clip] = c[:2] + max_range_m * heading
    return points


def plan_patch(
    prior_xyz: np.ndarray,
    prior_sigma_xy_m: float,
    R_wc: np.ndarray,
    yaw_deg: float,
    intrinsics: Intrinsics,
    ground_z: float,
    map_gsd: float,
    params: PatchConfig = PatchConfig(),
) -> PatchPlan:
    """Rotated patch (yaw up) covering the footprint x scale plus the uncertainty."""
    if not np.isfinite(ground_z):
        raise ValueError(f"ground height under the prior must be finite, got {ground_z!r}")
    if prior_xyz[2] - ground_z <= 1.0:
        raise ValueError(
            f"the prior camera height {prior_xyz[2]:.1f} m is not above the ground ({ground_z:.1f} m)"
        )
    height = prior_xyz[2] - ground_z
    max_range = min(params.max_range_m, params.max_range_heights * height)
    fp = ground_footprint(prior_xyz, R_wc, intrinsics, ground_z, max_range)
    psi = np.radians(yaw_deg)
    right = np.array([np.cos(psi), -np.sin(psi)])
    up = np.array([np.sin(psi), np.cos(psi)])
    a = fp @ right
    b = fp @ up
    centre = right * (a.min() + a.max()) / 2 + up * (b.min() + b.max()) / 2
    margin = 2.0 * params.uncertainty_sigmas * max(prior_sigma_xy_m, 0.0)
    width_m = (a.max() - a.min()) * params.footprint_scale + margin
    height_m = (b.max() - b.min()) * params.footprint_scale + margin
    # Match the image's ground resolution at its centre, never finer than the map and
    # never more than max_patch_px on a side.
    gsd = max(map_gsd, centre_ground_resolution(height, R_wc, intrinsics), max(width_m, height_m) / params.max_patch_px)
    return PatchPlan(
        centre_xy=centre,
        yaw_deg=float(yaw_deg),
        gsd=float(gsd),
        width_px=max(16, int(np.ceil(width_m / gsd))),
        height_px=max(16, int(np.ceil(height_m / gsd))),
        footprint_xy=fp,
    )


def centre_ground_resolution(height_m: float, R_wc: np.ndarray, intrinsics: Intrinsics) -> float:
    """Metres per pixel on flat ground at the image centre: slant range r over f across
    the view and r / (f sin(depression)) along it; their geometric mean."""
    forward = np.asarray(R_wc, float)[:, 2]
    sin_dep = max(-forward[2], 0.1)  # below ~6 degrees the centre ray barely meets the ground
    r = height_m / sin_dep
    f = np.sqrt(intrinsics.fx * intrinsics.fy)
    return float(r / (f * np.sqrt(sin_dep)))
