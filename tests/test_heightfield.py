"""Parity of the numpy ray caster of ``deco_core.heightfield`` with the numba one of
the scene generator (``deco_tools.synth.raycast``), and the core's freedom from numba.

Both run the same max-mipmap traversal with the same floating-point expressions, so
their hits agree exactly."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.heightfield import MISS, TOP, WALL, HeightfieldTracer, HeightRaster, RayHits, pixel_rays
from deco_tools.synth.raycast import FastHeightfieldTracer

REPO = Path(__file__).resolve().parents[1]


def _trace_both(raster: HeightRaster, origin, d, max_range: float = np.inf) -> tuple[RayHits, RayHits]:
    d = np.asarray(d, float).reshape(-1, 3)
    return (HeightfieldTracer(raster).trace(origin, d, max_range),
            FastHeightfieldTracer(raster).trace(origin, d, max_range))


def _assert_same_hits(a: RayHits, b: RayHits) -> None:
    np.testing.assert_array_equal(a.kind, b.kind)
    np.testing.assert_array_equal(a.row, b.row)
    np.testing.assert_array_equal(a.col, b.col)
    np.testing.assert_array_equal(a.axis, b.axis)
    np.testing.assert_array_equal(a.step, b.step)
    np.testing.assert_array_equal(a.normal, b.normal)
    np.testing.assert_array_equal(np.isnan(a.t), np.isnan(b.t))
    hit = ~np.isnan(b.t)
    np.testing.assert_allclose(a.t[hit], b.t[hit], rtol=1e-12, atol=0)


def _box_and_hole() -> HeightRaster:
    """1 m cells over x in [0, 100), y in (0, 80]: ground at 0, a 12 m box over
    x in [40, 55), y in (40, 50] and a nodata hole over x in [10, 16), y in (14, 20]."""
    h = np.zeros((80, 100), np.float32)
    h[30:40, 40:55] = 12.0
    h[60:66, 10:16] = np.nan
    return HeightRaster(h, 0.0, 80.0, 1.0)


def _one(raster: HeightRaster, origin, d, max_range: float = np.inf) -> RayHits:
    a, b = _trace_both(raster, origin, d, max_range)
    _assert_same_hits(a, b)
    return a


def test_analytic_box_top_hit():
    r = _one(_box_and_hole(), [47.3, 45.2, 50.0], [0, 0, -1])
    assert (r.kind[0], r.row[0], r.col[0], r.axis[0]) == (TOP, 34, 47, -1)
    assert r.t[0] == 38.0
    np.testing.assert_array_equal(r.normal[0], [0, 0, 1])


def test_analytic_box_walls_face_the_ray():
    west = _one(_box_and_hole(), [20.5, 44.5, 5.0], [1, 0, 0])
    assert (west.kind[0], west.row[0], west.col[0], west.axis[0], west.step[0]) == (WALL, 35, 40, 0, 12.0)
    assert west.t[0] == 19.5
    np.testing.assert_array_equal(west.normal[0], [-1, 0, 0])
    north = _one(_box_and_hole(), [47.5, 70.0, 6.0], [0, -1, -0.05])
    assert (north.kind[0], north.row[0], north.col[0], north.axis[0], north.step[0]) == (WALL, 30, 47, 1, 12.0)
    assert north.t[0] == 20.0
    np.testing.assert_array_equal(north.normal[0], [0, 1, 0])


def test_analytic_hole_passes_rays_to_its_rim_walls_or_through():
    raster = _box_and_hole()
    through = _one(raster, [12.5, 17.5, 30.0], [0, 0, -1])
    assert through.kind[0] == MISS and np.isnan(through.t[0])
    rim = _one(raster, [13.0, 17.0, 30.0], [1, 0, -20])
    assert (rim.kind[0], rim.row[0], rim.col[0], rim.axis[0]) == (WALL, 63, 16, 0)
    assert rim.t[0] == 3.0 and rim.step[0] > 1e29     # the rim above nodata counts as a wall
    over = _one(raster, [13.0, 17.0, 30.0], [1, 0, -4.8])
    assert (over.kind[0], over.col[0]) == (TOP, 19) and over.t[0] == 6.25


def test_analytic_misses_and_start_inside():
    raster = _box_and_hole()
    for origin, d in (([50, 20, 5], [0.3, 0.2, 1]), ([90, 5, 3], [1, 0, 0]), ([-10, 40, 20], [-1, 0.1, -0.1])):
        r = _one(raster, origin, d)
        assert r.kind[0] == MISS and np.isnan(r.t[0]) and r.row[0] == -1
    clipped = _one(raster, [47.3, 45.2, 50.0], [0, 0, -1], max_range=30.0)
    assert clipped.kind[0] == MISS
    inside = _one(raster, [47.3, 45.2, 5.0], [1, 0, -0.1])  # camera below the box top
    assert (inside.kind[0], inside.t[0], inside.axis[0]) == (TOP, 0.0, -1)


def test_analytic_grid_aligned_and_corner_rays():
    # rays through cell corners and along cell edges: ties between the axes
    raster = _box_and_hole()
    rng = np.random.default_rng(0)
    d = np.concatenate([rng.integers(-3, 4, (300, 2)), -rng.integers(1, 4, (300, 1))], axis=1).astype(float)
    for origin in ([47.0, 45.0, 30.0], [38.0, 60.0, 20.0], [60.0, 30.0, 8.0]):
        _assert_same_hits(*_trace_both(raster, origin, d))


def _rough_raster(rng: np.random.Generator) -> HeightRaster:
    h = rng.uniform(0.0, 2.0, (157, 203)).astype(np.float32)
    for _ in range(40):
        r, c = rng.integers(0, 150, 2)
        h[r:r + rng.integers(3, 25), c:c + rng.integers(3, 25)] += rng.uniform(3.0, 40.0)
    h[rng.random(h.shape) < 0.02] = np.nan
    for _ in range(5):
        r, c = rng.integers(0, 150, 2)
        h[r:r + rng.integers(2, 10), c:c + rng.integers(2, 10)] = np.nan
    return HeightRaster(h, -60.0, 50.0, 0.7)


def test_random_heightfield_camera_poses_match():
    rng = np.random.default_rng(1)
    raster = _rough_raster(rng)
    K = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48, (-0.05, 0.01, 0.0, 0.0))
    poses = [(Attitude(rng.uniform(-180, 180), rng.uniform(25, 65), rng.uniform(-10, 10)),
              [rng.uniform(-60, 80), rng.uniform(-60, 50), rng.uniform(50, 160)]) for _ in range(6)]
    poses += [(Attitude(yaw, 90.0, 0.0), [rng.uniform(-40, 60), rng.uniform(-40, 40), rng.uniform(40, 150)])
              for yaw in (0.0, 90.0, 33.0)]
    # low among the buildings (rising rays), and from outside the grid
    poses += [(Attitude(rng.uniform(-180, 180), rng.uniform(-15, 15), 0.0), [0.0, 0.0, 6.0]),
              (Attitude(45.0, 20.0, 0.0), [-120.0, -100.0, 30.0])]
    kinds = np.zeros(3, int)
    for att, centre in poses:
        d = pixel_rays(K) @ camera_to_world(att).T
        for max_range in (np.inf, 120.0):
            a, b = _trace_both(raster, centre, d, max_range)
            _assert_same_hits(a, b)
            kinds += np.bincount(b.kind, minlength=3)
    assert np.all(kinds > 1000)


def test_random_heightfield_random_rays_match():
    rng = np.random.default_rng(2)
    raster = _rough_raster(rng)
    n = 20_000
    d = rng.normal(size=(n, 3))
    d[: n // 4, 2] = -np.abs(d[: n // 4, 2])
    # nearly and exactly parallel to a grid axis
    d[n // 4: n // 2, rng.integers(0, 2)] *= 10.0 ** rng.uniform(-14, -3, n // 4)
    d[n // 2: n // 2 + 500, 0] = 0.0
    d[n // 2 + 500: n // 2 + 1000, 1] = 0.0
    d[n // 2 + 1000: n // 2 + 1100, :2] = 0.0
    for origin in ([10.3, -20.7, 70.0], [-30.0, 10.0, 15.0], [100.0, 100.0, 45.0]):
        a, b = _trace_both(raster, origin, d)
        _assert_same_hits(a, b)
        assert np.all(np.bincount(b.kind, minlength=3) > 100)


def test_core_tracer_does_not_import_numba():
    code = ("import sys\n"
            "import numpy as np\n"
            "import deco_core.heightfield as hf\n"
            "tracer = hf.HeightfieldTracer(hf.HeightRaster(np.zeros((4, 4)), 0.0, 4.0, 1.0))\n"
            "tracer.trace([1.5, 1.5, 5.0], [[0.1, 0.2, -1.0]])\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite')))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
