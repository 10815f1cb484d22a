import numpy as np
import pytest

from deco_tools.metrics import FrameOutcome, horizontal_error, summarize


def test_summary_counts_failures_in_denominator():
    outcomes = [
        FrameOutcome(True, (0.5, 0.0), (0.0, 0.0), True, 0.5),   # 0.5 m
        FrameOutcome(True, (2.0, 0.0), (0.0, 0.0), True, 0.3),   # 2.0 m
        FrameOutcome(True, (3.0, 4.0), (0.0, 0.0), True, 0.1),   # 5.0 m
        FrameOutcome(False, None, (0.0, 0.0), True, 0.1),        # PnP ran, rejected
        FrameOutcome(False, None, (0.0, 0.0), False),            # never reached PnP
    ]
    s = summarize(outcomes)
    assert s.frames == 5 and s.localized == 3
    assert s.t1 == pytest.approx(20.0)
    assert s.t3 == pytest.approx(40.0)
    assert s.inlier_ratio == pytest.approx(100 * (0.5 + 0.3 + 0.1 + 0.1) / 4)
    assert s.median_error_m == pytest.approx(2.0)
    assert s.percentiles_m[90] == pytest.approx(np.percentile([0.5, 2.0, 5.0], 90))


def test_threshold_is_inclusive_and_horizontal_only():
    assert horizontal_error((1.0, 0.0, 50.0), (0.0, 0.0, 0.0)) == pytest.approx(1.0)
    s = summarize([FrameOutcome(True, (1.0, 0.0), (0.0, 0.0), True, 1.0)])
    assert s.t1 == 100.0


def test_empty_and_all_failed():
    s = summarize([])
    assert s.frames == 0 and np.isnan(s.t1)
    s = summarize([FrameOutcome(False, truth_xy=(0, 0))] * 3)
    assert s.t3 == 0.0 and np.isnan(s.inlier_ratio) and np.isnan(s.median_error_m)


def test_covariance_consistency():
    cov = np.diag([1.0, 4.0])
    outcomes = [
        FrameOutcome(True, (0.5, 0.0), (0.0, 0.0), True, 0.5, cov),   # d2 = 0.25
        FrameOutcome(True, (0.0, 3.0), (0.0, 0.0), True, 0.5, cov),   # d2 = 2.25
        FrameOutcome(True, (3.0, 0.0), (0.0, 0.0), True, 0.5, cov),   # d2 = 9
        FrameOutcome(True, (0.1, 0.0), (0.0, 0.0), True, 0.5, None),  # no covariance
    ]
    s = summarize(outcomes)
    assert s.within_1sigma == pytest.approx(100 / 3)
    assert s.within_2sigma == pytest.approx(200 / 3)
