"""Perspective renderer of a synthetic scene: the numba heightfield ray caster of
:mod:`.raycast` plus facade shading, the sunlit top texture (mip-mapped by the ray
footprint), sun/shadow on walls, haze and sky, with supersampling."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit, prange

from deco_core.camera import Intrinsics
from deco_tools.synth.raycast import FastHeightfieldTracer, RaycastResult, pixel_rays, trace_ray
from deco_tools.synth.textures import F_BASE, F_X0, F_Y0, facade_colour

ZENITH = np.array([0.33, 0.52, 0.85])


@dataclass(frozen=True)
class Shading:
    sun_direction: np.ndarray   # unit vector towards the sun (ENU)
    sun_intensity: float
    ambient: float
    haze_rgb: np.ndarray        # colour of distant air (RGB in [0, 1])
    haze_distance_m: float      # e-folding distance of the haze
    max_range_m: float          # surfaces fade into haze towards this range and vanish beyond


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray             # (H, W, 3) uint8
    geometry: RaycastResult     # depth, surface class, normals of the pixel-centre rays


@dataclass(frozen=True)
class FrameSamples:
    """One frame of one world before its pixels are averaged: what a z-buffer needs to
    composite the frame over worlds that each hold part of the scene."""

    rgb: np.ndarray             # (H * W, n_sub, 3) float64 colour of every sample
    t: np.ndarray               # (H * W, n_sub) float64 hit parameter (z-depth), inf where nothing is hit
    depth: np.ndarray           # (H, W) float32 z-depth of the pixel-centre rays, NaN where nothing is hit
    surface_class: np.ndarray   # (H, W) uint8

    def nearest(self, other: FrameSamples) -> FrameSamples:
        """Per sample and per pixel, whichever of the two hits first (``self`` on ties
        and where neither hits)."""
        take = other.t < self.t
        far = np.float32(np.inf)
        pix = np.where(np.isnan(other.depth), far, other.depth) < np.where(np.isnan(self.depth), far, self.depth)
        return FrameSamples(np.where(take[..., None], other.rgb, self.rgb), np.where(take, other.t, self.t),
                            np.where(pix, other.depth, self.depth),
                            np.where(pix, other.surface_class, self.surface_class))

    def image(self) -> np.ndarray:
        """(H, W, 3) uint8, averaged as :meth:`SceneRenderer.render` averages."""
        acc = self.rgb[:, 0].copy()
        for k in range(1, self.rgb.shape[1]):
            acc += self.rgb[:, k]
        rgb = (acc / self.rgb.shape[1]).astype(np.float32)
        return _to_uint8(rgb.reshape(*self.depth.shape, 3))


class SceneRenderer:
    """Renders frames of one scene; keeps the traversal index and texture pyramid."""

    def __init__(self, tracer: FastHeightfieldTracer, building_id: np.ndarray, facades: np.ndarray,
                 lit_texture: np.ndarray, tex_gsd: float, shadow: np.ndarray, shading: Shading,
                 supersample: int = 2) -> None:
        if supersample < 1 or supersample > 4:
            raise ValueError(f"supersample must be 1..4, got {supersample!r}")
        if building_id.shape != tracer.raster.shape or shadow.shape != tracer.raster.shape:
            raise ValueError(f"building_id {building_id.shape} / shadow {shadow.shape} do not match the "
                             f"heightfield {tracer.raster.shape}")
        self.tracer = tracer
        self.building_id = np.ascontiguousarray(building_id, np.int32)
        self.facades = np.ascontiguousarray(facades, np.float64)
        self.shadow = np.ascontiguousarray(shadow, np.float32)
        self.shading = shading
        self.supersample = int(supersample)
        self.tex_gsd = float(tex_gsd)
        self.lit_texture = np.ascontiguousarray(lit_texture, np.float32)
        levels = [self.lit_texture]
        while min(levels[-1].shape[:2]) > 8 and len(levels) < 10:
            lv = levels[-1]
            levels.append(cv2.resize(lv, (lv.shape[1] // 2, lv.shape[0] // 2), interpolation=cv2.INTER_AREA))
        self.tex_shape = np.array([lv.shape[:2] for lv in levels], np.int64)
        sizes = np.array([lv.size for lv in levels], np.int64)
        self.tex_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.tex_flat = np.concatenate([lv.ravel() for lv in levels]).astype(np.float32)
        self._rays: dict[Intrinsics, tuple[np.ndarray, np.ndarray]] = {}

    def _camera_rays(self, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Camera rays of the samples and of the pixel centres."""
        if intrinsics not in self._rays:
            self._rays[intrinsics] = (pixel_rays(intrinsics, self.supersample), pixel_rays(intrinsics, 1))
        return self._rays[intrinsics]

    def render(self, R_wc: np.ndarray, centre: np.ndarray, intrinsics: Intrinsics) -> Frame:
        R_wc = np.asarray(R_wc, np.float64)
        centre = np.asarray(centre, np.float64).reshape(3)
        rays_ss, rays_c = self._camera_rays(intrinsics)
        H, W = intrinsics.height, intrinsics.width
        rgb = np.empty((H * W, 3), np.float32)
        r = self.tracer.raster
        sh = self.shading
        _render(centre, R_wc, rays_ss, self.supersample ** 2, 0.5 * (intrinsics.fx + intrinsics.fy) * self.supersample,
                r.west, r.north, r.gsd, self.tracer.mip_flat, self.tracer.mip_offset, self.tracer.mip_shape,
                self.tracer.zmax, sh.max_range_m, self.tracer.slope_step_m, self.building_id, self.facades,
                self.tex_flat, self.tex_offset, self.tex_shape, self.tex_gsd, self.shadow,
                np.asarray(sh.sun_direction, np.float64), sh.sun_intensity, sh.ambient,
                np.asarray(sh.haze_rgb, np.float64), sh.haze_distance_m, ZENITH, rgb)
        hits = self.tracer.trace(centre, rays_c @ R_wc.T, sh.max_range_m)
        return Frame(rgb=_to_uint8(rgb.reshape(H, W, 3)), geometry=self.tracer.images(hits, H, W))

    def render_samples(self, R_wc: np.ndarray, centre: np.ndarray, intrinsics: Intrinsics) -> FrameSamples:
        """The frame :meth:`render` gives, before its samples are averaged."""
        R_wc = np.asarray(R_wc, np.float64)
        centre = np.asarray(centre, np.float64).reshape(3)
        rays_ss, rays_c = self._camera_rays(intrinsics)
        n_sub = self.supersample ** 2
        rgb = np.empty((len(rays_ss), 3), np.float64)
        t = np.empty(len(rays_ss), np.float64)
        r = self.tracer.raster
        sh = self.shading
        _render_samples(centre, R_wc, rays_ss, 0.5 * (intrinsics.fx + intrinsics.fy) * self.supersample, r.west,
                        r.north, r.gsd, self.tracer.mip_flat, self.tracer.mip_offset, self.tracer.mip_shape,
                        self.tracer.zmax, sh.max_range_m, self.tracer.slope_step_m, self.building_id, self.facades,
                        self.tex_flat, self.tex_offset, self.tex_shape, self.tex_gsd, self.shadow,
                        np.asarray(sh.sun_direction, np.float64), sh.sun_intensity, sh.ambient,
                        np.asarray(sh.haze_rgb, np.float64), sh.haze_distance_m, ZENITH, rgb, t)
        t[np.isnan(t)] = np.inf
        H, W = intrinsics.height, intrinsics.width
        geometry = self.tracer.images(self.tracer.trace(centre, rays_c @ R_wc.T, sh.max_range_m), H, W)
        return FrameSamples(rgb.reshape(H * W, n_sub, 3), t.reshape(H * W, n_sub), geometry.depth,
                            geometry.surface_class)

    def render_rays(self, origin: np.ndarray, directions: np.ndarray, f_px: float, shading: Shading) -> np.ndarray:
        """Colours (N, 3) float32 of world rays from ``origin``, one sample each;
        ``f_px`` sizes the ray footprint (footprint = distance / f_px)."""
        rays = np.ascontiguousarray(directions, np.float64)
        rgb = np.empty((len(rays), 3), np.float32)
        r = self.tracer.raster
        _render(np.asarray(origin, np.float64).reshape(3), np.eye(3), rays, 1, float(f_px), r.west, r.north, r.gsd,
                self.tracer.mip_flat, self.tracer.mip_offset, self.tracer.mip_shape, self.tracer.zmax,
                shading.max_range_m, self.tracer.slope_step_m, self.building_id, self.facades, self.tex_flat,
                self.tex_offset, self.tex_shape, self.tex_gsd, self.shadow, np.asarray(shading.sun_direction, np.float64),
                shading.sun_intensity, shading.ambient, np.asarray(shading.haze_rgb, np.float64),
                shading.haze_distance_m, ZENITH, rgb)
        return rgb


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)


@njit(cache=True, inline="always")
def _tex_level(tex_flat, off, shape, level, u, v, out, wgt):
    """Bilinear lookup at pyramid level ``level``; u, v in level-0 texel units."""
    s = 1 << level
    uu = (u + 0.5) / s - 0.5
    vv = (v + 0.5) / s - 0.5
    h = shape[level, 0]
    w = shape[level, 1]
    x0 = int(np.floor(uu))
    y0 = int(np.floor(vv))
    fx = uu - x0
    fy = vv - y0
    base = off[level]
    for dy in range(2):
        yy = min(max(y0 + dy, 0), h - 1)
        wy = fy if dy == 1 else 1.0 - fy
        for dx in range(2):
            xx = min(max(x0 + dx, 0), w - 1)
            wx = fx if dx == 1 else 1.0 - fx
            k = base + (yy * w + xx) * 3
            ww = wgt * wx * wy
            out[0] += ww * tex_flat[k]
            out[1] += ww * tex_flat[k + 1]
            out[2] += ww * tex_flat[k + 2]


@njit(cache=True, inline="always")
def _tex(tex_flat, off, shape, tex_gsd, west, north, x, y, footprint, out):
    """Trilinear (mip-mapped) lookup of the top texture at local (x, y)."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    n_levels = shape.shape[0]
    lod = np.log2(max(footprint / tex_gsd, 1.0))
    l0 = min(int(np.floor(lod)), n_levels - 1)
    l1 = min(l0 + 1, n_levels - 1)
    f = min(lod - l0, 1.0) if l1 != l0 else 0.0
    u = (x - west) / tex_gsd - 0.5
    v = (north - y) / tex_gsd - 0.5
    _tex_level(tex_flat, off, shape, l0, u, v, out, 1.0 - f)
    if f > 0.0:
        _tex_level(tex_flat, off, shape, l1, u, v, out, f)


@njit(cache=True, parallel=True)
def _render(origin, R, rays, n_sub, f_px, west, north, gsd, mip_flat, mip_offset, mip_shape, zmax, max_range,
            slope_step, bid, facades, tex_flat, tex_off, tex_shape, tex_gsd, shadow, sun, sun_int, ambient,
            haze, haze_d, zenith, rgb):
    n_pix = rgb.shape[0]
    for p in prange(n_pix):
        acc0 = 0.0
        acc1 = 0.0
        acc2 = 0.0
        c = np.empty(3)
        for k in range(n_sub):
            i = p * n_sub + k
            rx, ry, rz = rays[i, 0], rays[i, 1], rays[i, 2]
            dx = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
            dy = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
            dz = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
            _shade(origin, dx, dy, dz, f_px, west, north, gsd, mip_flat, mip_offset, mip_shape, zmax, max_range,
                   slope_step, bid, facades, tex_flat, tex_off, tex_shape, tex_gsd, shadow, sun, sun_int, ambient,
                   haze, haze_d, zenith, c)
            acc0 += c[0]
            acc1 += c[1]
            acc2 += c[2]
        rgb[p, 0] = acc0 / n_sub
        rgb[p, 1] = acc1 / n_sub
        rgb[p, 2] = acc2 / n_sub


@njit(cache=True, parallel=True)
def _render_samples(origin, R, rays, f_px, west, north, gsd, mip_flat, mip_offset, mip_shape, zmax, max_range,
                    slope_step, bid, facades, tex_flat, tex_off, tex_shape, tex_gsd, shadow, sun, sun_int, ambient,
                    haze, haze_d, zenith, rgb, t_hit):
    """Every sample's colour (float64, before the pixel's average) and hit parameter
    (NaN on a miss), for compositing renders of several worlds."""
    for i in prange(rays.shape[0]):
        c = np.empty(3)
        rx, ry, rz = rays[i, 0], rays[i, 1], rays[i, 2]
        dx = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
        dy = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
        dz = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
        t_hit[i] = _shade(origin, dx, dy, dz, f_px, west, north, gsd, mip_flat, mip_offset, mip_shape, zmax,
                          max_range, slope_step, bid, facades, tex_flat, tex_off, tex_shape, tex_gsd, shadow, sun,
                          sun_int, ambient, haze, haze_d, zenith, c)
        rgb[i, 0] = c[0]
        rgb[i, 1] = c[1]
        rgb[i, 2] = c[2]


@njit(cache=True, inline="always")
def _shade(origin, dx, dy, dz, f_px, west, north, gsd, mip_flat, mip_offset, mip_shape, zmax, max_range,
           slope_step, bid, facades, tex_flat, tex_off, tex_shape, tex_gsd, shadow, sun, sun_int, ambient,
           haze, haze_d, zenith, c):
    """Colour of one sample ray into ``c``; returns its hit parameter (NaN on a miss)."""
    H = bid.shape[0]
    W = bid.shape[1]
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    t, kind, row, col, axis, step = trace_ray(origin[0], origin[1], origin[2], dx, dy, dz, west, north,
                                              gsd, mip_flat, mip_offset, mip_shape, zmax, max_range / norm)
    if kind == 0:
        e = min(max(2.5 * dz / norm, 0.0), 1.0)  # sky gradient with the ray elevation
        for j in range(3):
            c[j] = haze[j] * (1.0 - e) + zenith[j] * e
    else:
        x = origin[0] + t * dx
        y = origin[1] + t * dy
        z = origin[2] + t * dz
        dist = t * norm
        fp = dist / f_px
        if kind == 2 and step > slope_step:
            nx = -np.sign(dx) if axis == 0 else 0.0
            ny = -np.sign(dy) if axis == 1 else 0.0
            if axis == 0:
                pr = row
                pc = col - 1 if dx > 0 else col + 1
            else:
                pc = col
                pr = row - 1 if dy < 0 else row + 1
            pr = min(max(pr, 0), H - 1)
            pc = min(max(pc, 0), W - 1)
            lam = max(nx * sun[0] + ny * sun[1], 0.0)
            lit = 1.0 if z >= shadow[pr, pc] - 0.05 else 0.0
            b = bid[row, col]
            cos_inc = abs(dx if axis == 0 else dy) / norm
            fpw = fp / max(cos_inc, 0.2)
            if b > 0 and bid[pr, pc] != b:
                s = (y - facades[b, F_Y0]) if axis == 0 else (x - facades[b, F_X0])
                hz = z - facades[b, F_BASE]
                facade_colour(facades[b], s, hz, fpw, c)
                occl = 0.72 + 0.28 * min(hz / 4.0, 1.0)
                light = (ambient * 0.9 + sun_int * lam * lit) * occl
            else:
                # small structures (parapet inside, vents, cars, canopy edges): their top colour
                _tex(tex_flat, tex_off, tex_shape, tex_gsd, west, north, x - 0.5 * gsd * nx,
                     y - 0.5 * gsd * ny, fpw, c)
                light = (0.55 + 0.7 * lam * lit)
            for j in range(3):
                c[j] *= light
        else:
            cos_inc = max(-dz / norm, 0.2)
            _tex(tex_flat, tex_off, tex_shape, tex_gsd, west, north, x, y, fp / cos_inc, c)
        # haze, fading completely at the far clip so the cut-off is invisible
        tr = np.exp(-dist / haze_d)
        q = min(max((dist - 0.75 * max_range) / (0.25 * max_range), 0.0), 1.0)
        tr *= 1.0 - q * q * (3.0 - 2.0 * q)
        for j in range(3):
            c[j] = c[j] * tr + haze[j] * (1.0 - tr)
    return t
