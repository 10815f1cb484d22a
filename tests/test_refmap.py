import numpy as np
import pytest
import rasterio
from geotiffs import E0, N0, UTM32, height_function, ortho_pattern, utm_tile, write_raster
from pyproj import Proj, Transformer
from rasterio.transform import from_origin

from deco_core.refmap import MapError, ReferenceMap, grid_affine


def test_local_frame_and_pixel_transforms(tmp_path):
    ortho, dsm = utm_tile(tmp_path)
    m = ReferenceMap(ortho, dsm)
    # Origin: ortho centre rounded to metres; tile is 100 m wide from E0, N0.
    assert (m.frame.origin_e, m.frame.origin_n) == (E0 + 50, N0 + 50)
    assert m.bounds_local == pytest.approx((-50, 50, -50, 50))
    # Centre of the top-left pixel is (0, 0) in OpenCV convention.
    np.testing.assert_allclose(m.ortho_pixel_from_local([[-49.75, 49.75]]), [[0.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(m.ortho_pixel_from_local([[0.25, -0.25]]), [[100.0, 100.0]], atol=1e-9)
    assert m.gsd == pytest.approx(0.5)


def test_wgs84_round_trip_matches_pyproj(tmp_path):
    m = ReferenceMap(*utm_tile(tmp_path))
    xyz = np.array([[10.0, -20.0, 512.0], [-45.0, 30.0, 498.0]])
    llh = m.local_to_wgs84(xyz)
    lon, lat = Transformer.from_crs(UTM32, "EPSG:4326", always_xy=True).transform(xyz[:, 0] + E0 + 50, xyz[:, 1] + N0 + 50)
    np.testing.assert_allclose(llh[:, :2], np.column_stack([lat, lon]), atol=1e-10)
    assert 48.0 < llh[0, 0] < 48.3 and 11.5 < llh[0, 1] < 11.7  # Munich
    np.testing.assert_allclose(m.wgs84_to_local(llh), xyz, atol=1e-6)


def test_dsm_on_another_grid_is_sampled_through_world_coordinates(tmp_path):
    m = ReferenceMap(*utm_tile(tmp_path, dsm_gsd=2.0))
    xy = np.array([[0.0, 0.0], [13.3, -27.9], [-40.1, 44.4]])
    expected = height_function(xy[:, 0] + E0 + 50, xy[:, 1] + N0 + 50)
    np.testing.assert_allclose(m.dsm_height(xy), expected, atol=1e-3)
    assert np.isnan(m.dsm_height([[5000.0, 0.0]])).all()


@pytest.mark.parametrize("dtype, nodata", [(np.float32, -9999.0), (np.int16, -32768), (np.uint16, 0)])
def test_dsm_nodata_is_rejected_and_any_dtype_works(tmp_path, dtype, nodata):
    ortho, dsm = utm_tile(tmp_path, dsm_nodata=nodata, dsm_dtype=dtype)
    m = ReferenceMap(ortho, dsm)
    with rasterio.open(dsm) as ds:
        hole_e, hole_n = ds.xy(6, 6)
    hole = np.array([[hole_e - m.frame.origin_e, hole_n - m.frame.origin_n]])
    assert np.isnan(m.dsm_height(hole)).all()
    ok = m.dsm_height([[30.0, -30.0]])
    assert np.isfinite(ok).all()
    tolerance = 1e-3 if dtype == np.float32 else 1.0  # integer DSMs are quantised
    assert ok[0] == pytest.approx(height_function(E0 + 80, N0 + 20), abs=tolerance)


def test_geographic_tile_gets_a_metric_local_frame(tmp_path):
    # The same area as a lon/lat raster: local coordinates must be metres.
    size, deg = 200, 1e-5
    to_ll = Transformer.from_crs(UTM32, "EPSG:4326", always_xy=True)
    lon0, lat0 = to_ll.transform(E0, N0)
    transform = from_origin(lon0, lat0 + size * deg, deg, deg)
    ortho = write_raster(tmp_path / "o.tif", ortho_pattern(size, size), transform, "EPSG:4326")
    dsm = write_raster(tmp_path / "d.tif", np.full((size, size), 520.0, np.float32), transform, "EPSG:4326")
    m = ReferenceMap(ortho, dsm)
    x0, x1, y0, y1 = m.bounds_local
    # 200 * 1e-5 deg: ~149 m of longitude at 48.1 N and ~222 m of latitude.
    assert x1 - x0 == pytest.approx(200 * deg * 111_320 * np.cos(np.radians(48.14)), rel=0.01)
    assert y1 - y0 == pytest.approx(200 * deg * 111_132, rel=0.01)
    assert abs(x0 + x1) < 1.0 and abs(y0 + y1) < 1.0  # centred
    assert m.dsm_height([[0.0, 0.0]])[0] == pytest.approx(520.0)
    llh = m.local_to_wgs84([[0.0, 0.0, 520.0]])
    assert llh[0, 0] == pytest.approx(lat0 + size * deg / 2, abs=1e-7)  # tile centre
    region = m.resample_region(grid_affine((0, 0), 0.0, 0.5, 64, 64), 64, 64)
    assert region.valid.all()


def test_windowed_reads_give_the_same_answers(tmp_path):
    ortho, dsm = utm_tile(tmp_path)
    full = ReferenceMap(ortho, dsm)
    windowed = ReferenceMap(ortho, dsm, memory_budget_mb=0.001)
    assert not windowed.ortho.in_memory and full.ortho.in_memory
    xy = np.array([[1.0, 2.0], [-30.0, 41.0]])
    np.testing.assert_allclose(windowed.dsm_height(xy), full.dsm_height(xy), atol=1e-5)
    A = grid_affine((3.0, -4.0), 30.0, 0.5, 80, 60)
    a, b = full.resample_region(A, 80, 60, 30.0), windowed.resample_region(A, 80, 60, 30.0)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert np.abs(a.image.astype(int) - b.image.astype(int)).max() <= 1


def test_region_is_rotated_with_yaw_up(tmp_path):
    m = ReferenceMap(*utm_tile(tmp_path))
    # Grid rotated by yaw 90: patch "up" points East, so moving up in the patch
    # increases the map column (the red channel encodes the column).
    A = grid_affine((0.0, 0.0), 90.0, 0.5, 40, 40)
    region = m.resample_region(A, 40, 40, 90.0)
    col_at = lambda v: float(region.image[v, 20, 0])
    assert col_at(5) > col_at(35)
    np.testing.assert_allclose(region.local_xy([[19.5, 19.5]]), [[0.0, 0.0]], atol=1e-9)
    uv = np.array([[3.0, 7.0], [30.5, 12.25]])
    np.testing.assert_allclose(region.pixel_of(region.local_xy(uv)), uv, atol=1e-9)
    # Outside the tile is marked invalid, not filled with data.
    far = m.resample_region(grid_affine((50.0, 0.0), 0.0, 0.5, 40, 40), 40, 40)
    assert not far.valid[:, -5:].any() and far.valid[:, :5].all()


def test_coarse_region_is_area_averaged(tmp_path):
    m = ReferenceMap(*utm_tile(tmp_path))
    # The blue channel is an 8 px checkerboard; at 4 m per pixel it averages to grey.
    region = m.resample_region(grid_affine((0.0, 0.0), 0.0, 4.0, 20, 20), 20, 20)
    blue = region.image[3:-3, 3:-3, 2].astype(float)
    assert 90 < blue.mean() < 165 and blue.std() < 40


def test_bad_rasters_have_clear_errors(tmp_path):
    ortho, dsm = utm_tile(tmp_path)
    with pytest.raises(MapError, match="does not exist"):
        ReferenceMap(tmp_path / "missing.tif", dsm)
    corrupt = tmp_path / "corrupt.tif"
    corrupt.write_bytes(b"II*\x00not really a tiff" * 10)
    with pytest.raises(MapError, match="cannot be read"):
        ReferenceMap(corrupt, dsm)
    no_crs = write_raster(tmp_path / "nocrs.tif", ortho_pattern(20, 20), from_origin(E0, N0, 1, 1), None)
    with pytest.raises(MapError, match="no CRS"):
        ReferenceMap(no_crs, dsm)
    ReferenceMap(no_crs, dsm, crs_override=UTM32)  # the override makes it usable
    mislabelled = write_raster(tmp_path / "mis.tif", ortho_pattern(20, 20), from_origin(E0, N0, 1, 1), "EPSG:4326")
    with pytest.raises(MapError, match="not degrees"):
        ReferenceMap(mislabelled, dsm)
    empty = write_raster(tmp_path / "empty.tif", np.full((10, 10), -9999.0, np.float32), from_origin(E0, N0 + 100, 10, 10),
                         UTM32, nodata=-9999.0)
    with pytest.raises(MapError, match="no valid height"):
        ReferenceMap(ortho, empty)
    five = write_raster(tmp_path / "five.tif", np.zeros((5, 10, 10), np.uint8), from_origin(E0, N0, 1, 1), UTM32)
    with pytest.raises(MapError, match="5 bands"):
        ReferenceMap(five, dsm)


def test_uint16_and_gray_orthophotos_are_converted(tmp_path):
    _, dsm = utm_tile(tmp_path)
    gray = write_raster(tmp_path / "g.tif", (np.arange(400, dtype=np.uint16).reshape(20, 20) * 100),
                        from_origin(E0, N0 + 20, 1, 1), UTM32)
    m = ReferenceMap(gray, dsm)
    region = m.resample_region(grid_affine(m.ortho_pixel_from_local([[0, 0]])[0] * 0, 0.0, 1.0, 20, 20), 20, 20)
    assert region.image.dtype == np.uint8 and region.image.shape == (20, 20, 3)
    assert np.array_equal(region.image[..., 0], region.image[..., 1])
    assert region.image[region.valid].max() > 200


def test_explicit_origin_shifts_the_frame_and_heights(tmp_path):
    ortho, dsm = utm_tile(tmp_path)
    m = ReferenceMap(ortho, dsm, origin=(E0, N0, 400.0))
    assert m.bounds_local == pytest.approx((0, 100, 0, 100))
    assert m.dsm_height([[50.0, 50.0]])[0] == pytest.approx(height_function(E0 + 50, N0 + 50) - 400.0, abs=1e-3)
    llh = m.local_to_wgs84([[50.0, 50.0, 100.0]])
    np.testing.assert_allclose(m.wgs84_to_local(llh), [[50.0, 50.0, 100.0]], atol=1e-6)
    assert llh[0, 2] == pytest.approx(500.0)
    np.testing.assert_allclose(m.crs_to_local(m.local_to_crs([[1.0, 2.0, 3.0]])), [[1.0, 2.0, 3.0]])


def test_the_map_knows_its_grid_convergence(tmp_path):
    rm = ReferenceMap(*utm_tile(tmp_path))
    lat, lon, _ = rm.local_to_wgs84(np.zeros(3))[0]
    assert rm.north.convergence_deg == pytest.approx(-Proj("EPSG:32632").get_factors(lon, lat).meridian_convergence,
                                                     abs=1e-6)
    assert rm.north.convergence_deg == pytest.approx(-1.91, abs=0.02)


def test_an_orthometric_dsm_without_geoid_height_is_warned_about(tmp_path):
    ortho, dsm = utm_tile(tmp_path, dsm_crs="EPSG:32632+5773")
    rm = ReferenceMap(ortho, dsm)
    assert rm.vertical_datum == "orthometric"
    assert len(rm.warnings) == 1 and "EGM96 height" in rm.warnings[0] and "geoid_height_m is 0" in rm.warnings[0]
    fixed = ReferenceMap(ortho, dsm, geoid_height_m=47.3)
    assert fixed.warnings == []
    assert fixed.local_to_wgs84(np.array([0.0, 0.0, 500.0]))[0, 2] == pytest.approx(547.3)
    plain = tmp_path / "plain"
    plain.mkdir()
    declared = ReferenceMap(*utm_tile(plain), vertical_datum="orthometric")
    assert "declared orthometric" in declared.warnings[0]
    ellipsoidal = ReferenceMap(*utm_tile(plain), geoid_height_m=47.3)
    assert ellipsoidal.vertical_datum == "ellipsoidal" and ellipsoidal.warnings == []


def test_the_geoid_height_shifts_an_orthometric_dsm_and_only_converts_an_ellipsoidal_one_to_amsl(tmp_path):
    """N (map.geoid_height_m) does one thing per datum: h = H + N for an orthometric DSM,
    nothing for an ellipsoidal one; AMSL is h - N for both (what PX4's alt is)."""
    ortho, dsm = utm_tile(tmp_path, dsm_crs="EPSG:32632+5773")
    plain = tmp_path / "plain"
    plain.mkdir()
    orthometric = ReferenceMap(ortho, dsm, geoid_height_m=47.3)
    ellipsoidal = ReferenceMap(*utm_tile(plain), geoid_height_m=47.3)
    point = np.array([[10.0, 20.0, 500.0]])
    h_orthometric = orthometric.local_to_wgs84(point)[0, 2]
    h_ellipsoidal = ellipsoidal.local_to_wgs84(point)[0, 2]
    assert (h_orthometric, orthometric.amsl_m(h_orthometric)) == pytest.approx((547.3, 500.0))
    assert (h_ellipsoidal, ellipsoidal.amsl_m(h_ellipsoidal)) == pytest.approx((500.0, 452.7))   # old: 547.3, 500.0
    for m in (orthometric, ellipsoidal):
        np.testing.assert_allclose(m.wgs84_to_local(m.local_to_wgs84(point)), point, atol=1e-6)
        assert m.geoid_known and m.ellipsoidal_m(m.amsl_m(123.0)) == pytest.approx(123.0)
    assert not ReferenceMap(*utm_tile(plain)).geoid_known
