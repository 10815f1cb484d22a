"""The localizer configuration: one typed schema that owns every default, type,
range, choice and description.

Precedence (deco_node and `deco config show` alike): built-in defaults < the
``config_file`` < parameters the user set. ``config/deco.yaml`` is generated from this
schema (``python -m deco_core.config > config/deco.yaml``; a test keeps it equal),
and the node declares one ROS parameter per option (``options()``). Unknown keys,
wrong types and out-of-range values raise ConfigError naming the key and the value.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from deco_core.models import pipelines
from deco_core.models.registry import PRECISIONS
from deco_core.models.session import GRAPH_OPTIMIZATIONS
from deco_core.models.depth import PRESETS, SHIPPED_MODEL, SHIPPED_PRESET
from deco_core.options import OptionMeta, check_options, meta_of, option
from deco_core.yaml_input import key_line, read_yaml

MODES = ("deco", "baseline")
DEPTH_SOURCES = ("onnx", "dsm_render", "oracle")
GRAVITY_SOURCES = ("attitude", "plane")
FIRST_PASSES = ("depth", "baseline")
PROVIDERS = ("cpu", "cuda", "tensorrt")


def _default_config_path() -> Path:
    """The source tree's config/deco.yaml, or the installed share/deco_ros copy."""
    in_tree = Path(__file__).resolve().parent.parent / "config" / "deco.yaml"
    if in_tree.exists():
        return in_tree
    return Path(sys.prefix) / "share" / "deco_ros" / "config" / "deco.yaml"


DEFAULT_CONFIG_PATH = _default_config_path()


class ConfigError(ValueError):
    """A configuration value that cannot be used; ``key`` is the dotted option it
    concerns, when one does (so a file's loader can name the line)."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class CovisConfig:
    """The co-visibility map and the GS-CoVis score; defaults are the paper's (Sec.
    4.1.3) except ``top_k`` and ``candidate_multiplier`` (the paper's 1024 of 4096 is
    config/paper.yaml; 512 of 3072 is the real-time default) and ``delta`` and the
    discontinuity test, which the paper leaves open."""

    top_k: int = option(512, "K keypoints kept (paper: 1024; 512 keeps DECO's two passes within a 1 s budget on 2 "
                             "cores); the detector gives candidate_multiplier x K candidates, at most what it was "
                             "exported for (4096 for the ONNX detectors)",
                        range=(1, 4096))
    candidate_multiplier: int = option(6, "detector candidates = multiplier x K (paper: 4; 6 gives DECO 3072 "
                                          "candidates to choose 512 from, the detector export the map databases "
                                          "are built with)", range=(1, 16))
    lam: float = option(1.0, "lambda of the GS-CoVis score w = a^lambda * rho (eq. 9)", range=(0.0, 10.0))
    delta: int = option(2, "finite-difference step in pixels (eq. 3); 2 averages depth noise over a 5 px stencil "
                           "while keeping the invalid band at depth edges narrow enough for the closing to bridge",
                        range=(1, 16))
    kernel_size: int = option(5, "elliptical structuring element of the opening then closing (eq. 7), odd pixels",
                              range=(1, 31), odd=True)
    discontinuity_ratio: float = option(3.0, "a pixel lies across a depth edge when its forward and backward depth "
                                             "steps differ by more than this factor", range=(1.001, 1000.0))
    discontinuity_floor: float = option(0.01, "depth-step tolerance relative to the pixel's depth, per pixel of "
                                              "step: tiny steps on surfaces facing the camera are not edges",
                                        range=(0.0, 1.0))

    def __post_init__(self) -> None:
        for name in ("top_k", "candidate_multiplier", "delta", "kernel_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        check_options(self)

    @property
    def num_candidates(self) -> int:
        return self.top_k * self.candidate_multiplier


@dataclass(frozen=True)
class DepthCheckConfig:
    enabled: bool = option(True, "check every learned-depth co-visibility map (depth.source onnx) against the DSM "
                                 "rendered at the prior pose; a frame whose map invents walls on ground the DSM "
                                 "says is flat uses the baseline ranking (~/status depth_check_fired)")
    max_invented_walls: float = option(0.2, "the check fires when more than this fraction of the surely-flat "
                                            "surface is wall in the learned map", range=(0.0, 1.0))
    wall_below: float = option(0.5, "a learned co-visibility below this is wall (or unusable depth)",
                               range=(0.0, 1.0))
    flat_above: float = option(0.9, "a rendered co-visibility above this is flat (ground or roof)", range=(0.0, 1.0))
    margin_px: int = option(32, "the rendered flat surface is eroded by this many image pixels: the prior pose's "
                                "error moves the render against the image by about this much (10 m / 5 deg at "
                                "100-300 m and 640 px: 20-50 px)", range=(0, 512))
    min_flat_fraction: float = option(0.05, "below this much surely-flat image the check has no evidence and "
                                            "passes", range=(0.0, 1.0))
    render_scale: float = option(0.25, "the DSM is rendered at this fraction of the image resolution",
                                 range=(0.05, 1.0))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class TrackingConfig:
    enabled: bool = option(True, "use the last fixes carried to the frame time: frame-to-map tracking "
                                 "(tracking.guided), and the DSM renders of the depth source and the depth check "
                                 "when that is tighter than the frame's prior (~/status render_from)")
    max_age_s: float = option(3.0, "fixes older than this are not carried", range=(0.0, 60.0))
    drift_m_per_s: float = option(1.5, "the carried position's sigma grows by this per second since the last fix "
                                       "(constant-velocity error of a turning or accelerating UAV)",
                                  range=(0.0, 100.0))
    acceleration_mps2: float = option(2.0, "1-sigma acceleration of the UAV between two frames: the process noise of "
                                           "the constant-velocity filter over the fixes (turns, wind)",
                                      range=(0.01, 100.0))
    fix_sigma_floor_m: float = option(0.5, "the filter takes a fix as at least this uncertain (the covariance PnP "
                                           "reports is often optimistic; one fix a metre off must not throw the "
                                           "velocity)", range=(0.01, 100.0))
    max_speed_mps: float = option(30.0, "the fastest the UAV flies: two fixes that imply more give no velocity, and "
                                        "with a single fix the carried position's sigma grows by this per second",
                                  range=(0.1, 200.0))
    max_sigma_m: float = option(5.0, "a prediction less certain than this is not tracked: the full pipeline runs "
                                     "(the first frame after a single fix, a long gap)", range=(0.1, 1000.0))
    guided: bool = option(True, "track each frame against the map from the pose the last fixes predict: the "
                                "reference keypoints projected into the image, each query keypoint matched only "
                                "near its predicted position, then PnP; the full pipeline relocalizes when the "
                                "track is lost (~/status tracking, track_lost)")
    detector: str = option("", "detector of the tracked frames; empty: the pipeline's tracker (aliked-t16 for the "
                               "ALIKED pipelines) where its database is at hand (tracking.features, or the one `deco "
                               "map build` nests in map.features), else the pipeline's own detector; a detector named "
                               "here without a database has its tiles detected in flight. ALIKED-t16 (half of "
                               "ALIKED-n16's channels) detects and describes a 384-px frame in 56 ms where "
                               "ALIKED-n16 takes 91, and in sequence at 5 Hz tracked the oblique and nadir flights "
                               "more precisely (T@1 100 %, median error 0.14-0.15 m against 0.17-0.18)",
                           choices=("",) + tuple(pipelines.DETECTORS))
    retrack: bool = option(True, "when the tracked frames' own detector (tracking.detector) loses the track, track "
                                 "the frame again with the pipeline's detector before relocalizing")
    features: str = option("", "map feature database of the tracked frames' own detector; empty: the one `deco map "
                               "build` nests in map.features (tracking-DETECTOR), else its tiles are detected in "
                               "flight as first needed")
    top_k: int = option(512, "query keypoints a tracked frame matches (ranked by the DSM rendered at the "
                             "predicted pose in mode deco, by detector score in baseline)", range=(16, 4096))
    behind_top_k: int = option(256, "query keypoints of a tracked frame while its caller is dropping frames (one of "
                                    "the last 5 frames noted was never localized: the node's latest-frame queue "
                                    "replaced it) at a camera period under tracking.full_budget_period_s, so that a "
                                    "slower computer catches up with the camera (0: tracking.top_k always)",
                               range=(0, 4096))
    reference_keypoints: int = option(2048, "reference keypoints of a tracked frame's patch, the best by score",
                                      range=(16, 100000))
    query_edge: int = option(384, "tracked frames are detected at this longer image side, pixels (0: "
                                  "models.query_edge, which a relocalization then reuses; the detection is most "
                                  "of a tracked frame's time: at 5 Hz through the node 384 px gave T@1 99.7 % on "
                                  "the oblique and nadir bags where 320 gave 96.0 and 98.7, for 20 ms a frame)",
                             range=(0, 8192))
    prepare_beside_detection: bool = option(True, "a tracked frame's reference patch and DSM render at the "
                                                  "predicted pose are made on a second thread while the image "
                                                  "is detected (they need the pose, not the image); off: one "
                                                  "thread does all")
    render_scale: float = option(0.25, "the DSM is rendered at the predicted pose at this fraction of the image "
                                       "resolution to rank a tracked frame's keypoints (mode deco)",
                                 range=(0.05, 1.0))
    attitude_sigma_deg: float = option(1.0, "1-sigma attitude error of the prediction (the IMU's pitch and roll, "
                                            "the heading the last fix corrected)", range=(0.0, 30.0))
    search_sigmas: float = option(3.0, "a query keypoint is matched to reference keypoints predicted within this "
                                       "many sigmas of it (from the position's and the attitude's)",
                                  range=(0.5, 20.0))
    search_floor_px: float = option(4.0, "... plus this many pixels (keypoint localisation)", range=(0.0, 200.0))
    ratio: float = option(0.95, "the best reference descriptor within the radius must be closer than this times "
                                "the second best (1: no ratio test; matches are always mutual)",
                          range=(0.05, 1.0))
    rematch_radius_px: float = option(6.0, "a tracked fix's keypoints are matched again within this many pixels "
                                           "of where the fix projects the reference keypoints (the prediction's "
                                           "radius is tens of pixels, where the ratio test loses alike "
                                           "neighbours), and PnP solved again: its pose is kept when it has "
                                           "more inliers and passes the gates, the track held or lost on the "
                                           "first match's support (5 Hz oblique flights in sequence: T@1 99.0 "
                                           "-> 99.7 % and 69.7 -> 74.0 %, T@3 unchanged, for about 4 ms a "
                                           "tracked frame; 0: no second match)", range=(0.0, 200.0))
    rematch_max_shift_sigmas: float = option(8.0, "the rematched pose is kept only this close to the first fix, "
                                                  "in sigmas of the first fix's PnP position covariance: more "
                                                  "matches that move a fix farther slid along an ambiguity of "
                                                  "the view (nadir 5 Hz in sequence: the rematches that moved a "
                                                  "fix 9-13 sigmas took it from 0.1-0.4 to 1.2-2.4 m; on the map "
                                                  "from another time 8 keeps what no limit gives, 3 loses T@1)",
                                             range=(0.1, 1000.0))
    min_inliers: int = option(15, "a tracked frame with fewer PnP inliers loses the track", range=(4, 100000))
    min_inlier_ratio: float = option(0.3, "a tracked frame with a lower inlier ratio loses the track",
                                     range=(0.0, 1.0))
    max_innovation_m: float = option(5.0, "a tracked fix farther than this (or max_innovation_sigmas of the "
                                          "prediction, if more) from the predicted position loses the track",
                                     range=(0.1, 1000.0))
    max_innovation_sigmas: float = option(4.0, "see max_innovation_m", range=(0.5, 100.0))
    relocalize_sigma_m: float = option(0.0, "a lost track relocalizes first from the prediction, with this sigma "
                                            "(or the prediction's, if larger): a smaller patch for the global "
                                            "matcher and tighter gates than the frame's prior; when that fails, "
                                            "from the frame's prior (0: from the frame's prior only)",
                                       range=(0.0, 100.0))
    escalate_top_k: int = option(768, "a track lost for want of support (too few keypoints, matches or inliers) "
                                      "is tried once more with this many keypoints before relocalizing (0: "
                                      "relocalize at once)", range=(0, 4096))
    escalate_full_size: bool = option(False, "that attempt detects the image again at models.query_edge (which a "
                                             "relocalization then reuses) instead of taking more of the tracked "
                                             "detection's keypoints: at 5 Hz through the node a full-size attempt "
                                             "took 450-590 ms and dropped the next frame, the tracked detection's "
                                             "768 keypoints about 130 ms more than the tracked frame")
    full_top_k: int = option(768, "K of the frames that are not tracked (relocalizations, the first frame), at "
                                  "least covis.top_k and at most covis.num_candidates: tracked frames are cheap, "
                                  "so these may spend more (on a map from another time 768 localized 75 % of a "
                                  "1 Hz flight within 3 m through the node, 512 65 %, inside the 1 s period)",
                             range=(0, 4096))
    full_reference_keypoints: int = option(1536, "reference keypoints of those frames, at least "
                                                 "reference.max_keypoints", range=(0, 100000))
    full_matcher_layers: int = option(5, "LightGlue layers of those frames (a truncated export of its own, "
                                         "like models.matcher_layers; 0: all nine; at most 9): on a map from "
                                         "another time 5 layers localized 76.7 % of a 1 Hz flight within 3 m "
                                         "through the node at p95 1.49 s, 3 layers 71.7 %", range=(0, 9))
    full_budget_period_s: float = option(0.5, "those frames spend full_top_k, full_reference_keypoints and "
                                              "full_matcher_layers only "
                                              "where the camera's period (the shortest interval between its last "
                                              "frames) is at least this: at 5 Hz on 2 cores a relocalization at K "
                                              "768 took 1.1-2.2 s, and the frames it dropped lost the track again",
                                         range=(0.0, 60.0))
    catch_up_wait_periods: float = option(0.2, "a frame that waited for the localizer longer than this many "
                                               "camera periods (the frame before it overran the period: the "
                                               "node's latest-frame queue held it) runs the full pipeline in one "
                                               "pass at the pipeline's own budget (covis.top_k, "
                                               "reference.max_keypoints, models.matcher_layers; no cheap first "
                                               "pass) instead of the full budget, so that a chain of "
                                               "relocalizations longer than the period does not push every later "
                                               "fix further behind the camera (a map from another time at 1 Hz: "
                                               "p95 1.1-1.3 s against 1.7-2.1 s, T@3 1 point lower; 0: never)",
                                          range=(0.0, 100.0))
    max_attitude_error_deg: float = option(5.0, "a tracked fix whose orientation differs from the predicted "
                                                "attitude by more than this loses the track", range=(0.1, 180.0))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class PatchConfig:
    footprint_scale: float = option(1.5, "reference patch extent = camera footprint extent x this (paper: 1.5)",
                                    range=(1.0, 10.0))
    max_range_m: float = option(600.0, "footprint rays are clipped at this horizontal distance (near-horizontal "
                                       "views, sky)", range=(10.0, 20000.0))
    max_range_heights: float = option(3.0, "... and at this many heights above ground: farther ground is seen too "
                                           "coarsely and hazily to match", range=(0.5, 100.0))
    uncertainty_sigmas: float = option(2.0, "the patch grows by this many prior sigmas on every side",
                                       range=(0.0, 10.0))
    max_patch_px: int = option(1024, "longest reference patch side, pixels; the patch GSD coarsens to respect it",
                               range=(64, 8192))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class PnPConfig:
    """Defaults are the paper's (Sec. 4.1.3)."""

    reprojection_error_px: float = option(4.0, "RANSAC inlier threshold, pixels", range=(0.1, 50.0))
    iterations: int = option(2000, "RANSAC iterations", range=(1, 100000))
    confidence: float = option(0.999, "RANSAC confidence", range=(0.5, 0.999999))
    refine: bool = option(True, "Levenberg-Marquardt refinement on the inliers")
    seed: int = option(0, "seed of OpenCV's RANSAC (cv::theRNG, seeded per call for repeatability)",
                       range=(0, 2**31 - 1))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class ModelsConfig:
    pipeline: str = option("aliked+lightglue", "named detector + matcher pair (docs/models.md)",
                           choices=("",) + tuple(pipelines.PIPELINES))
    detector: str = option("", "detector replacing the pipeline's own (checked against the matcher); "
                               "empty: the pipeline's", choices=("",) + tuple(pipelines.DETECTORS))
    matcher: str = option("", "matcher replacing the pipeline's own (checked against the detector); "
                              "empty: the pipeline's", choices=("",) + tuple(pipelines.MATCHERS))
    match_threshold: float = option(0.1, "LightGlue match confidence threshold", range=(0.0, 0.999))
    providers: tuple[str, ...] = option(("cpu",), "onnxruntime providers in priority order (cuda, tensorrt, "
                                                  "cpu); unavailable ones fall back to the next with a warning",
                                        choices=PROVIDERS)
    intra_op_threads: int = option(0, "onnxruntime intra-op threads (0: onnxruntime decides)", range=(0, 256))
    detector_max_edge: int = option(1024, "images with a longer side are downscaled before detection, pixels",
                                    range=(64, 8192))
    query_edge: int = option(512, "the camera image is resized (up or down) so its longer side is this many "
                                  "pixels before detection, keypoints mapped back; 0: native size (paper)",
                             range=(0, 8192))
    matcher_layers: int = option(3, "LightGlue layers run (a truncated export, its own ONNX graph: `deco models "
                                    "export --layers N`); 0: all (paper). 3 meets the 1 s budget on 2 cores; "
                                    "mnn has no layers and ignores it",
                                 range=(0, 9))
    detector_precision: str = option("fp32", "int8: the dynamically quantised export of the detector (`deco models "
                                             "export --quantize int8`)", choices=PRECISIONS)
    describe_selected: bool = option(True, "describe only the keypoints a pass selects, with the detector's split "
                                           "export (`deco models export --split`; aliked-n16 in fp32, others "
                                           "describe every candidate): the same fixes, ALIKED's detection and "
                                           "description about 4x faster")
    matcher_precision: str = option("fp32", "int8: the dynamically quantised export of the matcher (mnn ignores it)",
                                    choices=PRECISIONS)
    graph_optimization: str = option("all", "onnxruntime graph optimisation level", choices=GRAPH_OPTIMIZATIONS)
    memory_arena: bool = option(True, "onnxruntime keeps freed tensors for the next run (off: memory goes back "
                                      "between frames, a lower resident size)")
    shared_arena: bool = option(True, "with memory_arena: one CPU arena for every session, grown by what is asked "
                                      "(the detector and the matcher peak at different times: less memory at the "
                                      "same speed)")
    thread_spinning: bool = option(False, "onnxruntime threads busy-wait after each run (faster back-to-back runs "
                                          "of one model; on 2 cores it steals them from the next model's session: "
                                          "a tracked frame's detection 92 ms with it, 59 ms without)")
    gpu_fp16: bool = option(True, "TensorRT builds fp16 engines where the GPU supports them (CUDA runs the fp32 "
                                  "graph)")
    engine_cache_dir: str = option("", "TensorRT engine cache folder (engines are built once per model and GPU); "
                                       "empty: $XDG_CACHE_HOME/deco/trt")

    def __post_init__(self) -> None:
        check_options(self)
        if not self.providers:
            raise ValueError("providers must name at least one provider, e.g. [cpu]")
        if 0 < self.query_edge < 64:
            raise ValueError(f"query_edge must be 0 (native) or at least 64 pixels, got {self.query_edge}")
        try:
            detector, matcher = pipelines.resolve(self.pipeline, self.detector, self.matcher)
        except pipelines.PipelineError as exc:
            raise ValueError(str(exc)) from None
        if pipelines.detector(detector).backend != "onnx" and self.detector_precision != "fp32":
            raise ValueError(f"detector_precision applies to the ONNX detectors, not to {detector!r}")

    @property
    def detector_name(self) -> str:
        """The detector that runs: ``detector``, or the pipeline's."""
        return pipelines.resolve(self.pipeline, self.detector, self.matcher)[0]

    @property
    def matcher_name(self) -> str:
        return pipelines.resolve(self.pipeline, self.detector, self.matcher)[1]

    @property
    def splits_detector(self) -> bool:
        """Query images run the detector's split export (describe_selected, where one exists)."""
        return (self.describe_selected and pipelines.detector(self.detector_name).split
                and self.detector_precision == "fp32")


@dataclass(frozen=True)
class DepthConfig:
    source: str = option("dsm_render", "depth source of the first pass when refine.first_pass is depth, or of "
                                       "the only pass without refine: onnx, a monocular depth network (DECO-MDE by "
                                       "default); dsm_render, the DSM rendered at the prior pose; oracle, "
                                       "ground-truth depth (benchmark scenes only)",
                         choices=DEPTH_SOURCES)
    onnx_model: str = option("", "ONNX monocular depth model (source onnx); empty: the shipped DECO-MDE")
    onnx_preset: str = option(SHIPPED_PRESET, "pre/post-processing preset of that model (docs/models.md)",
                              choices=tuple(PRESETS))

    def __post_init__(self) -> None:
        check_options(self)
        if self.source == "onnx" and not self.onnx_model and self.onnx_preset != SHIPPED_PRESET:
            raise ValueError(f"onnx_model is empty, which means the shipped DECO-MDE, but onnx_preset is "
                             f"{self.onnx_preset!r}: give the path of your {self.onnx_preset} model")

    @property
    def model_path(self) -> str:
        """The ONNX file to load: onnx_model, or the shipped DECO-MDE when it is empty."""
        return self.onnx_model or str(SHIPPED_MODEL)


@dataclass(frozen=True)
class GravityConfig:
    source: str = option("attitude", "attitude: gravity from the IMU attitude (paper default); plane: "
                                     "dominant-plane fallback (Sec. 5.3), also used when a frame has no attitude",
                         choices=GRAVITY_SOURCES)
    plane_min_confidence: float = option(0.15, "below this the plane estimate is not trusted and DECO falls back "
                                               "to the baseline ranking", range=(0.0, 1.0))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class RefinementConfig:
    enabled: bool = option(True, "DECO second pass: the DSM is rendered at the first pass's pose, its co-visibility "
                                  "map ranks the keypoints, which are matched and solved again; the second fix "
                                  "is kept when it passes the gates (~/status fix_pass says which)")
    first_pass: str = option("baseline", "ranking of the first pass: baseline (detector score: no depth runs) or "
                                         "depth (the co-visibility map of depth.source, checked by depth_check)",
                             choices=FIRST_PASSES)
    render_scale: float = option(0.5, "the DSM is rendered at this fraction of the image resolution for the "
                                      "second pass (a quarter of the cost at 0.5)", range=(0.05, 1.0))
    first_top_k: int = option(0, "K of the first pass when refining (its pose only seeds the render and the "
                                   "patch: a cheaper match); 0: covis.top_k. A first pass that fails is redone at "
                                   "full size", range=(0, 4096))
    first_reference_keypoints: int = option(0, "reference keypoints of that first pass (the best of the patch by "
                                                 "score); 0: reference.max_keypoints", range=(0, 16384))
    first_matcher: str = option("mnn", "matcher of that first pass: empty, the pipeline's; mnn, mutual nearest "
                                    "neighbours of the descriptors (milliseconds: a pose to render from is enough)",
                                choices=("", "mnn"))
    max_disagreement_m: float = option(3.0, "a refined fix farther than this (or 3 sigmas of the first fix) from "
                                            "the first is kept only with at least the first's inliers",
                                       range=(0.0, 1000.0))
    patch_sigma_m: float = option(2.0, "the second pass's reference patch is planned at the first pass's pose "
                                       "with this uncertainty (a smaller, finer patch than the prior's)",
                                  range=(0.0, 100.0))
    trust_first_inliers: bool = option(True, "the second pass counts the first pass's PnP inliers as co-visible "
                                             "(a = 1) where the render gives them at least trust_min_covis: pitched "
                                             "roofs and crowns that match are kept")
    trust_min_covis: float = option(0.4, "only first-pass inliers whose rendered co-visibility is at least this "
                                         "are trusted: the render still vetoes walls and depth edges, whose "
                                         "matches carry the first pose's bias (0: every inlier)", range=(0.0, 1.0))
    guided_below_period_s: float = option(0.5, "where the camera's period is below this (or not known yet, "
                                               "with tracking: the first frame), the second pass matches each "
                                               "keypoint near where "
                                               "the first pass's pose projects the map (the tracker's guided "
                                               "matcher, tracking.*) instead of with models.matcher: at 5 Hz a "
                                               "relocalization must end within a few periods, or the frames it "
                                               "drops lose the track again (0: never)", range=(0.0, 60.0))
    guided_after_full_pass: bool = option(True, "where the cheap first pass failed and the full pipeline's own "
                                                "pass (LightGlue) gave the first pose, the second pass is guided "
                                                "from it, as below guided_below_period_s: a frame runs LightGlue "
                                                "once (off: twice, 0.3-0.5 s more on 2 cores)")

    @property
    def cheap_first_pass(self) -> bool:
        """The first pass is the cheap one (first_top_k, first_reference_keypoints or
        first_matcher set), redone at full size where it fails."""
        return bool(self.first_top_k or self.first_reference_keypoints or self.first_matcher)

    def __post_init__(self) -> None:
        if self.first_pass == "prior":
            raise ValueError("first_pass 'prior' was renamed to 'depth' (the configured depth source ranks the "
                             "first pass)")
        check_options(self)


@dataclass(frozen=True)
class TerrainConfig:
    """Maps whose DSM is a terrain DEM without buildings (deco_core.terrain)."""

    dsm_kind: str = option("auto", "what the map's DSM is: surface (buildings and trees in it), terrain (a bare "
                                   "DEM such as Copernicus GLO-30); auto: the DSM GeoTIFF's DSM_KIND tag, else "
                                   "terrain when its cells are min_cell_m or coarser",
                           choices=("auto", "surface", "terrain"))
    min_cell_m: float = option(10.0, "with dsm_kind auto and no DSM_KIND tag, a DSM with cells this coarse is a "
                                     "terrain DEM", range=(0.01, 10000.0))
    ground_prior: bool = option(True, "on a terrain map the refined pass ranks keypoints by the rendered "
                                      "co-visibility times the ground prior: a learned depth (depth.source; "
                                      "DECO-MDE where it is dsm_render) against the terrain rendered at the first "
                                      "pass's pose, keypoints on what the DEM lacks (roofs, trees) last")
    margin: float = option(0.06, "a learned depth shorter than the terrain's by this fraction of it (after its "
                                 "scale) starts to lose the ground prior, by twice this it has none",
                           range=(0.001, 0.5))
    envelope_quantile: float = option(0.8, "the learned depth's scale per image row band is this quantile of its "
                                           "ratio to the terrain's (the ground is the upper envelope)",
                                      range=(0.5, 1.0))
    min_band_pixels: int = option(200, "a row band with fewer comparable pixels sets no scale (render grid)",
                                  range=(1, 1000000))
    min_comparable_fraction: float = option(0.2, "with less of the image where both depths are valid the ground "
                                                 "prior is not applied", range=(0.0, 1.0))
    render_scale: float = option(0.25, "the terrain is rendered at this fraction of the image resolution for the "
                                       "ground prior", range=(0.05, 1.0))

    def __post_init__(self) -> None:
        check_options(self)


VERTICAL_DATUMS = ("auto", "ellipsoidal", "orthometric")


@dataclass(frozen=True)
class MapConfig:
    crs_override: str = option("", "CRS of rasters without one (or mislabelled ones), e.g. EPSG:32632")
    geoid_height_m: float = option(0.0, "geoid undulation N at the map, metres (h = H + N; 0: unknown): added to "
                                        "an orthometric DSM's heights for ellipsoidal outputs; with an "
                                        "ellipsoidal DSM it only converts to heights above mean sea level (PX4)",
                                   range=(-150.0, 150.0))
    vertical_datum: str = option("auto", "heights of the DSM: auto (orthometric when its CRS has an orthometric "
                                         "vertical part, else ellipsoidal), ellipsoidal or orthometric; an "
                                         "orthometric DSM with geoid_height_m 0 is warned about",
                                 choices=VERTICAL_DATUMS)
    memory_budget_mb: float = option(192.0, "memory for the map, MiB: the rasters are held whole when both fit in "
                                            "half of it (a 600 m map at 0.2 m/px: 36 MB), else each larger than a "
                                            "quarter is read by windows through a tile cache of a quarter (GDAL's "
                                            "block cache a sixteenth), and the reference tiles detected in flight "
                                            "keep what is left; the node's own models take about 0.9 GB beside it",
                                     range=(16.0, 65536.0))
    features: str = option("", "map feature database folder from `deco map build` (reference tiles detected "
                               "before the flight); empty: tiles are detected in flight as first needed")
    detect_missing_tiles: bool = option(False, "with map.features: the tiles of a patch that no yaw bin or level "
                                               "within 30 deg and 2 levels holds are detected between frames (each "
                                               "a 512 px detection: seconds a frame may wait for, 0.4-0.6 GB more of "
                                               "arena); off: the patch goes without them")
    ortho_kind: str = option("auto", "what the orthophoto is: true (rectified onto the surface model: an "
                                     "OpenDroneMap orthophoto), conventional (rectified onto the bare terrain, "
                                     "what stands above it leaned away from each survey photo's nadir: most "
                                     "national and commercial orthos not sold as true); auto: the ortho GeoTIFF's "
                                     "ORTHO_KIND tag, else true", choices=("auto", "true", "conventional"))
    lean_max_height_m: float = option(2.0, "on a conventional ortho, matches whose reference point stands more than "
                                           "this above the local terrain are not lifted into PnP: a roof there is "
                                           "displaced from where the DSM has it by its height times its distance "
                                           "from the survey photo's nadir over the flying height (photos 600 m up: "
                                           "a 20 m roof 2-6 m); 0: every match is lifted", range=(0.0, 1000.0))
    lean_buffer_m: float = option(0.0, "on a conventional ortho, a match is also left out when something within "
                                       "this of its reference point stands above lean_max_height_m: a roof's image "
                                       "leans out over the ground beside it by its lean (0: the point itself only)",
                                  range=(0.0, 100.0))
    lean_terrain_window_m: float = option(50.0, "the local terrain under a reference point is the DSM's opening "
                                                "over a square this wide: wider than the largest building, so that "
                                                "no roof is taken for ground", range=(1.0, 2000.0))

    def __post_init__(self) -> None:
        check_options(self)
        if self.crs_override:
            from pyproj import CRS
            from pyproj.exceptions import CRSError

            try:
                CRS.from_user_input(self.crs_override)
            except CRSError:
                raise ValueError(f"crs_override {self.crs_override!r} is not a coordinate reference system "
                                 "(e.g. EPSG:32632)") from None


@dataclass(frozen=True)
class ReferenceConfig:
    yaw_bin_deg: float = option(15.0, "reference features are detected once per yaw bin of this width and cached",
                                range=(0.5, 90.0))
    yaw_span_deg: float = option(360.0, "the yaw bins' sheets cover the compass (360) or a quarter of it (90: a "
                                        "quarter of the sheets, the camera image turned by quarter turns onto "
                                        "them, exactly)",
                                 range=(90.0, 360.0))
    cache_features: bool = option(True, "keep reference features per tile and yaw bin (off: detect every frame)")
    max_keypoints: int = option(1024, "reference keypoints per map patch, the best by detector score: the "
                                      "matcher's cost grows with them",
                                range=(16, 16384))

    def __post_init__(self) -> None:
        check_options(self)
        if self.yaw_span_deg not in (90.0, 360.0):
            raise ValueError(f"reference.yaw_span_deg must be 90 or 360, got {self.yaw_span_deg!r}")
        bins = self.yaw_span_deg / self.yaw_bin_deg
        if self.yaw_span_deg == 90.0 and abs(bins - round(bins)) > 1e-9:
            raise ValueError(f"reference.yaw_bin_deg must divide reference.yaw_span_deg 90, got {self.yaw_bin_deg!r}")


@dataclass(frozen=True)
class GatesConfig:
    min_inliers: int = option(12, "minimum PnP inliers for a fix", range=(4, 100000))
    weak_inlier_margin: int = option(4, "a fix with fewer than min_inliers inliers, by at most this many, is kept "
                                        "only where the frame has an attitude prior, the fix's down direction "
                                        "agrees with it within weak_max_tilt_deg (a pose fitted to a few chance "
                                        "matches tilts the camera; the IMU's pitch and roll do not drift) and the "
                                        "fix lies within weak_max_prior_sigmas of the position prior: 8-11 inliers "
                                        "at min_inliers 12 (docs/performance.md, weak fixes; 0: off)",
                                     range=(0, 100000))
    weak_max_tilt_deg: float = option(2.5, "see weak_inlier_margin: the angle between the fix's and the attitude "
                                           "prior's down directions in the camera", range=(0.1, 90.0))
    weak_max_prior_sigmas: float = option(3.0, "... and such a fix lies within this many sigmas of the position "
                                               "prior, horizontally (a few chance matches can fit a level camera "
                                               "100 m away)", range=(0.5, 100.0))
    min_inlier_ratio: float = option(0.08, "minimum PnP inlier ratio for a fix", range=(0.0, 1.0))
    max_prior_distance_m: float = option(150.0, "a fix farther than this (horizontally, or 3 prior sigmas if more) "
                                                "from the prior is implausible", range=(1.0, 100000.0))
    max_height_error_m: float = option(150.0, "... or whose height differs from the prior's by more than this",
                                       range=(1.0, 100000.0))
    max_reprojection_rmse_px: float = option(3.0, "maximum inlier reprojection RMSE, pixels", range=(0.1, 50.0))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class CovarianceConfig:
    """The PnP covariance assumes independent pixel noise; the real error also has
    parts shared by all correspondences (map registration, DSM sampling at building
    edges). The defaults were calibrated on the demo scene (seed 7), not on the
    benchmark scenes they are reported on (docs/benchmark.md)."""

    scale: float = option(2.2, "inflation of the PnP (Gauss-Newton) standard deviations (the PnP covariance is "
                               "a lower bound)", range=(1.0, 100.0))
    floor_ref_px: float = option(0.5, "horizontal position floor, in reference-patch pixels", range=(0.0, 100.0))

    def __post_init__(self) -> None:
        check_options(self)


@dataclass(frozen=True)
class LocalizerConfig:
    mode: str = option("deco", "deco: DECO co-visibility selection, in two passes (refine.*: a cheap first pass, "
                                "then the DSM rendered at its pose ranks the keypoints); "
                                "baseline: top-K by detector score, the plain pipeline", choices=MODES)
    models: ModelsConfig = field(default_factory=ModelsConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    covis: CovisConfig = field(default_factory=CovisConfig)
    depth_check: DepthCheckConfig = field(default_factory=DepthCheckConfig)
    refine: RefinementConfig = field(default_factory=RefinementConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    gravity: GravityConfig = field(default_factory=GravityConfig)
    map: MapConfig = field(default_factory=MapConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    patch: PatchConfig = field(default_factory=PatchConfig)
    pnp: PnPConfig = field(default_factory=PnPConfig)
    gates: GatesConfig = field(default_factory=GatesConfig)
    covariance: CovarianceConfig = field(default_factory=CovarianceConfig)

    def __post_init__(self) -> None:
        check_options(self)
        detector = pipelines.detector(self.models.detector_name)
        if self.covis.num_candidates > detector.max_candidates:
            raise ValueError(
                f"covis.top_k x covis.candidate_multiplier = {self.covis.num_candidates} candidates, but detector "
                f"{detector.name!r} gives at most {detector.max_candidates} (top_k <= "
                f"{detector.max_candidates // self.covis.candidate_multiplier})")

    def with_mode(self, mode: str) -> "LocalizerConfig":
        return from_dict({**to_dict(self), "mode": mode})


@dataclass(frozen=True)
class Option:
    """One leaf of the schema, by its dotted key (as the node's parameter is named)."""

    key: str
    type: type
    default: object
    meta: OptionMeta


def options(cls=LocalizerConfig, prefix: str = "", instance=None) -> list[Option]:
    """Every leaf option, depth first in declaration order; ``instance`` supplies the
    values reported as defaults (the effective file configuration, for the node)."""
    instance = instance if instance is not None else cls()
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        value = getattr(instance, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hints[f.name]):
            out += options(hints[f.name], key + ".", value)
        else:
            meta = meta_of(f)
            if meta is None:
                raise TypeError(f"{cls.__name__}.{f.name} is not declared with deco_core.options.option()")
            out.append(Option(key, hints[f.name], value, meta))
    return out


def to_dict(config) -> dict:
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            value = to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


RENAMED: dict[str, str] = {
    "depth_gate": "depth_check",
    "depth_gate.enabled": "depth_check.enabled",
    "depth_gate.max_invented_walls": "depth_check.max_invented_walls",
    "depth_gate.wall_below": "depth_check.wall_below",
    "depth_gate.flat_above": "depth_check.flat_above",
    "depth_gate.margin_px": "depth_check.margin_px",
    "depth_gate.min_flat_fraction": "depth_check.min_flat_fraction",
    "depth_gate.render_scale": "depth_check.render_scale",
}
"""Old option key -> its new key: an old key is refused with a line naming the new one."""

REMOVED: dict[str, str] = {
    "covis.min_covis": "a hard co-visibility test that never beat eq. 9 on the bench sets (docs/benchmark.md)",
}
"""Option keys that no longer exist -> why."""


def retired_key_message(key: str, renamed: dict[str, str] | None = None) -> str | None:
    """The one-line refusal of a renamed or removed key, None for any other key."""
    renamed = RENAMED if renamed is None else renamed
    if key in renamed:
        return f"{key} was renamed to {renamed[key]}"
    if key in REMOVED:
        return f"{key} was removed: {REMOVED[key]}"
    return None


def from_dict(data: dict, cls=LocalizerConfig, path: str = "", renamed: dict[str, str] | None = None):
    """Build ``cls`` from a (partial) mapping, checking keys and types; ``renamed``
    maps old dotted keys of this schema to new ones (default: the localizer's)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: expected a mapping, got {type(data).__name__} {data!r}", path or None)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for name in sorted(set(data) - names, key=str):
        key = f"{path}.{name}" if path else str(name)
        message = retired_key_message(key, renamed)
        if message:
            raise ConfigError(message, key)
        near = difflib.get_close_matches(str(name), names, n=1, cutoff=0.6)
        hint = f"did you mean {path + '.' if path else ''}{near[0]}?" if near else f"valid keys are {sorted(names)}"
        raise ConfigError(f"{key}: unknown key ({hint})", key)
    kwargs = {}
    for name, value in data.items():
        key = f"{path}.{name}" if path else name
        kwargs[name] = _coerce(value, hints[name], key, renamed)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        message = str(exc)
        head = message.split(" ", 1)[0]
        if head in names:
            key = f"{path}.{head}" if path else head
            raise ConfigError(f"{path}.{message}" if path else message, key) from None
        raise ConfigError(f"{path}: {message}" if path else message, path or None) from None


def _coerce(value, hint, key: str, renamed: dict[str, str] | None = None):
    if dataclasses.is_dataclass(hint):
        return from_dict(value, hint, key, renamed)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        # an optional value (``X | None``): None stands for unset
        (inner,) = set(typing.get_args(hint)) - {type(None)}
        return None if value is None else _coerce(value, inner, key, renamed)
    if origin is tuple:
        (item,) = set(typing.get_args(hint)) - {Ellipsis}
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}", key)
        try:
            return tuple(_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value))
        except ConfigError as exc:
            raise ConfigError(str(exc), key) from None
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}", key)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}", key)
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}", key)
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}", key)
        return float(value)
    if hint is str:
        if value is None:
            return ""
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}", key)
        return value
    raise ConfigError(f"{key}: unsupported configuration type {hint!r}", key)


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> LocalizerConfig:
    """The built-in defaults, updated by the file ``path`` (if any) and then by the
    nested mapping ``overrides``; an error the file's content causes names the file
    and the line of its key."""
    merged = read_config_file(Path(path)) if path is not None else {}
    from_file = merged
    if overrides:
        merged = merge_config(merged, overrides)
    try:
        return from_dict(merged)
    except ConfigError as exc:
        if path is None:
            raise
        keys = tuple(exc.key.split(".")) if exc.key else ()
        if keys and _holds(overrides or {}, keys) and not _holds(from_file, keys):
            raise
        line = key_line(path, keys) if keys and _holds(from_file, keys[:1]) else None
        raise ConfigError(f"{path}{f':{line}' if line else ''}: {exc}", exc.key) from None


def _holds(mapping: dict, keys: tuple[str, ...]) -> bool:
    """``mapping`` has the nested key ``keys``."""
    for key in keys:
        if not isinstance(mapping, dict) or key not in mapping:
            return False
        mapping = mapping[key]
    return True


def nested(flat: dict[str, object]) -> dict:
    """{"covis.top_k": 512} -> {"covis": {"top_k": 512}}."""
    out: dict = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = list(value) if isinstance(value, tuple) else value
    return out


def effective_config(config_file: str | Path | None, set_parameters: dict[str, object]) -> LocalizerConfig:
    """What the node runs with: defaults < ``config_file`` < the parameters the user
    set (dotted keys; a key that is not an option is an error naming it)."""
    keys = option_keys()
    for key in sorted(set(set_parameters) - keys):
        message = retired_key_message(key)
        if message:
            raise ConfigError(message)
    unknown = sorted(set(set_parameters) - keys)
    if unknown:
        raise ConfigError(f"unknown localizer parameter(s) {unknown}")
    return load_config(config_file, nested(set_parameters))


@functools.cache
def option_keys() -> frozenset[str]:
    """The dotted keys of every localizer option."""
    return frozenset(o.key for o in options())


def tracking_database_name(detector: str) -> str:
    """The folder inside a map feature database where `deco map build` puts the
    database of the tracked frames' own detector (tracking_detector_name)."""
    return f"tracking-{detector}"


def tracking_detector_name(config: LocalizerConfig) -> str:
    """The detector the tracked frames are planned for: tracking.detector, else the
    pipeline's tracker (pipelines.tracker); the pipeline's own where no frame is tracked
    (tracking.enabled, tracking.guided off)."""
    t, m = config.tracking, config.models
    if not (t.enabled and t.guided):
        return m.detector_name
    return t.detector or pipelines.tracker(m.pipeline, m.detector_name)


def tracking_config(config: LocalizerConfig, planned: bool = False) -> LocalizerConfig:
    """The configuration of the tracked frames' detector and reference tiles: the
    pipeline's own unless they are planned for another (tracking_detector_name), with its
    own database (tracking.features, else the one `deco map build` nests in
    map.features; guided matching needs no matcher, so mnn pairs with any detector).
    The pipeline's tracker (tracking.detector empty) runs only where its database is at
    hand: with a database built without it, or none, the pipeline's own detector tracks
    from the tiles it has already, rather than detecting a second set in flight.
    ``planned``: the tracker's configuration whatever is at hand (what `deco map build`
    and `deco models export --for-config` prepare)."""
    detector = tracking_detector_name(config)
    if detector == config.models.detector_name:
        return config
    features = config.tracking.features
    if not features and config.map.features:
        nested = Path(config.map.features) / tracking_database_name(detector)
        features = str(nested) if nested.is_dir() else ""
    if not (features or config.tracking.detector or planned):
        return config
    return dataclasses.replace(config, models=dataclasses.replace(config.models, pipeline="", detector=detector,
                                                                   matcher="mnn", detector_precision="fp32"),
                               map=dataclasses.replace(config.map, features=features))


def full_budget_config(config: LocalizerConfig) -> LocalizerConfig:
    """The configuration of the full-budget frames' matcher (tracking.full_matcher_layers,
    never fewer layers than models.matcher_layers: 0 is all of them; without guided
    tracking, no frame spends it, and a matcher without layers, mnn, is the pipeline's
    own)."""
    m, t, layers = config.models, config.tracking, config.tracking.full_matcher_layers
    if (not (t.enabled and t.guided) or pipelines.matcher(m.matcher_name).backend != "onnx"
            or m.matcher_layers == 0 or (layers and layers <= m.matcher_layers)):
        return config
    return dataclasses.replace(config, models=dataclasses.replace(m, matcher_layers=layers))


GUIDED_PASS_KEYS = tuple(f"tracking.{k}" for k in (
    "reference_keypoints", "render_scale", "attitude_sigma_deg", "search_sigmas", "search_floor_px", "ratio",
    "rematch_radius_px", "rematch_max_shift_sigmas", "min_inliers", "min_inlier_ratio", "max_innovation_m",
    "max_innovation_sigmas", "max_attitude_error_deg"))
"""The tracking options a second pass guided from the first pass's pose runs by
(refine.guided_below_period_s, guided_after_full_pass), tracking on or off."""


def runs_ground_prior(config: LocalizerConfig) -> bool:
    """The refined pass ranks by the ground prior (a resolved terrain map, deco mode;
    deco_core.terrain)."""
    return (config.mode == "deco" and config.refine.enabled and config.terrain.dsm_kind == "terrain"
            and config.terrain.ground_prior and config.depth.source in ("onnx", "oracle"))


def runs_depth(config: LocalizerConfig) -> bool:
    """The configured depth source runs on some frames: DECO without a refined pass,
    or with one whose first pass ranks by depth (the default's first pass does not), or
    the ground prior of a terrain map."""
    return config.mode == "deco" and (not (config.refine.enabled and config.refine.first_pass == "baseline")
                                      or runs_ground_prior(config))


def inert_options(config: LocalizerConfig) -> dict[str, str]:
    """Options that change nothing under ``config`` -> why (``deco config show``
    marks them, the node logs them once at start-up)."""
    out: dict[str, str] = {}

    def inert(prefix: str, why: str, keep: tuple[str, ...] = ()) -> None:
        for o in options():
            if (o.key == prefix or o.key.startswith(prefix + ".")) and o.key not in keep and o.key not in out:
                out[o.key] = why

    m, r = config.models, config.refine
    if config.mode == "baseline":
        why = "mode is baseline: keypoints are ranked by detector score"
        for section in ("depth", "depth_check", "gravity", "refine", "terrain"):
            inert(section, why)
        inert("tracking.render_scale", why)
        inert("covis", why, keep=("covis.top_k", "covis.candidate_multiplier"))
    elif not runs_depth(config):
        why = "refine.first_pass is baseline: no depth source runs"
        for section in ("depth", "depth_check", "gravity"):
            inert(section, why)
    elif r.enabled and r.first_pass == "baseline":
        why = "only the terrain map's ground prior runs the depth source (no depth check, no gravity)"
        for section in ("depth_check", "gravity"):
            inert(section, why)
    if config.mode == "deco" and not r.enabled:
        inert("refine", "refine.enabled is false: one pass", keep=("refine.enabled",))
        inert("terrain", "refine.enabled is false: the ground prior ranks the refined pass")
    if config.terrain.dsm_kind == "surface" or not config.terrain.ground_prior:
        why = ("terrain.dsm_kind is surface" if config.terrain.ground_prior else "terrain.ground_prior is false")
        inert("terrain", why, keep=("terrain.dsm_kind", "terrain.min_cell_m", "terrain.ground_prior"))
    if config.map.ortho_kind == "true":
        inert("map.lean_max_height_m", "map.ortho_kind is true: nothing in it leans")
        inert("map.lean_terrain_window_m", "map.ortho_kind is true: nothing in it leans")
        inert("map.lean_buffer_m", "map.ortho_kind is true: nothing in it leans")
    elif config.map.lean_max_height_m == 0:
        inert("map.lean_terrain_window_m", "map.lean_max_height_m is 0: every match is lifted")
        inert("map.lean_buffer_m", "map.lean_max_height_m is 0: every match is lifted")
    if config.mode == "deco" and r.enabled and not r.trust_first_inliers:
        inert("refine.trust_min_covis", "refine.trust_first_inliers is false")
    if config.depth.source != "onnx":
        inert("depth.onnx_model", f"depth.source is {config.depth.source}")
        inert("depth.onnx_preset", f"depth.source is {config.depth.source}")
        inert("depth_check", "the depth check tests learned depth only (depth.source onnx)")
    if not config.depth_check.enabled:
        inert("depth_check", "depth_check.enabled is false", keep=("depth_check.enabled",))
    # a second pass guided from the first pass's pose uses the tracker's matching and gates
    after_full = r.guided_after_full_pass and r.cheap_first_pass
    if config.mode == "deco" and r.enabled and not r.cheap_first_pass:
        inert("refine.guided_after_full_pass", "no cheap first pass (refine.first_top_k, "
                                               "first_reference_keypoints, first_matcher): none is redone at full size")
    guided_pass = GUIDED_PASS_KEYS if config.mode == "deco" and r.enabled and (
        r.guided_below_period_s > 0 or after_full) else ()
    if not config.tracking.enabled:
        inert("tracking", "tracking.enabled is false", keep=("tracking.enabled",) + guided_pass)
    elif not config.tracking.guided:
        why = "tracking.guided is false"
        for o in options():
            if o.key.startswith("tracking.") and o.key not in ("tracking.enabled", "tracking.guided", "tracking.max_age_s",
                                                              "tracking.drift_m_per_s", "tracking.max_speed_mps",
                                                              *guided_pass):
                inert(o.key, why)
        if not runs_depth(config):
            inert("tracking", "tracking.guided is false and no depth source runs",
                  keep=("tracking.guided",) + guided_pass)
    if config.gravity.source == "attitude":
        inert("gravity.plane_min_confidence", "gravity.source is attitude (every frame has one)")
    if pipelines.matcher(m.matcher_name).backend != "onnx":
        for key in ("models.match_threshold", "models.matcher_layers", "models.matcher_precision",
                    "tracking.full_matcher_layers"):
            inert(key, f"the matcher is {m.matcher_name}")
    elif full_budget_config(config) is config:
        inert("tracking.full_matcher_layers", f"models.matcher_layers {m.matcher_layers} runs as many LightGlue "
                                              "layers or more (0: all)")
    if "tensorrt" not in m.providers:
        inert("models.gpu_fp16", "models.providers has no tensorrt")
        inert("models.engine_cache_dir", "models.providers has no tensorrt")
    if not m.memory_arena:
        inert("models.shared_arena", "models.memory_arena is false")
    if config.map.features and not config.reference.cache_features:
        inert("map.features", "reference.cache_features is false")
    if not (config.map.features and config.reference.cache_features):
        inert("map.detect_missing_tiles", "no map feature database is read (every tile is detected in flight)")
    return {o.key: out[o.key] for o in options() if o.key in out}


def inert_summary(inert: dict[str, str]) -> list[str]:
    """``inert_options`` as short lines, one per reason: "depth.*, gravity.* (why)",
    a section that is inert as a whole written as SECTION.*."""
    sections: dict[str, list[str]] = {}
    for o in options():
        sections.setdefault(o.key.rpartition(".")[0], []).append(o.key)
    by_reason: dict[str, list[str]] = {}
    for key, why in inert.items():
        by_reason.setdefault(why, []).append(key)
    lines = []
    for why, keys in by_reason.items():
        names, done = [], set()
        for key in keys:
            head = key.rpartition(".")[0]
            if head and all(inert.get(k) == why for k in sections[head]):
                if head not in done:
                    names.append(f"{head}.*")
                    done.add(head)
            else:
                names.append(key)
        lines.append(f"{', '.join(names)} ({why})")
    return lines


def config_yaml(config: LocalizerConfig, comment, header: tuple[str, ...] = ()) -> str:
    """``config`` as YAML, one line per option in schema order, each followed by
    ``comment(option)`` (empty: no comment)."""
    lines = list(header)
    section = None
    for o in options(instance=config):
        head, _, leaf = o.key.rpartition(".")
        if head != section:
            if head:
                lines.append(f"{head}:")
            section = head
        indent = "  " if head else ""
        value = yaml.safe_dump({leaf: list(o.default) if isinstance(o.default, tuple) else o.default},
                               default_flow_style=True, width=1000).strip()[1:-1]
        note = comment(o)
        lines.append(f"{indent}{value}  # {note}" if note else f"{indent}{value}")
    return "\n".join(lines) + "\n"


def schema_yaml() -> str:
    """config/deco.yaml: every option at its default, with its description."""
    def described(o: Option) -> str:
        note = o.meta.help
        if o.meta.range is not None:
            note += f" [{o.meta.range[0]:g}, {o.meta.range[1]:g}]"
        if o.meta.choices is not None:
            note += " (" + " | ".join(c or '""' for c in o.meta.choices) + ")"
        return note

    return config_yaml(LocalizerConfig(), described, (
        "# DECO localizer configuration: every option at its built-in default.",
        "# Generated from deco_core/config.py (python -m deco_core.config > config/deco.yaml);",
        "# a test keeps the two equal. A user file (--config, or the node's config_file)",
        "# overrides any subset; unknown keys and out-of-range values are errors.", ""))


def read_config_file(path: Path) -> dict:
    """The mapping of a localizer YAML file, unvalidated (``from_dict`` checks it)."""
    data = read_yaml(path, "config file", ConfigError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: config file must hold a mapping of options, got {type(data).__name__}")
    return data


def merge_config(base: dict, update: dict) -> dict:
    """``base`` updated by ``update``, section by section (nested mappings merge)."""
    out = dict(base)
    for k, v in update.items():
        out[k] = merge_config(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


if __name__ == "__main__":
    sys.stdout.write(schema_yaml())
