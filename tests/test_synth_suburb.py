"""The suburban district of the scene generator: sports fields flat in the DSM,
tree canopies and hedges in the DSM with vegetation in the orthophoto, leaf-off
trees in a cross-domain reference, and determinism."""

import numpy as np
import pytest
import rasterio

from deco_tools.synth.generate import build_scene, write_reference
from deco_tools.synth.options import SynthOptions

pytestmark = pytest.mark.slow
OPTIONS = dict(preset="suburban", tile_m=400.0, frames=1, seed=3)


@pytest.fixture(scope="module")
def suburb(tmp_path_factory):
    model = build_scene(SynthOptions(**OPTIONS))
    out = tmp_path_factory.mktemp("suburb")
    write_reference(model, out)
    with rasterio.open(out / "reference" / "dsm.tif") as f:
        dsm = f.read(1) - np.float32(model.geo.height)
    with rasterio.open(out / "reference" / "ortho.tif") as f:
        ortho = np.moveaxis(f.read(), 0, -1).astype(np.float32)
    return model, dsm, ortho


def raster_index(model, raster, row_cells, col_cells):
    """Pixel of a raster covering the tile, at a point given in heightfield cells."""
    scale = raster.shape[0] / model.layout.shape[0]
    return (np.clip((np.asarray(row_cells) * scale).astype(int), 0, raster.shape[0] - 1),
            np.clip((np.asarray(col_cells) * scale).astype(int), 0, raster.shape[1] - 1))


def test_the_suburb_has_its_open_ground_and_houses(suburb):
    model, _, _ = suburb
    kinds = {kind for _, kind in model.layout.lots}
    assert {"house", "sports"} <= kinds and kinds & {"green", "lawn"}
    assert model.layout.fields and model.layout.hedges and len(model.layout.trees) > 50
    assert all(b.roof in ("gable", "flat") and b.height <= 6.5 for b in model.layout.buildings)


def test_sports_fields_are_flat_in_the_dsm(suburb):
    model, dsm, _ = suburb
    for field in model.layout.fields:
        r0, c0, r1, c1 = field.rect
        rows, cols = raster_index(model, dsm, [r0 + 2, r1 - 2], [c0 + 2, c1 - 2])
        patch = dsm[rows[0]:rows[1], cols[0]:cols[1]]
        assert patch.size > 1000 and float(np.ptp(patch)) < 1e-3, np.ptp(patch)
        # the levelling is the field's own: the terrain around it still rolls
        assert float(np.ptp(model.layout.terrain)) > 1.0


def test_tree_canopies_are_in_the_dsm_and_green_in_the_ortho(suburb):
    model, dsm, ortho = suburb
    trees = [t for t in model.layout.trees if 5 < t.row < model.layout.shape[0] - 5 and 5 < t.col < model.layout.shape[1] - 5]
    rows, cols = raster_index(model, dsm, [t.row for t in trees], [t.col for t in trees])
    ground = model.layout.terrain[np.array([int(t.row) for t in trees]), np.array([int(t.col) for t in trees])]
    canopy = dsm[rows, cols] - ground
    # the dome's centre stands at least trunk + most of the crown above the ground
    assert np.median(canopy - np.array([t.trunk + 0.6 * t.crown for t in trees])) > 0
    orows, ocols = raster_index(model, ortho, [t.row for t in trees], [t.col for t in trees])
    rgb = ortho[orows, ocols]
    assert np.mean((rgb[:, 1] > rgb[:, 0]) & (rgb[:, 1] > rgb[:, 2])) > 0.8


def test_hedges_stand_above_the_gardens(suburb):
    model, _, _ = suburb
    heights, terrain = model.tracer.raster.heights, model.layout.terrain
    rises = []
    for hedge in model.layout.hedges[:50]:
        r0, c0, r1, c1 = hedge.rect
        rises.append(float(np.median(heights[r0:r1, c0:c1] - terrain[r0:r1, c0:c1])))
    assert 0.8 < np.median(rises) < 2.3


def test_same_options_give_the_same_world_and_another_seed_another(suburb):
    model, _, _ = suburb
    again = build_scene(SynthOptions(**OPTIONS))
    np.testing.assert_array_equal(again.tracer.raster.heights, model.tracer.raster.heights)
    np.testing.assert_array_equal(again.renderer.lit_texture, model.renderer.lit_texture)
    other = build_scene(SynthOptions(**{**OPTIONS, "seed": 4}))
    assert not np.array_equal(other.tracer.raster.heights, model.tracer.raster.heights)


def test_a_cross_domain_reference_is_leaf_off(suburb, tmp_path):
    model, _, ortho = suburb
    cross = build_scene(SynthOptions(**OPTIONS, cross_domain=True))
    write_reference(cross, tmp_path)
    with rasterio.open(tmp_path / "reference" / "ortho.tif") as f:
        leaf_off = np.moveaxis(f.read(), 0, -1).astype(np.float32)
    trees = model.layout.trees
    rows, cols = raster_index(model, ortho, [t.row for t in trees], [t.col for t in trees])

    def greenness(img):
        rgb = img[rows, cols]
        return float(np.mean(rgb[:, 1] / np.maximum(rgb.sum(axis=1), 1.0)))

    assert greenness(leaf_off) < greenness(ortho) - 0.03
