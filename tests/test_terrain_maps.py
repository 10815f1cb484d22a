"""Terrain-only maps (issue 31 items 3-4, deco_core.terrain): what the DSM is, the
configuration a terrain map runs, and the ground prior that ranks ground keypoints
over the roofs the DEM does not know."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from deco_core.config import LocalizerConfig, TerrainConfig, from_dict, inert_options
from deco_core.covis import CovisMap, select_deco
from deco_core.models.dsm_render import DsmRenderDepth
from deco_core.terrain import DsmKind, configure_for_map, dsm_kind, ground_prior, ground_weighted, runs_ground_prior
from deco_tools.synth.options import SynthOptions
from scenes import generated

TINY_TERRAIN = SynthOptions(tile_m=200.0, cell_m=0.5, dsm_gsd_m=0.5, tex_factor=1, ortho_gsd_m=0.25, frames=2,
                            camera="160x120", altitude_min_m=50.0, altitude_max_m=120.0, max_range_m=250.0, seed=3,
                            dsm_source="terrain")


def _dsm(path: Path, cell_m: float, tags: dict | None = None) -> Path:
    with rasterio.open(path, "w", driver="GTiff", width=8, height=8, count=1, dtype="float32", crs="EPSG:32632",
                       transform=from_origin(690000.0, 5335000.0, cell_m, cell_m)) as ds:
        ds.write(np.full((1, 8, 8), 560.0, np.float32))
        if tags:
            ds.update_tags(**tags)
    return path


def test_dsm_kind_says_the_config_then_the_tag_then_the_cell_size(tmp_path):
    auto = TerrainConfig()
    tagged_fine = _dsm(tmp_path / "tagged.tif", 0.5, {"DSM_KIND": "terrain"})
    tagged_coarse = _dsm(tmp_path / "surface30.tif", 30.0, {"DSM_KIND": "surface"})
    coarse = _dsm(tmp_path / "coarse.tif", 30.0)
    fine = _dsm(tmp_path / "fine.tif", 0.5)
    assert dsm_kind(tagged_fine, 0.5, auto) == DsmKind("terrain", "tag")
    assert dsm_kind(tagged_coarse, 30.0, auto) == DsmKind("surface", "tag")
    assert dsm_kind(coarse, 30.0, auto) == DsmKind("terrain", "cell size")
    assert dsm_kind(fine, 0.5, auto) == DsmKind("surface", "cell size")
    assert dsm_kind(coarse, 30.0, replace(auto, min_cell_m=50.0)).kind == "surface"
    assert dsm_kind(tagged_fine, 0.5, replace(auto, dsm_kind="surface")) == DsmKind("surface", "config")
    with pytest.raises(ValueError, match="dsm_kind"):
        from_dict({"terrain": {"dsm_kind": "dem"}})


def test_a_terrain_map_runs_the_ground_prior_with_decomde_and_a_surface_map_the_default():
    default = LocalizerConfig()
    terrain = configure_for_map(default, DsmKind("terrain", "tag"))
    assert terrain.terrain.dsm_kind == "terrain" and terrain.depth.source == "onnx"
    assert terrain.depth.model_path == default.depth.model_path           # the shipped DECO-MDE
    assert runs_ground_prior(terrain)
    assert replace(terrain, terrain=default.terrain, depth=default.depth) == default
    surface = configure_for_map(default, DsmKind("surface", "cell size"))
    assert surface == replace(default, terrain=replace(default.terrain, dsm_kind="surface"))
    assert not runs_ground_prior(surface)
    # what the user chose stays: no ground prior, the oracle of a benchmark, the baseline
    off = from_dict({"terrain": {"ground_prior": False}})
    assert configure_for_map(off, DsmKind("terrain", "tag")).depth.source == "dsm_render"
    assert not runs_ground_prior(configure_for_map(off, DsmKind("terrain", "tag")))
    oracle = configure_for_map(from_dict({"depth": {"source": "oracle"}}), DsmKind("terrain", "tag"))
    assert oracle.depth.source == "oracle" and runs_ground_prior(oracle)
    assert not runs_ground_prior(configure_for_map(default.with_mode("baseline"), DsmKind("terrain", "tag")))
    # the ground prior's settings are live under auto, inert once the map says surface
    assert not any(k.startswith("terrain.") for k in inert_options(default))
    assert "terrain.margin" in inert_options(surface) and "terrain.dsm_kind" not in inert_options(surface)


def _street(h: int = 60, w: int = 80) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A terrain depth growing towards the top of the image, a roof block whose depth is
    15 % shorter, and the roof's mask."""
    rows = np.arange(h, dtype=np.float32)[:, None]
    terrain = np.repeat(300.0 - 2.0 * rows, w, axis=1)
    roof = np.zeros((h, w), bool)
    roof[20:40, 30:60] = True
    return terrain, np.where(roof, 0.85 * terrain, terrain), roof


def test_the_ground_prior_ignores_the_learned_scale_and_depth_ramp():
    terrain, truth, roof = _street()
    rows = np.arange(truth.shape[0], dtype=np.float32)[:, None]
    learned = 0.37 * truth * (1.0 + 0.4 * rows / truth.shape[0])        # unknown scale, a 40 % ramp
    prior = ground_prior(learned, terrain, TerrainConfig(min_band_pixels=50))
    assert prior.applied and prior.comparable_fraction == 1.0
    assert np.all(prior.ground[~roof] > 0.99) and np.all(prior.ground[roof] < 0.01)
    assert prior.ground_fraction == pytest.approx(1.0 - roof.mean())


def test_the_ground_prior_is_not_applied_without_enough_comparable_depth():
    terrain, truth, _ = _street()
    learned = truth.copy()
    learned[:50] = np.nan                                                 # sky, or a network that saw nothing
    prior = ground_prior(learned, terrain, TerrainConfig(min_band_pixels=50))
    assert not prior.applied and np.all(prior.ground == 1.0)
    refined = np.full((120, 160), 0.8, np.float32)
    assert ground_weighted(refined, prior) is refined


@pytest.fixture(scope="module")
def tiny_terrain(tmp_path_factory):
    return generated(TINY_TERRAIN, tmp_path_factory.mktemp("terrain"))


def test_on_a_tiny_terrain_scene_the_ground_prior_keeps_ground_keypoints_over_roofs(tiny_terrain):
    scene, refmap = tiny_terrain
    assert dsm_kind(scene.dsm_path, refmap.dsm.gsd, TerrainConfig()) == DsmKind("terrain", "tag")
    renderer = DsmRenderDepth(refmap)
    params = TerrainConfig(min_band_pixels=50)
    fractions = []
    for record in scene.frames:
        truth = np.load(record.depth_path)
        ground = renderer.render(record.R_wc, record.position_enu, record.intrinsics)
        roof = np.isfinite(truth) & np.isfinite(ground) & (truth < 0.93 * ground)
        flat = np.isfinite(truth) & np.isfinite(ground) & (truth > 0.99 * ground)
        if flat.mean() < 0.2:
            continue                                                      # a frame of roofs: the premise fails
        prior = ground_prior(0.5 * truth, ground, params)                 # a learned depth of another scale
        assert prior.applied
        # every pixel a candidate of equal score, the render flat everywhere (a DEM)
        ys, xs = np.nonzero(roof | flat)
        keypoints = np.column_stack([xs, ys]).astype(np.float32)
        h, w = truth.shape
        rendered = CovisMap(np.ones((h, w), bool), np.ones((h, w), np.float32), np.ones((h, w), np.float32))
        weighted = replace(rendered, refined=ground_weighted(rendered.refined, prior))
        k = int(flat.sum() // 2)
        kept = select_deco(keypoints, np.ones(len(keypoints)), weighted,
                           replace(LocalizerConfig().covis, top_k=k)).indices
        fractions.append((roof[ys, xs].mean(), roof[ys[kept], xs[kept]].mean()))
    assert fractions
    for among_candidates, among_kept in fractions:
        assert among_kept < 0.1 < 0.4 < among_candidates


@pytest.mark.slow
def test_build_localizer_configures_the_localizer_for_a_terrain_map(tiny_terrain):
    from deco_core.assembly import build_localizer

    _, refmap = tiny_terrain
    localizer = build_localizer(LocalizerConfig(), refmap)
    assert localizer.config.terrain.dsm_kind == "terrain" and runs_ground_prior(localizer.config)
    assert localizer.config.depth.source == "onnx"


def test_the_bench_table_says_how_often_the_ground_prior_ran_and_was_applied():
    from deco_tools.bench import format_table

    row = {"scene": "terrain", "mode": "deco", "depth": "refine", "frames": 4, "localized": 3, "t1": 25.0,
           "t3": 50.0, "inlier_ratio": 30.0, "mean_inliers": 40.0, "median_error_m": 2.0, "within_1sigma": 50.0,
           "within_2sigma": 75.0, "stage_ms": {"total": 900.0}, "depth_check": {"checked": 0, "fired": 0},
           "refined_fixes": 2}
    assert "ground prior" not in format_table([row])
    assert "refined fixes 2/3, ground prior applied 3/4" in format_table([{**row, "ground_prior": {"ran": 4,
                                                                                                  "applied": 3}}])


def test_a_dem_in_degrees_is_judged_by_its_cells_in_metres(tmp_path):
    """Copernicus GLO-30 ships in EPSG:4326: its 1 arc second cells are about 30 m, not
    0.0003 (degrees read as metres made every such DEM a surface model)."""
    from deco_core.refmap import ReferenceMap

    ortho = tmp_path / "ortho.tif"
    with rasterio.open(ortho, "w", driver="GTiff", width=64, height=64, count=3, dtype="uint8", crs="EPSG:32632",
                       transform=from_origin(690000.0, 5335000.0, 5.0, 5.0)) as ds:
        ds.write(np.full((3, 64, 64), 128, np.uint8))
    from pyproj import Transformer

    lon, lat = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(690160.0, 5334840.0)
    arcsec = 1.0 / 3600.0
    dem = tmp_path / "glo30.tif"
    with rasterio.open(dem, "w", driver="GTiff", width=16, height=16, count=1, dtype="float32", crs="EPSG:4326",
                       transform=from_origin(lon - 8 * arcsec, lat + 8 * arcsec, arcsec, arcsec)) as ds:
        ds.write(np.full((1, 16, 16), 560.0, np.float32))
    refmap = ReferenceMap(ortho, dem)
    assert refmap.dsm.gsd == pytest.approx(arcsec)
    assert refmap.dsm_cell_m == pytest.approx(30.9 * np.sqrt(np.cos(np.radians(lat))), rel=0.01)
    assert dsm_kind(dem, refmap.dsm_cell_m, TerrainConfig()) == DsmKind("terrain", "cell size")
    assert ReferenceMap(ortho, ortho).dsm_cell_m == pytest.approx(5.0)


def test_the_depth_source_changes_only_where_the_ground_prior_is_its_only_user():
    """A terrain map turns depth.source dsm_render into DECO-MDE for the ground prior of
    the refined pass, and nowhere else: one pass without refine, or a first pass ranked
    by depth, keep the render the user chose. Where the prior runs, depth.* is live at
    start-up (the model loads then) and the depth check and gravity are not."""
    from deco_core.config import runs_depth

    terrain = DsmKind("terrain", "tag")
    one_pass = configure_for_map(from_dict({"refine": {"enabled": False}}), terrain)
    assert one_pass.depth.source == "dsm_render" and not runs_ground_prior(one_pass)
    by_depth = configure_for_map(from_dict({"refine": {"first_pass": "depth"}}), terrain)
    assert by_depth.depth.source == "dsm_render" and not runs_ground_prior(by_depth)
    default = configure_for_map(LocalizerConfig(), terrain)
    assert runs_ground_prior(default) and runs_depth(default) and not runs_depth(LocalizerConfig())
    inert = inert_options(default)
    assert not any(k.startswith("depth.") for k in inert)
    assert "depth_check.enabled" in inert and "gravity.source" in inert
