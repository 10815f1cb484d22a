import numpy as np
import pytest
from analytic import cast_planes, ground_and_wall, make_intrinsics

from deco_core.attitude import Attitude, angle_between_deg, camera_to_world, gravity_from_attitude
from deco_core.covis import (
    CovisConfig,
    CovisMap,
    covisibility_map,
    dominant_plane_gravity,
    gs_covis_score,
    rank_normalize,
    sample_bilinear,
    select_baseline,
    select_deco,
    surface_normals,
    top_k,
)


@pytest.mark.parametrize("normal", [(0.3, -0.4, -0.866), (0.0, -1.0, -0.2), (-0.5, 0.1, -0.8)])
def test_plane_normal_recovered_everywhere_valid(normal):
    intr = make_intrinsics()
    n = np.asarray(normal) / np.linalg.norm(normal)  # camera frame, facing the camera
    # Plane n.X = -10 in the camera frame: depth = -10 / (n . ray).
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], -1)
    with np.errstate(divide="ignore"):
        depth = (-10.0 / (rays @ n)).astype(np.float32)
    depth[depth <= 0] = np.nan
    normals, valid = surface_normals(depth, intr)
    assert valid.sum() > 0.9 * np.isfinite(depth[2:-2, 2:-2]).sum() - 2 * (intr.width + intr.height)
    cos = np.clip(normals[valid] @ n, -1, 1)
    assert np.degrees(np.arccos(cos)).max() < 0.5


def test_depth_discontinuity_is_invalid():
    intr = make_intrinsics()
    depth = np.full((intr.height, intr.width), 50.0, np.float32)
    depth[:, 160:] = 80.0
    _, valid = surface_normals(depth, intr)
    d = CovisConfig().delta
    assert not valid[:, 160 - d:160 + d].any()
    assert valid[d:-d, d:160 - d].all() and valid[d:-d, 160 + d:-d].all()


def test_ground_and_wall_prior_at_pitch_45():
    intr = make_intrinsics()
    depth, label = ground_and_wall(intr, pitch=45.0, altitude=100.0, wall_y=150.0)
    prior = covisibility_map(depth, intr, gravity_from_attitude(Attitude(0.0, 45.0, 0.0)))
    a = prior.refined
    # True edge: first image row (from the top) that sees the ground, per column.
    edge_rows = np.argmax(label == 0, axis=0)
    assert np.ptp(edge_rows) <= 1  # horizontal edge for yaw 0, roll 0
    v_edge = int(np.median(edge_rows))
    rows = np.arange(intr.height)[:, None]
    inner_cols = slice(5, intr.width - 5)
    ground = (label == 0) & (rows >= v_edge + 5) & (rows < intr.height - 5)
    wall = (label == 1) & (rows < v_edge - 5) & (rows >= 5)
    assert np.abs(a[:, inner_cols][ground[:, inner_cols]] - 1).max() < 0.05
    assert a[:, inner_cols][wall[:, inner_cols]].max() < 0.05
    # Boundary of a_hat = 0.5 within 3 px of the true edge in every inner column.
    crossing = np.argmax(a[:, inner_cols] >= 0.5, axis=0)
    assert np.abs(crossing - v_edge).max() <= 3


def test_prior_is_invariant_to_depth_scale():
    intr = make_intrinsics()
    depth, _ = ground_and_wall(intr, pitch=35.0, wall_y=120.0)
    depth = depth * (1 + 0.01 * np.random.default_rng(0).standard_normal(depth.shape)).astype(np.float32)
    g = gravity_from_attitude(Attitude(0.0, 35.0, 2.0))
    p1 = covisibility_map(depth, intr, g)
    p2 = covisibility_map(depth * np.float32(7.3), intr, g)
    np.testing.assert_array_equal(p1.valid, p2.valid)
    np.testing.assert_allclose(p1.refined, p2.refined, atol=1e-5)
    g1 = dominant_plane_gravity(depth, intr)
    g2 = dominant_plane_gravity(depth * np.float32(7.3), intr)
    assert angle_between_deg(g1.gravity_cam, g2.gravity_cam) < 1e-3
    assert g1.confidence == pytest.approx(g2.confidence, abs=1e-3)


def test_sky_scores_zero_and_shapes_are_checked():
    intr = make_intrinsics()
    depth = np.full((intr.height, intr.width), np.nan, np.float32)
    prior = covisibility_map(depth, intr, (0, 0, 1))
    assert not prior.valid.any() and prior.refined.max() == 0
    with pytest.raises(ValueError, match="does not match"):
        covisibility_map(np.ones((10, 10), np.float32), intr, (0, 0, 1))
    with pytest.raises(ValueError, match="gravity"):
        covisibility_map(np.ones((intr.height, intr.width), np.float32), intr, (0, 0, 0))


def test_bilinear_sampling():
    field = np.array([[0.0, 1.0], [2.0, 3.0]], np.float32)
    out = sample_bilinear(field, np.array([[0.5, 0.5], [0.0, 0.0], [1.0, 1.0], [0.25, 0.0], [5.0, -3.0]]))
    np.testing.assert_allclose(out, [1.5, 0.0, 3.0, 0.25, 1.0])


def test_rank_normalization_with_ties():
    rho = rank_normalize([0.9, 0.5, 0.9, 0.1, 0.5])
    # Descending ranks with shared best rank: 0.9 -> 0, 0.5 -> 2, 0.1 -> 4; N - 1 = 4.
    np.testing.assert_allclose(rho, [1.0, 0.5, 1.0, 0.0, 0.5])
    np.testing.assert_allclose(rank_normalize([3.0, 1.0, 2.0]), [1.0, 0.0, 0.5])
    np.testing.assert_allclose(rank_normalize([7.0]), [1.0])
    assert rank_normalize([]).shape == (0,)
    # Independent of the input order.
    s = np.random.default_rng(0).integers(0, 5, 50).astype(float)
    perm = np.random.default_rng(1).permutation(50)
    np.testing.assert_allclose(rank_normalize(s)[perm], rank_normalize(s[perm]))
    with pytest.raises(ValueError, match="finite"):
        rank_normalize([1.0, np.nan])


def test_gs_covis_score():
    np.testing.assert_allclose(gs_covis_score([0.5, 1.0, 0.0], [1.0, 0.5, 1.0], 1.0), [0.5, 0.5, 0.0])
    np.testing.assert_allclose(gs_covis_score([0.5, 0.0], [0.8, 0.8], 0.0), [0.8, 0.8])
    np.testing.assert_allclose(gs_covis_score([0.5], [1.0], 2.0), [0.25])


def test_top_k_with_fewer_points_and_ties():
    np.testing.assert_array_equal(top_k([0.1, 0.9, 0.5], 10), [1, 2, 0])
    np.testing.assert_array_equal(top_k([0.5, 0.5, 0.5], 2), [0, 1])
    np.testing.assert_array_equal(top_k([0.5, 0.5, 0.5], 2, secondary=[0.0, 0.2, 0.1]), [1, 2])
    assert len(top_k([], 5)) == 0


def test_deco_selection_prefers_covisible_points_and_baseline_ignores_them():
    intr = make_intrinsics()
    depth, label = ground_and_wall(intr, pitch=45.0, wall_y=150.0)
    prior = covisibility_map(depth, intr, gravity_from_attitude(Attitude(0.0, 45.0, 0.0)))
    rng = np.random.default_rng(0)
    kp = np.column_stack([rng.uniform(10, intr.width - 10, 400), rng.uniform(10, intr.height - 10, 400)])
    on_wall = label[kp[:, 1].astype(int), kp[:, 0].astype(int)] == 1
    scores = rng.uniform(0, 1, 400) + on_wall * 1.0  # walls are the most salient
    assert on_wall.sum() > 60
    params = CovisConfig(top_k=60)
    deco = select_deco(kp, scores, prior, params)
    base = select_baseline(scores, params)
    assert len(deco.indices) == len(base.indices) == 60
    assert on_wall[base.indices].all()
    assert on_wall[deco.indices].mean() < 0.1
    np.testing.assert_array_equal(base.indices, np.argsort(-scores)[:60])
    small = select_deco(kp[:7], scores[:7], prior, params)
    assert len(small.indices) == 7


def test_eq9_ranks_a_salient_slope_point_ahead_and_other_evidence_overrides_the_map():
    prior_map = np.zeros((10, 40), np.float32)
    prior_map[:, 10:20], prior_map[:, 20:30], prior_map[:, 30:] = 0.3, 0.7, 1.0
    prior = CovisMap(valid=np.ones_like(prior_map, bool), raw=prior_map, refined=prior_map)
    kp = np.array([[5.0, 5.0], [15.0, 5.0], [25.0, 5.0], [35.0, 5.0], [36.0, 5.0], [24.0, 5.0]])
    scores = np.array([9.0, 8.0, 7.0, 1.0, 2.0, 0.5])  # a = 0, 0.3, 0.7, 1, 1, 0.7
    paper = select_deco(kp, scores, prior, CovisConfig(top_k=6))
    # eq. 9: the salient point on the slope (a 0.7, rho 0.8) beats the weak level ones
    assert paper.indices.tolist()[:3] == [2, 4, 1]
    # other evidence of co-visibility (a first pass's inliers) overrides the prior: a = 1
    vouched = select_deco(kp, scores, prior, CovisConfig(top_k=6), covisible=np.array([0]))
    assert vouched.covis[0] == 1.0 and vouched.indices[0] == 0 and vouched.covis[1] == pytest.approx(0.3)
    # ... where the prior does not call it a wall: below covisible_min the prior's a stands
    vetted = select_deco(kp, scores, prior, CovisConfig(top_k=6), covisible=np.array([0, 1, 2]), covisible_min=0.5)
    assert vetted.covis[[0, 1]].tolist() == [0.0, pytest.approx(0.3)] and vetted.covis[2] == 1.0
    assert vetted.indices[0] == 2


def _corner_of_two_walls(intr):
    # Level camera looking North-East at a building corner: two walls, no ground.
    att = Attitude(45.0, 0.0, 0.0)
    planes = [
        ((1, 0, 0), 100.0, lambda p: p[..., 1] <= 100.0),  # wall x = 100, facing West
        ((0, 1, 0), 100.0, lambda p: p[..., 0] <= 100.0),  # wall y = 100, facing South
    ]
    return cast_planes(intr, att, (0.0, 0.0, 0.0), planes)


def test_dominant_plane_gravity_on_ground_dominated_cloud():
    intr = make_intrinsics()
    att = Attitude(0.0, 50.0, 3.0)
    R = camera_to_world(att)
    planes = [((0, 0, 1), 0.0, lambda p: p[..., 1] <= 180.0), ((0, 1, 0), 180.0, lambda p: p[..., 2] >= 0)]
    depth, label = cast_planes(intr, att, (0.0, 0.0, 120.0), planes)
    assert (label == 0).mean() > 0.6
    est = dominant_plane_gravity(depth, intr)
    assert angle_between_deg(est.gravity_cam, R.T @ [0, 0, -1]) < 2.0
    assert est.confidence > 0.3


def test_dominant_plane_gravity_is_unsure_on_two_equal_walls():
    intr = make_intrinsics()
    depth, label = _corner_of_two_walls(intr)
    assert abs((label == 0).mean() - (label == 1).mean()) < 0.05
    est = dominant_plane_gravity(depth, intr)
    assert est.confidence < 0.1
    ground = dominant_plane_gravity(*_ground_only(intr))
    assert ground.confidence > 0.9


def _ground_only(intr):
    att = Attitude(0.0, 60.0, 0.0)
    depth, _ = cast_planes(intr, att, (0.0, 0.0, 100.0), [((0, 0, 1), 0.0, lambda p: np.ones(p.shape[:-1], bool))])
    return depth, intr


@pytest.mark.parametrize("kwargs", [dict(delta=0), dict(kernel_size=4), dict(lam=-1.0), dict(top_k=0)])
def test_invalid_params(kwargs):
    with pytest.raises(ValueError):
        CovisConfig(**kwargs)
