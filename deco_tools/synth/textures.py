"""Materials: noise fields, top-surface (map) paint helpers and the procedural
facade shader evaluated per ray hit by the renderer.

Facades never appear in the top-down map, so their look is defined here only as a
function of (building parameters, position along the wall, height above the base).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

# Facade parameter table columns (one row per building id; row 0 unused).
F_WALL, F_FRAME, F_GLASS = 0, 3, 6
F_FLOOR_H, F_BAY_W, F_WIN_W, F_WIN_H, F_SILL = 9, 10, 11, 12, 13
F_LEDGE, F_BALCONY, F_MATERIAL, F_SEED, F_SHOP, F_S0 = 14, 15, 16, 17, 18, 19
F_BASE, F_TOP = 20, 21
F_X0, F_Y0 = 22, 23   # local x of the west edge, y of the south edge (facade coordinates)
N_FACADE_PARAMS = 24

_WALL_COLOURS = np.array([
    [0.80, 0.76, 0.68], [0.62, 0.36, 0.27], [0.72, 0.70, 0.66], [0.86, 0.82, 0.70], [0.55, 0.55, 0.57],
    [0.74, 0.56, 0.42], [0.90, 0.88, 0.84], [0.46, 0.40, 0.36], [0.78, 0.66, 0.52], [0.60, 0.66, 0.70],
])


def value_noise(rng: np.random.Generator, shape: tuple[int, int], scale_px: float) -> np.ndarray:
    """Smooth noise in [-1, 1] with features of about ``scale_px`` pixels (float32)."""
    h, w = shape
    gh, gw = int(np.ceil(h / scale_px)) + 3, int(np.ceil(w / scale_px)) + 3
    grid = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
    big = cv2.resize(grid, (int(gw * scale_px), int(gh * scale_px)), interpolation=cv2.INTER_CUBIC)
    return np.clip(big[int(scale_px):int(scale_px) + h, int(scale_px):int(scale_px) + w], -1.0, 1.0)


def fbm(rng: np.random.Generator, shape: tuple[int, int], scales_px: tuple[float, ...],
        gains: tuple[float, ...]) -> np.ndarray:
    """Sum of value noises (multi-scale texture), float32."""
    out = np.zeros(shape, np.float32)
    for s, g in zip(scales_px, gains):
        out += np.float32(g) * value_noise(rng, shape, max(s, 1.0))
    return out


def facade_table(rng: np.random.Generator, buildings, cell: float, west: float, north: float) -> np.ndarray:
    """Per-building facade parameters (materials, colours, window grid)."""
    table = np.zeros((len(buildings) + 1, N_FACADE_PARAMS), np.float32)
    for b in buildings:
        p = table[b.id]
        material = int(rng.choice([0, 0, 1, 1, 2, 3])) if b.height > 15 else int(rng.choice([0, 0, 1, 2]))
        wall = _WALL_COLOURS[rng.integers(len(_WALL_COLOURS))] * rng.uniform(0.85, 1.1)
        if material == 1:
            wall = np.array([0.58, 0.30, 0.22]) * rng.uniform(0.8, 1.15)
        p[F_WALL:F_WALL + 3] = np.clip(wall, 0, 1)
        p[F_FRAME:F_FRAME + 3] = rng.choice([0.95, 0.15, 0.45]) * np.ones(3) * rng.uniform(0.9, 1.0)
        p[F_GLASS:F_GLASS + 3] = np.array([0.16, 0.22, 0.28]) * rng.uniform(0.7, 1.3) + rng.uniform(-0.04, 0.04, 3)
        p[F_FLOOR_H] = rng.uniform(2.9, 3.9)
        p[F_BAY_W] = rng.uniform(2.2, 4.2)
        p[F_WIN_W] = p[F_BAY_W] * rng.uniform(0.35, 0.7)
        p[F_WIN_H] = p[F_FLOOR_H] * rng.uniform(0.38, 0.6)
        p[F_SILL] = rng.uniform(0.7, 1.0)
        p[F_LEDGE] = float(rng.random() < 0.6)
        p[F_BALCONY] = rng.uniform(0.0, 0.5) if rng.random() < 0.5 else 0.0
        p[F_MATERIAL] = material
        p[F_SEED] = rng.integers(1, 1 << 30)
        p[F_SHOP] = float(b.height > 8 and rng.random() < 0.45)
        p[F_S0] = rng.uniform(0.0, 1.0) * p[F_BAY_W]
        p[F_BASE] = b.base
        p[F_TOP] = b.top
        p[F_X0] = west + b.rect[1] * cell
        p[F_Y0] = north - b.rect[2] * cell
    return table


@njit(cache=True, inline="always")
def hash01(a, b, c):
    """Deterministic hash of three integers to [0, 1)."""
    h = (np.int64(a) * 73856093) ^ (np.int64(b) * 19349663) ^ (np.int64(c) * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@njit(cache=True, inline="always")
def vnoise(x, y, seed):
    """Lattice value noise in [0, 1) with smooth interpolation."""
    xi = np.floor(x)
    yi = np.floor(y)
    fx = x - xi
    fy = y - yi
    fx = fx * fx * (3.0 - 2.0 * fx)
    fy = fy * fy * (3.0 - 2.0 * fy)
    a = hash01(xi, yi, seed)
    b = hash01(xi + 1, yi, seed)
    c = hash01(xi, yi + 1, seed)
    d = hash01(xi + 1, yi + 1, seed)
    return a + (b - a) * fx + (c - a) * fy + (a - b - c + d) * fx * fy


@njit(cache=True, inline="always")
def _box(x, lo, hi, w):
    """Antialiased indicator of lo < x < hi with transition width w."""
    a = min(max((x - lo) / w + 0.5, 0.0), 1.0)
    b = min(max((hi - x) / w + 0.5, 0.0), 1.0)
    return a * b


@njit(cache=True)
def facade_colour(p, s, hz, fp, out):
    """Colour of the facade with parameters ``p`` at ``s`` metres along the wall and ``hz``
    metres above its base; ``fp`` is the pixel footprint (m) for antialiasing."""
    w = max(fp, 0.02)
    seed = int(p[F_SEED])
    material = int(p[F_MATERIAL])
    wall_h = p[F_TOP] - p[F_BASE]
    fh = p[F_FLOOR_H]
    bay_w = p[F_BAY_W]
    ss = s + p[F_S0]
    floor = np.floor(hz / fh)
    fz = hz - floor * fh
    bay = np.floor(ss / bay_w)
    fs = ss - bay * bay_w - 0.5 * bay_w
    # wall material: large stains, fine grain, brick courses
    n1 = vnoise(ss * 0.35, hz * 0.35, seed)
    n2 = vnoise(ss * 2.5, hz * 2.5, seed + 1)
    streak = vnoise(ss * 1.3, hz * 0.08, seed + 2)
    k = 0.78 + 0.28 * n1 + 0.10 * n2 - 0.12 * streak * streak
    if material == 1:
        k *= 0.9 + 0.2 * hash01(np.floor(hz / 0.45), np.floor(ss / 0.9 + 0.5 * (np.floor(hz / 0.45) % 2)), seed)
    elif material == 2:
        k *= 0.92 + 0.14 * hash01(np.floor(ss / 1.5), np.floor(hz / 1.2), seed) - 0.3 * (
            _box(ss % 1.5, -0.05, 0.05, w) + _box(hz % 1.2, -0.05, 0.05, w))
    for i in range(3):
        out[i] = p[F_WALL + i] * k
    roof_clear = hz < wall_h - 0.8 and hz > 0.0
    if material == 3 and floor >= 1 and roof_clear:
        # curtain wall: glass panels with mullions, each panel a slightly different tint
        g = 0.6 + 0.8 * hash01(bay, floor, seed + 3) + 0.4 * (hz / max(wall_h, 1.0))
        mull = max(_box(fs, -0.5 * bay_w, -0.5 * bay_w + 0.12, w), _box(fz, -0.1, 0.12, w))
        for i in range(3):
            out[i] = (1.0 - mull) * p[F_GLASS + i] * g + mull * p[F_FRAME + i]
        return
    if p[F_LEDGE] > 0.5 and floor >= 1 and roof_clear:
        led = _box(fz, -0.05, 0.22, w)
        sh = _box(fz, fh - 0.12, fh + 0.05, w)
        for i in range(3):
            out[i] = out[i] * (1.0 - led - 0.45 * sh) + led * min(p[F_WALL + i] * 1.3, 1.0)
    if not roof_clear or hz + fh - fz > wall_h - 0.3 and fz > p[F_SILL] + p[F_WIN_H]:
        return
    if floor < 1.0:
        # ground floor: doors and shop windows
        if hash01(bay, 7, seed) < 0.25:
            m = _box(fs, -0.6, 0.6, w) * _box(fz, -1.0, 2.2, w)
            dc = 0.25 + 0.25 * hash01(bay, 8, seed)
            for i in range(3):
                out[i] = out[i] * (1.0 - m) + m * dc * (1.2 if i == 0 else 0.8)
            return
        if p[F_SHOP] > 0.5:
            m = _box(fs, -0.5 * bay_w + 0.35, 0.5 * bay_w - 0.35, w) * _box(fz, 0.4, 2.8, w)
            fr = m - _box(fs, -0.5 * bay_w + 0.45, 0.5 * bay_w - 0.45, w) * _box(fz, 0.5, 2.7, w)
            lit = 0.6 + 1.2 * hash01(bay, 9, seed)
            for i in range(3):
                out[i] = out[i] * (1.0 - m) + (m - fr) * p[F_GLASS + i] * lit + fr * p[F_FRAME + i]
            return
    ww = p[F_WIN_W] * (0.5 if floor < 1.0 else 1.0)
    wh = p[F_WIN_H]
    lo_z = p[F_SILL]
    win = _box(fs, -0.5 * ww, 0.5 * ww, w) * _box(fz, lo_z, lo_z + wh, w)
    if win > 0.0:
        inner = _box(fs, -0.5 * ww + 0.1, 0.5 * ww - 0.1, w) * _box(fz, lo_z + 0.1, lo_z + wh - 0.1, w)
        cross = _box(fs, -0.05, 0.05, w) * inner
        inner = inner - cross
        frame = win - inner
        hv = hash01(bay, floor, seed + 4)
        g = 0.55 + 0.9 * hv
        blind = _box(fz, lo_z + wh * (0.3 + 0.7 * hash01(bay, floor, seed + 5)), lo_z + wh, w) \
            if hv > 0.7 else 0.0
        for i in range(3):
            glass = p[F_GLASS + i] * g * (1.0 - blind) + blind * 0.8
            out[i] = out[i] * (1.0 - win) + inner * glass + frame * p[F_FRAME + i]
    if floor >= 1.0 and p[F_BALCONY] > 0.0 and hash01(bay, floor, seed + 6) < p[F_BALCONY]:
        m = _box(fs, -0.5 * ww - 0.4, 0.5 * ww + 0.4, w) * _box(fz, -0.1, 1.05, w)
        rail = _box(fz, 0.95, 1.05, w) + 0.5 * _box((fs * 8.0) % 1.0, 0.0, 0.25, w * 8.0)
        for i in range(3):
            out[i] = out[i] * (1.0 - m) + m * (0.35 * p[F_WALL + i] + 0.25 * min(rail, 1.0))
