"""Trajectories in the formats evaluation tools read, and the per-frame CSV.

- TUM (evo ``evo_ape tum``): one line per pose, ``t x y z qx qy qz qw``, t in seconds.
- KITTI (evo ``evo_ape kitti``): one line per pose, the 3x4 matrix [R | t] row-major,
  no stamps; the fix and reference files hold the same frames in the same order (the
  reference taken at each fix's stamp), and ``times.txt`` their stamps.
- CSV: one row per camera frame, fixed or not.

All positions are in the map frame (ENU metres about the node's local origin).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deco_core.attitude import quaternion_to_matrix
from deco_tools.flight import Flight, Pose

CSV_COLUMNS = ("stamp_s", "status", "reason", "x_m", "y_m", "z_m", "latitude_deg", "longitude_deg", "altitude_m",
               "var_x", "var_y", "var_z", "var_rx", "var_ry", "var_rz", "num_matches", "num_inliers",
               "inlier_ratio", "reprojection_rmse_px", "latency_ms", "ref_x_m", "ref_y_m", "ref_z_m",
               "error_m")


class TrajectoryFormatError(ValueError):
    pass


@dataclass(frozen=True)
class StampedPoses:
    stamps_ns: np.ndarray
    positions: np.ndarray
    """(N, 3)."""
    quaternions: np.ndarray
    """(N, 4) x, y, z, w."""


def stamp_seconds(ns: int) -> str:
    """Seconds with nanosecond digits, exact (a float64 of 1.7e9 s keeps only ~0.2 us)."""
    return f"{ns // 10**9}.{ns % 10**9:09d}"


def fix_poses(flight: Flight) -> list[tuple[int, Pose]]:
    return [(f.stamp_ns, f.fix) for f in flight.frames if f.fix is not None]


def reference_poses(flight: Flight) -> list[tuple[int, Pose]]:
    return [(f.stamp_ns, f.reference) for f in flight.frames if f.reference is not None]


def write_tum(path: Path, poses: list[tuple[int, Pose]]) -> Path:
    lines = ["# t x y z qx qy qz qw (map frame, ENU metres; t: image stamp, seconds)"]
    for ns, p in poses:
        values = " ".join(f"{v:.6f}" for v in p.position)
        quat = " ".join(f"{v:.9f}" for v in p.quaternion)
        lines.append(f"{stamp_seconds(ns)} {values} {quat}")
    path.write_text("\n".join(lines) + "\n")
    return path


def read_tum(path: Path) -> StampedPoses:
    stamps, rows = [], []
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 8:
            raise TrajectoryFormatError(f"{path}:{number}: expected 8 fields (t x y z qx qy qz qw), got {len(fields)}")
        sec, _, frac = fields[0].partition(".")
        stamps.append(int(sec) * 10**9 + int((frac + "000000000")[:9]))
        rows.append([float(v) for v in fields[1:]])
    a = np.asarray(rows, float).reshape(-1, 7)
    return StampedPoses(np.asarray(stamps, np.int64), a[:, :3], a[:, 3:])


def _kitti_line(p: Pose) -> str:
    T = np.column_stack([quaternion_to_matrix(p.quaternion), p.position])
    return " ".join(f"{v:.9e}" for v in T.ravel())


def write_kitti(folder: Path, flight: Flight) -> tuple[Path, Path, Path]:
    """fixes.kitti, reference.kitti (the same frames: fixes with a reference) and times.txt."""
    pairs = [f for f in flight.frames if f.fix is not None and f.reference is not None]
    fixes, ref, times = folder / "fixes.kitti", folder / "reference.kitti", folder / "times.txt"
    fixes.write_text("".join(_kitti_line(f.fix) + "\n" for f in pairs))
    ref.write_text("".join(_kitti_line(f.reference) + "\n" for f in pairs))
    times.write_text("".join(stamp_seconds(f.stamp_ns) + "\n" for f in pairs))
    return fixes, ref, times


def read_kitti(path: Path) -> np.ndarray:
    """(N, 3, 4) pose matrices."""
    rows = []
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        fields = line.split()
        if len(fields) != 12:
            raise TrajectoryFormatError(f"{path}:{number}: expected 12 values (3x4 row-major), got {len(fields)}")
        rows.append([float(v) for v in fields])
    return np.asarray(rows, float).reshape(-1, 3, 4)


def _fmt(v, digits: int = 6) -> str:
    if v is None:
        return ""
    v = float(v)
    return "" if not np.isfinite(v) else f"{v:.{digits}f}"


def write_frames_csv(path: Path, flight: Flight) -> Path:
    with open(path, "w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(CSV_COLUMNS)
        for f in flight.frames:
            pos = f.fix.position if f.fix is not None else [None] * 3
            lla = f.lat_lon_alt if f.lat_lon_alt is not None else [None] * 3
            var = np.diag(f.covariance) if f.covariance is not None else [None] * 6
            ref = f.reference.position if f.reference is not None else [None] * 3
            w.writerow([stamp_seconds(f.stamp_ns), f.status, f.reason, *(_fmt(v, 4) for v in pos),
                        *(_fmt(v, 9) for v in lla[:2]), _fmt(lla[2], 4), *(_fmt(v, 6) for v in var),
                        f.num_matches, f.num_inliers, _fmt(f.inlier_ratio, 4), _fmt(f.reprojection_rmse_px, 3),
                        _fmt(f.latency_ms, 1), *(_fmt(v, 4) for v in ref), _fmt(f.error_m, 4)])
    return path
