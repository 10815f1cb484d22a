"""Every option of the scene generator, validated, with the view presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass

PITCH_PRESETS: dict[str, tuple[float, float]] = {
    "oblique": (20.0, 60.0),
    "nadir": (60.0, 90.0),
    "mixed": (20.0, 90.0),
    "suburban": (20.0, 60.0),
}
DISTRICTS = ("city", "suburban")
CAMERA_PRESETS: dict[str, tuple[int, int]] = {"640x480": (640, 480), "1024x768": (1024, 768)}
TRAJECTORIES = ("random", "lawnmower", "orbit")


@dataclass(frozen=True)
class SynthOptions:
    preset: str = "oblique"              # view preset: oblique | nadir | mixed | suburban (oblique over a suburb)
    district: str = ""                   # city | suburban; empty: suburban for the suburban preset, else city
    frames: int = 100
    seed: int = 0
    trajectory: str = "random"           # random | lawnmower | orbit
    tile_m: float = 600.0                # square tile side
    cell_m: float = 0.2                  # heightfield cell
    tex_factor: int = 2                  # texture cells per heightfield cell (texture GSD = cell / factor)
    ortho_gsd_m: float = 0.2
    dsm_gsd_m: float = 0.4
    dsm_holes: int = 0                   # number of nodata blobs punched into the DSM
    cross_domain: bool = False           # reference from another epoch/source
    camera: str = "640x480"
    fx_factor: float = 1.2               # fx = factor * width (0.8 .. 1.2); 1.2 = 45 deg horizontal FOV
    distortion: tuple[float, ...] = ()   # OpenCV order; images are rendered with it
    altitude_min_m: float = 80.0
    altitude_max_m: float = 300.0
    roll_max_deg: float = 5.0
    max_range_m: float = 450.0           # far clip: beyond it the view is haze/sky
    supersample: int = 2
    frame_rate_hz: float = 1.0
    speed_mps: float = 12.0              # lawnmower / orbit ground speed
    imu_rate_hz: float = 200.0
    gyro_noise_rad_s: float = 0.002
    accel_noise_m_s2: float = 0.02
    orientation_noise_deg: float = 0.05
    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 48.0
    crs: str = "EPSG:32632"
    origin_easting: float = 691_350.0    # tile centre; UTM 32N near Munich: far from zero on purpose
    origin_northing: float = 5_334_720.0
    origin_height: float = 560.0         # ellipsoidal height of the local origin (terrain datum)
    car_occupancy: float = 0.6

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(msg)
        need(self.preset in PITCH_PRESETS, f"preset must be one of {sorted(PITCH_PRESETS)}, got {self.preset!r}")
        need(self.district in ("",) + DISTRICTS, f"district must be one of {DISTRICTS}, got {self.district!r}")
        need(self.trajectory in TRAJECTORIES, f"trajectory must be one of {TRAJECTORIES}, got {self.trajectory!r}")
        need(self.camera in CAMERA_PRESETS or _parse_size(self.camera) is not None,
             f"camera must be one of {sorted(CAMERA_PRESETS)} or WIDTHxHEIGHT, got {self.camera!r}")
        need(self.frames >= 1, f"frames must be >= 1, got {self.frames!r}")
        need(100.0 <= self.tile_m <= 3000.0, f"tile_m must be in [100, 3000], got {self.tile_m!r}")
        need(0.05 <= self.cell_m <= 1.0, f"cell_m must be in [0.05, 1], got {self.cell_m!r}")
        need(self.tex_factor in (1, 2, 3, 4), f"tex_factor must be 1..4, got {self.tex_factor!r}")
        need(0.05 <= self.ortho_gsd_m <= 0.3, f"ortho_gsd_m must be in [0.05, 0.3], got {self.ortho_gsd_m!r}")
        need(self.cell_m <= self.dsm_gsd_m <= 5.0, f"dsm_gsd_m must be in [cell_m={self.cell_m}, 5], got {self.dsm_gsd_m!r}")
        need(self.dsm_holes >= 0, f"dsm_holes must be >= 0, got {self.dsm_holes!r}")
        need(0.6 <= self.fx_factor <= 1.5, f"fx_factor must be in [0.6, 1.5], got {self.fx_factor!r}")
        need(len(self.distortion) in (0, 4, 5, 8), f"distortion needs 0, 4, 5 or 8 coefficients, got {self.distortion!r}")
        need(20.0 <= self.altitude_min_m <= self.altitude_max_m <= 500.0,
             f"altitudes must satisfy 20 <= min <= max <= 500, got {self.altitude_min_m!r}..{self.altitude_max_m!r}")
        need(0.0 <= self.roll_max_deg <= 30.0, f"roll_max_deg must be in [0, 30], got {self.roll_max_deg!r}")
        need(50.0 <= self.max_range_m <= 5000.0, f"max_range_m must be in [50, 5000], got {self.max_range_m!r}")
        need(1 <= self.supersample <= 4, f"supersample must be 1..4, got {self.supersample!r}")
        need(self.frame_rate_hz > 0 and self.speed_mps > 0, "frame_rate_hz and speed_mps must be positive")
        need(50.0 <= self.imu_rate_hz <= 1000.0, f"imu_rate_hz must be in [50, 1000], got {self.imu_rate_hz!r}")
        need(min(self.gyro_noise_rad_s, self.accel_noise_m_s2, self.orientation_noise_deg) >= 0,
             "IMU noise levels must be >= 0")
        need(5.0 <= self.sun_elevation_deg <= 90.0, f"sun_elevation_deg must be in [5, 90], got {self.sun_elevation_deg!r}")
        need(0.0 <= self.car_occupancy <= 1.0, f"car_occupancy must be in [0, 1], got {self.car_occupancy!r}")
        object.__setattr__(self, "distortion", tuple(float(d) for d in self.distortion))

    @property
    def layout(self) -> str:
        """The district actually generated."""
        return self.district or ("suburban" if self.preset == "suburban" else "city")

    @property
    def pitch_range(self) -> tuple[float, float]:
        return PITCH_PRESETS[self.preset]

    @property
    def image_size(self) -> tuple[int, int]:
        return CAMERA_PRESETS.get(self.camera) or _parse_size(self.camera)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["distortion"] = list(self.distortion)
        return d


def _parse_size(text: str) -> tuple[int, int] | None:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        return None
    w, h = int(parts[0]), int(parts[1])
    return (w, h) if 16 <= w <= 4096 and 16 <= h <= 4096 else None
