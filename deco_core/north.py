"""True north against grid north (this module owns the convention).

The map frame's axes are the projected CRS's grid (x = grid east, y = grid north); an
IMU, a gimbal, PX4 and MAVROS report yaw against true north (the local ENU / NED
tangent plane). The two differ by the meridian convergence, which grows with the
distance from the projection's central meridian and with latitude (about 1.9 degrees
in UTM zone 32 at Munich, over 5 degrees at 70 N near a zone edge). Left uncorrected it
rotates the reference patch and every published orientation by that angle.

Convention: ``convergence_deg`` is the grid bearing of true north, clockwise from grid
north (negative east of the central meridian in the northern hemisphere, where true
north lies west of grid north). A direction with true bearing a has grid bearing
a + convergence_deg; as a rotation about up, grid = Rz(-convergence) true. It is
measured, not taken from a formula: the projected step of a short move north along
the meridian, so it holds for any conformal projection pyproj knows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyproj import CRS, Transformer

_STEP_DEG = 1e-5
"""About 1.1 m along the meridian: short enough that the meridian is straight."""


def convergence_deg(crs: CRS, lat: float, lon: float) -> float:
    """Grid bearing of true north at (lat, lon) in ``crs``, degrees clockwise."""
    if not crs.is_projected:
        return 0.0
    to_grid = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
    e0, n0 = to_grid.transform(lon, lat - _STEP_DEG / 2)
    e1, n1 = to_grid.transform(lon, lat + _STEP_DEG / 2)
    return float(np.degrees(np.arctan2(e1 - e0, n1 - n0)))


def _rz(angle_deg: float) -> np.ndarray:
    a = np.radians(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class NorthAlignment:
    """The rotation between the true-north ENU frame and the map grid at one place."""

    convergence_deg: float = 0.0

    @property
    def grid_from_true(self) -> np.ndarray:
        """R such that v_grid = R v_true (ENU components)."""
        return _rz(-self.convergence_deg)

    @property
    def true_from_grid(self) -> np.ndarray:
        return _rz(self.convergence_deg)

    def to_grid(self, R_true: np.ndarray) -> np.ndarray:
        """A rotation (true ENU <- sensor) as map grid <- sensor."""
        return self.grid_from_true @ np.asarray(R_true, float)

    def to_true(self, R_grid: np.ndarray) -> np.ndarray:
        """A rotation (map grid <- sensor) as true ENU <- sensor."""
        return self.true_from_grid @ np.asarray(R_grid, float)

    def covariance_to_true(self, cov_grid: np.ndarray) -> np.ndarray:
        """A 6x6 pose covariance (position, rotation about the axes) from map grid axes to
        true-north ENU axes."""
        R6 = np.kron(np.eye(2), self.true_from_grid)
        return R6 @ np.asarray(cov_grid, float) @ R6.T
