"""Ray casting of a 2.5D heightfield with explicit vertical walls.

The heightfield is a north-up raster of top-surface heights (local ENU metres):
cell ``(r, c)`` covers x in ``[west + c*gsd, west + (c+1)*gsd)`` and y in
``(north - (r+1)*gsd, north - r*gsd]`` and is a flat-topped column of height
``heights[r, c]``. Between two cells of different height there is a vertical wall.
NaN cells (DSM nodata) are holes: rays pass through them and can only hit the walls
of their neighbours.

Rays are parametrised as ``p(t) = centre + t * R_wc @ (x, y, 1)`` with camera-frame
rays of unit z, so the hit parameter ``t`` *is* the z-depth along the optical axis.

Traversal uses a max-mipmap of the heights (blocks of 2^L cells): a block is
skipped when the ray's segment over it stays above its maximum, which keeps high
oblique views fast. This module is shared by the synthetic scene renderer and the
``dsm_render`` depth source (render depth from a reference DSM at a prior pose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from deco_core.camera import Intrinsics

MISS = 0
TOP = 1
WALL = 2

SURFACE_SKY = 0
SURFACE_HORIZONTAL = 1
SURFACE_VERTICAL = 2

# Height used for nodata cells inside the traversal: below anything a ray reaches.
_HOLE = np.float32(-1.0e30)


@dataclass(frozen=True)
class HeightRaster:
    """Top-surface heights on a north-up grid in the local ENU frame."""

    heights: np.ndarray
    west: float
    north: float
    gsd: float

    def __post_init__(self) -> None:
        h = np.asarray(self.heights)
        if h.ndim != 2 or h.shape[0] < 1 or h.shape[1] < 1:
            raise ValueError(f"heights must be a non-empty 2-D array, got shape {h.shape}")
        if not np.isfinite(self.gsd) or self.gsd <= 0:
            raise ValueError(f"heightfield gsd must be positive, got {self.gsd!r}")
        if not (np.isfinite(self.west) and np.isfinite(self.north)):
            raise ValueError(f"heightfield origin must be finite, got west={self.west!r}, north={self.north!r}")
        object.__setattr__(self, "heights", np.ascontiguousarray(h, dtype=np.float32))

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape

    @property
    def east(self) -> float:
        return self.west + self.heights.shape[1] * self.gsd

    @property
    def south(self) -> float:
        return self.north - self.heights.shape[0] * self.gsd

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of local points; may fall outside the raster."""
        col = np.floor((np.asarray(x) - self.west) / self.gsd).astype(np.int64)
        row = np.floor((self.north - np.asarray(y)) / self.gsd).astype(np.int64)
        return row, col


@dataclass(frozen=True)
class RayHits:
    """Raw per-ray traversal output (flat arrays of N rays)."""

    t: np.ndarray          # float64 hit parameter (z-depth for unit-z camera rays), NaN on miss
    kind: np.ndarray       # uint8 MISS / TOP / WALL
    row: np.ndarray        # int32 cell hit (for walls: the higher cell the ray entered)
    col: np.ndarray
    axis: np.ndarray       # int8 wall orientation: 0 = wall normal along x, 1 = along y, -1 = top
    step: np.ndarray       # float32 wall height step (entered cell minus the cell left)
    normal: np.ndarray     # (N, 3) float32 world normal: walls face the ray's origin, tops +z, 0 on miss


@dataclass(frozen=True)
class RaycastResult:
    """Per-pixel ray-cast images."""

    depth: np.ndarray          # (H, W) float32 z-depth in metres, NaN where nothing is hit
    surface_class: np.ndarray  # (H, W) uint8 SURFACE_SKY / SURFACE_HORIZONTAL / SURFACE_VERTICAL
    normal: np.ndarray         # (H, W, 3) float32 world normal of the hit (walls: +-x/+-y, tops: +z), 0 on miss


class HeightfieldTracer:
    """Max-mipmap index of a :class:`HeightRaster`, built once, cast many times."""

    def __init__(self, raster: HeightRaster, vertical_slope_deg: float = 75.0) -> None:
        if not 0.0 < vertical_slope_deg < 90.0:
            raise ValueError(f"vertical_slope_deg must be in (0, 90), got {vertical_slope_deg!r}")
        self.raster = raster
        # A riser between two cells is a wall only if it is steeper than
        # vertical_slope_deg over one cell; lower risers sample a slope (pitched roof,
        # terrain, canopy) and count as horizontal-ish.
        self.slope_step_m = float(raster.gsd * np.tan(np.radians(vertical_slope_deg)))
        base = np.where(np.isfinite(raster.heights), raster.heights, _HOLE).astype(np.float32)
        self.zmax = float(base.max()) if np.any(base > _HOLE) else 0.0
        levels = [base]
        while max(levels[-1].shape) > 1:
            levels.append(_max_pool2(levels[-1]))
        self.n_levels = len(levels)
        self.mip_shape = np.array([lv.shape for lv in levels], dtype=np.int64)
        sizes = np.array([lv.size for lv in levels], dtype=np.int64)
        self.mip_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.mip_flat = np.concatenate([lv.ravel() for lv in levels]).astype(np.float32)

    def trace(self, origin: np.ndarray, directions: np.ndarray, max_range: float = np.inf) -> RayHits:
        """Trace rays ``origin + t * directions[i]`` (local ENU); ``max_range`` is the
        Euclidean distance beyond which a hit counts as a miss."""
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        d = np.ascontiguousarray(np.asarray(directions, dtype=np.float64).reshape(-1, 3))
        if not np.all(np.isfinite(origin)):
            raise ValueError(f"ray origin must be finite, got {origin.tolist()}")
        if not (max_range > 0):
            raise ValueError(f"max_range must be positive, got {max_range!r}")
        n = len(d)
        t = np.empty(n, np.float64)
        kind = np.empty(n, np.uint8)
        row = np.empty(n, np.int32)
        col = np.empty(n, np.int32)
        axis = np.empty(n, np.int8)
        step = np.empty(n, np.float32)
        r = self.raster
        _trace_many(origin, d, r.west, r.north, r.gsd, self.mip_flat, self.mip_offset, self.mip_shape,
                    self.zmax, float(min(max_range, 1e12)), t, kind, row, col, axis, step)
        normal = np.zeros((n, 3), np.float32)
        normal[kind == TOP, 2] = 1.0
        for a in (0, 1):
            sel = (kind == WALL) & (axis == a)
            normal[sel, a] = -np.sign(d[sel, a])
        return RayHits(t=t, kind=kind, row=row, col=col, axis=axis, step=step, normal=normal)

    def cast(self, R_wc: np.ndarray, centre: np.ndarray, intrinsics: Intrinsics,
             max_range: float = np.inf) -> RaycastResult:
        """Depth, surface class and normal images of a camera (distortion honoured:
        pixel (u, v) of the distorted image looks along ``intrinsics.rays``)."""
        R_wc = np.asarray(R_wc, dtype=np.float64)
        if R_wc.shape != (3, 3):
            raise ValueError(f"R_wc must be 3x3, got shape {R_wc.shape}")
        rays_cam = pixel_rays(intrinsics)
        hits = self.trace(centre, rays_cam @ R_wc.T, max_range)
        return self.images(hits, intrinsics.height, intrinsics.width)

    def images(self, hits: RayHits, height: int, width: int) -> RaycastResult:
        """Per-pixel images from the hits of one ray per pixel (row-major)."""
        return RaycastResult(
            depth=hits.t.astype(np.float32).reshape(height, width),
            surface_class=self.surface_class(hits).reshape(height, width),
            normal=hits.normal.reshape(height, width, 3),
        )

    def surface_class(self, hits: RayHits) -> np.ndarray:
        cls = np.where(hits.kind == MISS, SURFACE_SKY, SURFACE_HORIZONTAL).astype(np.uint8)
        cls[(hits.kind == WALL) & (hits.step > self.slope_step_m)] = SURFACE_VERTICAL
        return cls


def pixel_rays(intrinsics: Intrinsics, supersample: int = 1) -> np.ndarray:
    """Camera rays (N, 3) with unit z for every pixel (row-major), or for an
    ``supersample`` x ``supersample`` grid of sub-pixel samples per pixel, ordered
    (row, col, sub_row, sub_col)."""
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample!r}")
    s = int(supersample)
    offsets = (np.arange(s) + 0.5) / s - 0.5
    u = (np.arange(intrinsics.width)[:, None] + offsets[None, :]).ravel()
    v = (np.arange(intrinsics.height)[:, None] + offsets[None, :]).ravel()
    vv, uu = np.meshgrid(v, u, indexing="ij")
    # reorder (H*s, W*s) into (H, W, s, s)
    H, W = intrinsics.height, intrinsics.width
    uv = np.stack([uu, vv], axis=-1).reshape(H, s, W, s, 2).transpose(0, 2, 1, 3, 4).reshape(-1, 2)
    return intrinsics.rays(uv)


def raycast_heightfield(heights: np.ndarray, west: float, north: float, gsd: float,
                        R_wc: np.ndarray, centre: np.ndarray, intrinsics: Intrinsics,
                        max_range: float = np.inf, vertical_slope_deg: float = 75.0) -> RaycastResult:
    """One-shot convenience: z-depth (NaN on miss), surface class and normals of a
    camera at ``centre`` (local ENU) with rotation ``R_wc`` over a heightfield.
    Build a :class:`HeightfieldTracer` once instead when casting many frames."""
    tracer = HeightfieldTracer(HeightRaster(heights, west, north, gsd), vertical_slope_deg)
    return tracer.cast(R_wc, centre, intrinsics, max_range)


def _max_pool2(a: np.ndarray) -> np.ndarray:
    H, W = a.shape
    Hp, Wp = (H + 1) // 2 * 2, (W + 1) // 2 * 2
    p = np.full((Hp, Wp), _HOLE, np.float32)
    p[:H, :W] = a
    return p.reshape(Hp // 2, 2, Wp // 2, 2).max(axis=(1, 3))


@njit(cache=True, fastmath=False)
def trace_ray(ox, oy, oz, dx, dy, dz, west, north, gsd, mip_flat, mip_offset, mip_shape, zmax, t_max):
    """Trace one ray; returns (t, kind, row, col, axis, step). Grid units: u = columns
    (east), v = rows (south)."""
    n_levels = mip_shape.shape[0]
    H = mip_shape[0, 0]
    W = mip_shape[0, 1]
    u0 = (ox - west) / gsd
    v0 = (north - oy) / gsd
    du = dx / gsd
    dv = -dy / gsd
    big = 1e300
    # clip to the grid box
    t0 = 0.0
    t1 = t_max
    if du != 0.0:
        ta = (0.0 - u0) / du
        tb = (W - u0) / du
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif u0 < 0.0 or u0 >= W:
        return np.nan, 0, -1, -1, -1, 0.0
    if dv != 0.0:
        ta = (0.0 - v0) / dv
        tb = (H - v0) / dv
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif v0 < 0.0 or v0 >= H:
        return np.nan, 0, -1, -1, -1, 0.0
    # start where the ray comes down to the highest surface
    if dz < 0.0 and oz > zmax:
        t0 = max(t0, (zmax - oz) / dz)
    elif dz >= 0.0 and oz > zmax:
        return np.nan, 0, -1, -1, -1, 0.0
    if t0 >= t1:
        return np.nan, 0, -1, -1, -1, 0.0
    adu = abs(du)
    adv = abs(dv)
    eps = 1e-7 / max(max(adu, adv), 1e-12)
    t = t0
    axis = -1
    level = n_levels - 1
    while t < t1:
        te = t + eps
        uc = u0 + du * te
        vc = v0 + dv * te
        ci = int(np.floor(uc))
        ri = int(np.floor(vc))
        if ci < 0 or ri < 0 or ci >= W or ri >= H:
            break
        bc = ci >> level
        br = ri >> level
        size = 1 << level
        if du > 0.0:
            tu = ((bc + 1) * size - u0) / du
        elif du < 0.0:
            tu = (bc * size - u0) / du
        else:
            tu = big
        if dv > 0.0:
            tv = ((br + 1) * size - v0) / dv
        elif dv < 0.0:
            tv = (br * size - v0) / dv
        else:
            tv = big
        if tu < tv:
            t_exit = tu
            exit_axis = 0
        else:
            t_exit = tv
            exit_axis = 1
        if t_exit > t1:
            t_exit = t1
        z_in = oz + dz * t
        z_out = oz + dz * t_exit
        zmin = min(z_in, z_out)
        lw = mip_shape[level, 1]
        hmax = mip_flat[mip_offset[level] + br * lw + bc]
        if zmin > hmax:
            t = t_exit
            axis = exit_axis
            if level < n_levels - 1:
                level += 1
            continue
        if level > 0:
            level -= 1
            continue
        h = mip_flat[ri * W + ci]
        if z_in <= h:
            if axis < 0:
                # ray starts inside the surface (camera below a top): report a top hit
                return t, 1, ri, ci, -1, 0.0
            # the cell we left lies behind along the crossed axis
            if axis == 0:
                pc = ci - 1 if du > 0.0 else ci + 1
                pr = ri
            else:
                pr = ri - 1 if dv > 0.0 else ri + 1
                pc = ci
            hp = mip_flat[pr * W + pc] if (0 <= pr < H and 0 <= pc < W) else h
            return t, 2, ri, ci, axis, h - hp
        # descending ray crosses the cell's top inside the cell
        return (h - oz) / dz, 1, ri, ci, -1, 0.0
    return np.nan, 0, -1, -1, -1, 0.0


@njit(cache=True, parallel=True)
def _trace_many(origin, d, west, north, gsd, mip_flat, mip_offset, mip_shape, zmax, max_range,
                t, kind, row, col, axis, step):
    n = d.shape[0]
    for i in prange(n):
        norm = np.sqrt(d[i, 0] ** 2 + d[i, 1] ** 2 + d[i, 2] ** 2)
        res = trace_ray(origin[0], origin[1], origin[2], d[i, 0], d[i, 1], d[i, 2], west, north, gsd,
                        mip_flat, mip_offset, mip_shape, zmax, max_range / norm)
        t[i] = res[0]
        kind[i] = res[1]
        row[i] = res[2]
        col[i] = res[3]
        axis[i] = res[4]
        step[i] = res[5]
