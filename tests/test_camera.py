import numpy as np
import pytest

from deco_core.camera import Intrinsics


def test_projection_and_backprojection_round_trip():
    intr = Intrinsics(800.0, 810.0, 319.5, 239.5, 640, 480)
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-50, 50, 100), rng.uniform(-40, 40, 100), rng.uniform(10, 300, 100)])
    uv = intr.project(P)
    np.testing.assert_allclose(intr.backproject(uv, P[:, 2]), P, atol=1e-9)


def test_backproject_matches_paper_eq2():
    intr = Intrinsics(500.0, 400.0, 100.0, 50.0, 200, 100)
    X = intr.backproject(np.array([[150.0, 90.0]]), np.array([20.0]))
    np.testing.assert_allclose(X, [[(150 - 100) * 20 / 500, (90 - 50) * 20 / 400, 20.0]])


def test_dense_backprojection_equals_pointwise():
    intr = Intrinsics(300.0, 300.0, 40.0, 30.0, 80, 60)
    depth = np.random.default_rng(1).uniform(5, 10, (60, 80)).astype(np.float32)
    dense = intr.backproject_depth_map(depth)
    v, u = 17, 63
    np.testing.assert_allclose(dense[v, u], intr.backproject(np.array([[u, v]]), [depth[v, u]])[0], rtol=1e-6)


def test_points_behind_camera_give_nan():
    intr = Intrinsics(800.0, 800.0, 320.0, 240.0, 640, 480)
    uv = intr.project(np.array([[0.0, 0.0, -5.0], [0.0, 0.0, 5.0]]))
    assert np.all(np.isnan(uv[0])) and np.allclose(uv[1], (320, 240))


def test_distortion_round_trip():
    intr = Intrinsics(800.0, 800.0, 320.0, 240.0, 640, 480, (-0.12, 0.03, 0.001, -0.0005, 0.0))
    P = np.array([[10.0, -8.0, 50.0], [-20.0, 15.0, 60.0], [0.0, 0.0, 10.0]])
    uv = intr.project(P)
    assert not np.allclose(uv, intr.undistorted().project(P))
    np.testing.assert_allclose(intr.backproject(uv, P[:, 2]), P, atol=1e-4)


def test_scaling_keeps_pixel_centre_convention():
    intr = Intrinsics(800.0, 800.0, 319.5, 239.5, 640, 480)
    half = intr.scaled(320, 240)
    assert (half.fx, half.cx, half.cy) == (400.0, 159.5, 119.5)
    P = np.array([[3.0, -2.0, 40.0]])
    # A point's pixel in the half image = (u + 0.5) / 2 - 0.5
    np.testing.assert_allclose(half.project(P), (intr.project(P) + 0.5) / 2 - 0.5)


def test_crop_shifts_principal_point():
    intr = Intrinsics(800.0, 800.0, 320.0, 240.0, 640, 480)
    crop = intr.cropped(100, 50, 200, 100)
    P = np.array([[1.0, 2.0, 30.0]])
    np.testing.assert_allclose(crop.project(P), intr.project(P) - [100, 50])
    with pytest.raises(ValueError, match="outside"):
        intr.cropped(600, 0, 100, 100)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(fx=-1.0), "focal"),
        (dict(width=0), "image size"),
        (dict(dist=(0.1, 0.2, 0.3)), "distortion"),
        (dict(cx=float("nan")), "cx"),
    ],
)
def test_invalid_intrinsics(kwargs, match):
    base = dict(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480)
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        Intrinsics(**base)


def test_dict_round_trip_and_missing_field():
    intr = Intrinsics(800.0, 800.0, 320.0, 240.0, 640, 480, (0.1, 0.0, 0.0, 0.0, 0.0))
    assert Intrinsics.from_dict(intr.to_dict()) == intr
    with pytest.raises(ValueError, match="'fy'"):
        Intrinsics.from_dict({"fx": 1.0})
