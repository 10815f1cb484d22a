"""LazyFeatures: candidates described when a subset is taken, each at most once per
view, in the shape and order Features promises."""

import numpy as np
import pytest

from deco_core.models.features import Features, LazyFeatures, fresh_view


class Describer:
    """Descriptor i is (i, i, i): which candidates were described is visible."""

    def __init__(self):
        self.calls = []

    def __call__(self, indices):
        self.calls.append(np.asarray(indices).tolist())
        return np.repeat(np.asarray(indices, np.float32)[:, None], 3, axis=1)


def lazy(n=10):
    describe = Describer()
    xy = np.arange(2 * n, dtype=np.float32).reshape(n, 2)
    return LazyFeatures(xy, np.linspace(1, 0, n, dtype=np.float32), (64, 48), describe, 3), describe


def test_subset_describes_only_the_new_candidates_once():
    f, describe = lazy()
    a = f.subset(np.array([4, 1, 4]))
    assert isinstance(a, Features) and describe.calls == [[1, 4]]
    np.testing.assert_array_equal(a.descriptors[:, 0], [4, 1, 4])
    np.testing.assert_array_equal(a.keypoints_xy, f.keypoints_xy[[4, 1, 4]])
    b = f.subset(np.array([1, 2]))
    assert describe.calls == [[1, 4], [2]] and f.num_described == 3
    np.testing.assert_array_equal(b.descriptors[:, 0], [1, 2])


def test_a_boolean_mask_and_all_descriptors():
    f, describe = lazy(5)
    mask = np.array([True, False, True, False, False])
    np.testing.assert_array_equal(f.subset(mask).descriptors[:, 0], [0, 2])
    np.testing.assert_array_equal(f.descriptors[:, 0], np.arange(5))
    assert describe.calls == [[0, 2], [1, 3, 4]]


def test_a_view_shares_the_detection_but_describes_for_itself():
    f, describe = lazy()
    f.subset(np.array([0, 1]))
    v = fresh_view(f)
    assert v is not f and v.num_described == 0 and v.keypoints_xy is f.keypoints_xy
    v.subset(np.array([1]))
    assert describe.calls == [[0, 1], [1]]
    whole = Features(np.zeros((2, 2), np.float32), np.ones(2, np.float32), np.zeros((2, 3), np.float32), (4, 4))
    assert fresh_view(whole) is whole


def test_relocated_keeps_scores_and_describer():
    f, describe = lazy(4)
    moved = f.relocated(f.keypoints_xy * 2, (128, 96))
    assert moved.image_size == (128, 96) and moved.scores is f.scores
    np.testing.assert_array_equal(moved.subset(np.array([3])).keypoints_xy, [[12, 14]])
    assert describe.calls == [[3]]


def test_a_describer_of_the_wrong_shape_is_an_error_and_bad_inputs_are_refused():
    f = LazyFeatures(np.zeros((3, 2), np.float32), np.ones(3, np.float32), (8, 8),
                     lambda idx: np.zeros((len(idx), 5), np.float32), 3)
    with pytest.raises(ValueError, match=r"\(1, 5\), expected \(1, 3\)"):
        f.subset(np.array([0]))
    with pytest.raises(ValueError, match="scores must be"):
        LazyFeatures(np.zeros((3, 2), np.float32), np.ones(2, np.float32), (8, 8), None, 3)
