"""Conventional orthophotos (issue 31 item 5, deco_core.conventional): what the ortho is,
the height of a reference point above the local terrain, and the lift that keeps a
conventional ortho's matches on the ground."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from deco_core.config import LocalizerConfig, MapConfig, from_dict, inert_options
from deco_core.conventional import (OrthoKind, checks_lean, configure_for_ortho, height_above_terrain,
                                    ortho_kind)
from deco_core.refmap import ReferenceMap
from deco_tools.evaluate import frame_from_record
from deco_tools.synth.generate import generate_scene
from deco_tools.synth.options import SynthOptions
from scenes import generated

WEST, NORTH, CELL, SIDE = 690000.0, 5335000.0, 0.5, 400      # a 200 m map


def _ortho(path: Path, tags: dict | None = None) -> Path:
    with rasterio.open(path, "w", driver="GTiff", width=SIDE, height=SIDE, count=3, dtype="uint8", crs="EPSG:32632",
                       transform=from_origin(WEST, NORTH, CELL, CELL)) as ds:
        ds.write(np.full((3, SIDE, SIDE), 128, np.uint8))
        if tags:
            ds.update_tags(**tags)
    return path


def test_ortho_kind_says_the_config_then_the_tag_then_true(tmp_path):
    auto = MapConfig()
    tagged = _ortho(tmp_path / "tagged.tif", {"ORTHO_KIND": "Conventional "})
    true_tag = _ortho(tmp_path / "true.tif", {"ORTHO_KIND": "true"})
    untagged = _ortho(tmp_path / "plain.tif")
    odd = _ortho(tmp_path / "odd.tif", {"ORTHO_KIND": "oblique"})
    assert ortho_kind(tagged, auto) == OrthoKind("conventional", "tag")
    assert ortho_kind(true_tag, auto) == OrthoKind("true", "tag")
    assert ortho_kind(untagged, auto) == OrthoKind("true", "default")
    assert ortho_kind(odd, auto) == OrthoKind("true", "default")
    assert ortho_kind(untagged, replace(auto, ortho_kind="conventional")) == OrthoKind("conventional", "config")
    assert ortho_kind(tagged, replace(auto, ortho_kind="true")) == OrthoKind("true", "config")
    with pytest.raises(ValueError, match="ortho_kind"):
        from_dict({"map": {"ortho_kind": "leaning"}})


def test_only_a_resolved_conventional_ortho_checks_the_lean_and_its_options_are_live_only_there():
    default = LocalizerConfig()
    assert not checks_lean(default)                                   # auto: unresolved, as a bare Localizer
    conventional = configure_for_ortho(default, OrthoKind("conventional", "tag"))
    assert checks_lean(conventional) and conventional.map.ortho_kind == "conventional"
    assert replace(conventional, map=default.map) == default
    assert not checks_lean(replace(conventional, map=replace(conventional.map, lean_max_height_m=0.0)))
    true = configure_for_ortho(default, OrthoKind("true", "default"))
    assert not checks_lean(true)
    assert "map.lean_max_height_m" in inert_options(true) and "map.ortho_kind" not in inert_options(true)
    assert not any(k.startswith("map.lean") for k in inert_options(conventional))


def _dsm(path: Path) -> tuple[Path, dict]:
    """A slope of 10 % to the east, a 20 m block of 30 m x 30 m and a 6 m crown of 8 m
    across on it, a hole in the ground; heights ellipsoidal around 500 m."""
    cols = np.arange(SIDE, dtype=np.float64)
    ground = 500.0 + 0.1 * (cols + 0.5) * CELL                        # 20 m rise over the map
    z = np.repeat(ground[None], SIDE, axis=0)
    block = (slice(100, 160), slice(200, 260))
    z[block] += 20.0
    yy, xx = np.mgrid[0:SIDE, 0:SIDE]
    crown = (yy - 300) ** 2 + (xx - 100) ** 2 <= 8 ** 2
    z[crown] += 6.0
    z[250:256, 300:306] = np.nan
    with rasterio.open(path, "w", driver="GTiff", width=SIDE, height=SIDE, count=1, dtype="float32", crs="EPSG:32632",
                       transform=from_origin(WEST, NORTH, CELL, CELL), nodata=float("nan")) as ds:
        ds.write(z.astype(np.float32)[None])
    return path, {"block": block, "crown": (300, 100)}


def _local(row: float, col: float, refmap: ReferenceMap) -> np.ndarray:
    e, n = WEST + (col + 0.5) * CELL, NORTH - (row + 0.5) * CELL
    return np.array([e - refmap.frame.origin_e, n - refmap.frame.origin_n])


def test_height_above_terrain_is_a_roofs_height_a_crowns_and_zero_on_a_slope(tmp_path):
    dsm, where = _dsm(tmp_path / "dsm.tif")
    refmap = ReferenceMap(_ortho(tmp_path / "ortho.tif"), dsm)
    points = {"roof": (130, 230), "roof edge": (102, 202), "crown": where["crown"], "slope west": (50, 20),
              "slope east": (350, 380), "beside the block": (130, 270), "beside the hole": (253, 310)}
    xy = np.array([_local(r, c, refmap) for r, c in points.values()])
    z = refmap.dsm_height(xy)
    above = dict(zip(points, height_above_terrain(refmap, xy, z, window_m=50.0)))
    assert above["roof"] == pytest.approx(20.0, abs=0.5)
    assert above["roof edge"] == pytest.approx(20.0, abs=0.5)
    assert above["crown"] == pytest.approx(6.0, abs=0.5)
    for ground in ("slope west", "slope east", "beside the block", "beside the hole"):
        assert abs(above[ground]) < 0.3, ground
    # the ground 5 m beside the block is where its roof's image may lean: a 6 m buffer says so
    buffered = dict(zip(points, height_above_terrain(refmap, xy, z, window_m=50.0, buffer_m=6.0)))
    assert buffered["beside the block"] == pytest.approx(20.0, abs=0.5)
    assert abs(buffered["slope west"]) < 0.3 and buffered["roof"] == pytest.approx(20.0, abs=0.5)
    # a window narrower than the block takes its roof for ground
    narrow = height_above_terrain(refmap, xy[:1], z[:1], window_m=10.0)
    assert abs(narrow[0]) < 0.5
    hole = height_above_terrain(refmap, _local(252, 302, refmap)[None], np.array([np.nan]), window_m=50.0)
    assert np.isnan(hole[0])


LEAN = SynthOptions(tile_m=200.0, cell_m=0.5, dsm_gsd_m=0.5, tex_factor=1, ortho_gsd_m=0.25, frames=3,
                    camera="320x240", altitude_min_m=60.0, altitude_max_m=90.0, max_range_m=250.0, seed=3,
                    ortho_lean_height_m=300.0, ortho_photo_spacing_m=200.0)


@pytest.fixture(scope="module")
def lean_scene(tmp_path_factory):
    return generated(LEAN, tmp_path_factory.mktemp("lean"))


def test_the_generator_tags_a_conventional_ortho_and_only_it(lean_scene, tmp_path):
    scene, _ = lean_scene
    assert ortho_kind(scene.ortho_path, MapConfig()) == OrthoKind("conventional", "tag")
    true = tmp_path / "true"
    generate_scene(replace(LEAN, ortho_lean_height_m=0.0, frames=1), true)
    with rasterio.open(true / "reference" / "ortho.tif") as ds:
        assert "ORTHO_KIND" not in ds.tags()


@pytest.mark.slow
def test_on_a_conventional_ortho_the_lift_leaves_out_the_matches_above_the_terrain(lean_scene):
    from deco_core.assembly import build_localizer

    scene, refmap = lean_scene
    conventional = build_localizer(LocalizerConfig(), refmap)
    assert conventional.config.map.ortho_kind == "conventional"
    true = build_localizer(from_dict({"map": {"ortho_kind": "true"}}), refmap)
    leaning = []
    for record in scene.frames:
        frame = frame_from_record(record)
        a, b = conventional.localize(frame), true.localize(frame)
        assert b.num_leaning == 0
        assert a.num_correspondences + a.num_leaning <= a.num_matches
        leaning.append(a.num_leaning)
    assert sum(leaning) > 0


@pytest.mark.slow
def test_where_the_ground_alone_gives_no_fix_every_match_is_lifted_as_on_a_true_ortho(lean_scene):
    from deco_core.assembly import build_localizer

    scene, refmap = lean_scene
    # a buffer as wide as the map: every match stands beside something, the ground alone has none
    everything = build_localizer(from_dict({"map": {"lean_buffer_m": 100.0}}), refmap)
    true = build_localizer(from_dict({"map": {"ortho_kind": "true"}}), refmap)
    gates = everything.config.gates
    support = gates.min_inliers - gates.weak_inlier_margin   # the frames have an attitude prior
    fixed = 0
    for record in scene.frames:
        frame = frame_from_record(record)
        a, b = everything.localize(frame), true.localize(frame)
        if b.num_correspondences >= support:
            assert a.leaning_fallback and a.num_leaning == 0
            assert a.status == b.status and a.num_correspondences == b.num_correspondences
        else:                                   # every match too would be too few: no second solve
            assert not a.leaning_fallback and a.num_leaning == b.num_correspondences
            assert a.status == b.status and a.num_correspondences == 0
        if b.success:
            fixed += 1
            np.testing.assert_allclose(a.position_enu, b.position_enu)
    assert fixed > 0

