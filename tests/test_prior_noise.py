"""The simulated estimator prior: per-frame yaw signs for independent trials, one sign
for a flight when the heading error is an IMU's bias; and the scene's recorded
position priors (--prior-source scene) in place of the drawn offset."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from deco_core.attitude import Attitude
from deco_tools.dataset import PositionPrior
from deco_tools.evaluate import PriorNoise, noisy_prior, prior_sigma_m, require_recorded_priors


def _records(n, prior=False):
    return [SimpleNamespace(id=i, position_enu=np.array([i * 2.4, 0.0, 100.0]), attitude=Attitude(10.0, 50.0, 0.0),
                            prior=PositionPrior(np.array([i * 2.4 + 31.5, -12.25, 104.0]), 2.0 + i, "gnss")
                            if prior else None)
            for i in range(n)]


def test_per_frame_signs_vary_and_a_constant_bias_does_not():
    per_frame = {round(noisy_prior(r, PriorNoise(10.0, 5.0))[1].yaw - 10.0, 6) for r in _records(20)}
    assert per_frame == {-5.0, 5.0}
    constant = {round(noisy_prior(r, PriorNoise(10.0, 5.0, yaw_mode="constant"))[1].yaw - 10.0, 6)
                for r in _records(20)}
    assert len(constant) == 1 and constant <= {-5.0, 5.0}
    # the position draw is the same either way
    for r in _records(5):
        np.testing.assert_array_equal(noisy_prior(r, PriorNoise(10.0, 5.0))[0],
                                      noisy_prior(r, PriorNoise(10.0, 5.0, yaw_mode="constant"))[0])


def test_an_unknown_yaw_mode_is_refused():
    with pytest.raises(ValueError, match="yaw_mode must be one of per_frame, constant"):
        PriorNoise(yaw_mode="sometimes")


def test_a_scene_prior_is_the_recorded_position_and_sigma_with_the_yaw_error():
    records = _records(6, prior=True)
    for r in records:
        position, att = noisy_prior(r, PriorNoise(yaw_deg=5.0, source="scene"))
        np.testing.assert_array_equal(position, r.prior.position_enu)
        assert abs(att.yaw - 10.0) == 5.0 and att.pitch == 50.0
        assert prior_sigma_m(r, PriorNoise(sigma_m=7.0, source="scene")) == r.prior.sigma_m
        # the same yaw draw as the truth's prior: only the position source differs
        assert att == noisy_prior(r, PriorNoise(10.0, 5.0))[1]
        assert prior_sigma_m(r, PriorNoise(sigma_m=7.0)) == 7.0
    position, _ = noisy_prior(records[0], PriorNoise(10.0))
    assert np.hypot(*(position - records[0].position_enu)[:2]) == 10.0


def test_a_scene_prior_must_be_recorded_and_alone():
    record = _records(1)[0]
    with pytest.raises(ValueError, match="frame 0 has no recorded 'prior'"):
        noisy_prior(record, PriorNoise(source="scene"))
    scene = SimpleNamespace(info=SimpleNamespace(root=Path("/data/flight")))
    records = _records(3, prior=True) + _records(9)[3:]
    require_recorded_priors(scene, records[:3])
    with pytest.raises(ValueError, match=r"^/data/flight/frames\.jsonl: frame\(s\) 3, 4, 5, 6, 7 and 1 more have no "
                                         r"'prior'"):
        require_recorded_priors(scene, records)
    with pytest.raises(ValueError, match="prior source must be one of truth, scene, got 'gps'"):
        PriorNoise(source="gps")
    with pytest.raises(ValueError, match="--prior-offset-m applies to --prior-source truth"):
        PriorNoise(offset_m=5.0, source="scene")
