"""Scene generator entry point: city -> surfaces -> reference rasters -> trajectory
-> rendered frames -> IMU -> scene folder."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import rasterio
from rasterio.io import DatasetWriter
from tqdm import tqdm

from deco_core.attitude import Attitude, attitude_from_camera_to_world, camera_to_world
from deco_core.camera import Intrinsics
from deco_tools.synth import ortho
from deco_tools.synth.camera_errors import CameraErrors, apply_camera_errors
from deco_tools.synth.city import CityLayout, draw_cars, generate_layout
from deco_tools.synth.composite import CompositeFrame, TileWorld, composite_frames
from deco_tools.synth.conventional import conventional_ortho, plan_mosaic, seam_gains
from deco_tools.synth.epoch import earlier_world, paint_sites, winter_sun
from deco_tools.synth.imu import R_BODY_CAMERA, AttitudeError, ImuNoise, simulate_imu, write_imu_csv
from deco_tools.synth.mapsurface import MapSurfaceBuilder, TileGrid
from deco_tools.synth.options import SynthOptions
from deco_tools.synth.raycast import FastHeightfieldTracer, HeightRaster
from deco_tools.synth.render import SceneRenderer, Shading
from deco_tools.synth.suburb import generate_suburb
from deco_tools.synth.surface import Sun, bake_lighting, rasterize
from deco_tools.synth.textures import facade_table, value_noise
from deco_tools.synth.trajectory import TrajectoryPlan, check_transect_length, plan_trajectory

GENERATOR_NAME = "deco_tools.synth"
GENERATOR_VERSION = "1.2"
HAZE_RGB = np.array([0.73, 0.77, 0.83])
HAZE_DISTANCE_M = 2500.0

# Independent random streams per stage, so that changing one stage's draws does not
# shift the others.
_STREAMS = {"terrain": 1, "layout": 2, "cars": 3, "surface": 4, "facades": 5, "trajectory": 6, "imu": 7,
            "ref_cars": 8, "ref_look": 9, "dsm_holes": 10, "ortho_shift": 11, "mosaic": 12, "seams": 13,
            "ortho_holes": 14, "time_gap": 15, "dsm_errors": 16, "frame_errors": 17, "attitude": 18}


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


def write_reference(scene: SceneModel, out_dir: Path, into: _MapTile | None = None) -> dict:
    """reference/ortho.tif and reference/dsm.tif (cross-domain: another epoch, season
    and source: cars parked elsewhere, leaf-off vegetation, other sun, colours, blur;
    time gap: an earlier year; and the real world's map errors of the options), or
    ``into`` a tile's windows of a map of tiles. Returns what the map is, for
    scene.yaml's ``reference``."""
    o = scene.options
    geo = scene.geo
    tex_gsd = o.cell_m / o.tex_factor
    layout, heights, renderer = scene.layout, scene.tracer.raster.heights, scene.renderer
    lit = renderer.lit_texture
    errors: dict = {}
    look = rng_for(o.seed, "ref_look") if o.cross_domain else None
    if o.cross_domain or o.time_gap:
        sites: tuple = ()
        drawn, razed = layout, frozenset()
        if o.time_gap:
            gap = rng_for(o.seed, "time_gap")
            earlier = earlier_world(layout, gap)
            layout, sites = earlier.layout, earlier.sites
            drawn, razed = earlier.drawn, earlier.built_since
            errors["time_gap"] = {"buildings_built_since": len(sites), "trees_planted_since": earlier.trees_missing}
        ref_cars = draw_cars(rng_for(o.seed, "ref_cars"), layout.car_slots, o.car_occupancy)
        # another season too: bare trees and winter lawns in the reference
        ref_surface = rasterize(drawn, ref_cars, rng_for(o.seed, "surface"), o.tex_factor, leaf_off=True,
                                razed=razed)
        if sites:
            paint_sites(ref_surface.albedo, sites, o.tex_factor, gap)
        if o.cross_domain:
            ref_sun = Sun((o.sun_azimuth_deg + look.uniform(40.0, 120.0)) % 360.0, float(look.uniform(28.0, 62.0)))
        else:
            ref_sun = winter_sun(scene.sun, gap)
        lit, shadow = bake_lighting(ref_surface, o.cell_m, ref_sun)
        heights = ref_surface.heights
        if o.ortho_lean_height_m > 0:
            shading = Shading(ref_sun.direction, ref_sun.intensity, ref_sun.ambient, HAZE_RGB, HAZE_DISTANCE_M,
                              o.max_range_m)
            tracer = FastHeightfieldTracer(HeightRaster(heights, geo.west, geo.north, o.cell_m))
            renderer = SceneRenderer(tracer, ref_surface.building_id, renderer.facades, lit, tex_gsd, shadow, shading,
                                     o.supersample)
    rgb = _ortho_rgb(scene, layout, lit, renderer, errors)
    if o.ortho_shift_m > 0:
        a = rng_for(o.seed, "ortho_shift").uniform(0.0, 2.0 * np.pi)
        shift = (o.ortho_shift_m * float(np.cos(a)), o.ortho_shift_m * float(np.sin(a)))
        rgb = ortho.shift_ortho(rgb.astype(np.float32), shift, o.ortho_gsd_m)
        errors["ortho_shift_en_m"] = [round(v, 6) for v in shift]
    rgb = ortho.cross_domain(rgb, look) if o.cross_domain else ortho.to_uint8(rgb)
    nodata = None
    if o.ortho_holes:
        rgb = ortho.ortho_with_holes(rgb, o.ortho_holes, o.ortho_gsd_m, rng_for(o.seed, "ortho_holes"))
        nodata = ortho.ORTHO_NODATA
    dsm_gsd = o.dsm_gsd_m
    if o.dsm_source == "terrain":
        dsm_gsd = o.terrain_gsd_m
        dsm = ortho.terrain_dem(layout.terrain, o.cell_m, dsm_gsd, geo.size_m)
    elif o.dsm_source == "photogrammetric":
        dsm = ortho.photogrammetric_dsm(heights, o.cell_m, dsm_gsd, geo.size_m, layout.trees, o.dsm_holes,
                                        rng_for(o.seed, "dsm_errors"))
    else:
        dsm = ortho.dsm_from_heights(heights, o.cell_m, dsm_gsd, geo.size_m, o.dsm_holes,
                                     rng_for(o.seed, "dsm_holes"))
    if into is None:
        ref = Path(out_dir) / "reference"
        ref.mkdir(parents=True, exist_ok=True)
        ortho.write_ortho(ref / "ortho.tif", rgb, geo, o.ortho_gsd_m, nodata, o.ortho_lean_height_m > 0)
        ortho.write_dsm(ref / "dsm.tif", dsm, geo, dsm_gsd, o.dsm_kind)
    else:
        into.write(rgb, dsm)
    meta = {"ortho": "reference/ortho.tif", "dsm": "reference/dsm.tif", "ortho_gsd_m": o.ortho_gsd_m,
            "dsm_gsd_m": dsm_gsd, "cross_domain": o.cross_domain, "dsm_kind": o.dsm_kind, "dsm_source": o.dsm_source}
    if nodata is not None:
        meta["ortho_nodata"] = nodata
    if errors:
        meta["errors"] = errors
    return meta


@dataclass(frozen=True)
class _MapTile:
    """Where one tile's rasters go in the reference rasters of a map of tiles."""

    ortho: DatasetWriter
    dsm: DatasetWriter
    row: int
    col: int
    tiles: int
    geo: ortho.GeoFrame
    """The map's frame (the DSM's heights are written against its origin height)."""

    def write(self, rgb: np.ndarray, dsm: np.ndarray) -> None:
        px, cells = self.ortho.height // self.tiles, self.dsm.height // self.tiles
        if rgb.shape[:2] != (px, px) or min(dsm.shape) < cells:
            raise ValueError(f"a map tile's rasters are {rgb.shape[:2]} and {dsm.shape}, not its share of the "
                             f"map ({px} and {cells} px)")
        ortho.write_ortho_window(self.ortho, rgb, self.row * px, self.col * px)
        ortho.write_dsm_window(self.dsm, dsm[:cells, :cells], self.geo, self.row * cells, self.col * cells)


def map_tile_options(options: SynthOptions, map_tiles: int, row: int, col: int) -> SynthOptions:
    """The options of tile (row, col) of a map of ``map_tiles`` x ``map_tiles`` tiles:
    its own world (seed) centred where it lies; the centre tile's are ``options``."""
    c = map_tiles // 2
    if (row, col) == (c, c):
        return options
    seed = int(np.random.default_rng([int(options.seed), 1000, row, col]).integers(2**31))
    return replace(options, seed=seed, origin_easting=options.origin_easting + (col - c) * options.tile_m,
                   origin_northing=options.origin_northing - (row - c) * options.tile_m)


def map_tile_cells(options: SynthOptions, map_tiles: int) -> tuple[int, int, float]:
    """A tile's orthophoto pixels and DSM cells per side, and the DSM's cell; a
    ValueError when the map cannot be cut into whole tiles."""
    if map_tiles < 1 or map_tiles % 2 == 0:
        raise ValueError(f"map_tiles must be an odd number >= 1, got {map_tiles!r}")
    o = options
    dsm_gsd = o.terrain_gsd_m if o.dsm_source == "terrain" else o.dsm_gsd_m
    px, cells = o.tile_m / o.ortho_gsd_m, o.tile_m / dsm_gsd
    if abs(px - round(px)) > 1e-6 or abs(cells - round(cells)) > 1e-6:
        raise ValueError(f"a map of tiles needs tile_m ({o.tile_m:g}) to be a whole number of orthophoto "
                         f"({o.ortho_gsd_m:g} m) and DSM ({dsm_gsd:g} m) cells")
    return round(px), round(cells), dsm_gsd


def check_map_options(options: SynthOptions, map_tiles: int) -> None:
    """A ValueError, before anything is built, for a map of tiles that cannot be cut or a
    transect longer than the map."""
    map_tile_cells(options, map_tiles)
    if options.trajectory == "transect":
        check_transect_length(options.frames, options.frame_rate_hz, options.speed_mps, map_tiles * options.tile_m)


def write_map_tiles(options: SynthOptions, out_dir: Path, map_tiles: int, progress: bool = False,
                    on_tile: Callable[[int, int, SceneModel], None] | None = None) -> tuple[SceneModel, dict]:
    """reference/ortho.tif and dsm.tif of a map of ``map_tiles`` x ``map_tiles`` tiles
    (odd), each tile's world built, written into its window, shown to ``on_tile`` and
    dropped before the next (the memory of one tile, whatever the map's size); the
    centre tile is built last and returned with the map's reference metadata."""
    o = options
    px, cells, dsm_gsd = map_tile_cells(o, map_tiles)
    half = 0.5 * map_tiles * o.tile_m
    geo = ortho.GeoFrame(o.crs, o.origin_easting, o.origin_northing, o.origin_height, -half, half, 2 * half)
    ref = Path(out_dir) / "reference"
    ref.mkdir(parents=True, exist_ok=True)
    nodata = ortho.ORTHO_NODATA if o.ortho_holes else None
    side, dsm_side = map_tiles * px, map_tiles * cells
    c = map_tiles // 2
    others = [(r, k) for r in range(map_tiles) for k in range(map_tiles) if (r, k) != (c, c)]
    with rasterio.open(ref / "ortho.tif", "w", **ortho.ortho_profile(side, side, geo, o.ortho_gsd_m, nodata)) as odst, \
            rasterio.open(ref / "dsm.tif", "w", **ortho.dsm_profile(dsm_side, dsm_side, geo, dsm_gsd)) as ddst:
        for row, col in tqdm(others, desc="map tiles", unit="tile", disable=not progress):
            tile = build_scene(map_tile_options(o, map_tiles, row, col))
            write_reference(tile, out_dir, _MapTile(odst, ddst, row, col, map_tiles, geo))
            if on_tile is not None:
                on_tile(row, col, tile)
            del tile  # the tile's world is gone before the next is built
        scene = build_scene(o)
        meta = write_reference(scene, out_dir, _MapTile(odst, ddst, c, c, map_tiles, geo))
        if on_tile is not None:
            on_tile(c, c, scene)
        ortho.finish_ortho(odst, o.ortho_lean_height_m > 0)
        ortho.finish_dsm(ddst, o.dsm_kind)
    return scene, {**meta, "map_tiles": map_tiles}


def _ortho_rgb(scene: SceneModel, layout: CityLayout, lit: np.ndarray, renderer: SceneRenderer,
               errors: dict) -> np.ndarray:
    """The ortho's float RGB: the true ortho (the sunlit top texture), or the
    conventional one, and the mosaic's exposure seams."""
    o = scene.options
    geo = scene.geo
    if not (o.ortho_lean_height_m > 0 or o.ortho_seams):
        return ortho.resample_texture(lit, o.cell_m / o.tex_factor, o.ortho_gsd_m, geo.size_m)
    mosaic = plan_mosaic(geo.west, geo.north, geo.size_m, o.ortho_gsd_m, o.ortho_photo_spacing_m,
                         rng_for(o.seed, "mosaic"))
    if o.ortho_lean_height_m > 0:
        n = mosaic.labels.shape[0]
        idx = np.clip(np.floor((np.arange(n) + 0.5) * o.ortho_gsd_m / o.cell_m).astype(int), 0,
                      layout.terrain.shape[0] - 1)
        ground = layout.terrain[np.ix_(idx, idx)].astype(np.float64)
        rgb = conventional_ortho(renderer, ground, geo.west, geo.north, o.ortho_gsd_m, mosaic, o.ortho_lean_height_m)
        errors["ortho_photos"] = len(mosaic.centres)
    else:
        rgb = ortho.resample_texture(lit, o.cell_m / o.tex_factor, o.ortho_gsd_m, geo.size_m)
    if o.ortho_seams:
        rgb = rgb * seam_gains(len(mosaic.centres), rng_for(o.seed, "seams"))[mosaic.labels]
    return rgb


@dataclass(frozen=True)
class _Flight:
    """A planned flight, its map written, and its frames to come (rendered as they are
    iterated, or composited over the map's tiles)."""

    reference: dict
    geo: ortho.GeoFrame
    intrinsics: Intrinsics
    plan: TrajectoryPlan
    positions: np.ndarray
    attitudes: np.ndarray
    frames: Iterator[CompositeFrame]
    world_s: float
    reference_s: float


def _flight_over_centre(o: SynthOptions, out_dir: Path, map_tiles: int, times: np.ndarray,
                        progress: bool) -> _Flight:
    """The frames over one world: the scene's, or a map of tiles' centre tile."""
    t_start = time.perf_counter()
    if map_tiles == 1:
        scene = build_scene(o)
        t_world = time.perf_counter()
        reference = write_reference(scene, out_dir)
    else:
        scene, reference = write_map_tiles(o, out_dir, map_tiles, progress)
        t_world = t_start  # the tiles' worlds and rasters are built together: all reference time
    t_ref = time.perf_counter()
    terrain_at = TileWorld(scene.renderer, scene.layout.terrain).terrain_at
    plan = plan_trajectory(o.trajectory, rng_for(o.seed, "trajectory"), o.frames, o.frame_rate_hz, scene.tracer,
                           terrain_at, scene.intrinsics, o.pitch_range, (o.altitude_min_m, o.altitude_max_m),
                           o.roll_max_deg, o.max_range_m, o.speed_mps)
    positions, attitudes = plan.sample(times)

    def frames() -> Iterator[CompositeFrame]:
        for i in tqdm(range(o.frames), desc="render", unit="frame", disable=not progress):
            t0 = time.perf_counter()
            frame = scene.renderer.render(camera_to_world(Attitude(*attitudes[i])), positions[i], scene.intrinsics)
            dt = time.perf_counter() - t0
            yield CompositeFrame(frame.rgb, frame.geometry.depth, frame.geometry.surface_class,
                                 positions[i][2] - terrain_at(positions[i][0], positions[i][1]), dt)

    return _Flight(reference, scene.geo, scene.intrinsics, plan, positions, attitudes, frames(),
                   t_world - t_start, t_ref - t_world)


def _flight_across(o: SynthOptions, out_dir: Path, map_tiles: int, times: np.ndarray, progress: bool) -> _Flight:
    """A transect across the map of tiles: planned on the map's coarse surface, each
    frame composited over the tiles it sees, one tile's world in memory at a time."""
    t_start = time.perf_counter()
    check_map_options(o, map_tiles)
    grid = TileGrid(map_tiles, o.tile_m)
    surface = MapSurfaceBuilder(grid, int(round(o.tile_m / o.cell_m)), o.cell_m)

    def add(row: int, col: int, scene: SceneModel) -> None:
        surface.add(row, col, scene.tracer.raster.heights, scene.layout.terrain)

    if map_tiles == 1:
        scene = build_scene(o)
        reference = write_reference(scene, out_dir)
        add(0, 0, scene)
    else:
        scene, reference = write_map_tiles(o, out_dir, map_tiles, progress, on_tile=add)
    t_ref = time.perf_counter()
    whole = surface.finish()
    del surface
    plan = plan_trajectory(o.trajectory, rng_for(o.seed, "trajectory"), o.frames, o.frame_rate_hz, whole.tracer,
                           whole.terrain_at, scene.intrinsics, o.pitch_range, (o.altitude_min_m, o.altitude_max_m),
                           o.roll_max_deg, o.max_range_m, o.speed_mps)
    positions, attitudes = plan.sample(times)
    c = map_tiles // 2
    # the generator holds the centre tile's world alone, and drops it before the next
    frames = composite_frames(grid, positions, [camera_to_world(Attitude(*a)) for a in attitudes], scene.intrinsics,
                              o.max_range_m, whole.floor_m, lambda row, col: _tile_world(o, map_tiles, row, col),
                              first=((c, c), TileWorld(scene.renderer, scene.layout.terrain)), scratch_in=out_dir,
                              progress=lambda tiles: tqdm(tiles, desc="render tiles", unit="tile",
                                                          disable=not progress))
    flight = _Flight(reference, scene.geo, scene.intrinsics, plan, positions, attitudes, frames, 0.0,
                     t_ref - t_start)
    del scene
    return flight


def _tile_world(o: SynthOptions, map_tiles: int, row: int, col: int) -> TileWorld:
    scene = build_scene(map_tile_options(o, map_tiles, row, col))
    return TileWorld(scene.renderer, scene.layout.terrain)


def generate_scene(options: SynthOptions, out_dir: Path | str, progress: bool = False,
                   map_tiles: int = 1) -> SceneSummary:
    """Generate a complete scene folder; same options and seed give identical files.
    ``map_tiles`` > 1: the reference map is ``map_tiles`` x ``map_tiles`` tiles of
    ``tile_m`` (write_map_tiles); the frames fly over its centre tile, or, with the
    ``transect`` trajectory, across the tiles (composited over their worlds)."""
    from deco_tools.synth.writer import SceneWriter

    t_start = time.perf_counter()
    o = options
    out_dir = Path(out_dir)
    times = np.arange(o.frames) / o.frame_rate_hz
    fly = _flight_across if o.trajectory == "transect" else _flight_over_centre
    flight = fly(o, out_dir, map_tiles, times, progress)
    writer = SceneWriter(out_dir, flight.geo)
    camera_errors = CameraErrors(o.exposure_ev, o.motion_blur_px, o.jpeg_quality)
    attitude_error = (AttitudeError.draw(o.imu_tilt_error_deg, o.imu_yaw_error_deg, rng_for(o.seed, "attitude"))
                      if o.attitude_errors else AttitudeError())
    render_s = []
    for i, frame in enumerate(flight.frames):
        att = Attitude(*flight.attitudes[i])
        render_s.append(frame.render_s)
        rgb = frame.rgb
        if camera_errors.any:
            rgb = apply_camera_errors(rgb, camera_errors, np.random.default_rng([o.seed, _STREAMS["frame_errors"], i]))
        prior = (attitude_from_camera_to_world(attitude_error.matrix(times[i]) @ camera_to_world(att))
                 if o.attitude_errors else None)
        writer.add_frame(i, int(round(times[i] * 1e9)), flight.intrinsics, att, flight.positions[i], rgb,
                         frame.depth, frame.surface_class, frame.height_above_ground_m, prior)
    imu = simulate_imu(flight.plan, o.imu_rate_hz, times[-1], ImuNoise(o.gyro_noise_rad_s, o.accel_noise_m_s2,
                                                                        o.orientation_noise_deg),
                       rng_for(o.seed, "imu"), attitude_error)
    imu_meta = {"rate_hz": o.imu_rate_hz, "file": "imu.csv", "camera_mount_R_bc": R_BODY_CAMERA.tolist()}
    if o.attitude_errors:
        imu_meta["attitude_error"] = {k: round(v, 6) for k, v in (
            ("tilt_east_deg", attitude_error.tilt_east_deg), ("tilt_north_deg", attitude_error.tilt_north_deg),
            ("yaw_deg", attitude_error.yaw_deg), ("period_s", attitude_error.period_s))}
    write_imu_csv(out_dir / "imu.csv", imu)
    writer.finish({
        "frame_rate_hz": o.frame_rate_hz,
        "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION, "seed": o.seed, "preset": o.preset,
                      "options": o.to_dict()},
        "imu": imu_meta,
        "reference": flight.reference,
        **({"camera_errors": {"exposure_ev": o.exposure_ev, "motion_blur_px": o.motion_blur_px,
                              "jpeg_quality": o.jpeg_quality}} if camera_errors.any else {}),
        "notes": ("Synthetic DECO scene. Depth is z-depth along the optical axis in metres, float32, NaN where "
                  "nothing is hit (sky or beyond max_range_m); it is aligned with the (distorted) image. "
                  "Surface classes: 0 sky, 1 horizontal-ish top surface, 2 vertical wall. "
                  f"Trajectory: {o.trajectory}."),
    })
    return SceneSummary(out_dir, o.frames, tuple(render_s), flight.world_s, flight.reference_s,
                        time.perf_counter() - t_start)
