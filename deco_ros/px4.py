"""PX4 over uXRCE-DDS: VehicleAttitude in; the aux global position EKF2 fuses
(VehicleGlobalPosition in v1.16, EKF2_AGP_*; AuxGlobalPosition in v1.18, EKF2_AGP0_*)
and VehicleOdometry (external vision) out. The types are px4_msgs v1.16.0's plus
release/1.18's AuxGlobalPosition (msg_defs/px4_msgs; deco_ros.px4_release pins both).

Frames: PX4 reports the FRD body in NED with the quaternion w first; the node works in
ENU / FLU with x, y, z, w (deco_core.tangent owns the rotation between them). NED is
true north at PX4's local origin; the map frame is a projected grid, so the odometry
goes map -> WGS84 -> the tangent frame at ``local.origin`` (deco_core.north for the
orientation).

Time (``px4.time_sync``): the uXRCE-DDS client adds its time offset to every outgoing
``timestamp`` / ``timestamp_sample`` and subtracts it from incoming ones; the offset is
the synchronisation with the agent's clock under UXRCE_DDS_SYNCT = 1 (PX4's default)
and 0 under UXRCE_DDS_SYNCT = 0. ``hardware``: SYNCT 1, PX4's stamps are microseconds of
this computer's clock (the OS clock, or the recorded clock of a replayed flight).
``sitl``: SYNCT 0 with the simulator's /clock and use_sim_time, as PX4's ROS 2 guide
says for Gazebo: PX4's clock is the simulation's (GZBridge sets it every step), so its
stamps are sim-time microseconds. Either way the node reads ``timestamp_sample`` as its
own clock and stamps each fix's ``timestamp_sample`` with the image time: EKF2 then
places it at the moment the picture was taken, and the processing latency is already
in the stamp (EKF2_AGP_DELAY / EKF2_EV_DELAY stay near 0; EKF2_DELAY_MAX must cover it).

Heights: PX4's ``alt`` is AMSL. Without GNSS, EKF2's ``alt_ellipsoid`` equals ``alt``:
its geoid offset is learnt from GPS samples only, so the node reads ``alt`` + N
(deco_core.refmap owns N and the DSM's datum).
"""

from __future__ import annotations

import numpy as np

from deco_core.attitude import matrix_to_quaternion, quaternion_to_matrix
from deco_core.refmap import ReferenceMap
from deco_core.tangent import enu_flu_from_ned_frd, ned_frd_from_enu_flu
from deco_ros.convert import ConversionError, PriorPosition, check_local, horizontal_sigma_m, unit_quaternion


def _us(ns: int) -> int:
    return max(0, int(ns) // 1000)


def _sample_us(msg) -> int:
    """The sample time of a PX4 message, its publication time when it has none (0)."""
    return int(msg.timestamp_sample) or int(msg.timestamp)


UNSYNCED_S = 3600.0
"""A PX4 stamp this far from the node's clock is on another time base (PX4's boot time,
the OS clock against sim time, or the reverse): it never pairs with a camera stamp."""

TIME_SYNC_EXPECTS = {
    "hardware": "UXRCE_DDS_SYNCT = 1 (PX4's default): PX4 stamps in microseconds of this computer's clock",
    "sitl": "UXRCE_DDS_SYNCT = 0, use_sim_time and the simulator's /clock: PX4 stamps in sim-time microseconds",
}
"""What each ``px4.time_sync`` mode expects of PX4 and the node, for the start-up log line."""
TIME_SYNC_FIX = {
    "hardware": "set UXRCE_DDS_SYNCT = 1 and run the node on the OS clock, or px4.time_sync sitl for a "
                "simulation on sim time",
    "sitl": "set UXRCE_DDS_SYNCT = 0 so PX4 stamps sim time, and give the node the simulator's /clock, or "
            "px4.time_sync hardware when PX4's time is synchronised with the OS clock",
}


def time_sync_line(mode: str, use_sim_time: bool) -> str:
    """The start-up line saying the time mode; ValueError for sitl without sim time
    (PX4's sim-time stamps would never pair with OS-clock images)."""
    if mode == "sitl" and not use_sim_time:
        raise ValueError("px4.time_sync sitl needs use_sim_time true (and the simulator's /clock): PX4's stamps are "
                         "sim time under UXRCE_DDS_SYNCT = 0")
    clock = "sim time (/clock)" if use_sim_time else "the OS clock"
    return f"px4.time_sync {mode}: expects {TIME_SYNC_EXPECTS[mode]}; this node runs on {clock}"


def attitude_sample(msg, now_ns: int | None = None, time_sync: str = "hardware") -> tuple[int, np.ndarray]:
    """VehicleAttitude -> (stamp ns, body FLU in ENU as x, y, z, w). With ``now_ns`` (the
    node's clock) a stamp more than an hour away is refused, with what ``time_sync``
    (px4.time_sync) says to fix."""
    w, x, y, z = unit_quaternion(msg.q, "VehicleAttitude q (w, x, y, z)")
    R_ned_frd = quaternion_to_matrix(np.array([x, y, z, w]))
    stamp_us = _sample_us(msg)
    if stamp_us <= 0:
        raise ConversionError("VehicleAttitude has no timestamp (timestamp_sample and timestamp are 0)")
    if now_ns is not None and abs(stamp_us * 1000 - now_ns) > UNSYNCED_S * 1e9:
        raise ConversionError(f"VehicleAttitude timestamp_sample is {(stamp_us * 1000 - now_ns) / 1e9:.0f} s from the "
                              f"node's clock: not the time base px4.time_sync {time_sync} expects "
                              f"({TIME_SYNC_FIX[time_sync]})")
    return stamp_us * 1000, matrix_to_quaternion(enu_flu_from_ned_frd(R_ned_frd))


def check_heights(refmap: ReferenceMap) -> None:
    """PX4 speaks AMSL: an ellipsoidal DSM needs N to read ``alt`` and to write it; an
    orthometric DSM's heights are AMSL already. ValueError naming the fix."""
    if refmap.vertical_datum == "ellipsoidal" and not refmap.geoid_known:
        raise ValueError(f"PX4 heights are AMSL (EKF2's alt_ellipsoid equals alt without GNSS) and the DSM "
                         f"{refmap.dsm.path} is ellipsoidal: set map.geoid_height_m to the geoid height N at the map "
                         "(h = AMSL + N, about 47 m in central Europe)")


def global_prior(msg, wgs84_to_local, default_sigma_m: float, geoid_height_m: float) -> PriorPosition:
    """VehicleGlobalPosition (EKF2's estimate, dead reckoning without GNSS) as a prior:
    the height from alt (AMSL) + N, never alt_ellipsoid (= alt without GNSS); sigma
    from eph, the sample time from timestamp_sample."""
    if not msg.lat_lon_valid:
        raise ConversionError("prior VehicleGlobalPosition has lat_lon_valid false")
    llh = np.array([msg.lat, msg.lon, float(msg.alt) + geoid_height_m], float)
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
    are 1-sigma metres, eph the horizontal ellipse's major axis (EKF2 applies eph^2 to
    north and east alike, so it never flatters the fix); alt is AMSL (h - N),
    alt_ellipsoid h."""
    from px4_msgs.msg import VehicleGlobalPosition

    cov = np.asarray(covariance_enu, float)[:3, :3]
    lat, lon, h = (float(v) for v in lat_lon_h)
    return VehicleGlobalPosition(
        timestamp=_us(now_ns), timestamp_sample=_us(stamp_ns), lat=lat, lon=lon, alt=h - geoid_height_m,
        alt_ellipsoid=h, lat_lon_valid=True, alt_valid=True, eph=horizontal_sigma_m(cov),
        epv=float(np.sqrt(cov[2, 2])), terrain_alt=float("nan"), terrain_alt_valid=False, dead_reckoning=False)


def aux_global_position(stamp_ns: int, now_ns: int, lat_lon_h: np.ndarray, covariance_enu: np.ndarray,
                        geoid_height_m: float, source_id: int):
    """A fix as PX4 v1.18's AuxGlobalPosition (source vision; ``source_id`` picks the
    EKF2_AGPn_* slot): eph the horizontal ellipse's major axis and epv 1-sigma metres,
    alt AMSL (h - N)."""
    from px4_msgs.msg import AuxGlobalPosition

    cov = np.asarray(covariance_enu, float)[:3, :3]
    lat, lon, h = (float(v) for v in lat_lon_h)
    return AuxGlobalPosition(
        timestamp=_us(now_ns), timestamp_sample=_us(stamp_ns), id=int(source_id),
        source=AuxGlobalPosition.SOURCE_VISION, lat=lat, lon=lon, alt=h - geoid_height_m,
        eph=horizontal_sigma_m(cov), epv=float(np.sqrt(cov[2, 2])), lat_lon_reset_counter=0)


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
