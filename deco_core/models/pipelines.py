"""Named feature pipelines: the one registry of detectors, matchers and the pairings
that belong together (as hloc names its extractor + matcher configurations).

A matcher trained for one detector's descriptors silently returns wrong matches on
another's, even when the descriptor sizes agree (ALIKED and DISK are both 128-D), so
a configuration names a pipeline, or a detector and matcher that this module accepts
as a pair. Adding a detector is one entry in DETECTORS (plus its exporter module in
deco_tools/export for an ONNX model); docs/models.md, "Adding a model", walks through it.
"""

from __future__ import annotations

from dataclasses import dataclass

# Candidates fixed when an ONNX detector is exported (`deco models export --num-keypoints`).
EXPORTED_CANDIDATES = 4096


@dataclass(frozen=True)
class DetectorSpec:
    name: str
    backend: str
    """onnx: exported by `deco models export` into the model cache; opencv: built in."""
    descriptor_dim: int
    max_candidates: int
    """The most candidates one image can give: the exported top-K for ONNX models."""
    split: bool = False
    """Its descriptors come from a per-keypoint head, exported also as a graph of its
    own (`deco models export NAME --split`), so only selected keypoints are described."""


@dataclass(frozen=True)
class MatcherSpec:
    name: str
    backend: str
    trained_for: str | None
    """The detector whose descriptors the weights were trained on; None: any detector."""


@dataclass(frozen=True)
class Pipeline:
    name: str
    detector: str
    matcher: str
    description: str
    tracker: str = ""
    """The detector of its tracked frames (frame-to-map tracking matches guided, with no
    matcher, against that detector's own reference tiles); empty: ``detector``."""


DETECTORS: dict[str, DetectorSpec] = {
    "aliked-n16": DetectorSpec("aliked-n16", "onnx", 128, EXPORTED_CANDIDATES, split=True),
    "aliked-t16": DetectorSpec("aliked-t16", "onnx", 64, EXPORTED_CANDIDATES, split=True),
    "disk": DetectorSpec("disk", "onnx", 128, EXPORTED_CANDIDATES),
    "xfeat": DetectorSpec("xfeat", "onnx", 64, EXPORTED_CANDIDATES),
    "sift": DetectorSpec("sift", "opencv", 128, 16384),
}

MATCHERS: dict[str, MatcherSpec] = {
    "lightglue-aliked": MatcherSpec("lightglue-aliked", "onnx", "aliked-n16"),
    "lightglue-disk": MatcherSpec("lightglue-disk", "onnx", "disk"),
    "lighterglue-xfeat": MatcherSpec("lighterglue-xfeat", "onnx", "xfeat"),
    "mnn": MatcherSpec("mnn", "numpy", None),
}

PIPELINES: dict[str, Pipeline] = {p.name: p for p in (
    Pipeline("aliked+lightglue", "aliked-n16", "lightglue-aliked", "ALIKED-n16 + LightGlue (the paper's best pair)",
             "aliked-t16"),
    Pipeline("disk+lightglue", "disk", "lightglue-disk", "DISK + LightGlue"),
    Pipeline("xfeat+lighterglue", "xfeat", "lighterglue-xfeat", "XFeat + LighterGlue (the lightest learned pair)"),
    Pipeline("aliked+mnn", "aliked-n16", "mnn", "ALIKED-n16 + mutual nearest neighbour", "aliked-t16"),
    Pipeline("aliked-t16+mnn", "aliked-t16", "mnn", "ALIKED-t16 (half ALIKED-n16's channels) + mutual nearest "
                                                      "neighbour"),
    Pipeline("sift+mnn", "sift", "mnn", "OpenCV SIFT + mutual nearest neighbour (needs no weights)"),
)}


class PipelineError(ValueError):
    """A detector, matcher or pipeline name that does not exist, or a pair that does not belong together."""


def detector(name: str) -> DetectorSpec:
    try:
        return DETECTORS[name]
    except KeyError:
        raise PipelineError(f"unknown detector {name!r}; known: {', '.join(DETECTORS)}") from None


def matcher(name: str) -> MatcherSpec:
    try:
        return MATCHERS[name]
    except KeyError:
        raise PipelineError(f"unknown matcher {name!r}; known: {', '.join(MATCHERS)}") from None


def pipeline(name: str) -> Pipeline:
    try:
        return PIPELINES[name]
    except KeyError:
        raise PipelineError(f"unknown pipeline {name!r}; known: {', '.join(PIPELINES)}") from None


def check_pair(detector_name: str, matcher_name: str) -> None:
    """Raise PipelineError unless the matcher may be used on this detector's features."""
    det, mat = detector(detector_name), matcher(matcher_name)
    if mat.trained_for is not None and mat.trained_for != det.name:
        raise PipelineError(f"matcher {mat.name!r} was trained for {mat.trained_for!r} features, not for detector "
                            f"{det.name!r}; use pipeline {_pipeline_of(det.name)!r} or matcher 'mnn'")


def resolve(name: str, detector_name: str = "", matcher_name: str = "") -> tuple[str, str]:
    """(detector, matcher) of a configuration: an explicit detector or matcher replaces
    the pipeline's own, and the resulting pair is checked."""
    p = pipeline(name) if name else None
    det = detector_name or (p.detector if p else "")
    mat = matcher_name or (p.matcher if p else "")
    if not det or not mat:
        raise PipelineError(f"no pipeline is set, so both detector and matcher are needed (got detector {det!r}, "
                            f"matcher {mat!r}); pipelines: {', '.join(PIPELINES)}")
    check_pair(det, mat)
    return det, mat


def onnx_models() -> dict[str, str | None]:
    """Exportable ONNX models: name -> the detector a matcher needs (None for detectors)."""
    out: dict[str, str | None] = {d.name: None for d in DETECTORS.values() if d.backend == "onnx"}
    out.update({m.name: m.trained_for for m in MATCHERS.values() if m.backend == "onnx"})
    return out


def tracker(name: str, detector_name: str) -> str:
    """The detector of the tracked frames of pipeline ``name`` run with ``detector_name``:
    the pipeline's tracker where the pipeline's own detector runs, else that detector."""
    p = pipeline(name) if name else None
    return p.tracker if p is not None and p.tracker and p.detector == detector_name else detector_name


def _pipeline_of(detector_name: str) -> str:
    return next((p.name for p in PIPELINES.values() if p.detector == detector_name and p.matcher != "mnn"),
                f"{detector_name}+mnn")
