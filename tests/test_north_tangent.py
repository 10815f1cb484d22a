"""Conventions pinned: true vs grid north (deco_core.north) and the flight stack's
tangent plane with NED/FRD (deco_core.tangent)."""

import numpy as np
import pytest
from pyproj import CRS, Proj, Transformer

from deco_core.attitude import quaternion_to_matrix
from deco_core.north import NorthAlignment, convergence_deg
from deco_core.tangent import TangentFrame, ecef_to_llh, enu_flu_from_ned_frd, llh_to_ecef, ned_frd_from_enu_flu

SITES = [("EPSG:32632", 48.1375, 11.5708, -1.915), ("EPSG:32632", 70.0, 14.5, -5.170),
         ("EPSG:32632", -40.0, 6.0, -1.929), ("EPSG:3413", 75.0, -20.0, -25.0), ("EPSG:32632", 10.0, 9.0, 0.0)]


@pytest.mark.parametrize("crs, lat, lon, expected", SITES)
def test_convergence_is_the_grid_bearing_of_true_north(crs, lat, lon, expected):
    c = convergence_deg(CRS.from_user_input(crs), lat, lon)
    assert c == pytest.approx(expected, abs=2e-3)
    # PROJ's meridian convergence is the angle from true to grid north: the opposite sign.
    assert c == pytest.approx(-Proj(crs).get_factors(lon, lat).meridian_convergence, abs=1e-6)


def test_a_true_north_vector_points_along_the_projected_meridian_in_the_grid():
    crs = CRS.from_epsg(3413)
    lat, lon = 75.0, -20.0
    north = NorthAlignment(convergence_deg(crs, lat, lon))
    to_grid = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
    e0, n0 = to_grid.transform(lon, lat)
    e1, n1 = to_grid.transform(lon, lat + 0.001)
    step = np.array([e1 - e0, n1 - n0]) / np.hypot(e1 - e0, n1 - n0)
    np.testing.assert_allclose((north.grid_from_true @ [0.0, 1.0, 0.0])[:2], step, atol=1e-5)
    # True east is 90 degrees clockwise of true north in the grid as well (conformal).
    np.testing.assert_allclose((north.grid_from_true @ [1.0, 0.0, 0.0])[:2], [step[1], -step[0]], atol=1e-5)


def test_to_grid_and_to_true_are_inverse_and_a_geographic_map_needs_none():
    north = NorthAlignment(-5.17)
    R = quaternion_to_matrix(np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9]))
    np.testing.assert_allclose(north.to_true(north.to_grid(R)), R, atol=1e-12)
    yaw = np.degrees(np.arctan2(*(north.to_grid(np.eye(3)) @ [1.0, 0, 0])[[1, 0]]))
    assert yaw == pytest.approx(5.17)  # ENU yaw (counter-clockwise from east) grows by -convergence
    assert convergence_deg(CRS.from_epsg(4326), 48.0, 11.0) == 0.0
    # A covariance long along grid north is long along the grid's north in true axes.
    cov = north.covariance_to_true(np.diag([1.0, 9.0, 1.0, 0.1, 0.1, 0.4]))
    along = north.true_from_grid @ [0.0, 1.0, 0.0]
    assert along @ cov[:3, :3] @ along == pytest.approx(9.0)
    assert np.trace(cov) == pytest.approx(11.6)


def test_ecef_matches_pyproj_and_round_trips():
    llh = np.array([[48.1375, 11.5708, 610.0], [-33.9, 151.2, -20.0], [70.0, -160.0, 3000.0]])
    to_ecef = Transformer.from_crs(CRS.from_epsg(4979), CRS.from_epsg(4978), always_xy=True)
    x, y, z = to_ecef.transform(llh[:, 1], llh[:, 0], llh[:, 2])
    np.testing.assert_allclose(llh_to_ecef(llh), np.column_stack([x, y, z]), atol=1e-6)
    back = ecef_to_llh(llh_to_ecef(llh))
    np.testing.assert_allclose(back[:, :2], llh[:, :2], atol=1e-10)
    np.testing.assert_allclose(back[:, 2], llh[:, 2], atol=1e-4)


def test_tangent_frame_axes_and_ned():
    frame = TangentFrame(48.1375, 11.5708, 600.0)
    north_100m = frame.llh_from_enu([0.0, 100.0, 0.0])[0]
    assert north_100m[0] > 48.1375 and north_100m[1] == pytest.approx(11.5708, abs=1e-9)
    enu = np.array([[120.0, -35.0, 42.0]])
    np.testing.assert_allclose(frame.enu_from_llh(frame.llh_from_enu(enu)), enu, atol=1e-4)
    np.testing.assert_allclose(frame.ned_from_llh(frame.llh_from_enu(enu)), [[-35.0, 120.0, -42.0]], atol=1e-4)
    np.testing.assert_allclose(frame.enu_from_llh(frame.llh_from_ned([[-35.0, 120.0, -42.0]])), enu, atol=1e-4)
    with pytest.raises(ValueError, match="latitude"):
        TangentFrame(95.0, 0.0)


def test_px4_body_frames():
    # PX4 identity: nose north, level. In ENU/FLU the body x axis points north, z up.
    R = enu_flu_from_ned_frd(np.eye(3))
    np.testing.assert_allclose(R @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1.0, 0], [-1.0, 0, 0], atol=1e-12)  # left = west
    assert np.linalg.det(R) == pytest.approx(1.0)
    R_any = quaternion_to_matrix(np.array([0.2, 0.1, -0.4, 0.85]) / np.linalg.norm([0.2, 0.1, -0.4, 0.85]))
    np.testing.assert_allclose(enu_flu_from_ned_frd(ned_frd_from_enu_flu(R_any)), R_any, atol=1e-12)
