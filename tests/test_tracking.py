"""The pose track that DSM renders are made from once the localizer has fixed a
frame: a constant-velocity filter over the fixes, the heading error the last fix measured in
the attitude prior, and a track that forgets stale or out-of-order fixes."""

import numpy as np
import pytest

from deco_core.attitude import Attitude, camera_to_world
from deco_core.tracking import PoseTrack, TrackedFix, TrackingConfig, yaw_correction

S = 1_000_000_000


def fix(t_s, position, attitude_true, attitude_prior, sigma=0.5):
    return TrackedFix(int(t_s * S), np.array(position, float), camera_to_world(attitude_true), sigma, attitude_prior)


def test_two_fixes_carry_the_position_at_their_velocity():
    track = PoseTrack(TrackingConfig(drift_m_per_s=1.5))
    att = Attitude(30.0, 45.0, 2.0)
    track.add(fix(10.0, [0, 0, 100], att, att))
    track.add(fix(11.0, [12, -5, 101], att, att))
    carried = track.predict(int(12.5 * S), att)
    # the speed before the second fix is unknown (sigma max_speed_mps / 2): their velocity
    np.testing.assert_allclose(carried.position, [30, -12.5, 102.5], atol=0.05)
    assert carried.fixes == 2 and carried.age_s == pytest.approx(1.5)
    assert carried.sigma_m >= 0.5 + 1.5 * 1.5  # never below the linear growth the gates were tuned with


def test_the_filter_carries_noisy_fixes_better_than_the_last_two():
    """Fixes at 5 Hz along a straight line at 12 m/s, each up to a metre off: the
    velocity of the last two is metres per second off, the filter's is not."""
    rng = np.random.default_rng(7)
    att = Attitude(90.0, 50.0, 0.0)
    filtered, two_point = [], []
    track = PoseTrack(TrackingConfig(acceleration_mps2=2.0, fix_sigma_floor_m=0.5))
    fixes = []
    for i in range(40):
        t = 0.2 * i
        truth = np.array([12.0 * t, 3.0, 120.0])
        if i >= 5:
            later = np.array([12.0 * (t + 0.4), 3.0, 120.0])
            (t0, p0), (t1, p1) = fixes[-2], fixes[-1]
            two_point.append(np.linalg.norm(p1 + (p1 - p0) / (t1 - t0) * (t + 0.4 - t1) - later))
            filtered.append(np.linalg.norm(track.predict(int((t + 0.4) * S), att).position - later))
        noisy = truth + np.append(rng.normal(0.0, 0.4, 2), 0.0)
        fixes.append((t, noisy))
        track.add(fix(t, noisy, att, att, sigma=0.4))
    assert np.median(filtered) < 0.5 * np.median(two_point)
    assert max(filtered) < 2.0 < max(two_point)


@pytest.mark.parametrize("pitch", [30.0, 60.0, 89.0])
def test_the_heading_error_measured_at_the_fix_turns_the_next_attitude(pitch):
    track = PoseTrack()
    # the attitude prior reads 4 degrees less yaw than the camera really has
    track.add(fix(1.0, [0, 0, 100], Attitude(104.0, pitch, 1.0), Attitude(100.0, pitch, 1.0)))
    carried = track.predict(int(1.5 * S), Attitude(120.0, pitch, -2.0))
    np.testing.assert_allclose(camera_to_world(carried.attitude), camera_to_world(Attitude(124.0, pitch, -2.0)),
                               atol=1e-9)


def test_yaw_correction_is_a_turn_about_the_vertical_with_the_attitude_convention():
    R = yaw_correction(camera_to_world(Attitude(10.0, 40.0, 0.0)), camera_to_world(Attitude(0.0, 40.0, 0.0)))
    np.testing.assert_allclose(R[2], [0, 0, 1], atol=1e-12)
    # yaw is clockwise from north: +10 deg of yaw turns north towards east
    np.testing.assert_allclose(R @ [0, 1, 0], [np.sin(np.radians(10)), np.cos(np.radians(10)), 0], atol=1e-12)


def test_one_fix_is_held_still_and_a_stale_one_is_not_carried():
    track = PoseTrack(TrackingConfig(max_age_s=3.0))
    att = Attitude(0.0, 50.0, 0.0)
    track.add(fix(5.0, [1, 2, 3], att, att))
    np.testing.assert_allclose(track.predict(int(6 * S), att).position, [1, 2, 3])
    assert track.predict(int(8.5 * S), att) is None


def test_a_stamp_before_the_last_fix_empties_the_track():
    track = PoseTrack()
    att = Attitude(0.0, 50.0, 0.0)
    track.add(fix(5.0, [0, 0, 100], att, att))
    track.add(fix(6.0, [5, 0, 100], att, att))
    assert track.predict(int(4 * S), att) is None          # a replayed bag or a clock jump
    assert track.predict(int(6.5 * S), att) is None        # nothing left
    track.add(fix(7.0, [0, 0, 100], att, att))
    track.add(fix(3.0, [9, 9, 100], att, att))             # out of order: starts over from it
    np.testing.assert_allclose(track.predict(int(3.5 * S), att).position, [9, 9, 100])


def test_a_velocity_faster_than_the_vehicle_flies_is_not_carried():
    """Two fixes 100 m apart in 1 s: one of them is wrong, so the prediction holds the
    last one still with the single fix's sigma (tracking.max_speed_mps)."""
    track = PoseTrack(TrackingConfig(max_speed_mps=30.0, drift_m_per_s=1.5))
    att = Attitude(0.0, 50.0, 0.0)
    track.add(fix(1.0, [0, 0, 100], att, att))
    track.add(fix(2.0, [100, 0, 100], att, att))
    carried = track.predict(int(2.2 * S), att)
    np.testing.assert_allclose(carried.position, [100, 0, 100])
    assert carried.fixes == 1 and carried.sigma_m == pytest.approx(0.5 + 30.0 * 0.2)
    track.add(fix(2.2, [103, 0, 100], att, att))
    carried = track.predict(int(2.4 * S), att)
    assert carried.fixes == 2 and 0.5 + 1.5 * 0.2 <= carried.sigma_m < 0.5 + 30.0 * 0.2
    # two fixes 0.2 s apart, each 0.5 m uncertain: 15 m/s measured, 14 m/s believed
    np.testing.assert_allclose(carried.position, [106, 0, 100], atol=0.3)


def test_a_displaced_track_predicts_the_displaced_pose():
    track = PoseTrack()
    att = Attitude(40.0, 60.0, 0.0)
    track.add(fix(1.0, [0, 0, 100], att, att))
    track.add(fix(2.0, [10, 0, 100], att, att))
    track.displace(np.array([0.0, 20.0, 0.0]), 30.0)
    carried = track.predict(int(3 * S), att)
    np.testing.assert_allclose(carried.position, [20, 20, 100], atol=0.05)
    # the heading measured at the fix turns by the injected 30 degrees
    np.testing.assert_allclose(camera_to_world(carried.attitude), camera_to_world(Attitude(70.0, 60.0, 0.0)),
                               atol=1e-9)
    assert track.age_s(int(3 * S)) == pytest.approx(1.0) and PoseTrack().age_s(0) is None


def test_a_fix_the_track_cannot_explain_restarts_it_from_the_last_two():
    """A relocalized fix 6 m off the filter's prediction (the track was wrong: an injected
    displacement): the filter restarts from that fix with the speed it had learnt,
    instead of averaging the wrong position in."""
    track = PoseTrack(TrackingConfig(max_innovation_m=5.0))
    att = Attitude(0.0, 50.0, 0.0)
    for i in range(10):
        track.add(fix(0.2 * i, [10.0 * 0.2 * i, 0, 100], att, att))
    track.displace(np.array([6.0, 0.0, 0.0]), 0.0)
    track.add(fix(2.0, [20.0, 0, 100], att, att))      # the truth: 6 m behind the displaced track
    track.add(fix(2.2, [22.0, 0, 100], att, att))
    carried = track.predict(int(2.4 * S), att)
    assert carried.fixes == 2
    np.testing.assert_allclose(carried.position, [24, 0, 100], atol=0.1)


def test_a_vertical_jump_beyond_the_vehicle_speed_restarts_the_track():
    track = PoseTrack(TrackingConfig(max_speed_mps=30.0))
    att = Attitude(0.0, 50.0, 0.0)
    for i in range(5):
        track.add(fix(0.2 * i, [2.0 * i, 0, 100], att, att))
    track.add(fix(1.0, [10.0, 0, 300], att, att))      # 200 m up in 0.2 s
    assert track.predict(int(1.2 * S), att).fixes == 1
