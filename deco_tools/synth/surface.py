"""Rasterisation of a city layout into the scene's surfaces: top heights and building
ids on the cell grid, albedo on a finer texture grid, and sun lighting with cast
shadows (baked into the top texture, shared by the renderer and the orthophoto)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from deco_tools.synth.city import Car, CityLayout
from deco_tools.synth.textures import fbm, value_noise


@dataclass(frozen=True)
class Surface:
    heights: np.ndarray       # (n, n) float32 top heights, local metres (cell grid)
    building_id: np.ndarray   # (n, n) int32, 0 = not a building
    albedo: np.ndarray        # (n*f, n*f, 3) float32 in [0, 1] (texture grid)
    tex_factor: int           # texture cells per height cell along each axis


@dataclass(frozen=True)
class Sun:
    azimuth_deg: float        # clockwise from North, direction towards the sun
    elevation_deg: float
    intensity: float = 0.85
    ambient: float = 0.38

    @property
    def direction(self) -> np.ndarray:
        az, el = np.radians([self.azimuth_deg, self.elevation_deg])
        return np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])


LAWN_RGB = (0.30, 0.50, 0.19)
LEAF_OFF_LAWN_RGB = (0.46, 0.44, 0.27)
BRANCH_RGB = np.array([0.36, 0.31, 0.26], np.float32)


def rasterize(layout: CityLayout, cars: tuple[Car, ...], rng: np.random.Generator, tex_factor: int,
              leaf_off: bool = False, razed: frozenset[int] = frozenset()) -> Surface:
    """``leaf_off``: bare crowns (branches over the ground they no longer hide) and
    winter lawns, the look of a reference flown in another season. ``razed``: ids of
    buildings drawn and then taken down to the terrain (their albedo is left for the
    caller to paint): each building's look is the next draws of ``rng``, so leaving one
    out of ``layout`` would repaint every roof drawn after it."""
    n = layout.shape[0]
    f = int(tex_factor)
    N = n * f
    heights = layout.terrain.astype(np.float32).copy()
    bid = np.zeros((n, n), np.int32)
    A = _ground(rng, N, f, layout.cell)
    fine = fbm(rng, (N, N), (2.0, 6.0), (0.5, 0.5))  # shared grain for man-made surfaces
    lawn = LEAF_OFF_LAWN_RGB if leaf_off else LAWN_RGB
    for (r0, c0, r1, c1), kind in layout.lots:
        sl = np.s_[r0 * f:r1 * f, c0 * f:c1 * f]
        if kind == "parking" or (kind == "building" and rng.random() < 0.4):
            _paint(A, sl, (0.33, 0.33, 0.34) if kind == "parking" else (0.62, 0.6, 0.56), fine, 0.12)
        elif kind in ("lawn", "green", "house", "sports"):
            _paint(A, sl, lawn, fine, 0.25)
    for field in layout.fields:
        _paint_pitch(A, field, f, layout.cell, fine, lawn)
    houses = [lot for lot, kind in layout.lots if kind == "house"]
    for b in layout.buildings:
        lot = next((lot for lot in houses if _inside(b.rect, lot)), None)
        if lot is not None:
            _paint_driveway(A, b, lot, layout.cell, f, fine)
    for road in layout.roads:
        _paint_road(A, road, n, f, layout.cell, fine, rng)
    _paint_intersections(A, layout, f, fine, rng)
    for (r0, c0, r1, c1), kind in layout.lots:
        if kind == "parking":
            _paint_stalls(A, (r0, c0, r1, c1), f, layout.cell)
    for car in cars:
        r0, c0, r1, c1 = car.slot.rect
        heights[r0:r1, c0:c1] = np.maximum(heights[r0:r1, c0:c1], heights[r0:r1, c0:c1].min() + car.height)
        _paint_car(A, car, f)
    for b in layout.buildings:
        _raster_building(heights, bid, A, b, layout, f, rng, fine)
    for d in layout.roof_details:
        r0, c0, r1, c1 = d.rect
        heights[r0:r1, c0:c1] = heights[r0:r1, c0:c1].max() + d.height
        sl = np.s_[r0 * f:r1 * f, c0 * f:c1 * f]
        if d.kind == "skylight":
            A[sl] = (0.18, 0.24, 0.3)
            A[r0 * f:r1 * f, c0 * f:c1 * f][f:-f, f:-f] *= 0.7
        elif d.kind == "hvac":
            _paint(A, sl, (0.78, 0.78, 0.76), fine, 0.05)
            cy, cx = (r0 + r1) * f // 2, (c0 + c1) * f // 2
            rad = max(1, min(r1 - r0, c1 - c0) * f // 3)
            cv2.circle(A, (cx, cy), rad, (0.15, 0.15, 0.16), -1)
        else:
            _paint(A, sl, (0.66, 0.67, 0.7), fine, 0.08)
    if razed:
        gone = np.isin(bid, list(razed))
        for d in layout.roof_details:
            if d.building in razed:
                r0, c0, r1, c1 = d.rect
                gone[r0:r1, c0:c1] = True
        heights[gone] = layout.terrain[gone]
        bid[gone] = 0
    for hedge in layout.hedges:
        _raster_hedge(heights, A, hedge, f, rng)
    for tree in layout.trees:
        _raster_tree(heights, A, tree, f, rng, leaf_off)
    return Surface(heights=heights, building_id=bid, albedo=np.clip(A, 0.0, 1.0), tex_factor=f)


def shadow_surface(heights: np.ndarray, gsd: float, sun: Sun) -> np.ndarray:
    """Height above which a point is sunlit, per cell: a point (x, y, z) is in cast
    shadow when z < S(x, y) (line sweep towards the sun)."""
    az = np.radians(sun.azimuth_deg)
    su, sv = np.sin(az), -np.cos(az)  # towards the sun in (col, row) units
    tan_el = np.tan(np.radians(sun.elevation_deg))
    h = np.ascontiguousarray(heights, np.float32)
    transposed = abs(sv) > abs(su)
    if transposed:
        h = np.ascontiguousarray(h.T)
        su, sv = sv, su
    flip = su < 0
    if flip:
        h = np.ascontiguousarray(h[:, ::-1])
        su = -su
    S = _sweep(h, sv / su, gsd * np.hypot(1.0, sv / su) * tan_el)
    if flip:
        S = S[:, ::-1]
    if transposed:
        S = S.T
    return np.ascontiguousarray(S)


def bake_lighting(surface: Surface, gsd: float, sun: Sun) -> tuple[np.ndarray, np.ndarray]:
    """Sunlit top texture (texture grid, float32 RGB) and the shadow surface (cell grid)."""
    h = surface.heights
    S = shadow_surface(h, gsd, sun)
    gy, gx = np.gradient(cv2.GaussianBlur(h, (3, 3), 0.7), gsd)
    # gradient rows run south: dz/dy_north = -gy
    nrm = np.stack([-gx, gy, np.ones_like(h)], axis=-1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    lam = np.clip(nrm @ sun.direction.astype(np.float32), 0.0, 1.0)
    lit = (h >= S - 0.05).astype(np.float32)
    light = sun.ambient * (0.55 + 0.45 * nrm[..., 2]) + sun.intensity * lam * lit
    f = surface.tex_factor
    light_t = cv2.resize(light.astype(np.float32), (h.shape[1] * f, h.shape[0] * f), interpolation=cv2.INTER_NEAREST)
    light_t = cv2.GaussianBlur(light_t, (0, 0), 0.5 * f)  # soft shadow edges (penumbra)
    return np.clip(surface.albedo * light_t[..., None], 0.0, 1.0).astype(np.float32), S


@njit(cache=True)
def _sweep(h, slope, drop):
    """Columns are swept from the sun side (the last column faces the sun)."""
    H, W = h.shape
    S = h.copy()
    for c in range(W - 2, -1, -1):
        for r in range(H):
            rr = r + slope
            r0 = int(np.floor(rr))
            fr = rr - r0
            if r0 < 0 or r0 + 1 >= H:
                continue
            up = S[r0, c + 1] * (1.0 - fr) + S[r0 + 1, c + 1] * fr - drop
            if up > S[r, c]:
                S[r, c] = up
    return S


def _paint(A, sl, rgb, noise, amount):
    A[sl] = np.asarray(rgb, np.float32) * (1.0 + amount * noise[sl])[..., None]


def _ground(rng, N, f, cell) -> np.ndarray:
    px = 1.0 / (cell / f)  # texture pixels per metre
    soil = value_noise(rng, (N, N), 40 * px) + 0.5 * value_noise(rng, (N, N), 9 * px)
    grain = fbm(rng, (N, N), (1.0, 3.0, 0.7 * px * 3), (0.35, 0.35, 0.3))
    grass = np.array([0.30, 0.45, 0.18], np.float32)
    dirt = np.array([0.52, 0.44, 0.32], np.float32)
    w = np.clip((soil - 0.55) * 2.5, 0.0, 1.0)[..., None]
    A = grass * (1 - w) + dirt * w
    A *= (1.0 + 0.22 * grain)[..., None]
    A[..., 1] *= 1.0 + 0.08 * value_noise(rng, (N, N), 4 * px)
    return A.astype(np.float32)


def _paint_road(A, road, n, f, cell, fine, rng):
    m = lambda metres: max(1, int(round(metres / cell * f)))  # noqa: E731  metres -> texture px
    lo, hi, sw = road.lo * f, road.hi * f, road.sidewalk * f
    N = n * f
    def box(a0, a1, b0, b1):  # along-road [a0, a1), across [b0, b1)
        return np.s_[a0:a1, b0:b1] if road.along_rows else np.s_[b0:b1, a0:a1]
    for s0, s1 in ((lo - sw, lo), (hi, hi + sw)):
        _paint(A, box(0, N, s0, s1), (0.66, 0.65, 0.62), fine, 0.1)
        slab = m(1.8)
        for a in range(int(rng.integers(slab)), N, slab):  # slab joints with per-slab tone
            A[box(a, a + 1, s0, s1)] *= 0.8
            A[box(a + 1, a + slab, s0, s1)] *= np.float32(rng.uniform(0.93, 1.07))
        A[box(0, N, s1 - 1 if s0 == lo - sw else s0, s1 if s0 == lo - sw else s0 + 1)] = (0.75, 0.74, 0.72)
    _paint(A, box(0, N, lo, hi), (0.24, 0.24, 0.25), fine, 0.18)
    for _ in range(int(rng.poisson(N * cell / f / 40))):  # repair patches
        a = int(rng.integers(N))
        la, lb = m(rng.uniform(1, 6)), m(rng.uniform(0.8, 3))
        b = int(rng.integers(lo, max(lo + 1, hi - lb)))
        A[box(a, a + la, b, b + lb)] *= np.float32(rng.uniform(0.75, 1.25))
    line = m(0.15)
    A[box(0, N, lo + m(0.3), lo + m(0.3) + line)] = (0.85, 0.85, 0.82)
    A[box(0, N, hi - m(0.3) - line, hi - m(0.3))] = (0.85, 0.85, 0.82)
    mid = (lo + hi) // 2
    dash, gap = m(3.0), m(6.0)
    colour = (0.85, 0.75, 0.25) if rng.random() < 0.4 else (0.86, 0.86, 0.84)
    for a in range(int(rng.integers(dash + gap)), N, dash + gap):
        A[box(a, a + dash, mid - line // 2, mid - line // 2 + line)] = colour


def _paint_intersections(A, layout, f, fine, rng):
    ns = [r for r in layout.roads if r.along_rows]
    ew = [r for r in layout.roads if not r.along_rows]
    m = lambda metres: max(1, int(round(metres / layout.cell * f)))  # noqa: E731
    for a in ns:
        for b in ew:
            c0, c1 = a.lo * f, a.hi * f
            r0, r1 = b.lo * f, b.hi * f
            _paint(A, np.s_[r0:r1, c0:c1], (0.24, 0.24, 0.25), fine, 0.18)
            sw_a, sw_b = a.sidewalk * f, b.sidewalk * f
            stripe = m(0.5)
            # zebra crossings on the four approaches, stop lines before them
            for rr in (r0 - sw_b + m(0.5), r1 + m(0.5)):
                for c in range(c0 + m(0.5), c1 - stripe, 2 * stripe):
                    A[rr:rr + m(3.0), c:c + stripe] = (0.88, 0.88, 0.86)
            for cc in (c0 - sw_a + m(0.5), c1 + m(0.5)):
                for r in range(r0 + m(0.5), r1 - stripe, 2 * stripe):
                    A[r:r + stripe, cc:cc + m(3.0)] = (0.88, 0.88, 0.86)
            A[max(0, r0 - sw_b - m(1.2)):max(0, r0 - sw_b - m(0.8)), (c0 + c1) // 2:c1 - m(0.3)] = (0.88, 0.88, 0.86)
            A[r1 + sw_b + m(0.8):r1 + sw_b + m(1.2), c0 + m(0.3):(c0 + c1) // 2] = (0.88, 0.88, 0.86)


def _paint_stalls(A, rect, f, cell):
    r0, c0, r1, c1 = (v * f for v in rect)
    m = lambda metres: max(1, int(round(metres / cell * f)))  # noqa: E731
    along_rows = (r1 - r0) < (c1 - c0)
    w = m(0.12)
    stall_w, stall_l, aisle = m(2.6), m(5.2), m(6.5)
    if along_rows:
        row, k = r0 + m(2), 0
        while row + stall_l <= r1 - m(2):
            for c in range(c0 + m(2), c1 - m(2), stall_w):
                A[row:row + stall_l, c:c + w] = (0.86, 0.86, 0.84)
            k += 1
            row += stall_l + (aisle if k % 2 == 1 else 0)
    else:
        col = c0 + m(2)
        while col + stall_l <= c1 - m(2):
            for r in range(r0 + m(2), r1 - m(2), stall_w):
                A[r:r + w, col:col + stall_l] = (0.86, 0.86, 0.84)
            col += stall_l + aisle


def _paint_car(A, car, f):
    r0, c0, r1, c1 = (v * f for v in car.slot.rect)
    A[r0:r1, c0:c1] = car.colour
    # windscreen and rear window: dark bands across the car length
    L = (r1 - r0) if car.slot.along_rows else (c1 - c0)
    for a, b in ((int(0.22 * L), int(0.38 * L)), (int(0.75 * L), int(0.85 * L))):
        if car.slot.along_rows:
            A[r0 + a:r0 + b, c0 + 1:c1 - 1] = (0.08, 0.09, 0.1)
        else:
            A[r0 + 1:r1 - 1, c0 + a:c0 + b] = (0.08, 0.09, 0.1)


def _raster_building(heights, bid, A, b, layout, f, rng, fine):
    r0, c0, r1, c1 = b.rect
    mask = np.ones((r1 - r0, c1 - c0), bool)
    if b.notch is not None:
        nr0, nc0, nr1, nc1 = b.notch
        mask[nr0 - r0:nr1 - r0, nc0 - c0:nc1 - c0] = False
    roof = np.full(mask.shape, b.base + b.height, np.float32)
    roof_rgb = np.array([[0.55, 0.55, 0.55], [0.68, 0.66, 0.6], [0.45, 0.46, 0.48], [0.74, 0.72, 0.7],
                         [0.38, 0.36, 0.34]][rng.integers(5)], np.float32) * rng.uniform(0.85, 1.15)
    if b.roof == "gable":
        roof_rgb = np.array([[0.55, 0.25, 0.18], [0.35, 0.3, 0.3], [0.5, 0.32, 0.22], [0.3, 0.32, 0.36]][rng.integers(4)],
                            np.float32) * rng.uniform(0.85, 1.15)
        across = np.arange(c1 - c0) if b.ridge_along_rows else np.arange(r1 - r0)
        half = len(across) / 2.0
        dist = np.abs(across + 0.5 - half) * layout.cell
        prof = (half * layout.cell - dist) * np.tan(np.radians(b.pitch_deg))
        roof += (prof[None, :] if b.ridge_along_rows else prof[:, None]).astype(np.float32)
    elif b.parapet > 0:
        rim = max(1, int(round(0.4 / layout.cell)))
        inner = cv2.erode(mask.astype(np.uint8), np.ones((2 * rim + 1, 2 * rim + 1), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
        roof[mask & ~inner] += b.parapet
    hs = heights[r0:r1, c0:c1]
    hs[mask] = roof[mask]
    bid[r0:r1, c0:c1][mask] = b.id
    # roof texture: membrane/gravel grain and stains on flat roofs, tile rows on gables
    sl = np.s_[r0 * f:r1 * f, c0 * f:c1 * f]
    mask_t = cv2.resize(mask.astype(np.uint8), ((c1 - c0) * f, (r1 - r0) * f), interpolation=cv2.INTER_NEAREST).astype(bool)
    Hh, Ww = mask_t.shape
    tex = roof_rgb * (1.0 + 0.15 * fine[sl])[..., None]
    tex *= (1.0 + 0.15 * value_noise(rng, (Hh, Ww), max(4.0, 3.0 / layout.cell * f)))[..., None]
    if b.roof == "gable":
        px_per_row = max(2, int(round(0.35 / layout.cell * f)))
        coord = np.arange(Hh if b.ridge_along_rows else Ww)
        rows_k = (0.85 + 0.15 * ((coord // px_per_row) % 2)).astype(np.float32)
        tex *= (rows_k[:, None, None] if b.ridge_along_rows else rows_k[None, :, None])
        mid = (Ww if b.ridge_along_rows else Hh) // 2
        if b.ridge_along_rows:
            tex[:, mid - 1:mid + 1] = roof_rgb * 0.6
        else:
            tex[mid - 1:mid + 1, :] = roof_rgb * 0.6
    elif b.parapet > 0:
        rim_t = max(1, int(round(0.4 / layout.cell * f)))
        inner_t = cv2.erode(mask_t.astype(np.uint8), np.ones((2 * rim_t + 1, 2 * rim_t + 1), np.uint8),
                            borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
        tex[mask_t & ~inner_t] = np.float32(0.8) * np.ones(3, np.float32) + 0.05 * fine[sl][mask_t & ~inner_t][:, None]
    A[sl][mask_t] = tex[mask_t]


def _raster_tree(heights, A, tree, f, rng, leaf_off=False):
    R = tree.radius
    r0, r1 = int(np.floor(tree.row - R)), int(np.ceil(tree.row + R)) + 1
    c0, c1 = int(np.floor(tree.col - R)), int(np.ceil(tree.col + R)) + 1
    n = heights.shape[0]
    r0c, r1c, c0c, c1c = max(r0, 0), min(r1, n), max(c0, 0), min(c1, n)
    if r0c >= r1c or c0c >= c1c:
        return
    rr, cc = np.mgrid[r0c:r1c, c0c:c1c]
    d = np.hypot(rr + 0.5 - tree.row, cc + 0.5 - tree.col) / R
    inside = d < 1.0
    ground = float(heights[r0c:r1c, c0c:c1c].min())
    bumps = value_noise(rng, rr.shape, max(2.0, R / 2.5)) * 0.25 * tree.crown
    dome = ground + tree.trunk + tree.crown * np.sqrt(np.clip(1.0 - d * d, 0.0, 1.0)) + bumps * (1 - d)
    hs = heights[r0c:r1c, c0c:c1c]
    sel = inside & (dome > hs)
    hs[sel] = dome[sel]
    # canopy texture on the finer grid: leaf clumps, darker rim
    t0, t1, u0, u1 = r0c * f, r1c * f, c0c * f, c1c * f
    tr, tc = np.mgrid[t0:t1, u0:u1]
    dt = np.hypot((tr + 0.5) / f - tree.row, (tc + 0.5) / f - tree.col) / R
    clumps = 0.5 * value_noise(rng, tr.shape, 1.5 * f) + 0.5 * value_noise(rng, tr.shape, max(2.0, R * f / 3))
    base = np.array([0.16 + 0.1 * tree.tone, 0.3 + 0.12 * (1 - tree.tone), 0.1 + 0.05 * tree.tone], np.float32)
    col = base * (0.95 + 0.45 * clumps - 0.35 * dt * dt)[..., None]
    sel_t = dt < 1.0
    if leaf_off:
        # bare branches: the ground shows through, more towards the rim
        cover = np.clip(0.75 - 0.45 * dt + 0.25 * clumps, 0.15, 0.85)[..., None]
        col = BRANCH_RGB * (0.9 + 0.3 * clumps)[..., None] * cover + A[t0:t1, u0:u1] * (1 - cover)
    A[t0:t1, u0:u1][sel_t] = col[sel_t]


def _inside(inner, outer) -> bool:
    return outer[0] <= inner[0] and outer[1] <= inner[1] and inner[2] <= outer[2] and inner[3] <= outer[3]


def _paint_pitch(A, field, f, cell, fine, lawn):
    """Mowing stripes, white markings (touch and goal lines, halfway line, centre
    circle, penalty and goal areas) and, around some pitches, a running track."""
    m = lambda metres: max(1, int(round(metres / cell * f)))  # noqa: E731  metres -> texture px
    pad = m(22)
    r0, c0, r1, c1 = (v * f for v in field.rect)
    R0, C0 = max(0, r0 - pad), max(0, c0 - pad)
    R1, C1 = min(A.shape[0], r1 + pad), min(A.shape[1], c1 + pad)
    patch, grain = A[R0:R1, C0:C1].copy(), fine[R0:R1, C0:C1]
    r0, r1, c0, c1 = r0 - R0, r1 - R0, c0 - C0, c1 - C0
    if not field.along_rows:  # paint in pitch coordinates (long axis along rows), then turn back
        patch, grain = np.ascontiguousarray(patch.transpose(1, 0, 2)), grain.T
        r0, c0, r1, c1 = c0, r0, c1, r1
    white = (0.92, 0.93, 0.9)
    if field.track:
        w = m(7.5)
        outer = (r0 - m(12) - w, c0 - m(1.5) - w, r1 + m(12) + w, c1 + m(1.5) + w)
        _paint(patch, np.s_[outer[0]:outer[2], outer[1]:outer[3]], (0.62, 0.30, 0.22), grain, 0.1)
        _paint(patch, np.s_[outer[0] + w:outer[2] - w, outer[1] + w:outer[3] - w], lawn, grain, 0.25)
        for k in range(1, 6):
            e = k * w // 6
            cv2.rectangle(patch, (outer[1] + e, outer[0] + e), (outer[3] - 1 - e, outer[2] - 1 - e), white, 1)
    stripe = m(5.5)
    for k, a in enumerate(range(r0, r1, stripe)):
        patch[a:min(a + stripe, r1), c0:c1] *= np.float32(1.07 if k % 2 else 0.94)
    line = m(0.15)
    cv2.rectangle(patch, (c0, r0), (c1 - 1, r1 - 1), white, line)
    mid_r, mid_c = (r0 + r1) // 2, (c0 + c1) // 2
    cv2.line(patch, (c0, mid_r), (c1 - 1, mid_r), white, line)
    cv2.circle(patch, (mid_c, mid_r), m(9.15), white, line)
    for end, sign in ((r0, 1), (r1 - 1, -1)):
        for depth_m, half_m in ((16.5, 20.16), (5.5, 9.16)):
            edge = end + sign * m(depth_m)
            cv2.rectangle(patch, (mid_c - m(half_m), min(end, edge)), (mid_c + m(half_m), max(end, edge)), white, line)
    if not field.along_rows:
        patch = patch.transpose(1, 0, 2)
    A[R0:R1, C0:C1] = patch


def _paint_driveway(A, b, lot, cell, f, fine):
    """Paving from a house to the nearest edge of its lot."""
    r0, c0, r1, c1 = b.rect
    gaps = {"n": r0 - lot[0], "s": lot[2] - r1, "w": c0 - lot[1], "e": lot[3] - c1}
    side = min(gaps, key=gaps.get)
    w = max(1, int(round(3.0 / cell)))
    cm, rm = (c0 + c1) // 2, (r0 + r1) // 2
    rect = {"n": (lot[0], cm - w // 2, r0, cm + w - w // 2), "s": (r1, cm - w // 2, lot[2], cm + w - w // 2),
            "w": (rm - w // 2, lot[1], rm + w - w // 2, c0), "e": (rm - w // 2, c1, rm + w - w // 2, lot[3])}[side]
    a0, b0, a1, b1 = rect
    _paint(A, np.s_[a0 * f:a1 * f, b0 * f:b1 * f], (0.6, 0.59, 0.56), fine, 0.12)


def _raster_hedge(heights, A, hedge, f, rng):
    r0, c0, r1, c1 = hedge.rect
    hs = heights[r0:r1, c0:c1]
    top = float(hs.min()) + hedge.height
    hs[...] = np.maximum(hs, top + 0.15 * value_noise(rng, hs.shape, 3.0))
    sl = np.s_[r0 * f:r1 * f, c0 * f:c1 * f]
    leaf = 0.7 + 0.5 * value_noise(rng, A[sl].shape[:2], 1.5)
    A[sl] = np.array([0.14, 0.27, 0.1], np.float32) * leaf[..., None]
