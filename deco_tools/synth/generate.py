"""Scene generator entry point: city -> surfaces -> reference rasters -> trajectory
-> rendered frames -> IMU -> scene folder."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_tools.synth import ortho
from deco_tools.synth.city import CityLayout, draw_cars, generate_layout
from deco_tools.synth.imu import R_BODY_CAMERA, ImuNoise, simulate_imu, write_imu_csv
from deco_tools.synth.options import SynthOptions
from deco_tools.synth.raycast import FastHeightfieldTracer, HeightRaster
from deco_tools.synth.render import SceneRenderer, Shading
from deco_tools.synth.suburb import generate_suburb
from deco_tools.synth.surface import Sun, bake_lighting, rasterize
from deco_tools.synth.textures import facade_table, value_noise
from deco_tools.synth.trajectory import plan_trajectory

GENERATOR_NAME = "deco_tools.synth"
GENERATOR_VERSION = "1.2"
HAZE_RGB = np.array([0.73, 0.77, 0.83])
HAZE_DISTANCE_M = 2500.0

# Independent random streams per stage, so that changing one stage's draws does not
# shift the others.
_STREAMS = {"terrain": 1, "layout": 2, "cars": 3, "surface": 4, "facades": 5, "trajectory": 6, "imu": 7,
            "ref_cars": 8, "ref_look": 9, "dsm_holes": 10}


@dataclass(frozen=True)
class SceneModel:
    """The generated world, before any file is written."""

    options: SynthOptions
    layout: CityLayout
    tracer: FastHeightfieldTracer
    renderer: SceneRenderer
    intrinsics: Intrinsics
    geo: ortho.GeoFrame
    sun: Sun


@dataclass(frozen=True)
class SceneSummary:
    path: Path
    n_frames: int
    frame_render_s: tuple[float, ...]   # per-frame render time
    world_s: float                      # city, surfaces and lighting
    reference_s: float                  # ortho and DSM rasters
    total_s: float


def rng_for(seed: int, stream: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), _STREAMS[stream]])


def build_scene(options: SynthOptions) -> SceneModel:
    """Procedural city, lit surfaces and renderer for ``options``."""
    o = options
    n = int(round(o.tile_m / o.cell_m))
    half = 0.5 * n * o.cell_m
    west, north = -half, half
    rt = rng_for(o.seed, "terrain")
    # gentle relief (a few metres over the tile) plus a slight tilt
    terrain = (4.0 * value_noise(rt, (n, n), 250.0 / o.cell_m) + 1.5 * value_noise(rt, (n, n), 80.0 / o.cell_m))
    yy, xx = np.mgrid[0:n, 0:n] * o.cell_m
    terrain = (terrain + rt.uniform(-0.01, 0.01) * (xx - half) + rt.uniform(-0.01, 0.01) * (yy - half)).astype(np.float32)
    if o.layout == "suburban":
        layout = generate_suburb(rng_for(o.seed, "layout"), o.cell_m, terrain)
    else:
        layout = generate_layout(rng_for(o.seed, "layout"), o.cell_m, terrain)
    cars = draw_cars(rng_for(o.seed, "cars"), layout.car_slots, o.car_occupancy)
    surface = rasterize(layout, cars, rng_for(o.seed, "surface"), o.tex_factor)
    sun = Sun(o.sun_azimuth_deg, o.sun_elevation_deg)
    lit, shadow = bake_lighting(surface, o.cell_m, sun)
    facades = facade_table(rng_for(o.seed, "facades"), layout.buildings, o.cell_m, west, north)
    tracer = FastHeightfieldTracer(HeightRaster(surface.heights, west, north, o.cell_m))
    shading = Shading(sun.direction, sun.intensity, sun.ambient, HAZE_RGB, HAZE_DISTANCE_M, o.max_range_m)
    renderer = SceneRenderer(tracer, surface.building_id, facades, lit, o.cell_m / o.tex_factor, shadow, shading,
                             o.supersample)
    w, h = o.image_size
    K = Intrinsics(o.fx_factor * w, o.fx_factor * w, (w - 1) / 2.0, (h - 1) / 2.0, w, h, o.distortion)
    geo = ortho.GeoFrame(o.crs, o.origin_easting, o.origin_northing, o.origin_height, west, north, n * o.cell_m)
    return SceneModel(o, layout, tracer, renderer, K, geo, sun)


def write_reference(scene: SceneModel, out_dir: Path) -> None:
    """reference/ortho.tif and reference/dsm.tif (cross-domain: another epoch, season
    and source: cars parked elsewhere, leaf-off vegetation, other sun, colours, blur)."""
    o = scene.options
    heights = scene.tracer.raster.heights
    lit = scene.renderer.lit_texture
    if o.cross_domain:
        look = rng_for(o.seed, "ref_look")
        ref_cars = draw_cars(rng_for(o.seed, "ref_cars"), scene.layout.car_slots, o.car_occupancy)
        # another season too: bare trees and winter lawns in the reference
        ref_surface = rasterize(scene.layout, ref_cars, rng_for(o.seed, "surface"), o.tex_factor, leaf_off=True)
        ref_sun = Sun((o.sun_azimuth_deg + look.uniform(40.0, 120.0)) % 360.0, float(look.uniform(28.0, 62.0)))
        lit, _ = bake_lighting(ref_surface, o.cell_m, ref_sun)
        heights = ref_surface.heights
    rgb = ortho.resample_texture(lit, o.cell_m / o.tex_factor, o.ortho_gsd_m, scene.geo.size_m)
    rgb = ortho.cross_domain(rgb, look) if o.cross_domain else ortho.to_uint8(rgb)
    ref = Path(out_dir) / "reference"
    ref.mkdir(parents=True, exist_ok=True)
    ortho.write_ortho(ref / "ortho.tif", rgb, scene.geo, o.ortho_gsd_m)
    dsm = ortho.dsm_from_heights(heights, o.cell_m, o.dsm_gsd_m, scene.geo.size_m, o.dsm_holes,
                                 rng_for(o.seed, "dsm_holes"))
    ortho.write_dsm(ref / "dsm.tif", dsm, scene.geo, o.dsm_gsd_m)


def generate_scene(options: SynthOptions, out_dir: Path | str, progress: bool = False) -> SceneSummary:
    """Generate a complete scene folder; same options and seed give identical files."""
    from deco_tools.synth.writer import SceneWriter

    t_start = time.perf_counter()
    o = options
    out_dir = Path(out_dir)
    scene = build_scene(o)
    t_world = time.perf_counter()
    write_reference(scene, out_dir)
    t_ref = time.perf_counter()
    terrain = scene.layout.terrain
    raster = scene.tracer.raster

    def terrain_at(x: float, y: float) -> float:
        r, c = raster.cell_of(x, y)
        return float(terrain[int(np.clip(r, 0, terrain.shape[0] - 1)), int(np.clip(c, 0, terrain.shape[1] - 1))])

    plan = plan_trajectory(o.trajectory, rng_for(o.seed, "trajectory"), o.frames, o.frame_rate_hz, scene.tracer,
                           terrain_at, scene.intrinsics, o.pitch_range, (o.altitude_min_m, o.altitude_max_m),
                           o.roll_max_deg, o.max_range_m, o.speed_mps)
    times = np.arange(o.frames) / o.frame_rate_hz
    positions, attitudes = plan.sample(times)
    writer = SceneWriter(out_dir, scene.geo)
    render_s = []
    for i in tqdm(range(o.frames), desc="render", unit="frame", disable=not progress):
        att = Attitude(*attitudes[i])
        t0 = time.perf_counter()
        frame = scene.renderer.render(camera_to_world(att), positions[i], scene.intrinsics)
        render_s.append(time.perf_counter() - t0)
        writer.add_frame(i, int(round(times[i] * 1e9)), scene.intrinsics, att, positions[i], frame.rgb,
                         frame.geometry.depth, frame.geometry.surface_class,
                         positions[i][2] - terrain_at(positions[i][0], positions[i][1]))
    imu = simulate_imu(plan, o.imu_rate_hz, times[-1], ImuNoise(o.gyro_noise_rad_s, o.accel_noise_m_s2,
                                                                 o.orientation_noise_deg), rng_for(o.seed, "imu"))
    write_imu_csv(out_dir / "imu.csv", imu)
    writer.finish({
        "frame_rate_hz": o.frame_rate_hz,
        "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION, "seed": o.seed, "preset": o.preset,
                      "options": o.to_dict()},
        "imu": {"rate_hz": o.imu_rate_hz, "file": "imu.csv", "camera_mount_R_bc": R_BODY_CAMERA.tolist()},
        "reference": {"ortho": "reference/ortho.tif", "dsm": "reference/dsm.tif", "ortho_gsd_m": o.ortho_gsd_m,
                      "dsm_gsd_m": o.dsm_gsd_m, "cross_domain": o.cross_domain},
        "notes": ("Synthetic DECO scene. Depth is z-depth along the optical axis in metres, float32, NaN where "
                  "nothing is hit (sky or beyond max_range_m); it is aligned with the (distorted) image. "
                  "Surface classes: 0 sky, 1 horizontal-ish top surface, 2 vertical wall. "
                  f"Trajectory: {o.trajectory}."),
    })
    t_end = time.perf_counter()
    return SceneSummary(out_dir, o.frames, tuple(render_s), t_world - t_start, t_ref - t_world, t_end - t_start)
