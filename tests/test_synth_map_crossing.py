"""A flight across a map of tiles (issue 29 item 6): `--trajectory transect` crosses
tile edges, and its frames are composited over the tiles' worlds, one world at a time:
a frame over an edge shows each tile's own render on its side, its depth is the
nearest of the worlds' depths, and over one world the composite is that world's
render exactly."""

import json
from dataclasses import replace

import numpy as np
import pytest

from deco_core.attitude import Attitude, camera_to_world
from deco_tools.dataset import load_scene
from deco_tools.synth.composite import TileWorld, composite_frames
from deco_tools.synth.generate import build_scene, generate_scene, map_tile_options
from deco_tools.synth.mapsurface import TileGrid
from deco_tools.synth.options import SynthOptions

# Tiles of 120 m, small frames: the map and its 16 frames are made in seconds.
_CROSSING = SynthOptions(trajectory="transect", tile_m=120.0, cell_m=0.5, tex_factor=1, ortho_gsd_m=0.25,
                         dsm_gsd_m=0.5, max_range_m=150.0, frames=16, camera="160x120", seed=5,
                         altitude_min_m=40.0, altitude_max_m=80.0)
_GRID = TileGrid(3, _CROSSING.tile_m)


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    out = tmp_path_factory.mktemp("crossing") / "scene"
    generate_scene(_CROSSING, out, map_tiles=3)
    return out


def _records(scene_dir):
    return [json.loads(line) for line in (scene_dir / "frames.jsonl").read_text().splitlines()]


def _hit_points(frame, depth):
    """Local ENU points of a frame's pixel-centre hits (depth is z-depth)."""
    v, u = np.nonzero(np.isfinite(depth))
    rays = frame.intrinsics.rays(np.column_stack([u, v]).astype(float)) * depth[v, u][:, None]
    return frame.position_enu + rays @ frame.R_wc.T


def test_a_transect_crosses_tile_edges_at_the_frame_rate(crossing):
    records = _records(crossing)
    assert len(records) == _CROSSING.frames
    stamps = np.array([r["stamp_ns"] for r in records])
    assert np.all(np.diff(stamps) == 1_000_000_000)
    tiles = [_GRID.tile_of(*r["pose"]["position_enu"][:2]) for r in records]
    edges = sum(a != b for a, b in zip(tiles, tiles[1:]))
    assert edges >= 2 and len(set(tiles)) >= 3
    assert not list(crossing.glob(".composite-*"))  # the z-buffer's scratch folder is gone
    assert "transect" in (crossing / "scene.yaml").read_text()


def _worlds(options, tiles):
    def world(row, col):
        scene = build_scene(map_tile_options(options, tiles, row, col))
        return TileWorld(scene.renderer, scene.layout.terrain)
    return world


def _composite(options, tiles, frame):
    grid = TileGrid(tiles, options.tile_m)
    R_wc = camera_to_world(frame.attitude)
    return next(composite_frames(grid, frame.position_enu[None], [R_wc], frame.intrinsics, options.max_range_m,
                                 -50.0, _worlds(options, tiles)))


def test_a_frame_over_a_tile_edge_shows_each_tiles_world_on_its_side_and_the_nearest_depth(crossing):
    scene = load_scene(crossing)
    # the frame whose visible ground is shared most evenly between two tiles
    best = None
    for frame in scene.frames:
        seen = [_GRID.tile_of(x, y) for x, y in _hit_points(frame, frame.load_depth())[:, :2]]
        counts = sorted(((seen.count(t), t) for t in set(seen)), reverse=True)
        if len(counts) >= 2 and (best is None or counts[1][0] > best[0]):
            best = (counts[1][0], frame, [counts[0][1], counts[1][1]])
    assert best is not None and best[0] > 0.1 * best[1].load_depth().size
    _, frame, two = best
    K, R_wc, centre = frame.intrinsics, camera_to_world(frame.attitude), frame.position_enu
    composite = _composite(_CROSSING, 3, frame)
    world = _worlds(_CROSSING, 3)
    samples, images = {}, {}
    for row in range(3):
        for col in range(3):
            tw = world(row, col)
            local = centre - _GRID.offset(row, col)
            samples[row, col] = tw.renderer.render_samples(R_wc, local, K)
            images[row, col] = tw.renderer.render(R_wc, local, K)
            del tw
    names = list(samples)
    np.testing.assert_array_equal(composite.depth, np.fmin.reduce(np.stack([s.depth for s in samples.values()])))
    t = np.stack([s.t for s in samples.values()])          # (tiles, pixels, samples)
    first = np.where(np.isfinite(t.min(axis=0)), np.argmin(t, axis=0), -1)
    for tile in two:
        k = names.index(tile)
        # the pixels all of whose samples hit this tile first are its own render
        own = np.all(first == k, axis=1).reshape(composite.depth.shape)
        assert own.sum() > 0.1 * own.size
        np.testing.assert_array_equal(composite.rgb[own], images[tile].rgb[own])
        np.testing.assert_array_equal(composite.depth[own], images[tile].geometry.depth[own])
        np.testing.assert_array_equal(composite.surface_class[own], images[tile].geometry.surface_class[own])
    # the frame written is that composite (rendered at the unrounded pose frames.jsonl rounds)
    written = frame.load_image().astype(int)
    assert np.mean(np.abs(written - composite.rgb) <= 1) > 0.99


def test_a_transect_over_one_tile_is_the_tiles_own_render(tmp_path):
    options = replace(_CROSSING, tile_m=300.0, frames=4)
    generate_scene(options, tmp_path / "one")
    scene = load_scene(tmp_path / "one")
    world = build_scene(options)
    for frame in scene.frames:
        direct = world.renderer.render(camera_to_world(frame.attitude), frame.position_enu, frame.intrinsics)
        composite = _composite(options, 1, frame)
        np.testing.assert_array_equal(composite.rgb, direct.rgb)
        np.testing.assert_array_equal(composite.depth, direct.geometry.depth)
        np.testing.assert_array_equal(composite.surface_class, direct.geometry.surface_class)
        assert np.mean(np.abs(frame.load_image().astype(int) - direct.rgb) <= 1) > 0.99


def test_a_transect_too_long_for_the_map_is_refused_with_what_to_change(tmp_path):
    # longer than the map: refused before anything is written
    with pytest.raises(ValueError, match=r"no transect of 60 frames \(708 m at 12 m/s\) fits the 360 m map.*--map-tiles"):
        generate_scene(replace(_CROSSING, frames=60), tmp_path / "long", map_tiles=3)
    assert not (tmp_path / "long").exists()
    # shorter than the map, but its footprints would leave it
    with pytest.raises(ValueError, match="no transect of 9 frames .* fits the 120 m map .*max_range_m"):
        generate_scene(replace(_CROSSING, frames=9), tmp_path / "wide")


def test_deco_synth_refuses_a_transect_longer_than_the_map_in_one_line(tmp_path, capsys):
    from deco_tools.cli import main

    out = tmp_path / "scene"
    code = main(["synth", "--out", str(out), "--trajectory", "transect", "--frames", "60", "--map-tiles", "3",
                 "--tile-m", "120", "--camera", "160x120"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "no transect of 60 frames (708 m at 12 m/s) fits the 360 m map" in err and "--map-tiles" in err
    assert not out.exists()
