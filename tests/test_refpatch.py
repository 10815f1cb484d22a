import numpy as np
import pytest

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.refmap import MapRegion
from deco_core.refpatch import PatchConfig, ground_footprint, plan_patch

INTR = Intrinsics(640.0, 640.0, 319.5, 239.5, 640, 480)


def test_nadir_footprint_is_the_image_scaled_by_height():
    R = camera_to_world(Attitude(0.0, 90.0, 0.0))
    fp = ground_footprint((10.0, 20.0, 150.0), R, INTR, 50.0, 600.0)
    # 100 m above ground, f = 640: 640 px -> ~100 m wide, 480 px -> ~75 m tall.
    assert fp[:, 0].max() - fp[:, 0].min() == pytest.approx(100.0 * 639 / 640, rel=1e-6)
    assert fp[:, 1].max() - fp[:, 1].min() == pytest.approx(100.0 * 479 / 640, rel=1e-6)
    np.testing.assert_allclose(fp.mean(axis=0), (10.0, 20.0), atol=1e-6)


def test_oblique_footprint_lies_ahead_and_is_clipped():
    att = Attitude(90.0, 15.0, 0.0)  # looking East, upper rays above the horizon
    fp = ground_footprint((0.0, 0.0, 100.0), camera_to_world(att), INTR, 0.0, 500.0)
    assert fp[:, 0].min() > 0  # everything is East of the camera
    assert np.linalg.norm(fp, axis=1).max() == pytest.approx(500.0, rel=1e-6)


def test_patch_is_yaw_up_and_grows_with_uncertainty():
    att = Attitude(30.0, 45.0, 0.0)
    R = camera_to_world(att)
    plan = plan_patch(np.array([0.0, 0.0, 120.0]), 0.0, R, att.yaw, INTR, 0.0, 0.2)
    wider = plan_patch(np.array([0.0, 0.0, 120.0]), 10.0, R, att.yaw, INTR, 0.0, 0.2)
    assert wider.width_px * wider.gsd == pytest.approx(plan.width_px * plan.gsd + 40.0, abs=2 * wider.gsd)
    region = MapRegion(np.zeros((plan.height_px, plan.width_px, 3), np.uint8), np.ones((plan.height_px, plan.width_px), bool),
                       plan.local_from_pixel, plan.gsd, plan.yaw_deg)
    # The far edge of the footprint (along the heading) is at the top of the patch.
    heading = np.array([np.sin(np.radians(30)), np.cos(np.radians(30))])
    far = plan.footprint_xy[np.argmax(plan.footprint_xy @ heading)]
    near = plan.footprint_xy[np.argmin(plan.footprint_xy @ heading)]
    assert region.pixel_of(far)[0, 1] < region.pixel_of(near)[0, 1]
    # Footprint x 1.5 fits inside the patch.
    px = region.pixel_of(plan.footprint_xy)
    assert px.min() >= 0 and px[:, 0].max() <= plan.width_px and px[:, 1].max() <= plan.height_px
    assert max(plan.width_px, plan.height_px) <= PatchConfig().max_patch_px


def test_patch_rejects_a_prior_below_the_ground():
    R = camera_to_world(Attitude(0.0, 90.0, 0.0))
    with pytest.raises(ValueError, match="not above the ground"):
        plan_patch(np.array([0.0, 0.0, 10.0]), 5.0, R, 0.0, INTR, 20.0, 0.2)
    with pytest.raises(ValueError, match="finite"):
        plan_patch(np.array([0.0, 0.0, 10.0]), 5.0, R, 0.0, INTR, float("nan"), 0.2)
    with pytest.raises(ValueError, match="footprint_scale"):
        PatchConfig(footprint_scale=0.5)
