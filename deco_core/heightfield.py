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
oblique views fast.

Backends: :class:`HeightfieldTracer` traces all rays in lockstep with numpy (the
onboard runtime has no numba); it serves the ``dsm_render`` depth source (render
depth from a reference DSM at a prior pose). The scene generator uses
``deco_tools.synth.raycast.FastHeightfieldTracer``, the same class with the per-ray
numba kernel ``trace_ray`` swapped in through :meth:`HeightfieldTracer._traverse`.
Both give the same hits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core.camera import Intrinsics

MISS = 0
TOP = 1
WALL = 2

SURFACE_SKY = 0
SURFACE_HORIZONTAL = 1
SURFACE_VERTICAL = 2

# Height used for nodata cells inside the traversal: below anything a ray reaches.
_HOLE = np.float32(-1.0e30)
# Exit parameter along a grid axis a ray runs parallel to.
_BIG = 1e300
# Rays traced together: the per-ray state of a chunk stays in cache.
_CHUNK = 1 << 15

# Per-ray (t, kind, row, col, axis, step) of a traversal, the fields of RayHits but normal.
Traversal = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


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
        t, kind, row, col, axis, step = self._traverse(origin, d, float(min(max_range, 1e12)))
        normal = np.zeros((len(d), 3), np.float32)
        normal[kind == TOP, 2] = 1.0
        for a in (0, 1):
            sel = (kind == WALL) & (axis == a)
            normal[sel, a] = -np.sign(d[sel, a])
        return RayHits(t=t, kind=kind, row=row, col=col, axis=axis, step=step, normal=normal)

    def _traverse(self, origin: np.ndarray, d: np.ndarray, max_range: float) -> Traversal:
        """Backend hook (overridden by the generator's numba tracer): per-ray (t, kind,
        row, col, axis, step) of rays ``d`` (N, 3) from ``origin``, ``max_range`` finite."""
        r = self.raster
        return _trace_lockstep(origin, d, r.west, r.north, r.gsd, self.mip_flat, self.mip_offset, self.mip_shape,
                               self.zmax, max_range)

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


def _trace_lockstep(origin: np.ndarray, d: np.ndarray, west: float, north: float, gsd: float,
                    mip_flat: np.ndarray, mip_offset: np.ndarray, mip_shape: np.ndarray, zmax: float,
                    max_range: float) -> Traversal:
    """Numpy form of the per-ray max-mipmap traversal (whose numba form is
    ``deco_tools.synth.raycast.trace_ray``): the same clipping, block tests and hit
    rules, with the loop state of all rays in arrays, one block test per ray in
    flight and iteration, in chunks of rays.

    Levels are visited in another order (a binary search for the start level, no
    ascent into an unchanged parent block). That changes how many blocks are tested,
    not which cell is the first the ray does not pass above, and every t comes from
    the same floating-point expressions, so the hits are the same."""
    n = len(d)
    out: Traversal = (np.full(n, np.nan), np.zeros(n, np.uint8), np.full(n, -1, np.int32),
                      np.full(n, -1, np.int32), np.full(n, -1, np.int8), np.zeros(n, np.float32))
    ox, oy, oz = (float(v) for v in origin)
    H, W = int(mip_shape[0, 0]), int(mip_shape[0, 1])
    u0 = (ox - west) / gsd
    v0 = (north - oy) / gsd
    dx, dy, dz = (np.ascontiguousarray(d[:, k]) for k in range(3))
    du = dx / gsd
    dv = -dy / gsd
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        norm = np.sqrt(dx ** 2 + dy ** 2 + dz ** 2)
        live = np.isfinite(norm) & (norm > 0.0)
        t0 = np.zeros(n)
        t1 = max_range / norm
        # clip to the grid box
        for q0, dq, size in ((u0, du, W), (v0, dv, H)):
            moving = dq != 0.0
            ta = (0.0 - q0) / dq
            tb = (size - q0) / dq
            t0 = np.where(moving, np.maximum(t0, np.minimum(ta, tb)), t0)
            t1 = np.where(moving, np.minimum(t1, np.maximum(ta, tb)), t1)
            if q0 < 0.0 or q0 >= size:
                live &= moving
        # start where the ray comes down to the highest surface
        if oz > zmax:
            down = dz < 0.0
            t0 = np.where(down, np.maximum(t0, (zmax - oz) / dz), t0)
            live &= down
        live &= t0 < t1
    eps = 1e-7 / np.maximum(np.maximum(np.abs(du), np.abs(dv)), 1e-12)
    cell_dtype = np.int32 if mip_flat.size < 2 ** 31 else np.int64
    grid = _Grid(u0, v0, oz, H, W, len(mip_shape) - 1, mip_flat, mip_offset.astype(cell_dtype), cell_dtype)
    rays = np.flatnonzero(live)
    with np.errstate(divide="ignore", invalid="ignore"):
        for s in range(0, len(rays), _CHUNK):
            idx = rays[s:s + _CHUNK]
            _trace_chunk(_RayState(idx, t0[idx], t1[idx], du[idx], dv[idx], dz[idx], eps[idx]), grid, out)
    return out


@dataclass(frozen=True)
class _Grid:
    """Ray origin in grid units (u = columns east, v = rows south) and the max-mipmap."""

    u0: float
    v0: float
    oz: float
    H: int
    W: int
    top: int                 # coarsest mipmap level
    mip_flat: np.ndarray
    level_offset: np.ndarray
    cell_dtype: type         # of flat mipmap indices


class _RayState:
    """Loop state of the rays of one chunk, int32 and bool where possible (the loop is
    memory bound)."""

    __slots__ = ("idx", "t", "t1", "du", "dv", "dz", "eps", "su", "sv", "level", "crossed", "exit_v", "rising",
                 "flat_u", "flat_v")
    _ARRAYS = ("idx", "t", "t1", "du", "dv", "dz", "eps", "su", "sv", "level", "crossed", "exit_v")

    def __init__(self, idx: np.ndarray, t: np.ndarray, t1: np.ndarray, du: np.ndarray, dv: np.ndarray,
                 dz: np.ndarray, eps: np.ndarray) -> None:
        self.idx, self.t, self.t1, self.du, self.dv, self.dz, self.eps = idx, t, t1, du, dv, dz, eps
        # a ray leaves a block through its far side (+1) when moving towards +u / +v
        self.su = (du > 0.0).astype(np.int32)
        self.sv = (dv > 0.0).astype(np.int32)
        self.level = np.zeros(len(idx), np.int32)
        # the kernel's crossed axis: none yet (crossed False), else a row side if exit_v
        self.crossed = np.zeros(len(idx), bool)
        self.exit_v = np.zeros(len(idx), bool)
        # None in the common case of a camera above every surface (all rays descend)
        rising = dz > 0.0
        self.rising: np.ndarray | None = rising if rising.any() else None
        self.flat_u = _zeros_of(du)
        self.flat_v = _zeros_of(dv)

    def take(self, keep: np.ndarray) -> _RayState:
        out = object.__new__(_RayState)
        for name in self._ARRAYS:
            setattr(out, name, getattr(self, name)[keep])
        out.rising = None if self.rising is None else self.rising[keep]
        out.flat_u = None if self.flat_u is None else _zeros_of(out.du)
        out.flat_v = None if self.flat_v is None else _zeros_of(out.dv)
        return out


def _zeros_of(a: np.ndarray) -> np.ndarray | None:
    """Indices of zero entries (rays parallel to a grid axis never cross it), None if none."""
    z = np.flatnonzero(a == 0.0)
    return z if z.size else None


def _cells(st: _RayState, g: _Grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell (row, col) each ray is in just after ``t``, and whether it has left the
    grid or its range (then row, col are arbitrary)."""
    te = st.t + st.eps
    uc = st.du * te
    uc += g.u0
    vc = st.dv * te
    vc += g.v0
    ci = np.floor(uc, out=uc).astype(np.int32)
    ri = np.floor(vc, out=vc).astype(np.int32)
    # negative indices wrap to huge unsigned ones
    gone = ci.view(np.uint32) >= g.W
    gone |= ri.view(np.uint32) >= g.H
    gone |= st.t >= st.t1
    return ri, ci, gone


def _block_test(st: _RayState, g: _Grid, ri: np.ndarray, ci: np.ndarray, level: np.ndarray,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Test each ray's block at ``level`` from ``t`` to where the ray leaves it:
    (passes above it, exit t, exits through a row side, indices of the next block
    along u and along v)."""
    bc = ci >> level
    br = ri >> level
    nb_u = bc + st.su
    nb_v = br + st.sv
    tu = ((nb_u << level) - g.u0) / st.du
    tv = ((nb_v << level) - g.v0) / st.dv
    if st.flat_u is not None:
        tu[st.flat_u] = _BIG
    if st.flat_v is not None:
        tv[st.flat_v] = _BIG
    exit_v = tv <= tu
    t_exit = np.minimum(tu, tv)
    np.minimum(t_exit, st.t1, out=t_exit)
    # lowest point of the segment: its exit when descending, its entry when rising
    zmin = st.dz * (t_exit if st.rising is None else np.where(st.rising, st.t, t_exit))
    zmin += g.oz
    # flat index: the level's width ceil(W / 2^level) by arithmetic, cheaper than a gather
    cell = np.left_shift(1, level, dtype=g.cell_dtype)
    cell += g.W - 1
    cell >>= level
    cell *= br
    cell += bc
    cell += g.level_offset.take(level)
    return zmin > g.mip_flat.take(cell, mode="clip"), t_exit, exit_v, nb_u, nb_v


def _trace_chunk(st: _RayState, g: _Grid, out: Traversal) -> None:
    """Trace the rays of ``st`` to their hits (written to ``out``) or misses."""
    # Start each ray at the coarsest level whose block it passes above, where the
    # kernel arrives after descending from the top (level 0 if none). Passing a block
    # implies passing its sub-blocks, so a binary search over the levels finds it.
    ri, ci, _ = _cells(st, g)
    lo = np.zeros(len(st.idx), np.int32)
    hi = np.full(len(st.idx), g.top, np.int32)
    for _ in range(g.top.bit_length()):
        mid = lo + hi + 1
        mid >>= 1
        skip = _block_test(st, g, ri, ci, mid)[0]
        # lo <= mid <= hi + 1, so the masked updates are a max and a min (np.where and
        # masked copies are slow on mixed masks)
        np.maximum(lo, mid * skip, out=lo)
        mid -= 1
        mid += g.top * skip
        np.minimum(hi, mid, out=hi)
    st.level = lo
    # Every iteration either advances t to a new cell boundary, descends a level or
    # finishes a ray, so this bound is never reached.
    for _ in range(4 * (g.H + g.W + g.top + 2)):
        if not st.idx.size:
            return
        ri, ci, gone = _cells(st, g)
        skip, t_exit, exit_v, nb_u, nb_v = _block_test(st, g, ri, ci, st.level)
        # Finished rays (gone, or hits marked by t1 = -inf) stay in the arrays with
        # frozen state until enough have accumulated to compact.
        np.greater(skip, gone, out=skip)
        stop = skip | gone
        at0 = st.level == 0
        hit = np.greater(at0, stop)
        # After passing a block go up a level only where the parent block changes: for
        # a ray that does not rise, an unchanged parent fails its test again.
        nb_u &= 1
        nb_v &= 1
        up = ((nb_v == 0) & exit_v) | ((nb_u == 0) & ~exit_v)
        if st.rising is not None:
            up |= st.rising
        up &= skip
        _select(st.t, t_exit, skip)
        st.crossed |= skip
        st.exit_v ^= (st.exit_v ^ exit_v) & skip
        st.level += up
        np.minimum(st.level, g.top, out=st.level)
        stop |= at0
        st.level -= ~stop
        n_done = np.count_nonzero(gone) + np.count_nonzero(hit)
        if n_done:
            st.t1[np.flatnonzero(hit)] = -np.inf
            if 4 * n_done > len(st.idx):
                done = gone | hit
                finished = np.flatnonzero(done)
                k = finished[np.isneginf(st.t1[finished])]
                if k.size:
                    _record_hits(k, st, ri[k], ci[k], g, out)
                st = st.take(np.flatnonzero(~done))
    raise RuntimeError("heightfield traversal did not terminate")


def _select(dst: np.ndarray, src: np.ndarray, mask: np.ndarray) -> None:
    """``dst[mask] = src[mask]`` for float64 arrays, exact, as bit operations (faster
    than a masked copy on mixed masks)."""
    m = mask.view(np.int8).astype(np.int64)
    np.negative(m, out=m)
    d = dst.view(np.int64)
    x = src.view(np.int64) ^ d
    x &= m
    d ^= x


def _record_hits(k: np.ndarray, st: _RayState, ri: np.ndarray, ci: np.ndarray, g: _Grid, out: Traversal) -> None:
    """Store the hits of rays ``k`` of ``st``, which reached level-0 cells ``ri, ci``
    without passing above them."""
    t_hit, kind, row, col, axis, step = out
    gi = st.idx[k]
    exit_v = st.exit_v[k]
    t = st.t[k]
    dz = st.dz[k]
    h = g.mip_flat.take(np.multiply(ri, g.W, dtype=g.cell_dtype) + ci)
    front = dz * t + g.oz <= h
    # A ray entering a cell below its top hits the wall it crossed, or, if it started
    # there (camera below a top), the top itself; otherwise it comes down onto the top.
    wall = front & st.crossed[k]
    t_top = h.astype(np.float64)
    t_top -= g.oz
    t_top /= dz
    _select(t_top, t, front)
    t_hit[gi] = t_top
    kind[gi] = wall + np.uint8(TOP)
    row[gi] = ri
    col[gi] = ci
    axis[gi] = (exit_v & wall).view(np.int8) - (~wall).view(np.int8)
    w = np.flatnonzero(wall)
    if w.size:
        kw, rw, cw, hw = k[w], ri[w], ci[w], h[w]
        # the cell left lies behind along the crossed axis
        row_side = exit_v[w]
        rw = rw + row_side * (1 - 2 * st.sv[kw])
        cw = cw + ~row_side * (1 - 2 * st.su[kw])
        inside = (rw >= 0) & (rw < g.H) & (cw >= 0) & (cw < g.W)
        hp = np.where(inside, g.mip_flat.take(np.multiply(rw, g.W, dtype=g.cell_dtype) + cw, mode="clip"), hw)
        step[gi[w]] = hw - hp
