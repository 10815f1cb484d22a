"""Truncated, quantised and split model variants: exported into the same cache under
their own keys, loaded through the same runtime classes, and still matching a real
photograph (or, split, giving the single graph's features to float rounding). The fixture exports
what is missing (LightGlue-ALIKED cut to 5 layers, the int8 ALIKED detector, ALIKED's
keypoints and descriptors graphs), a no-op when current."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from deco_core.models import registry
from deco_core.models.detectors import OnnxDetector
from deco_core.models.matchers import LightGlueMatcher
from deco_core.models.session import SessionConfig
from deco_tools import model_export as exporting
from deco_tools import model_quantize
from deco_tools.export import parity

pytestmark = pytest.mark.models

HOMOGRAPHY = np.array([[0.92, 0.10, 30.0], [-0.08, 0.97, 25.0], [1.5e-4, -5e-5, 1.0]])
CONFIG = SessionConfig(("cpu",))


@pytest.fixture(scope="module")
def models() -> registry.ModelRegistry:
    reg = registry.ModelRegistry()
    exporting.ensure_exported(["lightglue-aliked"], reg=reg, layers=5)
    exporting.ensure_exported(["aliked-n16"], reg=reg, precision="int8")
    exporting.ensure_exported(["aliked-n16", "aliked-t16"], reg=reg, split=True)
    return reg


@pytest.fixture(scope="module")
def photo_pair() -> tuple[np.ndarray, np.ndarray]:
    from skimage import data

    image = cv2.resize(data.astronaut(), (640, 480), interpolation=cv2.INTER_AREA)
    return image, cv2.warpPerspective(image, HOMOGRAPHY, (640, 480), flags=cv2.INTER_LINEAR)


def _corner_error(detector, matcher, photo_pair) -> tuple[int, float]:
    f0, f1 = (detector.detect(im) for im in photo_pair)
    f0, f1 = (f.subset(np.arange(min(1024, len(f)))) for f in (f0, f1))
    m = matcher.match(f0, f1)
    src, dst = f0.keypoints_xy[m.indices[:, 0]], f1.keypoints_xy[m.indices[:, 1]]
    estimate, inliers = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
    corners = np.array([[0, 0], [639, 0], [639, 479], [0, 479]], np.float64)[:, None]
    error = np.linalg.norm(cv2.perspectiveTransform(corners, estimate) - cv2.perspectiveTransform(corners, HOMOGRAPHY),
                           axis=2)
    return int(inliers.sum()), float(error.mean())


def test_variants_have_their_own_files_and_manifest_options(models):
    full = models.resolve("lightglue-aliked")
    cut = models.resolve("lightglue-aliked", layers=5)
    quant = models.resolve("aliked-n16", precision="int8")
    assert cut.path != full.path and cut.path.name.startswith("lightglue-aliked-l5-")
    assert cut.manifest["options"] == {"layers": 5}
    assert cut.manifest["parity"]["against"] == "the 5-layer export module"
    assert quant.manifest["options"] == {"num_keypoints": 4096, "precision": "int8"}
    assert quant.manifest["quantization"]["parity"]["retained"] >= model_quantize.MIN_RETAINED
    assert quant.manifest["quantization"]["from_sha256"] == models.resolve("aliked-n16").manifest["sha256_onnx"]
    assert quant.path.stat().st_size < 0.6 * models.resolve("aliked-n16").path.stat().st_size


def test_truncated_lightglue_loads_through_the_runtime_and_recovers_the_homography(models, photo_pair):
    detector = OnnxDetector.from_registry("aliked-n16", config=CONFIG, reg=models)
    matcher = LightGlueMatcher.from_registry("lightglue-aliked", config=CONFIG, reg=models, layers=5)
    inliers, error = _corner_error(detector, matcher, photo_pair)
    assert inliers > 100 and error < 2.0, (inliers, error)


def test_int8_detector_loads_through_the_runtime_and_recovers_the_homography(models, photo_pair):
    detector = OnnxDetector.from_registry("aliked-n16", config=CONFIG, reg=models, precision="int8")
    matcher = LightGlueMatcher.from_registry("lightglue-aliked", config=CONFIG, reg=models)
    inliers, error = _corner_error(detector, matcher, photo_pair)
    assert inliers > 100 and error < 2.0, (inliers, error)


def test_split_graphs_have_their_own_files_and_the_pair_passed_parity(models):
    full = models.resolve("aliked-n16")
    keypoints, descriptors = models.split_export(full)
    assert keypoints.manifest["options"] == {"num_keypoints": 4096, "part": "keypoints"}
    assert descriptors.manifest["options"] == {"num_keypoints": 4096, "part": "descriptors"}
    assert len({full.path, keypoints.path, descriptors.path}) == 3
    for entry in (keypoints, descriptors):
        for image in ("image0", "image1"):
            assert entry.manifest["parity"][image]["keypoints"] == 4096
            assert entry.manifest["parity"][image]["max_descriptor_error"] < 1e-4


@pytest.mark.parametrize(("name", "shape"), [("aliked-n16", (384, 512)), ("aliked-n16", (512, 512)),
                                           ("aliked-n16", (467, 633)), ("aliked-n16", (288, 384)),
                                           ("aliked-t16", (467, 633)), ("aliked-t16", (288, 384))])
def test_split_detector_describes_only_what_is_taken_and_as_the_single_graph(models, photo_pair, name, shape):
    """Camera-sized, tile-sized, odd-sized (padded) and tracked-frame inputs, keeping the
    best 3072 of 4096. The keypoints graph sums the score head's first convolution over
    the branches before upsampling them (the single graph after), so the scores agree
    to float rounding, and where two neighbours tie one may take the other's place: the
    export's own parity rule (parity.compare_detector)."""
    image = cv2.resize(photo_pair[1], shape[::-1], interpolation=cv2.INTER_AREA)
    single = OnnxDetector.from_registry(name, 3072, CONFIG, models)
    split = OnnxDetector.from_registry(name, 3072, CONFIG, models, split=True)
    assert split.splits and not single.splits
    whole = single.detect(image)
    lazy = split.detect_candidates(image)
    assert len(lazy) == len(whole) == 3072 and lazy.num_described == 0
    taken = np.random.default_rng(0).choice(3072, 300, replace=False)
    part = lazy.subset(taken)
    assert lazy.num_described == 300
    np.testing.assert_array_equal(part.keypoints_xy, lazy.keypoints_xy[taken])
    every = split.detect_candidates(image).subset(np.arange(3072))
    agreement = parity.compare_detector(every.keypoints_xy, every.scores, every.descriptors, np.ones(3072, bool),
                                        whole.keypoints_xy, whole.scores, whole.descriptors)
    assert agreement.tie_swaps <= 3 and agreement.max_keypoint_error_px < 1e-3
    assert agreement.max_descriptor_error < 1e-5
    np.testing.assert_allclose(part.descriptors, every.descriptors[taken], atol=1e-6)
    # the single graph is still there for map tiles, where every keypoint is kept
    np.testing.assert_array_equal(split.detect(image).keypoints_xy, whole.keypoints_xy)


def test_models_bench_times_the_split_detector_beside_the_single_graph(models):
    from deco_tools import model_bench

    rows = model_bench.run(models, 3072, 1, 0, ["aliked-n16"])
    variants = [(r["variant"], r["input"]) for r in rows]
    assert variants == [("fp32", "640x480 image, K=3072"), ("fp32", "1024x768 image, K=3072"),
                        ("split, 512 described", "384x288 image, K=3072"),
                        ("split, 512 described", "640x480 image, K=3072"),
                        ("split, 512 described", "1024x768 image, K=3072")]
    assert all(r["providers"] == "CPUExecutionProvider" and r["median_s"] > 0 for r in rows)
