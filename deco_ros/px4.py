"""PX4 v1.16 over uXRCE-DDS: VehicleAttitude in, VehicleGlobalPosition (the
``aux_global_position`` input EKF2 fuses with EKF2_AGP_*) and VehicleOdometry (external
vision) out. The types are px4_msgs v1.16.0's (msg_defs/px4_msgs).

Frames: PX4 reports the FRD body in NED with the quaternion w first; the node works in
ENU / FLU with x, y, z, w (deco_core.tangent owns the rotation between them). NED is
true north at PX4's local origin; the map frame is a projected grid, so the odometry
goes map -> WGS84 -> the tangent frame at ``local.origin`` (deco_core.north for the
orientation).

Time: uXRCE-DDS (UXRCE_DDS_SYNCT = 1, the default) synchronises PX4's clock with the
agent's: outgoing timestamps are shifted into the companion computer's clock, and
incoming ones are shifted back (0 means "stamp on arrival"). Both ``timestamp`` and
``timestamp_sample`` are microseconds of that clock, so the node reads
``timestamp_sample`` as its own clock (sim time included when PX4 SITL and the node
share it) and stamps each fix's ``timestamp_sample`` with the image time: EKF2 then
places it at the moment the picture was taken, and the processing latency is already
in the stamp (EKF2_AGP_DELAY / EKF2_EV_DELAY stay near 0; EKF2_DELAY_MAX must cover it).
"""

from __future__ import annotations

import numpy as np

from deco_core.attitude import matrix_to_quaternion, quaternion_to_matrix
from deco_core.tangent import enu_flu_from_ned_frd, ned_frd_from_enu_flu
from deco_ros.convert import ConversionError, PriorPosition, check_local, unit_quaternion


def _us(ns: int) -> int:
    return max(0, int(ns) // 1000)


def _sample_us(msg) -> int:
    """The sample time of a PX4 message, its publication time when it has none (0)."""
    return int(msg.timestamp_sample) or int(msg.timestamp)


UNSYNCED_S = 3600.0
"""A PX4 stamp this far from the node's clock is PX4 boot time: the clocks are not synchronised."""


def attitude_sample(msg, now_ns: int | None = None) -> tuple[int, np.ndarray]:
    """VehicleAttitude -> (stamp ns, body FLU in ENU as x, y, z, w). With ``now_ns`` (the
    node's clock) a stamp more than an hour away is refused: PX4's boot time, which
    never pairs with a camera stamp."""
    w, x, y, z = unit_quaternion(msg.q, "VehicleAttitude q (w, x, y, z)")
    R_ned_frd = quaternion_to_matrix(np.array([x, y, z, w]))
    stamp_us = _sample_us(msg)
    if stamp_us <= 0:
        raise ConversionError("VehicleAttitude has no timestamp (timestamp_sample and timestamp are 0)")
    if now_ns is not None and abs(stamp_us * 1000 - now_ns) > UNSYNCED_S * 1e9:
        raise ConversionError(f"VehicleAttitude timestamp_sample is {(stamp_us * 1000 - now_ns) / 1e9:.0f} s from this "
                              "computer's clock: PX4's time is not synchronised with it (set UXRCE_DDS_SYNCT = 1)")
    return stamp_us * 1000, matrix_to_quaternion(enu_flu_from_ned_frd(R_ned_frd))


def global_prior(msg, wgs84_to_local, default_sigma_m: float, geoid_height_m: float) -> PriorPosition:
    """VehicleGlobalPosition (EKF2's estimate, dead reckoning without GNSS) as a prior:
    sigma from eph, the sample time from timestamp_sample."""
    if not msg.lat_lon_valid:
        raise ConversionError("prior VehicleGlobalPosition has lat_lon_valid false")
    h = float(msg.alt_ellipsoid) if np.isfinite(msg.alt_ellipsoid) else float(msg.alt) + geoid_height_m
    llh = np.array([msg.lat, msg.lon, h], float)
    if not np.all(np.isfinite(llh)) or not (-90.0 <= llh[0] <= 90.0 and -180.0 <= llh[1] <= 180.0):
        raise ConversionError(f"prior VehicleGlobalPosition is not a valid position: {llh.tolist()}")
    stamp_us = _sample_us(msg)
    sigma = float(msg.eph) if np.isfinite(msg.eph) and msg.eph > 0 else default_sigma_m
    local = np.asarray(wgs84_to_local(llh)[0], float)
    detail = f"PX4 dead reckoning (eph {sigma:.1f} m)" if msg.dead_reckoning else ""
    return PriorPosition(stamp_us * 1000, check_local(local, "prior VehicleGlobalPosition in the map frame"), sigma,
                         detail)


def global_position(stamp_ns: int, now_ns: int, lat_lon_h: np.ndarray, covariance_enu: np.ndarray,
                    geoid_height_m: float):
    """A fix as the VehicleGlobalPosition EKF2 fuses on aux_global_position: eph and epv
    are 1-sigma metres (the larger horizontal axis, so eph never flatters the fix); alt
    is AMSL (h - N), alt_ellipsoid h."""
    from px4_msgs.msg import VehicleGlobalPosition

    cov = np.asarray(covariance_enu, float)[:3, :3]
    lat, lon, h = (float(v) for v in lat_lon_h)
    return VehicleGlobalPosition(
        timestamp=_us(now_ns), timestamp_sample=_us(stamp_ns), lat=lat, lon=lon, alt=h - geoid_height_m,
        alt_ellipsoid=h, lat_lon_valid=True, alt_valid=True, eph=float(np.sqrt(max(cov[0, 0], cov[1, 1]))),
        epv=float(np.sqrt(cov[2, 2])), terrain_alt=float("nan"), terrain_alt_valid=False, dead_reckoning=False)


def vehicle_odometry(stamp_ns: int, now_ns: int, position_ned: np.ndarray, R_enu_flu: np.ndarray,
                     covariance_enu: np.ndarray, quality: int):
    """A fix as VehicleOdometry: position NED and the FRD attitude in NED, variances on
    the diagonal (position N, E, D; rotation about N, E, D), velocity unknown (NaN)."""
    from px4_msgs.msg import VehicleOdometry

    cov = np.asarray(covariance_enu, float)
    q_xyzw = matrix_to_quaternion(ned_frd_from_enu_flu(R_enu_flu))
    nan3 = [float("nan")] * 3
    return VehicleOdometry(
        timestamp=_us(now_ns), timestamp_sample=_us(stamp_ns), pose_frame=VehicleOdometry.POSE_FRAME_NED,
        position=[float(v) for v in position_ned],
        q=[float(q_xyzw[3]), float(q_xyzw[0]), float(q_xyzw[1]), float(q_xyzw[2])],
        velocity_frame=VehicleOdometry.VELOCITY_FRAME_UNKNOWN, velocity=nan3, angular_velocity=nan3,
        position_variance=[float(cov[1, 1]), float(cov[0, 0]), float(cov[2, 2])],
        orientation_variance=[float(cov[4, 4]), float(cov[3, 3]), float(cov[5, 5])],
        velocity_variance=nan3, reset_counter=0, quality=int(np.clip(quality, 1, 100)))


def enu_from_vehicle_odometry(msg) -> tuple[np.ndarray, np.ndarray]:
    """VehicleOdometry (pose_frame NED) -> (position ENU, R_enu_flu): the inverse of
    :func:`vehicle_odometry`, for consumers and tests."""
    n, e, d = (float(v) for v in msg.position)
    w, x, y, z = (float(v) for v in msg.q)
    return np.array([e, n, -d]), enu_flu_from_ned_frd(quaternion_to_matrix(np.array([x, y, z, w])))
