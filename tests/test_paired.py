"""Paired statistics of two rows on the same frames (deco_tools.paired)."""

import math

import numpy as np
import pytest

from deco_tools.metrics import FrameOutcome, summarize
from deco_tools.paired import compare, format_comparison, sign_test_p


def outcome(error_m: float | None, ratio: float | None = 0.5) -> FrameOutcome:
    if error_m is None:
        return FrameOutcome(False, None, (0.0, 0.0), reached_pnp=ratio is not None,
                            inlier_ratio=ratio if ratio is not None else float("nan"))
    return FrameOutcome(True, (error_m, 0.0), (0.0, 0.0), reached_pnp=True, inlier_ratio=ratio)


def test_sign_test_is_the_exact_binomial():
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(8, 1) == pytest.approx(2 * (1 + 9) / 2 ** 9)
    assert sign_test_p(1, 8) == sign_test_p(8, 1)
    assert sign_test_p(5, 5) == 1.0
    assert sign_test_p(20, 0) == pytest.approx(2 / 2 ** 20)
    assert sign_test_p(6, 0) == pytest.approx(math.comb(6, 0) * 2 / 64)


def test_counts_and_observed_differences_match_the_summaries():
    rng = np.random.default_rng(3)
    first = [outcome(float(e), float(r)) for e, r in zip(rng.uniform(0, 5, 60), rng.uniform(0.3, 0.8, 60))]
    second = [outcome(max(0.0, o.estimate_xy[0] - 0.8), o.inlier_ratio + 0.05) for o in first]
    second[0] = outcome(None, None)
    c = compare(first, second, bootstrap=500)
    s1, s2 = summarize(first), summarize(second)
    assert c.t1_diff.estimate == pytest.approx(s2.t1 - s1.t1)
    assert c.t3_diff.estimate == pytest.approx(s2.t3 - s1.t3)
    assert c.inlier_ratio_diff.estimate == pytest.approx(s2.inlier_ratio - s1.inlier_ratio)
    e1 = np.array([o.estimate_xy[0] for o in first])
    e2 = np.array([np.inf] + [o.estimate_xy[0] for o in second[1:]])
    for k in c.counts:
        assert k.wins == int(np.sum((e2 <= k.threshold_m) & (e1 > k.threshold_m)))
        assert k.losses == int(np.sum((e1 <= k.threshold_m) & (e2 > k.threshold_m)))
        assert k.p_value == pytest.approx(sign_test_p(k.wins, k.losses))
    # A systematic 0.8 m gain on 60 frames is outside noise; the interval holds the estimate.
    assert c.t1_diff.excludes_zero and c.t1_diff.low <= c.t1_diff.estimate <= c.t1_diff.high
    assert c.inlier_ratio_diff.low == pytest.approx(5.0, abs=1.0)


def test_identical_rows_differ_by_nothing_and_noise_is_not_a_gain():
    first = [outcome(e) for e in np.linspace(0.1, 4.0, 40)]
    same = compare(first, list(first), bootstrap=300)
    assert same.t1_diff == same.t1_diff.__class__(0.0, 0.0, 0.0)
    assert all(k.wins == k.losses == 0 and k.p_value == 1.0 for k in same.counts)
    # One frame better, one worse: no evidence either way.
    swapped = list(first)
    swapped[0], swapped[-1] = outcome(3.5), outcome(0.5)
    c = compare(first, swapped, bootstrap=300)
    assert c.counts[0].wins == 1 and c.counts[0].losses == 1 and c.counts[0].p_value == 1.0
    assert not c.t1_diff.excludes_zero
    assert "@1 m +1/-1 (p=1)" in format_comparison("deco", c)


def test_the_bootstrap_is_seeded_and_refuses_unpaired_rows():
    rng = np.random.default_rng(0)
    a = [outcome(float(e)) for e in rng.uniform(0, 4, 30)]
    b = [outcome(float(e)) for e in rng.uniform(0, 4, 30)]
    assert compare(a, b, seed=7) == compare(a, b, seed=7)
    with pytest.raises(ValueError, match="same frames"):
        compare(a, b[:-1])
    with pytest.raises(ValueError, match="at least 100"):
        compare(a, b, bootstrap=10)


def test_the_json_form_reads_back():
    from deco_tools.bench import _json_safe
    from deco_tools.paired import comparison_from_json

    rng = np.random.default_rng(1)
    a = [outcome(float(e)) for e in rng.uniform(0, 4, 30)]
    b = [outcome(float(e)) if i % 3 else outcome(None, None) for i, e in enumerate(rng.uniform(0, 4, 30))]
    c = compare(a, b, bootstrap=200)
    back = comparison_from_json(_json_safe(c.to_json()))
    assert format_comparison("x", back) == format_comparison("x", c)
