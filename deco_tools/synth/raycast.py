"""Numba backend of the heightfield ray caster for the scene generator.

:mod:`deco_core.heightfield` defines the heightfield, its max-mipmap and the hit
semantics, and traces with a vectorised numpy kernel (the onboard runtime has no
numba). The generator renders many supersampled frames and needs the per-ray
compiled kernel here: :class:`FastHeightfieldTracer` swaps it in and shares
everything else with the core class; :func:`trace_ray` is also called per sample
by the renderer's shading kernel. Both kernels give the same hits.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from deco_core.heightfield import HeightfieldTracer, HeightRaster, RaycastResult, Traversal, pixel_rays

__all__ = ["FastHeightfieldTracer", "HeightRaster", "RaycastResult", "pixel_rays", "trace_ray"]


class FastHeightfieldTracer(HeightfieldTracer):
    """:class:`HeightfieldTracer` whose traversal runs the parallel numba kernel."""

    def _traverse(self, origin: np.ndarray, d: np.ndarray, max_range: float) -> Traversal:
        n = len(d)
        t = np.empty(n, np.float64)
        kind = np.empty(n, np.uint8)
        row = np.empty(n, np.int32)
        col = np.empty(n, np.int32)
        axis = np.empty(n, np.int8)
        step = np.empty(n, np.float32)
        r = self.raster
        _trace_many(origin, d, r.west, r.north, r.gsd, self.mip_flat, self.mip_offset, self.mip_shape,
                    self.zmax, max_range, t, kind, row, col, axis, step)
        return t, kind, row, col, axis, step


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
