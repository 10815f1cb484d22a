"""Writes the scene folder format (docs/synthetic-scenes.md): scene.yaml,
frames.jsonl, frames/, depth/, classes/, imu.csv. Files are byte-deterministic."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import yaml
from pyproj import Transformer

from deco_core.attitude import Attitude, camera_to_world, matrix_to_quaternion
from deco_core.camera import Intrinsics
from deco_tools.synth.ortho import GeoFrame

SCENE_FORMAT = "deco-scene/1"


class SceneWriter:
    def __init__(self, out_dir: Path, geo: GeoFrame) -> None:
        self.root = Path(out_dir)
        for sub in ("reference", "frames", "depth", "classes"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.geo = geo
        self._to_wgs84 = Transformer.from_crs(geo.crs, "EPSG:4326", always_xy=True)
        self._records: list[dict] = []

    def add_frame(self, frame_id: int, stamp_ns: int, intrinsics: Intrinsics, attitude: Attitude,
                  position_enu: np.ndarray, rgb: np.ndarray, depth: np.ndarray, classes: np.ndarray,
                  height_above_ground: float, prior_attitude: Attitude | None = None) -> None:
        """``prior_attitude``: what the IMU says the camera's attitude is, when it errs
        (written as ``prior_attitude``; ``attitude`` stays the truth)."""
        name = f"{frame_id:06d}"
        if not cv2.imwrite(str(self.root / "frames" / f"{name}.png"), rgb[..., ::-1]):
            raise OSError(f"could not write {self.root / 'frames' / (name + '.png')}")
        np.save(self.root / "depth" / f"{name}.npy", depth.astype(np.float32))
        cv2.imwrite(str(self.root / "classes" / f"{name}.png"), classes.astype(np.uint8))
        # the recorded attitude is the rounded one, and R_wc is derived from it exactly
        attitude = Attitude(_r(attitude.yaw, 9), _r(attitude.pitch, 9), _r(attitude.roll, 9))
        R_wc = camera_to_world(attitude)
        p = np.asarray(position_enu, float)
        e, n, h = p[0] + self.geo.easting, p[1] + self.geo.northing, p[2] + self.geo.height
        lon, lat = self._to_wgs84.transform(e, n)
        record = {
            "id": int(frame_id),
            "image": f"frames/{name}.png",
            "stamp_ns": int(stamp_ns),
            "intrinsics": intrinsics.to_dict(),
            "distortion": list(intrinsics.dist),
            "attitude": {"yaw": attitude.yaw, "pitch": attitude.pitch, "roll": attitude.roll},
            "pose": {
                "position_enu": [_r(v) for v in p],
                "position_crs": [_r(e), _r(n), _r(h)],
                "position_wgs84": [round(float(lat), 10), round(float(lon), 10), _r(h)],
                "R_wc": [[float(v) for v in row] for row in R_wc],
                "quaternion_wc": [float(v) for v in matrix_to_quaternion(R_wc)],
            },
            "depth": f"depth/{name}.npy",
            "surface_class": f"classes/{name}.png",
            "height_above_ground_m": _r(height_above_ground),
        }
        if prior_attitude is not None:
            record["prior_attitude"] = {"yaw": _r(prior_attitude.yaw, 9), "pitch": _r(prior_attitude.pitch, 9),
                                        "roll": _r(prior_attitude.roll, 9)}
        self._records.append(record)

    def finish(self, scene_meta: dict) -> None:
        with open(self.root / "frames.jsonl", "w", newline="\n") as fh:
            for rec in self._records:
                fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        meta = {
            "format": SCENE_FORMAT,
            "crs": self.geo.crs,
            "local_origin": {"easting": self.geo.easting, "northing": self.geo.northing, "height": self.geo.height},
            **scene_meta,
        }
        with open(self.root / "scene.yaml", "w", newline="\n") as fh:
            yaml.safe_dump(meta, fh, sort_keys=False, default_flow_style=None, width=100)


def _r(v: float, digits: int = 6) -> float:
    return round(float(v), digits)
