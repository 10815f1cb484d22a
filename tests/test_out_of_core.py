"""Maps out of core (issue 29 item 2): rasters larger than the memory budget are read
by windows through a bounded tile cache and answer as the whole array does; a striped
GeoTIFF a user brings still opens (and `deco map tile` makes a tiled copy); the
generator writes tiled rasters with overviews and makes a map of tiles one tile at a
time, whose centre tile is the single-tile scene's."""

import logging

import numpy as np
import pytest
import rasterio
from geotiffs import E0, N0, UTM32, height_function, ortho_pattern, utm_tile, write_raster
from rasterio.transform import from_origin

from deco_core.rasterlayout import TILE_PX, overview_factors, tile_copy
from deco_core.refmap import ReferenceMap, grid_affine
from deco_core.tilecache import TileCache
from deco_tools.synth.generate import generate_scene
from deco_tools.synth.options import SynthOptions


def _big_map(directory, size: int = 1300, gsd: float = 0.2):
    """An orthophoto and a DSM of ``size`` px (several cache tiles each)."""
    transform = from_origin(E0, N0 + size * gsd, gsd, gsd)
    ortho = write_raster(directory / "ortho.tif", ortho_pattern(size, size), transform, UTM32)
    n = size + 2
    dsm_gsd = gsd
    west, north = E0 - dsm_gsd, N0 + size * gsd + dsm_gsd
    cols, rows = np.meshgrid(np.arange(n), np.arange(n))
    heights = height_function(west + (cols + 0.5) * dsm_gsd, north - (rows + 0.5) * dsm_gsd).astype(np.float32)
    dsm = write_raster(directory / "dsm.tif", heights, from_origin(west, north, dsm_gsd, dsm_gsd), UTM32)
    return ortho, dsm


def test_a_map_larger_than_its_memory_budget_answers_windows_equal_to_whole_reads(tmp_path):
    ortho, dsm = _big_map(tmp_path)
    whole = ReferenceMap(ortho, dsm)
    # 5.1 MB of ortho, 6.8 MB of DSM; each cache holds a quarter of the budget: one tile
    windowed = ReferenceMap(ortho, dsm, memory_budget_mb=4.5)
    assert whole.ortho.in_memory and not windowed.ortho.in_memory and not windowed.dsm.in_memory
    rng = np.random.default_rng(3)
    for _ in range(12):  # windows across tile edges, partly outside the raster, of any size
        c0, r0 = (int(v) for v in rng.integers(-200, 1300, 2))
        cols, rows = (int(v) for v in rng.integers(1, 900, 2))
        np.testing.assert_array_equal(windowed.ortho.read_window(c0, r0, cols, rows),
                                      whole.ortho.read_window(c0, r0, cols, rows))
    np.testing.assert_array_equal(windowed.ortho.read_window(0, 0, 1300, 1300), whole.ortho._data)
    xy = rng.uniform(-140.0, 140.0, (500, 2))
    np.testing.assert_array_equal(windowed.dsm_height(xy), whole.dsm_height(xy))
    for yaw in (0.0, 37.0):
        A = grid_affine((12.0, -30.0), yaw, 0.2, 320, 240)
        a, b = windowed.resample_region(A, 320, 240, yaw), whole.resample_region(A, 320, 240, yaw)
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(a.valid, b.valid)
    for raster in (windowed.ortho, windowed.dsm):
        assert 0 < raster.cache.nbytes <= raster.cache.budget_bytes
    assert windowed.resident_bytes == windowed.ortho.cache.budget_bytes + windowed.dsm.cache.budget_bytes


def test_the_tile_cache_never_holds_more_than_its_budget():
    tile_bytes = 64 * 64 * 3
    loads = []

    def load(row, col):
        loads.append((row, col))
        return np.full((3, 64, 64), row * 10 + col, np.uint8)

    cache = TileCache(5 * tile_bytes + 100, load)
    for key in [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (0, 0), (1, 2), (2, 0), (0, 3), (0, 0)]:
        assert cache.get(*key)[0, 0, 0] == key[0] * 10 + key[1]
        assert cache.nbytes <= cache.budget_bytes and len(cache) <= 5
    # (0, 0) used again before (1, 2) came in: kept; (0, 1) was the oldest: evicted first
    assert loads.count((0, 0)) == 1 and len(loads) == 8
    cache.get(0, 1)
    assert loads.count((0, 1)) == 2
    huge = TileCache(tile_bytes - 1, load)
    huge.get(0, 0)
    assert huge.nbytes == 0 and len(huge) == 0  # a tile over the whole budget is used, never held


def test_a_striped_geotiff_opens_read_by_windows_and_says_a_tiled_copy_is_faster(tmp_path, caplog):
    size, gsd = 2200, 0.2
    transform = from_origin(E0, N0 + size * gsd, gsd, gsd)
    image = ortho_pattern(size, size)
    striped = tmp_path / "striped.tif"
    with rasterio.open(striped, "w", driver="GTiff", width=size, height=size, count=3, dtype="uint8", crs=UTM32,
                       transform=transform, compress="deflate") as dst:
        dst.write(image)
    _, dsm = utm_tile(tmp_path, size=400, gsd=1.1)
    with rasterio.open(striped) as ds:
        assert ds.block_shapes[0][1] == size  # strips, the whole width
    with caplog.at_level(logging.WARNING, logger="deco_core.refmap"):
        m = ReferenceMap(striped, dsm, memory_budget_mb=2.0)
    assert not m.ortho.in_memory
    advice = [r.getMessage() for r in caplog.records if "tiled copy" in r.getMessage()]
    assert len(advice) == 1 and "striped" in advice[0] and f"deco map tile {striped}" in advice[0]
    np.testing.assert_array_equal(m.ortho.read_window(700, 1500, 600, 333), image[:, 1500:1833, 700:1300])

    tiled = tmp_path / "tiled.tif"
    assert tile_copy(striped, tiled) == (size, size)
    with rasterio.open(tiled) as ds:
        assert ds.block_shapes[0] == (TILE_PX, TILE_PX) and ds.overviews(1) == overview_factors(size, size)
        np.testing.assert_array_equal(ds.read(), image)
        assert ds.transform == transform and ds.crs == rasterio.crs.CRS.from_user_input(UTM32)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="deco_core.refmap"):
        ReferenceMap(tiled, dsm, memory_budget_mb=2.0)
    assert not [r for r in caplog.records if "tiled copy" in r.getMessage()]


def test_a_tiled_copy_never_replaces_what_exists(tmp_path):
    ortho, _ = utm_tile(tmp_path)
    existing = tmp_path / "out.tif"
    existing.write_bytes(b"mine")
    with pytest.raises(ValueError, match="out.tif exists"):
        tile_copy(ortho, existing)
    assert existing.read_bytes() == b"mine"


# A scene small enough to generate three times over in seconds.
_TINY = SynthOptions(tile_m=100.0, cell_m=0.5, tex_factor=1, ortho_gsd_m=0.25, dsm_gsd_m=0.5, max_range_m=150.0,
                     frames=2, camera="160x120", seed=5,
                     altitude_min_m=60.0, altitude_max_m=80.0)


def test_the_generator_writes_tiled_rasters_with_overviews_and_a_map_of_tiles_centred_on_the_scene(tmp_path):
    single = tmp_path / "single"
    mosaic = tmp_path / "mosaic"
    generate_scene(_TINY, single)
    generate_scene(_TINY, mosaic, map_tiles=3)
    for name, px in (("ortho.tif", 400), ("dsm.tif", 200)):
        with rasterio.open(single / "reference" / name) as one, rasterio.open(mosaic / "reference" / name) as many:
            assert one.block_shapes[0] == (TILE_PX, TILE_PX) == many.block_shapes[0]
            assert many.shape == (3 * px, 3 * px) and many.overviews(1) == overview_factors(3 * px, 3 * px)
            assert many.transform.c == one.transform.c - 100.0 and many.transform.f == one.transform.f + 100.0
            centre = many.read(window=rasterio.windows.Window(px, px, px, px))
            np.testing.assert_array_equal(centre, one.read())  # NaN (nodata) where the scene has it
            corner = many.read(window=rasterio.windows.Window(0, 0, px, px))
            assert not np.array_equal(corner, centre)  # every tile its own world
    for name in ("frames.jsonl", "frames/000000.png", "imu.csv"):
        assert (single / name).read_bytes() == (mosaic / name).read_bytes()
    refmap = ReferenceMap(mosaic / "reference" / "ortho.tif", mosaic / "reference" / "dsm.tif")
    assert refmap.bounds_local == pytest.approx((-150.0, 150.0, -150.0, 150.0), abs=1e-6)


def test_a_dsm_too_large_to_trace_whole_is_rendered_in_a_window_around_the_camera(tmp_path, monkeypatch):
    from deco_core.attitude import Attitude, camera_to_world
    from deco_core.camera import Intrinsics
    from deco_core.models import dsm_render

    ortho, dsm = _big_map(tmp_path, size=1300, gsd=1.0)
    refmap = ReferenceMap(ortho, dsm, memory_budget_mb=4.5)
    whole = dsm_render.DsmRenderDepth(refmap, max_range_m=250.0)
    monkeypatch.setattr(dsm_render, "HEIGHTFIELD_CELLS", 570_000)  # the window (752 x 752 cells) at 1 m, the DSM's
    windowed = dsm_render.DsmRenderDepth(refmap, max_range_m=250.0)
    assert whole._whole and not windowed._whole
    K = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)
    R_wc = camera_to_world(Attitude(30.0, 75.0, 0.0))
    centres = []
    for x, y in ((0.0, 0.0), (100.0, -50.0), (-300.0, 250.0)):
        centre = np.array([x, y, 650.0])
        expected = whole.render(R_wc, centre, K)
        assert np.isfinite(expected).mean() > 0.9
        np.testing.assert_array_equal(windowed.render(R_wc, centre, K), expected)
        centres.append((tuple(windowed._window_centre), windowed._tracer.raster.heights.shape))
    # read again only past half the range; 750 m and the cells it cuts at each side, clipped by the map's edge
    assert centres == [((0.0, 0.0), (752, 752)), ((0.0, 0.0), (752, 752)), ((-300.0, 250.0), (752, 727))]
