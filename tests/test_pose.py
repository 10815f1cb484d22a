import numpy as np
import pytest

from deco_core.attitude import Attitude, camera_to_world, extrinsic_from_pose
from deco_core.camera import Intrinsics
from deco_core.config import LocalizerConfig
from deco_core.pose import MIN_CORRESPONDENCES, PnPConfig, camera_centre, solve_pnp


def _scene(n=300, outlier_fraction=0.5, noise_px=1.0, seed=0, dist=()):
    rng = np.random.default_rng(seed)
    intr = Intrinsics(700.0, 700.0, 511.5, 383.5, 1024, 768, dist)
    att = Attitude(37.0, 50.0, 2.0)
    centre = np.array([120.0, -80.0, 50.0])
    M = extrinsic_from_pose(att, centre)
    # Ground and rooftop points inside the view: sample pixels, intersect at a random height.
    uv = np.column_stack([rng.uniform(0, 1024, n), rng.uniform(0, 768, n)])
    rays_w = intr.rays(uv) @ camera_to_world(att).T
    heights = rng.choice([0.0, 5.0, 15.0, 25.0], n) + rng.uniform(-1, 1, n)
    t = (heights - centre[2]) / rays_w[:, 2]
    X = centre + t[:, None] * rays_w
    x_cam = X @ M[:, :3].T + M[:, 3]
    uv_true = intr.project(x_cam)
    uv_obs = uv_true + noise_px * rng.standard_normal((n, 2))
    n_out = int(outlier_fraction * n)
    out = rng.choice(n, n_out, replace=False)
    uv_obs[out] = np.column_stack([rng.uniform(0, 1024, n_out), rng.uniform(0, 768, n_out)])
    return intr, centre, uv_obs, X, out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pnp_recovers_centre_with_half_outliers(seed):
    # 50 m above ground with 25 m of relief and a 72 degree FOV: for 1 px noise the
    # centre is then determined to a few cm (at 200 m the same noise gives ~10 cm).
    intr, centre, uv, X, out = _scene(seed=seed)
    res = solve_pnp(uv, X, intr)
    assert res.success, res.reason
    assert np.linalg.norm(res.camera_centre - centre) < 0.05
    assert res.num_correspondences == 300
    assert 0.45 <= res.inlier_ratio <= 0.55
    assert len(np.intersect1d(res.inliers, out)) <= 3
    assert res.reprojection_rmse_px < 2.0


def test_pnp_with_distortion():
    intr, centre, uv, X, _ = _scene(outlier_fraction=0.2, dist=(-0.1, 0.02, 0.0, 0.0, 0.0))
    res = solve_pnp(uv, X, intr)
    assert res.success and np.linalg.norm(res.camera_centre - centre) < 0.1


def test_covariance_is_positive_definite_and_consistent_in_scale():
    intr, centre, uv, X, _ = _scene(outlier_fraction=0.0, noise_px=1.0)
    res = solve_pnp(uv, X, intr)
    cov = res.covariance
    assert cov.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # Position sigmas of the right order for 1 px noise at ~60 m with f = 700.
    sig = np.sqrt(np.diag(cov)[:3])
    assert np.all(sig > 0.001) and np.all(sig < 0.5)
    quieter = solve_pnp(*_scene(outlier_fraction=0.0, noise_px=0.25)[2:4], intr)
    assert np.trace(quieter.covariance[:3, :3]) < 0.2 * np.trace(cov[:3, :3])


def test_too_few_correspondences_is_a_failure_with_reason():
    intr, _, uv, X, _ = _scene(n=3, outlier_fraction=0.0)
    res = solve_pnp(uv, X, intr)
    assert not res.success and "too few" in res.reason
    assert res.inlier_ratio == 0.0


@pytest.mark.parametrize("seed", range(10))
def test_pure_outliers_keep_at_most_the_minimal_sample_which_min_inliers_rejects(seed):
    # 50 random pixels against 50 random points: RANSAC finds no consensus, or keeps
    # only the 4 points its P3P sample fits exactly. 4 of 50 is the default
    # min_inlier_ratio (0.08) itself, so gates.min_inliers is the gate that refuses them.
    rng = np.random.default_rng(seed)
    intr = Intrinsics(1000.0, 1000.0, 511.5, 383.5, 1024, 768)
    uv = rng.uniform(0, 1000, (50, 2))
    X = rng.uniform(-100, 100, (50, 3))
    res = solve_pnp(uv, X, intr)
    if res.success:
        assert res.num_inliers == MIN_CORRESPONDENCES, res.num_inliers
    else:
        assert res.reason == "RANSAC found no consensus (0 inliers of 50)" and res.num_inliers == 0
    assert res.num_inliers < LocalizerConfig().gates.min_inliers


def test_camera_centre_formula():
    R = camera_to_world(Attitude(10.0, 30.0, 0.0)).T
    c = np.array([1.0, 2.0, 3.0])
    assert np.allclose(camera_centre(R, -R @ c), c)


def test_bad_inputs_and_params():
    intr = Intrinsics(1000.0, 1000.0, 511.5, 383.5, 1024, 768)
    with pytest.raises(ValueError, match="image points"):
        solve_pnp(np.zeros((5, 2)), np.zeros((4, 3)), intr)
    with pytest.raises(ValueError, match="non-finite"):
        solve_pnp(np.full((5, 2), np.nan), np.zeros((5, 3)), intr)
    with pytest.raises(ValueError, match="confidence"):
        PnPConfig(confidence=1.5)
    with pytest.raises(ValueError, match="iterations"):
        PnPConfig(iterations=0)


def test_covariance_matches_the_scatter_of_the_centre():
    # Over many noise draws the centre error's squared Mahalanobis distance under the
    # reported covariance averages the dimension (3) when the covariance is honest.
    d2 = []
    for seed in range(40):
        intr, centre, uv, X, _ = _scene(n=120, outlier_fraction=0.0, noise_px=1.0, seed=100 + seed)
        res = solve_pnp(uv, X, intr)
        err = res.camera_centre - centre
        d2.append(err @ np.linalg.solve(res.covariance[:3, :3], err))
    assert 2.0 < np.mean(d2) < 4.5
