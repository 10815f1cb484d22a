"""The do-no-harm gate of a learned prior, on analytic depth maps: a network that
draws walls on flat ground is caught, a right one is let through even when the DSM
render it is checked against is misaligned by the prior's pose error."""

import numpy as np
import pytest

from analytic import cast_planes, ground_and_wall, make_intrinsics
from deco_core.attitude import Attitude, gravity_from_attitude
from deco_core.covis import covisibility_map, resize_covis_map
from deco_core.depth_check import DepthCheckConfig, check_learned_map

INTR = make_intrinsics(320, 240, 300.0)
ATT = Attitude(0.0, 45.0, 0.0)
G = gravity_from_attitude(ATT)
# The margin is in image pixels; the analytic camera is half the width of a 640 px one.
PARAMS = DepthCheckConfig(margin_px=16)


def prior_of(depth):
    return covisibility_map(depth, INTR, G)


def flat_ground():
    return cast_planes(INTR, ATT, (0.0, 0.0, 100.0), [((0, 0, 1), 0.0, lambda p: np.ones(p.shape[:-1], bool))])[0]


def ground_with_invented_walls():
    """Flat ground where the network sees three building fronts standing on it."""
    planes = [((0, 0, 1), 0.0, lambda p: np.ones(p.shape[:-1], bool))]
    for y, x0, x1 in ((80.0, -60.0, -10.0), (110.0, 5.0, 60.0), (150.0, -40.0, 30.0)):
        planes.append(((0, 1, 0), y, lambda p, x0=x0, x1=x1: (p[..., 2] >= 0) & (p[..., 2] <= 25.0)
                       & (p[..., 0] >= x0) & (p[..., 0] <= x1)))
    return cast_planes(INTR, ATT, (0.0, 0.0, 100.0), planes)[0]


def rendered(depth, scale=0.25):
    small = INTR.scaled(round(INTR.width * scale), round(INTR.height * scale))
    import cv2
    coarse = cv2.resize(depth, (small.width, small.height), interpolation=cv2.INTER_NEAREST)
    return covisibility_map(coarse, small, G)


def test_invented_walls_on_flat_ground_fire_the_gate():
    check = check_learned_map(prior_of(ground_with_invented_walls()), rendered(flat_ground()), PARAMS)
    assert check.fired, check
    assert check.invented_walls > 0.2 and check.flat_fraction > 0.3


def test_a_right_prior_passes_even_against_a_misaligned_render():
    truth = flat_ground()
    # the learned prior is right about flat ground; the render, from a prior pose some
    # metres off, is shifted by 12 px (within the margin)
    assert not check_learned_map(prior_of(truth), rendered(np.roll(truth, 12, axis=1)), PARAMS).fired
    # a real wall in view, seen right by the network, is not an invented one
    scene_depth = ground_and_wall(INTR, wall_y=140.0)[0]
    check = check_learned_map(prior_of(scene_depth), rendered(np.roll(scene_depth, 8, axis=0)), PARAMS)
    assert not check.fired and check.invented_walls < 0.1, check


def test_no_flat_ground_in_the_render_is_no_evidence():
    wall_only = ground_and_wall(INTR, pitch=5.0, altitude=10.0, wall_y=30.0)[0]
    check = check_learned_map(prior_of(ground_with_invented_walls()), rendered(wall_only), PARAMS)
    assert not check.fired and np.isnan(check.invented_walls) and check.flat_fraction < PARAMS.min_flat_fraction


@pytest.mark.parametrize("value, key", [(1.5, "max_invented_walls"), (-1, "margin_px"), (0.0, "render_scale")])
def test_gate_parameters_are_range_checked(value, key):
    with pytest.raises(ValueError, match=key):
        DepthCheckConfig(**{key: value})


def test_a_coarse_prior_is_brought_to_the_image_resolution():
    coarse = rendered(flat_ground(), scale=0.5)
    full = resize_covis_map(coarse, INTR.width, INTR.height)
    assert full.refined.shape == full.valid.shape == (INTR.height, INTR.width)
    assert full.valid.dtype == bool
    np.testing.assert_allclose(np.median(full.refined[full.valid]), np.median(coarse.refined[coarse.valid]), atol=1e-3)
