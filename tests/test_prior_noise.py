"""The simulated estimator prior: per-frame yaw signs for independent trials, one sign
for a flight when the heading error is an IMU's bias."""

from types import SimpleNamespace

import numpy as np
import pytest

from deco_core.attitude import Attitude
from deco_tools.evaluate import PriorNoise, noisy_prior


def _records(n):
    return [SimpleNamespace(id=i, position_enu=np.array([i * 2.4, 0.0, 100.0]), attitude=Attitude(10.0, 50.0, 0.0))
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
