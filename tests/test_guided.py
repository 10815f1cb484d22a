"""Guided matching for frame-to-map tracking: reference keypoints projected from a
predicted pose, a search radius from the prediction's uncertainty, and matches kept
only when they are the best within the radius, pass the ratio test and are mutual."""

import numpy as np
import pytest

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_core.guided import GuidedMatcher, ProjectedReference, project_reference
from deco_core.models.features import Features

INTR = Intrinsics(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)


def _features(xy, desc):
    xy = np.asarray(xy, np.float32).reshape(-1, 2)
    return Features(xy, np.ones(len(xy), np.float32), np.asarray(desc, np.float32), (640, 480))


def _unit(v):
    v = np.atleast_2d(np.asarray(v, np.float32))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_a_nadir_camera_projects_ground_points_where_the_pinhole_puts_them():
    centre = np.array([10.0, 20.0, 100.0])
    R_wc = camera_to_world(Attitude(0.0, 90.0, 0.0))  # nadir, image up towards north
    points = np.array([[10.0, 20.0, 0.0], [20.0, 20.0, 0.0], [10.0, 30.0, 0.0], [10.0, 20.0, 200.0]])
    p = project_reference(points, R_wc, centre, INTR, position_sigma_m=1.0, attitude_sigma_rad=0.0, sigmas=3.0,
                          floor_px=2.0)
    # 10 m at 100 m depth is 50 px: east is image right, north image up
    np.testing.assert_allclose(p.uv[:3], [[319.5, 239.5], [369.5, 239.5], [319.5, 189.5]], atol=1e-6)
    assert np.all(np.isnan(p.uv[3])) and p.num_visible == 3  # above the camera
    # 1 m at 100 m is 5 px: 3 sigmas + the floor
    np.testing.assert_allclose(p.radius_px[:3], 3.0 * 5.0 + 2.0)


def test_the_radius_grows_with_the_attitude_sigma_and_shrinks_with_depth():
    R_wc = camera_to_world(Attitude(0.0, 90.0, 0.0))
    points = np.array([[0.0, 0.0, 50.0], [0.0, 0.0, 0.0]])
    p = project_reference(points, R_wc, np.array([0.0, 0.0, 100.0]), INTR, 1.0, np.radians(1.0), 1.0, 0.0)
    expected = [np.hypot(500.0 / 50.0, 500.0 * np.radians(1.0)), np.hypot(500.0 / 100.0, 500.0 * np.radians(1.0))]
    np.testing.assert_allclose(p.radius_px, expected)


def test_a_point_outside_the_image_by_more_than_its_radius_is_not_searched():
    R_wc = camera_to_world(Attitude(0.0, 90.0, 0.0))
    # 64 px and 70 px to the right of the image's last column
    points = np.array([[(639.0 - 319.5 + 4.0) / 5.0, 0.0, 0.0], [(639.0 - 319.5 + 70.0) / 5.0, 0.0, 0.0]])
    p = project_reference(points, R_wc, np.array([0.0, 0.0, 100.0]), INTR, 1.0, 0.0, 1.0, 1.0)  # radius 6 px
    assert np.all(np.isfinite(p.uv[0])) and np.all(np.isnan(p.uv[1]))


def test_each_query_keypoint_takes_the_most_similar_reference_within_the_radius():
    rng = np.random.default_rng(3)
    ref_desc = _unit(rng.normal(size=(3, 16)))
    # query 0 is reference 1's descriptor at reference 0's position: out of reach of 1
    query = _features([[100, 100], [300, 300]], [ref_desc[1], ref_desc[2]])
    reference = _features([[0, 0]] * 3, ref_desc)
    projected = ProjectedReference(np.array([[101.0, 100.0], [200.0, 200.0], [302.0, 299.0]]), np.full(3, 5.0))
    m = GuidedMatcher(projected, ratio=1.0).match(query, reference)
    assert m.indices.tolist() == [[0, 0], [1, 2]]


def test_the_ratio_test_drops_a_keypoint_with_two_alike_candidates_and_matches_are_mutual():
    d = _unit(np.eye(4, 16))
    alike = _unit(d[0] + 0.05 * d[1])[0]
    reference = _features([[0, 0]] * 3, np.vstack([d[0], alike, d[2]]))
    projected = ProjectedReference(np.array([[100.0, 100.0], [103.0, 100.0], [300.0, 300.0]]), np.full(3, 10.0))
    # between the two, a little nearer the first
    query = _features([[101, 100]], _unit(d[0] + 0.024 * d[1]))
    assert len(GuidedMatcher(projected, ratio=0.8).match(query, reference)) == 0
    assert GuidedMatcher(projected, ratio=1.0).match(query, reference).indices.tolist() == [[0, 0]]
    # two query keypoints want reference 2: only its own best keeps it
    two = _features([[300, 301], [301, 300]], np.vstack([_unit(d[2] + 0.3 * d[3])[0], d[2]]))
    assert GuidedMatcher(projected, ratio=1.0).match(two, reference).indices.tolist() == [[1, 2]]


def test_nothing_visible_gives_no_match_and_a_mismatched_projection_is_refused():
    reference = _features([[0, 0]] * 2, _unit(np.eye(2, 8)))
    query = _features([[10, 10]], _unit(np.eye(1, 8)))
    hidden = ProjectedReference(np.full((2, 2), np.nan), np.zeros(2))
    assert len(GuidedMatcher(hidden, 0.9).match(query, reference)) == 0
    with pytest.raises(ValueError, match="2 projected reference keypoints for 1"):
        GuidedMatcher(hidden, 0.9).match(query, reference.subset(np.array([0])))
    with pytest.raises(ValueError, match="ratio"):
        GuidedMatcher(hidden, 0.0)


def _dense_matches(projected, ratio, query, reference):
    """The definition, pair by pair over every query and reference keypoint."""
    pairs = []
    uv, radius = projected.uv, projected.radius_px
    q_unit, r_unit = _unit(query.descriptors), _unit(reference.descriptors)
    sims = np.full((len(query), len(reference)), -np.inf)
    for i, xy in enumerate(query.keypoints_xy.astype(np.float64)):
        for j in range(len(reference)):
            if np.all(np.isfinite(uv[j])) and np.sum((xy - uv[j]) ** 2) <= radius[j] ** 2:
                sims[i, j] = float(q_unit[i] @ r_unit[j])
    distance = lambda s: np.sqrt(np.maximum(2.0 - 2.0 * s, 0.0))  # noqa: E731
    for i in range(len(query)):
        order = np.argsort(-sims[i], kind="stable")
        best, second = sims[i, order[0]], sims[i, order[1]]
        if not np.isfinite(best) or (np.isfinite(second) and distance(best) > ratio * distance(second)):
            continue
        j = order[0]
        if np.argmax(sims[:, j]) == i:
            pairs.append([i, j])
    return pairs


@pytest.mark.parametrize("seed", range(6))
def test_the_matches_are_the_definition_s_for_radii_of_every_size(seed):
    # reference keypoints near their query keypoints, others anywhere, hidden ones, and
    # radii from 2 to 60 px: the band of the widest radius must not lose a pair
    rng = np.random.default_rng(seed)
    n_query, n_ref, true = 60, 90, 40
    q_desc = rng.normal(size=(n_query, 16))
    r_desc = rng.normal(size=(n_ref, 16))
    r_desc[:true] = q_desc[:true] + 0.6 * rng.normal(size=(true, 16))
    q_xy = rng.uniform(0, 640, (n_query, 2))
    uv = rng.uniform(0, 640, (n_ref, 2))
    uv[:true] = q_xy[:true] + rng.normal(0.0, 4.0, (true, 2))
    uv[rng.choice(n_ref, 10, replace=False)] = np.nan
    radius = rng.uniform(2.0, 60.0, n_ref)
    projected = ProjectedReference(uv, radius)
    query, reference = _features(q_xy, q_desc), _features(np.zeros((n_ref, 2)), r_desc)
    for ratio in (0.8, 0.95, 1.0):
        got = GuidedMatcher(projected, ratio).match(query, reference).indices.tolist()
        assert got == _dense_matches(projected, ratio, query, reference)
        assert got  # the near true pairs match
