"""Every option of the scene generator, validated, with the view presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

PITCH_PRESETS: dict[str, tuple[float, float]] = {
    "oblique": (20.0, 60.0),
    "nadir": (60.0, 90.0),
    "mixed": (20.0, 90.0),
    "suburban": (20.0, 60.0),
}
DISTRICTS = ("city", "suburban")
CAMERA_PRESETS: dict[str, tuple[int, int]] = {"640x480": (640, 480), "1024x768": (1024, 768)}
TRAJECTORIES = ("random", "lawnmower", "orbit", "transect")
DSM_SOURCES = ("exact", "photogrammetric", "terrain")
DJI_DISTORTION = (-0.26, 0.11, 0.0005, -0.0003, -0.03)   # k1 k2 p1 p2 k3, a DJI Phantom 4 class camera
# The real world's errors, all at once (docs/synthetic-scenes.md, "The real world's errors").
ERROR_PRESETS: dict[str, dict] = {
    "none": {},
    "real": {
        "dsm_source": "photogrammetric", "dsm_gsd_m": 0.8, "ortho_shift_m": 1.2, "ortho_lean_height_m": 600.0,
        "ortho_seams": True, "ortho_holes": 3, "time_gap": True, "distortion": DJI_DISTORTION,
        "motion_blur_px": 3.0, "exposure_ev": 0.5, "jpeg_quality": 70, "imu_tilt_error_deg": (1.0, 2.0),
        "imu_yaw_error_deg": (5.0, 20.0),
    },
}


@dataclass(frozen=True)
class SynthOptions:
    preset: str = "oblique"              # view preset: oblique | nadir | mixed | suburban (oblique over a suburb)
    district: str = ""                   # city | suburban; empty: suburban for the suburban preset, else city
    frames: int = 100
    seed: int = 0
    trajectory: str = "random"           # random | lawnmower | orbit | transect (across a map of tiles)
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
    speed_mps: float = 12.0              # lawnmower / orbit / transect ground speed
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
    # the real world's errors (each 0 / off by default); they go into the map, the images
    # and the IMU, never into the ground truth
    dsm_source: str = "exact"            # exact | photogrammetric | terrain (a coarse DEM without buildings)
    terrain_gsd_m: float = 30.0          # cell of the terrain DEM (dsm_source terrain)
    ortho_shift_m: float = 0.0           # ortho misregistered against the DSM by this, in a seeded direction
    ortho_lean_height_m: float = 0.0     # conventional ortho from photos this high above ground (0: true ortho)
    ortho_photo_spacing_m: float = 200.0  # between the conventional ortho's photos (its mosaic cells)
    ortho_seams: bool = False            # mosaic of photos of differing exposure and colour
    ortho_holes: int = 0                 # nodata blobs in the ortho
    time_gap: bool = False               # map from an earlier year: construction, younger trees, winter
    motion_blur_px: float = 0.0          # longest motion blur in the frames
    exposure_ev: float = 0.0             # per-frame exposure error, uniform in +-this (EV)
    jpeg_quality: int = 0                # frames JPEG-compressed at this quality (0: lossless)
    imu_tilt_error_deg: tuple[float, float] = (0.0, 0.0)  # roll and pitch error of the IMU, each in this range
    imu_yaw_error_deg: tuple[float, float] = (0.0, 0.0)   # its heading error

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
        need(self.dsm_source in DSM_SOURCES, f"dsm_source must be one of {DSM_SOURCES}, got {self.dsm_source!r}")
        need(not (self.dsm_source == "terrain" and self.dsm_holes),
             f"dsm_holes ({self.dsm_holes}) do not apply to dsm_source terrain (a void-filled DEM)")
        need(5.0 <= self.terrain_gsd_m <= 100.0, f"terrain_gsd_m must be in [5, 100], got {self.terrain_gsd_m!r}")
        need(0.0 <= self.ortho_shift_m <= 10.0, f"ortho_shift_m must be in [0, 10], got {self.ortho_shift_m!r}")
        need(self.ortho_lean_height_m == 0.0 or 150.0 <= self.ortho_lean_height_m <= 5000.0,
             f"ortho_lean_height_m must be 0 (true ortho) or in [150, 5000], got {self.ortho_lean_height_m!r}")
        need(50.0 <= self.ortho_photo_spacing_m <= 2000.0,
             f"ortho_photo_spacing_m must be in [50, 2000], got {self.ortho_photo_spacing_m!r}")
        need(self.ortho_holes >= 0, f"ortho_holes must be >= 0, got {self.ortho_holes!r}")
        need(0.0 <= self.motion_blur_px <= 30.0, f"motion_blur_px must be in [0, 30], got {self.motion_blur_px!r}")
        need(0.0 <= self.exposure_ev <= 3.0, f"exposure_ev must be in [0, 3], got {self.exposure_ev!r}")
        need(self.jpeg_quality == 0 or 5 <= self.jpeg_quality <= 100,
             f"jpeg_quality must be 0 (lossless) or in [5, 100], got {self.jpeg_quality!r}")
        for name, top in (("imu_tilt_error_deg", 10.0), ("imu_yaw_error_deg", 180.0)):
            rng = tuple(getattr(self, name))
            need(len(rng) == 2 and 0.0 <= rng[0] <= rng[1] <= top,
                 f"{name} must be a range LO HI with 0 <= LO <= HI <= {top:g}, got {rng!r}")
            object.__setattr__(self, name, tuple(float(v) for v in rng))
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

    @property
    def dsm_kind(self) -> str:
        """What the map's DSM models: the top surface, or the bare terrain."""
        return "terrain" if self.dsm_source == "terrain" else "surface"

    @property
    def attitude_errors(self) -> bool:
        return self.imu_tilt_error_deg[1] > 0 or self.imu_yaw_error_deg[1] > 0

    def to_dict(self) -> dict:
        """Every option, less the error options left at their defaults (so a scene
        without errors is written as before they existed)."""
        d = asdict(self)
        default = SynthOptions()
        for key in ERROR_OPTIONS:
            if d[key] == getattr(default, key):
                del d[key]
        for key in ("distortion", "imu_tilt_error_deg", "imu_yaw_error_deg"):
            if key in d:
                d[key] = list(d[key])
        return d


ERROR_OPTIONS = ("dsm_source", "terrain_gsd_m", "ortho_shift_m", "ortho_lean_height_m", "ortho_photo_spacing_m",
                 "ortho_seams", "ortho_holes", "time_gap", "motion_blur_px", "exposure_ev", "jpeg_quality",
                 "imu_tilt_error_deg", "imu_yaw_error_deg")


def with_errors(options: SynthOptions, preset: str) -> SynthOptions:
    """``options`` with the error preset's values (docs/synthetic-scenes.md)."""
    if preset not in ERROR_PRESETS:
        raise ValueError(f"error preset must be one of {sorted(ERROR_PRESETS)}, got {preset!r}")
    return replace(options, **ERROR_PRESETS[preset])


def _parse_size(text: str) -> tuple[int, int] | None:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        return None
    w, h = int(parts[0]), int(parts[1])
    return (w, h) if 16 <= w <= 4096 and 16 <= h <= 4096 else None
