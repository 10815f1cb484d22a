"""int8 dynamic quantisation of an exported model, kept only where it keeps the matches.

onnxruntime's dynamic quantisation stores the MatMul / Conv weights as int8 and
quantises activations per call, so it needs no calibration data. Whether a model
survives it is measured, not assumed: on the exporter's parity pair (a photograph
and a known homography warp of it) the quantised model must keep at least
MIN_RETAINED of the geometrically correct matches the fp32 pipeline finds (the
other half of the pair stays fp32).
"""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deco_core.models import registry
from deco_core.models.detectors import OnnxDetector
from deco_core.models.features import Features
from deco_core.models.matchers import LightGlueMatcher

LOG = logging.getLogger(__name__)
MIN_RETAINED = 0.95
CORRECT_PX = 3.0
PARITY_POINTS = 1024


class QuantizationError(RuntimeError):
    """The quantised model lost too many matches, or could not be written."""


@dataclass(frozen=True)
class MatchParity:
    correct_fp32: int
    correct_int8: int
    identical: int
    """int8 matches that are exactly the fp32 ones (matcher only; 0 for detectors)."""

    @property
    def retained(self) -> float:
        return self.correct_int8 / self.correct_fp32 if self.correct_fp32 else 0.0


def _parity_pair():
    from deco_tools.export.parity import parity_images

    image0, image1 = parity_images()
    homography = np.array([[0.95, 0.08, 20.0], [-0.06, 1.02, 10.0], [1e-5, 2e-5, 1.0]])
    return image0, image1, homography


def _correct(f0: Features, f1: Features, pairs: np.ndarray, homography: np.ndarray) -> int:
    if len(pairs) == 0:
        return 0
    p0 = np.column_stack([f0.keypoints_xy[pairs[:, 0]], np.ones(len(pairs))]) @ homography.T
    p1 = f1.keypoints_xy[pairs[:, 1]]
    return int(np.sum(np.linalg.norm(p0[:, :2] / p0[:, 2:] - p1, axis=1) < CORRECT_PX))


def measure(fp32_detector: Path, fp32_matcher: Path, int8_path: Path, kind: str, name: str) -> MatchParity:
    """Correct matches of the fp32 pair and of the pair with the int8 model swapped in."""
    image0, image1, homography = _parity_pair()

    def features(path: Path) -> tuple[Features, Features]:
        det = OnnxDetector(str(path), name)
        out = []
        for image in (image0, image1):
            f = det.detect(image)
            out.append(f.subset(np.arange(min(PARITY_POINTS, len(f)))))
        return out[0], out[1]

    f0, f1 = features(fp32_detector)
    base = LightGlueMatcher(str(fp32_matcher)).match(f0, f1).indices
    if kind == "detector":
        q0, q1 = features(int8_path)
        pairs = LightGlueMatcher(str(fp32_matcher)).match(q0, q1).indices
        return MatchParity(_correct(f0, f1, base, homography), _correct(q0, q1, pairs, homography), 0)
    pairs = LightGlueMatcher(str(int8_path)).match(f0, f1).indices
    identical = len({tuple(p) for p in base.tolist()} & {tuple(p) for p in pairs.tolist()})
    return MatchParity(_correct(f0, f1, base, homography), _correct(f0, f1, pairs, homography), identical)


def quantize(fp32: registry.ModelEntry, out: Path, detector: registry.ModelEntry,
             matcher: registry.ModelEntry) -> dict:
    """Write the int8 model of ``fp32`` to ``out`` when parity holds; the manifest
    entry's extra fields. ``detector`` and ``matcher``: the fp32 pair it is judged in."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    start = time.monotonic()
    kind = registry.spec(fp32.name).kind
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        staged = Path(tmp) / out.name
        quantize_dynamic(str(fp32.path), str(staged), weight_type=QuantType.QInt8)
        parity = measure(detector.path, matcher.path, staged, kind, detector.name)
        if parity.retained < MIN_RETAINED:
            raise QuantizationError(
                f"{fp32.name}: int8 keeps {parity.correct_int8} of {parity.correct_fp32} correct matches "
                f"({parity.retained:.1%} < {MIN_RETAINED:.0%}); not written")
        staged.replace(out)
    LOG.info("%s: int8 keeps %d of %d correct matches (%.1f%%)", fp32.name, parity.correct_int8,
             parity.correct_fp32, 100 * parity.retained)
    return {
        "quantization": {
            "method": "onnxruntime.quantization.quantize_dynamic, weights QInt8",
            "from": fp32.path.name, "from_sha256": fp32.manifest.get("sha256_onnx"),
            "parity": {"correct_fp32": parity.correct_fp32, "correct_int8": parity.correct_int8,
                       "retained": round(parity.retained, 4), "identical": parity.identical,
                       "pair": f"{detector.name} + {matcher.name}, parity photograph and its homography warp, "
                               f"{PARITY_POINTS} points, correct within {CORRECT_PX} px"},
            "seconds": round(time.monotonic() - start, 1),
        },
    }
