"""Heightfield ray caster on analytic heightfields, with both backends: the numpy
core tracer and the generator's numba tracer."""

import numpy as np
import pytest

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.heightfield import (SURFACE_HORIZONTAL, SURFACE_SKY, SURFACE_VERTICAL, HeightfieldTracer,
                                   HeightRaster, raycast_heightfield)
from deco_tools.synth.raycast import FastHeightfieldTracer

K = Intrinsics(100.0, 100.0, 49.5, 37.5, 100, 75)


@pytest.fixture(params=[HeightfieldTracer, FastHeightfieldTracer], ids=["numpy", "numba"])
def tracer_cls(request):
    return request.param


def _cast(tracer_cls, heights, west, north, R, c, max_range=np.inf):
    return tracer_cls(HeightRaster(heights, west, north, 0.5)).cast(R, c, K, max_range)


def _box_world():
    h = np.zeros((400, 400), np.float32)  # 0.5 m cells over [-100, 100]^2
    h[180:220, 190:210] = 20.0            # x in [-5, 5], y in [-10, 10]
    return h


def test_nadir_depth_is_altitude_minus_height(tracer_cls):
    R = camera_to_world(Attitude(0, 90, 0))
    res = _cast(tracer_cls, _box_world(), -100.0, 100.0, R, np.array([0.3, 0.2, 80.0]))
    assert res.depth[37, 49] == pytest.approx(60.0, abs=1e-4)    # roof of the box
    assert res.depth[2, 2] == pytest.approx(80.0, abs=1e-4)      # ground
    assert set(np.unique(res.surface_class)) <= {SURFACE_HORIZONTAL, SURFACE_VERTICAL}


def test_wall_hit_is_vertical_with_normal_towards_camera_and_exact_depth(tracer_cls):
    # camera south of the box looking north, level: the principal ray hits the south wall y = -10
    c = np.array([0.0, -60.0, 10.0])
    res = _cast(tracer_cls, _box_world(), -100.0, 100.0, camera_to_world(Attitude(0, 0, 0)), c)
    v, u = 37, 49
    assert res.surface_class[v, u] == SURFACE_VERTICAL
    assert res.depth[v, u] == pytest.approx(50.0, rel=1e-6)
    np.testing.assert_allclose(res.normal[v, u], [0, -1, 0])
    assert res.surface_class[0, u] in (SURFACE_SKY, SURFACE_VERTICAL)


def test_nodata_holes_let_rays_through_and_misses_are_nan(tracer_cls):
    h = _box_world()
    h[:, :] = np.nan
    res = _cast(tracer_cls, h, -100.0, 100.0, camera_to_world(Attitude(0, 90, 0)), np.array([0, 0, 50.0]))
    assert np.all(np.isnan(res.depth))
    assert np.all(res.surface_class == SURFACE_SKY)


def test_max_range_clips_hits(tracer_cls):
    res = _cast(tracer_cls, _box_world(), -100.0, 100.0, camera_to_world(Attitude(0, 90, 0)),
                np.array([0, -50.0, 100.0]), max_range=90.0)
    assert np.all(np.isnan(res.depth))


def test_depth_matches_analytic_plane_for_oblique_rays(tracer_cls):
    h = np.full((200, 200), 3.0, np.float32)
    R = camera_to_world(Attitude(37.0, 35.0, 4.0))
    c = np.array([10.0, -20.0, 40.0])
    res = _cast(tracer_cls, h, -50.0, 50.0, R, c)
    uv = np.stack(np.meshgrid(np.arange(K.width), np.arange(K.height)), -1).reshape(-1, 2).astype(float)
    d = K.rays(uv) @ R.T
    t = (3.0 - c[2]) / d[:, 2]
    end = c + t[:, None] * d
    inside = (d[:, 2] < 0) & (np.abs(end[:, 0]) < 49) & (np.abs(end[:, 1]) < 49)
    np.testing.assert_allclose(res.depth.ravel()[inside], t[inside], rtol=1e-5)


def test_one_shot_cast_is_the_core_tracer():
    R, c = camera_to_world(Attitude(20.0, 50.0, 0.0)), np.array([3.0, -70.0, 45.0])
    res = raycast_heightfield(_box_world(), -100.0, 100.0, 0.5, R, c, K)
    ref = _cast(HeightfieldTracer, _box_world(), -100.0, 100.0, R, c)
    np.testing.assert_array_equal(res.depth, ref.depth)
    np.testing.assert_array_equal(res.surface_class, ref.surface_class)


def test_invalid_raster_is_rejected_with_value():
    with pytest.raises(ValueError, match="gsd"):
        HeightRaster(np.zeros((4, 4)), 0.0, 0.0, -1.0)
