"""The local tangent plane a flight stack works in (this module owns it).

PX4's local NED frame and the ENU frame MAVROS reports are tangent to the WGS84
ellipsoid at the estimator's origin, with true north: not the map frame, which is a
projected grid (grid north, the projection's scale factor, an origin of its own).
Fixes go to a flight stack through WGS84: map -> latitude, longitude, ellipsoidal
height -> ECEF -> east, north, up at the origin. NED is (north, east, -up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Swaps (north, east, down) and (east, north, up); its own inverse."""
FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])
"""Body axes: forward-left-up (REP-103) from forward-right-down (PX4); its own inverse."""


def llh_to_ecef(llh: np.ndarray) -> np.ndarray:
    """(N, 3) latitude, longitude (degrees), ellipsoidal height (m) -> ECEF metres."""
    llh = np.asarray(llh, float).reshape(-1, 3)
    lat, lon, h = np.radians(llh[:, 0]), np.radians(llh[:, 1]), llh[:, 2]
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.column_stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                            (n * (1.0 - WGS84_E2) + h) * np.sin(lat)])


def ecef_to_llh(xyz: np.ndarray) -> np.ndarray:
    """ECEF metres -> latitude, longitude (degrees), ellipsoidal height (Bowring, then
    iterated: sub-millimetre for any height a drone flies at)."""
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    x, y, z = xyz.T
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(6):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - n
    return np.column_stack([np.degrees(lat), np.degrees(lon), h])


@dataclass(frozen=True)
class TangentFrame:
    """East-north-up at an origin (latitude, longitude in degrees, ellipsoidal height)."""

    lat: float
    lon: float
    h: float = 0.0

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat < 90.0 and -180.0 <= self.lon <= 180.0 and np.isfinite(self.h)):
            raise ValueError(f"tangent frame origin must be a latitude in (-90, 90), a longitude in [-180, 180] and "
                             f"a finite height, got {self.lat!r}, {self.lon!r}, {self.h!r}")

    @property
    def _rotation(self) -> np.ndarray:
        """Rows: east, north, up unit vectors in ECEF."""
        lat, lon = np.radians(self.lat), np.radians(self.lon)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])

    def enu_from_llh(self, llh: np.ndarray) -> np.ndarray:
        d = llh_to_ecef(llh) - llh_to_ecef([self.lat, self.lon, self.h])
        return d @ self._rotation.T

    def llh_from_enu(self, enu: np.ndarray) -> np.ndarray:
        enu = np.asarray(enu, float).reshape(-1, 3)
        return ecef_to_llh(llh_to_ecef([self.lat, self.lon, self.h]) + enu @ self._rotation)

    def ned_from_llh(self, llh: np.ndarray) -> np.ndarray:
        return self.enu_from_llh(llh) @ ENU_FROM_NED.T

    def llh_from_ned(self, ned: np.ndarray) -> np.ndarray:
        return self.llh_from_enu(np.asarray(ned, float).reshape(-1, 3) @ ENU_FROM_NED.T)


def ned_frd_from_enu_flu(R_enu_flu: np.ndarray) -> np.ndarray:
    """A body attitude in ENU/FLU (REP-103/145) as PX4's NED/FRD."""
    return ENU_FROM_NED @ np.asarray(R_enu_flu, float) @ FLU_FROM_FRD


def enu_flu_from_ned_frd(R_ned_frd: np.ndarray) -> np.ndarray:
    """PX4's NED/FRD body attitude as ENU/FLU."""
    return ENU_FROM_NED @ np.asarray(R_ned_frd, float) @ FLU_FROM_FRD
