"""The DECO localization pipeline of one frame (docs/architecture.md, "One frame,
stage by stage", has the stages of the default in order and the module of each).

    reference patch -> detect candidates -> first pass (rank, select K, match, lift
    with the DSM, PnP, gates) -> DSM rendered at that pose -> ranked second pass
    (GS-CoVis from the render, match, lift, PnP, gates) -> arbitration, covariance

Every failure is a result with a status and a reason, never an exception, so that a
node or a benchmark can report it and go on. Only construction (loading the map and
the models) raises.
"""

from __future__ import annotations

import enum
import logging
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from deco_core.attitude import (Attitude, angle_between_deg, attitude_from_camera_to_world, camera_to_world,
                                gravity_from_attitude, gravity_in_camera, rotation_angle_deg)
from deco_core.camera import Intrinsics
from deco_core.config import LocalizerConfig, runs_depth
from deco_core.conventional import checks_lean, height_above_terrain
from deco_core.covis import (CovisMap, Selection, covisibility_map, dominant_plane_gravity, resize_covis_map,
                             select_baseline, select_deco, top_k)
from deco_core.depth_check import DepthCheck, check_learned_map
from deco_core.guided import GuidedMatcher, project_reference
from deco_core.models.depth import DepthQuery, DepthSource
from deco_core.models.dsm_render import DsmRenderDepth
from deco_core.models.detectors import Detector, resize_long_edge, to_original_pixels
from deco_core.models.features import Features, LazyFeatures, Matches
from deco_core.models.matchers import Matcher, MutualNearestNeighbourMatcher
from deco_core.pose import PnPResult, solve_pnp
from deco_core.quarterturn import turn_image, turned_features, unturned_xy
from deco_core.refcache import ReferenceFeatureCache, ReferencePatch
from deco_core.refmap import ReferenceMap
from deco_core.refpatch import plan_patch
from deco_core.stages import Pass, Stage, stage_key
from deco_core.terrain import GroundPrior, ground_prior, ground_weighted, runs_ground_prior
from deco_core.tracking import CarriedPose, PoseTrack, TrackedFix

log = logging.getLogger(__name__)


_MNN = MutualNearestNeighbourMatcher()
"""The cheap first pass's matcher (stateless: one for every localizer)."""


class Status(enum.IntEnum):
    """Outcome of one frame; values are stable (deco_msgs/LocalizationStatus mirrors them)."""

    OK = 0
    BAD_INPUT = 1
    NO_PRIOR = 2
    OUTSIDE_MAP = 3
    DEPTH_FAILED = 4
    TOO_FEW_KEYPOINTS = 5
    TOO_FEW_MATCHES = 6
    PNP_FAILED = 7
    REJECTED_INLIERS = 8
    REJECTED_INLIER_RATIO = 9
    REJECTED_REPROJECTION = 10
    REJECTED_IMPLAUSIBLE = 11
    INTERNAL_ERROR = 12


CAMERA_PERIOD_FRAMES = 10
"""Frames whose stamps give the camera's period (Localizer.camera_period_s)."""
BEHIND_WINDOW_FRAMES = 5
"""A second at 5 Hz: how long a caller that dropped a frame counts as behind the camera."""
WARM_UP_RUNS = 2
"""Runs of each model in Localizer.warm_up."""
SUPPORT_LOSSES = (Status.TOO_FEW_KEYPOINTS, Status.TOO_FEW_MATCHES, Status.PNP_FAILED, Status.REJECTED_INLIERS,
                  Status.REJECTED_INLIER_RATIO)
"""A track lost for want of support, which more keypoints may give (tracking.escalate_top_k);
a fix that disagrees with the prediction or the attitude is a relocalization's case."""


@dataclass(frozen=True)
class Frame:
    """One camera frame with its priors, in the map's local ENU frame."""

    image: np.ndarray
    """(H, W, 3) RGB or (H, W) gray, uint8."""
    intrinsics: Intrinsics
    stamp_ns: int = 0
    attitude: Attitude | None = None
    """Camera attitude prior (IMU + mount, or gimbal)."""
    prior_position: np.ndarray | None = None
    """(3,) local ENU prior of the camera centre (estimator, last fix, ...)."""
    prior_sigma_m: float = 10.0
    """1-sigma horizontal uncertainty of the prior position."""
    depth: np.ndarray | None = None
    """Ground-truth z-depth, read only by the ``oracle`` depth source (benchmarks)."""
    waited_s: float = 0.0
    """How long the frame waited for the localizer after it was ready (the node's
    latest-frame queue while the frame before ran; tracking.catch_up_wait_periods)."""


@dataclass
class LocalizationResult:
    success: bool
    status: Status
    reason: str
    stamp_ns: int = 0
    position_enu: np.ndarray | None = None
    position_wgs84: np.ndarray | None = None
    """(lat deg, lon deg, ellipsoidal height m)."""
    R_wc: np.ndarray | None = None
    """Camera (optical) orientation in ENU."""
    covariance: np.ndarray | None = None
    """6x6 over (x, y, z [m], rotation about x, y, z [rad]) in ENU."""
    num_candidates: int = 0
    num_selected: int = 0
    num_reference: int = 0
    num_matches: int = 0
    num_correspondences: int = 0
    num_leaning: int = 0
    """Matches not lifted: on a conventional ortho, reference points above the terrain
    (deco_core.conventional)."""
    leaning_fallback: bool = False
    """On a conventional ortho the ground matches alone gave no fix, so every match was
    lifted."""
    num_inliers: int = 0
    inlier_ratio: float = float("nan")
    reprojection_rmse_px: float = float("nan")
    mean_covis_selected: float = float("nan")
    mean_covis_all: float = float("nan")
    gravity_source: str = "none"
    depth_check: DepthCheck | None = None
    """The do-no-harm check of a learned co-visibility map (None: not run)."""
    ground_prior: GroundPrior | None = None
    """The refined pass's ground prior on a terrain map (None: not run; deco_core.terrain)."""
    fix_pass: str = "first"
    """first | refined | track: the pass whose selection gave the reported result."""
    refine_detail: str = ""
    """Why a refined pass was not kept (empty when it was, or was not run)."""
    render_from: str = ""
    """prior | track: the pose the depth source and the depth check saw (empty: no depth ran)."""
    tracking: str = "full"
    """tracked: fixed by frame-to-map tracking from the predicted pose; relocalized: there
    was a track, this frame could not be tracked (``track_lost``) and the full pipeline
    ran; full: no track to try (no fix yet, a reset, tracking.guided off)."""
    track_lost: str = ""
    """Why the track was lost on this frame (relocalized only)."""
    relocalized_from: str = ""
    """prediction: a relocalization from the tracker's prediction (tracking.relocalize_sigma_m);
    else why it was not kept (the frame's prior then decided)."""
    caught_up: bool = False
    """The frame waited too long for the full budget (tracking.catch_up_wait_periods) and ran
    the full pipeline in one pass at the pipeline's own."""
    reached_pnp: bool = False
    reference_substitute: str = ""
    """What answered where the map feature database lacked tiles of the patch's own yaw
    bin and level (ReferencePatch.substitute_note); empty when nothing was missing."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    debug: "LocalizationDebug | None" = None

    def to_json(self) -> dict:
        arr = lambda a: None if a is None else np.asarray(a).tolist()
        return {
            "stamp_ns": int(self.stamp_ns), "success": self.success, "status": self.status.name,
            "reason": self.reason, "position_enu": arr(self.position_enu),
            "position_wgs84": arr(self.position_wgs84), "R_wc": arr(self.R_wc), "covariance": arr(self.covariance),
            "num_candidates": self.num_candidates, "num_selected": self.num_selected,
            "num_reference": self.num_reference, "num_matches": self.num_matches,
            "num_correspondences": self.num_correspondences, "num_leaning": self.num_leaning,
            "leaning_fallback": self.leaning_fallback,
            "num_inliers": self.num_inliers,
            "inlier_ratio": _finite_or_none(self.inlier_ratio),
            "reprojection_rmse_px": _finite_or_none(self.reprojection_rmse_px),
            "mean_covis_selected": _finite_or_none(self.mean_covis_selected),
            "mean_covis_all": _finite_or_none(self.mean_covis_all),
            "gravity_source": self.gravity_source, "reached_pnp": self.reached_pnp,
            "depth_check": None if self.depth_check is None else self.depth_check.to_json(),
            "ground_prior": None if self.ground_prior is None else self.ground_prior.to_json(),
            "fix_pass": self.fix_pass, "refine_detail": self.refine_detail, "render_from": self.render_from,
            "tracking": self.tracking, "track_lost": self.track_lost, "relocalized_from": self.relocalized_from,
            "reference_substitute": self.reference_substitute, "caught_up": self.caught_up,
            "timings_ms": {k: round(v, 3) for k, v in self.timings_ms.items()},
        }


@dataclass
class LocalizationDebug:
    """Intermediate arrays for visualisation (``localize(..., debug=True)``)."""

    depth: np.ndarray | None
    covis: CovisMap | None
    candidates: Features
    selection: Selection
    reference: ReferencePatch
    matches: Matches
    inlier_mask: np.ndarray
    """(len(matches),) bool: match is a PnP inlier."""


@dataclass(frozen=True)
class _View:
    """Where DSM renders of a frame are made from, and which estimate gave it."""

    position: np.ndarray
    attitude: Attitude
    source: str


@dataclass
class _Pass:
    """One selection -> match -> PnP -> gates pass of a frame."""

    run: Pass
    covis: CovisMap | None
    selection: Selection
    selected: Features
    reference: ReferencePatch
    matches: Matches | None = None
    num_correspondences: int = 0
    num_leaning: int = 0
    leaning_fallback: bool = False
    pnp: PnPResult | None = None
    inlier_mask: np.ndarray | None = None
    error: FrameError | None = None
    ground: GroundPrior | None = None


class _AtPrediction:
    """What tracking a frame needs at the predicted pose and not from the image: the
    reference patch of each feature cache and the DSM render, each made once for all
    the frame's attempts. ``start`` makes the first attempt's on another thread while the
    image is detected (tracking.prepare_beside_detection); ``wait`` hands the stage
    timings it took to the frame's."""

    def __init__(self, localizer: "Localizer", carried: CarriedPose, intrinsics: Intrinsics, mode: str):
        self._localizer = localizer
        self._carried = carried
        self._intrinsics = intrinsics
        self._mode = mode
        self._patches: dict[int, ReferencePatch | FrameError] = {}
        self._covis: list[CovisMap | None] = []
        self._future: Future | None = None
        self._timings: dict = {}

    def start(self, pool: ThreadPoolExecutor, features: ReferenceFeatureCache, run: Pass) -> None:
        self._future = pool.submit(self._prepare, features, run)

    def _prepare(self, features: ReferenceFeatureCache, run: Pass) -> None:
        try:
            self.patch(features, self._timings, run)
        except FrameError:
            return
        if self._mode == "deco":
            self.covis(self._timings, run)

    def wait(self, timings: dict) -> None:
        """Join the work started (its exceptions are the frame's) and add its timings."""
        future, self._future = self._future, None
        if future is not None:
            try:
                future.result()
            finally:
                timings.update(self._timings)

    def join(self) -> None:
        """Wait for the work started without taking its outcome: the renderer and the
        caches are not used by two threads at once, whatever the frame ended in."""
        if self._future is not None:
            self._future.exception()

    def patch(self, features: ReferenceFeatureCache, timings: dict, run: Pass) -> ReferencePatch:
        found = self._patches.get(id(features))
        if found is None:
            loc, carried = self._localizer, self._carried
            with _timed(timings, Stage.REFERENCE, run):
                try:
                    plan = loc._plan(carried.position, carried.sigma_m, carried.attitude, self._intrinsics)
                    found = features.patch(plan, loc.config.tracking.reference_keypoints)
                except ValueError as exc:
                    found = FrameError(Status.BAD_INPUT, f"no reference patch at the prediction: {exc}")
            self._patches[id(features)] = found
        if isinstance(found, FrameError):
            raise FrameError(found.status, found.reason)
        return found

    def covis(self, timings: dict, run: Pass) -> CovisMap | None:
        if not self._covis:
            loc, carried = self._localizer, self._carried
            with _timed(timings, Stage.RENDER, run):
                self._covis.append(loc._rendered_covis(camera_to_world(carried.attitude), carried.position,
                                                       self._intrinsics, loc.config.tracking.render_scale))
        return self._covis[0]


def _render_intrinsics(intrinsics: Intrinsics, scale: float) -> Intrinsics:
    """The camera a DSM render at ``scale`` of the image resolution is made with."""
    return intrinsics.scaled(max(8, round(intrinsics.width * scale)), max(8, round(intrinsics.height * scale)))


class FrameError(Exception):
    """A frame that cannot be processed; carries the status to report."""

    def __init__(self, status: Status, reason: str):
        super().__init__(reason)
        self.status = status
        self.reason = reason


class Localizer:
    def __init__(
        self,
        config: LocalizerConfig,
        refmap: ReferenceMap,
        detector: Detector,
        matcher: Matcher,
        reference: ReferenceFeatureCache,
        depth_source: Callable[[], DepthSource],
        renderer: Callable[[], DsmRenderDepth],
        tracking: tuple[Detector, ReferenceFeatureCache] | None = None,
        full_matcher: Callable[[], Matcher] | None = None,
    ):
        """Assembled by deco_core.assembly.build_localizer. ``detector`` detects the
        camera images, ``reference`` holds the map's features; ``depth_source`` and
        ``renderer`` make (or hand out shared) what ``config.depth`` names and the DSM
        renderer of the depth check and the refined pass, each asked for once.
        ``tracking``: the detector and reference features of the tracked frames when
        they are not the pipeline's (tracking.detector); ``full_matcher`` makes (or hands
        out shared) the matcher of the frames that spend the full budget
        (tracking.full_matcher_layers; default: ``matcher``)."""
        self.config = config
        self.refmap = refmap
        self.detector = detector
        self.matcher = matcher
        self.reference = reference
        self.track_detector, self.track_reference = tracking or (detector, reference)
        self._make_full_matcher = full_matcher or (lambda: matcher)
        self._full_matcher: Matcher | None = None
        self._make_depth_source = depth_source
        self._make_renderer = renderer
        # A configuration that runs the depth source loads it now (a bad model fails at
        # start-up); any other loads it only if a frame asks for it, so the node never holds it
        self._depth_source = depth_source() if runs_depth(config) else None
        self._renderer: DsmRenderDepth | None = None
        self.track = PoseTrack(config.tracking)
        """The last fixes, carried to later frames for the DSM renders (deco_core.tracking)."""
        self._stamps: deque[int] = deque(maxlen=CAMERA_PERIOD_FRAMES)
        self._localized: deque[int] = deque(maxlen=CAMERA_PERIOD_FRAMES)
        self._beside_detection: ThreadPoolExecutor | None = None
        self._catching_up = False

    @property
    def depth_source(self) -> DepthSource:
        if self._depth_source is None:
            self._depth_source = self._make_depth_source()
        return self._depth_source

    @property
    def full_matcher(self) -> Matcher:
        """The matcher of the frames that spend the full budget (_full_budget)."""
        if self._full_matcher is None:
            self._full_matcher = self._make_full_matcher()
        return self._full_matcher

    def _prepare_thread(self) -> ThreadPoolExecutor:
        if self._beside_detection is None:
            self._beside_detection = ThreadPoolExecutor(1, thread_name_prefix="deco-prepare")
        return self._beside_detection

    @property
    def renderer(self) -> DsmRenderDepth:
        """The DSM renderer (asked for on first use: its index of the DSM costs memory)."""
        if self._renderer is None:
            self._renderer = self._make_renderer()
        return self._renderer

    def warm_up(self, width: int = 640, height: int = 480) -> None:
        """Run each detector at the sizes frames are detected at with its descriptions,
        and the matcher at the full pipeline's K, on a textured image of the camera's
        size (640x480 unless told: the detector sees it resized to a longer side), the
        full-budget frames' matcher at their K (tracking.full_matcher_layers), and
        build the DSM renderer the default's passes use, so that the first live frame
        does not pay onnxruntime's first runs and the renderer's index (a cold first
        frame took 981 ms where the same frame warm took 587; onnxruntime's second run
        of a size was still 1.5x slower than its third). The track is left empty."""
        image = np.random.default_rng(0).integers(0, 256, (height, width, 3), np.uint8)
        t = self.config.tracking
        sizes = [(self.detector, 0, self.config.covis.top_k, self.matcher)]
        if t.enabled and t.guided:
            sizes.append((self.track_detector, t.query_edge, t.top_k, None))  # tracked frames match guided
        pipeline_size = None
        for detector, edge, k, matcher in sizes:
            for _ in range(WARM_UP_RUNS):
                candidates = self._detect_query(image, edge, detector)
                if len(candidates):
                    selected = candidates.subset(np.arange(min(k, len(candidates))))
                    if matcher is not None:
                        matcher.match(selected, selected)
            pipeline_size = candidates if pipeline_size is None else pipeline_size
        if t.enabled and t.guided and self.full_matcher is not self.matcher:
            # the full-budget frames' matcher (a 1 Hz camera's relocalizations), on the
            # pipeline size's candidates
            selected = pipeline_size.subset(np.arange(min(self._full_top_k(), len(pipeline_size))))
            for _ in range(WARM_UP_RUNS):
                self.full_matcher.match(selected, selected)
        if self.config.mode == "deco":
            _ = self.renderer

    # -- the pipeline ----------------------------------------------------------

    def localize(self, frame: Frame, mode: str | None = None, debug: bool = False) -> LocalizationResult:
        mode = mode or self.config.mode
        result = LocalizationResult(False, Status.INTERNAL_ERROR, "", stamp_ns=int(frame.stamp_ns))
        timings = result.timings_ms
        t_start = time.perf_counter()
        if frame.waited_s > 0:
            timings[stage_key(Stage.WAIT)] = frame.waited_s * 1e3
        self._catching_up = False
        # above the full budget's period a tracked frame is a small share of it: drops there
        # are the relocalizations', which fewer tracked keypoints would not shorten
        behind = self.frames_dropped_lately(int(frame.stamp_ns)) > 0 and not self._spends_full_budget()
        self.note_frame_stamp(int(frame.stamp_ns))
        self._localized.append(int(frame.stamp_ns))
        self._catching_up = result.caught_up = self._spends_full_budget() and self._waited_too_long(frame)
        try:
            self._run(frame, mode, debug, result, timings, behind)
        except FrameError as exc:
            result.status, result.reason = _untraced(exc).status, exc.reason
        except Exception as exc:  # the pipeline must never take its caller down
            log.exception("frame %d: unexpected error", frame.stamp_ns)
            result.status, result.reason = Status.INTERNAL_ERROR, f"{type(exc).__name__}: {exc}"
        timings[stage_key(Stage.TOTAL)] = (time.perf_counter() - t_start) * 1e3
        return result

    def _run(self, frame: Frame, mode: str, debug: bool, result: LocalizationResult, timings: dict,
             behind: bool) -> None:
        if mode not in ("deco", "baseline"):
            raise FrameError(Status.BAD_INPUT, f"unknown mode {mode!r}")
        image = _check_image(frame)
        candidates = None
        carried, result.track_lost = self._prediction(frame)
        if carried is not None:
            t = self.config.tracking
            attempts = [(Pass.TRACK, self.track_detector, self.track_reference)]
            if self.track_detector is not self.detector and t.retrack:
                attempts.append((Pass.RETRACK, self.detector, self.reference))
            losses = []
            attempt = 0
            full_edge = self.config.models.query_edge
            edges = {Pass.ESCALATE: full_edge if t.escalate_full_size else t.query_edge or full_edge}
            detections: dict[tuple[int, int], Features | LazyFeatures] = {}
            prepared = _AtPrediction(self, carried, frame.intrinsics, mode)
            if t.prepare_beside_detection:
                prepared.start(self._prepare_thread(), self.track_reference, Pass.TRACK)
            try:
                while attempt < len(attempts):
                    run, detector, reference = attempts[attempt]
                    attempt += 1
                    edge = edges.get(run, t.query_edge or full_edge)
                    top_k = (t.escalate_top_k if run is Pass.ESCALATE else
                             t.behind_top_k if behind and t.behind_top_k else t.top_k)
                    turns = reference.quarter_turns(carried.attitude.yaw)
                    detected = detections.get((id(detector), edge, turns))
                    if detected is None:
                        with _timed(timings, Stage.DETECT, run):
                            detected = detections[id(detector), edge, turns] = self._detect_query(
                                image, edge, detector, turns)
                    try:
                        tracked = self._track(frame, mode, detected, carried, timings, run, reference, top_k,
                                              prepared=prepared)
                    except FrameError as exc:
                        lost = _untraced(exc)
                    else:
                        if tracked.error is None:
                            result.tracking, result.fix_pass = "tracked", run.value
                            self._finish(tracked, frame, result, debug, None, detected)
                            return
                        lost = tracked.error
                    losses.append(f"{lost.status.name.lower()}: {lost.reason}" if len(attempts) == 1 else
                                  f"{run.value} {detector.name} {lost.status.name.lower()}: {lost.reason}")
                    if detector is self.detector and edge == full_edge:
                        candidates = detected
                    if (attempt == len(attempts) and run is not Pass.ESCALATE and lost.status in SUPPORT_LOSSES
                            and t.escalate_top_k and (t.escalate_top_k > top_k or edges[Pass.ESCALATE] != edge)):
                        attempts.append((Pass.ESCALATE, self.detector, self.reference))
            finally:
                prepared.join()
            result.track_lost = "; ".join(losses)
        if result.track_lost:
            # the fixes stay: a relocalized fix with the last one gives the velocity again
            # (PoseTrack refuses an implausible one, e.g. from a wrong fix before)
            result.tracking = "relocalized"
            log.info("frame %d: track lost (%s): relocalizing", frame.stamp_ns, result.track_lost)
            sigma = self.config.tracking.relocalize_sigma_m
            if carried is not None and sigma:
                # the prediction is tighter than the frame's prior: a smaller patch for the
                # global matcher and tighter gates; a wrong prediction fails them, and the
                # frame's prior decides
                at_prediction = replace(frame, prior_position=carried.position,
                                        prior_sigma_m=max(sigma, carried.sigma_m))
                if candidates is None:
                    with _timed(timings, Stage.DETECT):
                        candidates = self._detect_query(image, turns=self.reference.quarter_turns(frame.attitude.yaw))
                try:
                    self._run_full(at_prediction, mode, image, debug, result, timings, candidates)
                    result.relocalized_from = "prediction"
                    return
                except FrameError as exc:
                    result.relocalized_from = f"prior (from the prediction: {_untraced(exc).reason})"
        self._run_full(frame, mode, image, debug, result, timings, candidates)

    def _prediction(self, frame: Frame) -> tuple[CarriedPose | None, str]:
        """The pose the last fixes predict for a frame to be tracked from, or None and
        why not when there was a track ("" when there was none to try)."""
        t = self.config.tracking
        if not (t.enabled and t.guided) or frame.attitude is None:
            return None, ""
        age = self.track.age_s(int(frame.stamp_ns))
        if age is None:
            return None, ""
        carried = self.track.predict(int(frame.stamp_ns), frame.attitude)
        if carried is None:
            return None, (f"the last fix is {age:.1f} s old (tracking.max_age_s {t.max_age_s})" if age >= 0
                          else f"the frame is {-age:.1f} s older than the last fix")
        if carried.sigma_m > t.max_sigma_m:
            return None, (f"the prediction's sigma {carried.sigma_m:.1f} m > tracking.max_sigma_m {t.max_sigma_m} "
                          f"({'one fix: no velocity yet' if carried.fixes == 1 else 'the last fix is too old'})")
        if frame.prior_position is not None and np.all(np.isfinite(frame.prior_position)):
            # the estimator disagrees beyond both sigmas: its prior, not the track, decides
            gap = float(np.hypot(*(carried.position[:2] - np.asarray(frame.prior_position, float)[:2])))
            limit = 3.0 * (frame.prior_sigma_m + carried.sigma_m)
            if gap > limit:
                return None, (f"the prediction {np.round(carried.position[:2], 1).tolist()} is {gap:.0f} m from the "
                              f"frame's prior {np.round(np.asarray(frame.prior_position, float)[:2], 1).tolist()} "
                              f"(3 sigmas of both: {limit:.0f} m)")
        if not self.refmap.contains(carried.position[:2])[0]:
            return None, "the predicted position is outside the map"
        return carried, ""

    def _run_full(self, frame: Frame, mode: str, image: np.ndarray, debug: bool, result: LocalizationResult,
                  timings: dict, candidates: Features | LazyFeatures | None) -> None:
        """The full pipeline from the frame's prior (``candidates``: the frame's detection
        when a lost track made it already)."""
        cfg = self.config
        if frame.prior_position is None or frame.attitude is None:
            raise FrameError(Status.NO_PRIOR, "a prior position and a camera attitude are needed to pick the map patch")
        prior = np.asarray(frame.prior_position, float).reshape(3)
        if not np.all(np.isfinite(prior)):
            raise FrameError(Status.BAD_INPUT, f"prior position is not finite: {prior.tolist()}")
        if not self.refmap.contains(prior[:2])[0]:
            x0, x1, y0, y1 = self.refmap.bounds_local
            raise FrameError(Status.OUTSIDE_MAP, f"prior position ({prior[0]:.1f}, {prior[1]:.1f}) m is outside the map "
                                                 f"[{x0:.0f}, {x1:.0f}] x [{y0:.0f}, {y1:.0f}]")
        with _timed(timings, Stage.REFERENCE):
            try:
                plan = self._plan(prior, frame.prior_sigma_m, frame.attitude, frame.intrinsics)
            except ValueError as exc:
                raise FrameError(Status.BAD_INPUT, str(exc)) from None
            reference = self.reference.patch(plan, self._full_budget()[1])
        if candidates is not None and candidates.turns != reference.quarter_turns:
            candidates = None  # a tracked attempt's detection, turned onto another sheet
        result.num_reference = len(reference.features)
        result.reference_substitute = reference.substitute_note
        if len(reference.features) < self._min_support(frame):
            raise FrameError(Status.TOO_FEW_KEYPOINTS,
                             f"only {len(reference.features)} reference keypoints in the map patch")

        refine = mode == "deco" and cfg.refine.enabled
        depth = None
        covis_map = None
        if mode == "deco" and not (refine and cfg.refine.first_pass == "baseline"):
            view = self._render_view(frame, prior)
            result.render_from = view.source
            with _timed(timings, Stage.DEPTH):
                depth = self._depth(frame, image, view)
            with _timed(timings, Stage.COVIS):
                covis_map, result.gravity_source = self._covis_map(frame, depth)
            if covis_map is not None and self._checks_depth():
                with _timed(timings, Stage.DEPTH_CHECK):
                    result.depth_check = self._check_depth(frame, view, covis_map)
                if result.depth_check.fired:
                    covis_map = None

        if candidates is None:
            with _timed(timings, Stage.DETECT):
                candidates = self._detect_query(image, turns=reference.quarter_turns)
        result.num_candidates = len(candidates)
        if len(candidates) < self._min_support(frame):
            raise FrameError(Status.TOO_FEW_KEYPOINTS, f"only {len(candidates)} keypoints detected in the image "
                                                       "(textureless or blank frame?)")
        first, run = None, Pass.FIRST
        r = cfg.refine
        if refine and r.cheap_first_pass and not self._catching_up:
            # a cheaper first pass: its pose only seeds the render and the patch (a late
            # frame's one pass is already the cheaper budget's, and it mostly fails where
            # frames run late: on a map from another time)
            first = self._select(candidates, covis_map, _strongest(reference, r.first_reference_keypoints), timings,
                                 top_k=r.first_top_k)
            self._solve(first, frame, prior, timings, matcher=_MNN if r.first_matcher == "mnn" else None)
            if first.error is not None:
                result.refine_detail = f"cheap first pass failed ({first.error.reason}): redone at full size"
                first, run = None, Pass.FULL
        if first is None:
            first = self._select(candidates, covis_map, reference, timings, run, top_k=self._full_budget()[0])
            self._solve(first, frame, prior, timings, matcher=self._budget_matcher())
        kept = first
        if refine and first.error is None:
            if self._guides_second_pass() or (run is Pass.FULL and r.guided_after_full_pass):
                second = self._guided_pass(first, candidates, frame, mode, timings)
            else:
                second = self._refined_pass(first, candidates, frame, prior, timings)
            result.ground_prior = second.ground
            if second.error is not None:
                detail = f"refined pass not kept: {second.error.reason}"
            else:
                kept, detail = self._arbitrate(first, second)
            result.refine_detail = "; ".join(filter(None, [result.refine_detail, detail]))
        result.fix_pass = "refined" if kept is not first else "first"
        self._finish(kept, frame, result, debug, depth if kept is first else None, candidates)

    def _finish(self, kept: "_Pass", frame: Frame, result: LocalizationResult, debug: bool,
                depth: np.ndarray | None, candidates: Features | LazyFeatures) -> None:
        """Report the kept pass: its failure, or the fix (which the track then carries)."""
        self._record(kept, result)
        result.num_candidates = len(candidates)
        if debug:
            result.debug = LocalizationDebug(depth, kept.covis, candidates, kept.selection, kept.reference,
                                             kept.matches, kept.inlier_mask)
        if kept.error is not None:
            raise kept.error
        pnp = kept.pnp
        centre = pnp.camera_centre
        result.position_enu = centre
        result.position_wgs84 = self.refmap.local_to_wgs84(centre)[0]
        result.R_wc = pnp.R_cw.T
        result.covariance = self._reported_covariance(pnp.covariance, kept.reference.gsd)
        result.success, result.status, result.reason = True, Status.OK, ""
        sigma = float(np.sqrt(max(result.covariance[0, 0], result.covariance[1, 1])))
        self.track.add(TrackedFix(int(frame.stamp_ns), centre, result.R_wc, sigma, frame.attitude))

    def note_frame_stamp(self, stamp_ns: int) -> None:
        """A camera frame's stamp, localized or not: a caller that drops frames (the node's
        latest-frame slot) notes every frame, so the period is the camera's."""
        if int(stamp_ns) not in self._stamps:
            self._stamps.append(int(stamp_ns))

    def frames_dropped_lately(self, stamp_ns: int) -> int:
        """Of the last BEHIND_WINDOW_FRAMES frames noted before ``stamp_ns``, those never
        localized: the caller is behind the camera (tracking.behind_top_k)."""
        before = sorted(s for s in self._stamps if s < stamp_ns)[-BEHIND_WINDOW_FRAMES:]
        return sum(s not in self._localized for s in before)

    @property
    def camera_period_s(self) -> float | None:
        """The shortest interval between the last frames' stamps (the camera's period: frames
        the node dropped only lengthen the others); None before two frames."""
        stamps = np.sort(np.asarray(self._stamps, np.int64))
        steps = np.diff(stamps)
        steps = steps[steps > 0]
        return float(steps.min()) / 1e9 if len(steps) else None

    def _spends_full_budget(self) -> bool:
        t, period = self.config.tracking, self.camera_period_s
        return (t.enabled and t.guided and period is not None and period >= t.full_budget_period_s
                and not self._catching_up)

    def _waited_too_long(self, frame: Frame) -> bool:
        """The frame waited for its caller longer than tracking.catch_up_wait_periods of the
        camera's period: the frame before overran it, and a full budget now would push the
        next fixes further behind."""
        periods, period = self.config.tracking.catch_up_wait_periods, self.camera_period_s
        return bool(periods and period and frame.waited_s > periods * period)

    def _budget_matcher(self) -> Matcher:
        """The matcher of a frame's passes through the full pipeline (_full_budget)."""
        return self.full_matcher if self._spends_full_budget() else self.matcher

    def _full_budget(self) -> tuple[int, int]:
        """K and the reference keypoints of a frame run through the full pipeline: with
        tracking, tracked frames are cheap, so the others may spend more where the
        camera's period allows (tracking.full_top_k, tracking.full_reference_keypoints,
        tracking.full_matcher_layers: _budget_matcher, tracking.full_budget_period_s),
        never less than a configuration's own (covis.top_k, reference.max_keypoints)."""
        cfg = self.config
        if not self._spends_full_budget():
            return cfg.covis.top_k, cfg.reference.max_keypoints
        return self._full_top_k(), max(cfg.tracking.full_reference_keypoints, cfg.reference.max_keypoints)

    def _full_top_k(self) -> int:
        """The full budget's K (_full_budget, where the camera's period allows it)."""
        cfg = self.config
        return min(max(cfg.tracking.full_top_k, cfg.covis.top_k), cfg.covis.num_candidates)

    def _select(self, candidates: Features | LazyFeatures, covis_map: CovisMap | None, reference: ReferencePatch,
                timings: dict, run: Pass = Pass.FIRST, top_k: int = 0, covisible: np.ndarray | None = None,
                covisible_min: float = 0.0) -> "_Pass":
        """Rank the candidates (DECO with a co-visibility map, else by score) and keep ``top_k``
        (0: covis.top_k) for matching against ``reference``; the kept ones are described
        now when the detector is split (stage ``describe``). ``covisible``: candidates
        known co-visible where the map gives them ``covisible_min`` or more (select_deco)."""
        params = replace(self.config.covis, top_k=top_k) if top_k else self.config.covis
        with _timed(timings, Stage.SELECT, run):
            if covis_map is not None:
                selection = select_deco(candidates.keypoints_xy, candidates.scores, covis_map, params, covisible,
                                        covisible_min)
            else:
                selection = select_baseline(candidates.scores, params)
        with _timed(timings, Stage.DESCRIBE, run):
            selected = candidates.subset(selection.indices)
        return _Pass(run, covis_map, selection, selected, reference)

    def _solve(self, p: "_Pass", frame: Frame, prior: np.ndarray, timings: dict,
               matcher: Matcher | None = None, prior_sigma_m: float | None = None) -> None:
        """Match (with ``matcher``, default the pipeline's), lift, PnP and gates of one
        pass against ``prior`` (of ``prior_sigma_m``, default the frame's); a failure is
        kept in ``p.error``."""
        cfg = self.config
        reference = p.reference
        matcher = matcher or self.matcher
        with _timed(timings, Stage.MATCH, p.run):
            # a guided match compares positions in the camera image; any other, where both
            # images are seen alike (LightGlue's positions): in the turned image
            query = p.selected if isinstance(matcher, GuidedMatcher) else turned_features(p.selected, p.selected.turns)
            p.matches = matcher.match(query, reference.features)
        with _timed(timings, Stage.LIFT, p.run):
            uv = p.selected.keypoints_xy[p.matches.indices[:, 0]].astype(np.float64)
            ref_xy = reference.local_xy(reference.features.keypoints_xy[p.matches.indices[:, 1]])
            z = self.refmap.dsm_height(ref_xy)
            lifted = np.isfinite(z)
            leaning = np.zeros_like(lifted)
            if checks_lean(cfg):
                # a conventional ortho shows what stands above the ground metres from where the DSM has it
                above = height_above_terrain(self.refmap, ref_xy, z, cfg.map.lean_terrain_window_m,
                                             cfg.map.lean_buffer_m)
                leaning = lifted & ~(above <= cfg.map.lean_max_height_m)
        sigma = frame.prior_sigma_m if prior_sigma_m is None else prior_sigma_m
        xyz = np.column_stack([ref_xy, z])
        self._lift_solve(p, frame, prior, sigma, timings, uv, xyz, lifted & ~leaning)
        p.num_leaning = int(leaning.sum())
        if p.error is not None and p.num_leaning and int(lifted.sum()) >= self._min_support(frame):
            # the ground alone gives no fix: every match lifted, as on a true ortho (a fix the lean
            # biases rather than none)
            p.error, p.pnp, p.num_leaning, p.leaning_fallback = None, None, 0, True
            pnp_key = stage_key(Stage.PNP, p.run)
            first_ms = timings.pop(pnp_key, 0.0)
            self._lift_solve(p, frame, prior, sigma, timings, uv, xyz, lifted)
            timings[pnp_key] = timings.get(pnp_key, 0.0) + first_ms

    def _lift_solve(self, p: "_Pass", frame: Frame, prior: np.ndarray, sigma: float, timings: dict,
                    uv: np.ndarray, xyz: np.ndarray, lifted: np.ndarray) -> None:
        """PnP and gates of the pass's matches where ``lifted`` (image ``uv``, map ``xyz``)."""
        cfg = self.config
        p.inlier_mask = np.zeros(len(p.matches), bool)
        p.num_correspondences = int(lifted.sum())
        support = self._min_support(frame)
        if p.num_correspondences < support:
            left_out = int(np.isfinite(xyz[:, 2]).sum()) - p.num_correspondences
            p.error = FrameError(Status.TOO_FEW_MATCHES,
                                 f"{len(p.matches)} matches, {p.num_correspondences} with DSM heights"
                                 f"{f' on the ground ({left_out} above it in a conventional ortho)' if left_out else ''}"
                                 f": fewer than {_support_text(support, cfg)}")
            return
        with _timed(timings, Stage.PNP, p.run):
            p.pnp = solve_pnp(uv[lifted], xyz[lifted], frame.intrinsics, cfg.pnp)
        if p.pnp.inliers is not None:
            p.inlier_mask[np.flatnonzero(lifted)[p.pnp.inliers]] = True
        if not p.pnp.success:
            p.error = FrameError(Status.PNP_FAILED, p.pnp.reason)
            return
        try:
            self._gate(p.pnp, prior, sigma, frame.attitude)
        except FrameError as exc:
            p.error = _untraced(exc)

    def _track(self, frame: Frame, mode: str, candidates: Features | LazyFeatures, carried: CarriedPose,
               timings: dict, run: Pass, features: ReferenceFeatureCache, top_k: int,
               covisible: np.ndarray | None = None, covisible_min: float = 0.0,
               prepared: _AtPrediction | None = None) -> "_Pass":
        """Frame-to-map tracking of the frame's ``candidates``: the reference patch of
        ``features`` at the predicted pose, its keypoints projected into the image, the
        query keypoints (ranked by the DSM rendered there in mode deco) matched only near
        their predictions, PnP, the pipeline's gates against the prediction and the
        tracking gates. The pass, its failure in ``error`` (FrameError: nothing to match).
        ``prepared``: the patch and render at ``carried`` of the frame's attempts so far."""
        t = self.config.tracking
        R_wc, centre = camera_to_world(carried.attitude), carried.position
        prepared = prepared or _AtPrediction(self, carried, frame.intrinsics, mode)
        prepared.wait(timings)
        reference = prepared.patch(features, timings, run)
        if reference.quarter_turns != candidates.turns:
            # a second pass whose pose reads another quarter of the compass than the prior
            raise FrameError(Status.TOO_FEW_MATCHES, f"the patch at the pose is turned {reference.quarter_turns} "
                                                     f"quarter turns, the image was detected at {candidates.turns}")
        covis_map = prepared.covis(timings, run) if mode == "deco" else None
        p = self._select(candidates, covis_map, reference, timings, run, top_k=top_k, covisible=covisible,
                         covisible_min=covisible_min)
        with _timed(timings, Stage.LIFT, run):
            ref_xy = reference.local_xy(reference.features.keypoints_xy)
            points = np.column_stack([ref_xy, self.refmap.dsm_height(ref_xy)])
            projected = project_reference(points, R_wc, centre, frame.intrinsics, carried.sigma_m,
                                          np.radians(t.attitude_sigma_deg), t.search_sigmas, t.search_floor_px)
        if len(candidates) < t.min_inliers or projected.num_visible < t.min_inliers:
            raise FrameError(Status.TOO_FEW_KEYPOINTS, f"{len(candidates)} keypoints detected, "
                                                       f"{projected.num_visible} reference keypoints predicted in the "
                                                       f"image (tracking.min_inliers {t.min_inliers})")
        self._solve(p, frame, centre, timings, matcher=GuidedMatcher(projected, t.ratio),
                    prior_sigma_m=carried.sigma_m)
        if p.error is None:
            try:
                self._gate_track(p.pnp, carried)
            except FrameError as exc:
                p.error = _untraced(exc)
        if p.error is None and t.rematch_radius_px > 0:
            p = self._rematched(p, frame, centre, points, carried, timings)
        return p

    def _rematched(self, p: "_Pass", frame: Frame, centre: np.ndarray, points: np.ndarray, carried: CarriedPose,
                   timings: dict) -> "_Pass":
        """The tracked pass matched again from its own fix: the reference keypoints
        projected with the PnP pose, each query keypoint matched within
        tracking.rematch_radius_px of them, PnP again; its pose kept when it has more
        inliers, within tracking.rematch_max_shift_sigmas of the first fix and passes
        the gates. The track was held on the first match's support:
        matches found around a fix prove nothing about it (kept on their own counts, a
        track held through frames it should have lost, 3-5 m off on a map from another
        time)."""
        t, projecting, solving = self.config.tracking, {}, {}
        with _timed(projecting, Stage.LIFT, p.run):
            projected = project_reference(points, p.pnp.R_cw.T, p.pnp.camera_centre, frame.intrinsics, 0.0, 0.0, 0.0,
                                          t.rematch_radius_px)
        again = _Pass(p.run, p.covis, p.selection, p.selected, p.reference)
        self._solve(again, frame, centre, solving, matcher=GuidedMatcher(projected, t.ratio),
                    prior_sigma_m=carried.sigma_m)
        for part in (projecting, solving):  # the stages' times are the first solve's and these
            for key, ms in part.items():
                timings[key] = timings.get(key, 0.0) + ms
        if again.error is None and again.pnp.num_inliers > p.pnp.num_inliers and \
                _shift_sigmas(p.pnp, again.pnp) <= t.rematch_max_shift_sigmas:
            try:
                self._gate_track(again.pnp, carried)
            except FrameError:
                return p
            return again
        return p

    def _gate_track(self, pnp: PnPResult, carried: CarriedPose) -> None:
        """The tracking gates: a tracked fix needs more support than a relocalization
        (its matches were found near the prediction, so few of them prove little) and
        must agree with the prediction it came from."""
        t = self.config.tracking
        if pnp.num_inliers < t.min_inliers:
            raise FrameError(Status.REJECTED_INLIERS, f"{pnp.num_inliers} inliers < tracking.min_inliers={t.min_inliers}")
        if pnp.inlier_ratio < t.min_inlier_ratio:
            raise FrameError(Status.REJECTED_INLIER_RATIO, f"inlier ratio {pnp.inlier_ratio:.3f} < "
                                                           f"tracking.min_inlier_ratio={t.min_inlier_ratio}")
        innovation = float(np.linalg.norm(pnp.camera_centre - carried.position))
        limit = max(t.max_innovation_m, t.max_innovation_sigmas * carried.sigma_m)
        if innovation > limit:
            raise FrameError(Status.REJECTED_IMPLAUSIBLE,
                             f"fix {innovation:.1f} m from the prediction (limit {limit:.1f} m)")
        turn = rotation_angle_deg(pnp.R_cw.T @ camera_to_world(carried.attitude).T)
        if turn > t.max_attitude_error_deg:
            raise FrameError(Status.REJECTED_IMPLAUSIBLE, f"fix orientation {turn:.1f} deg from the predicted attitude "
                                                          f"(tracking.max_attitude_error_deg {t.max_attitude_error_deg})")

    def _trusted(self, first: "_Pass") -> tuple[np.ndarray | None, float]:
        """The candidates the second pass counts as co-visible (the first pass's PnP
        inliers, refine.trust_first_inliers) and the rendered co-visibility they need."""
        params = self.config.refine
        if not params.trust_first_inliers:
            return None, 0.0
        return first.selection.indices[first.matches.indices[first.inlier_mask, 0]], params.trust_min_covis

    def _guides_second_pass(self) -> bool:
        below, t = self.config.refine.guided_below_period_s, self.config.tracking
        period = self.camera_period_s
        if period is None:
            # a tracker's first frame: at 5 Hz the frames its second pass outlasts are lost
            return below > 0 and t.enabled and t.guided
        return period < below

    def _guided_pass(self, first: "_Pass", candidates: Features | LazyFeatures, frame: Frame, mode: str,
                     timings: dict) -> "_Pass":
        """The second pass tracked from the first pass's pose (refine.guided_below_period_s):
        the DSM rendered there ranks the keypoints, each matched near its prediction, and
        the tracking gates hold the fix to that pose."""
        pnp = first.pnp
        sigma = max(self.config.refine.patch_sigma_m, float(np.sqrt(max(pnp.covariance[0, 0], pnp.covariance[1, 1]))))
        carried = CarriedPose(pnp.camera_centre, attitude_from_camera_to_world(pnp.R_cw.T), sigma, 0.0, 1)
        try:
            second = self._track(frame, mode, candidates, carried, timings, Pass.REFINED, self.reference,
                                 self._full_budget()[0], *self._trusted(first))
        except FrameError as exc:
            second = _Pass(Pass.REFINED, None, first.selection, first.selected, first.reference)
            second.error = _untraced(exc)
        if mode == "deco" and second.covis is None and second.error is None:
            # ranked by score alone it would only repeat the first pass
            second.error = FrameError(Status.DEPTH_FAILED, "the DSM render at the first pose hit no surface")
        return second

    def _refined_pass(self, first: "_Pass", candidates: Features | LazyFeatures, frame: Frame, prior: np.ndarray,
                      timings: dict) -> "_Pass":
        """The DSM rendered at the first pass's pose ranks the keypoints again, matched
        against the reference patch of that pose: the first one's tiles, cut to the view
        with a margin of ``refine.patch_sigma_m`` instead of the prior's."""
        params = self.config.refine
        R_wc, centre = first.pnp.R_cw.T, first.pnp.camera_centre
        with _timed(timings, Stage.REFERENCE, Pass.REFINED):
            try:
                plan = self._plan(centre, params.patch_sigma_m, attitude_from_camera_to_world(R_wc), frame.intrinsics)
                # the first patch's yaw bin and resolution level: its tiles are detected already
                first_ref = first.reference
                plan = replace(plan, yaw_deg=first_ref.heading_deg, gsd=first_ref.gsd,
                               width_px=max(16, int(np.ceil(plan.width_px * plan.gsd / first_ref.gsd))),
                               height_px=max(16, int(np.ceil(plan.height_px * plan.gsd / first_ref.gsd))))
                reference = self.reference.patch(plan, self._full_budget()[1])
            except ValueError as exc:
                reference, failure = first.reference, f"no reference patch at the first pose: {exc}"
            else:
                failure = ""
        with _timed(timings, Stage.RENDER, Pass.REFINED):
            rendered = self._rendered_covis(R_wc, centre, frame.intrinsics, params.render_scale)
        if rendered is None or failure:
            second = _Pass(Pass.REFINED, None, first.selection, first.selected, reference)
            second.error = FrameError(Status.DEPTH_FAILED, failure or "the DSM render at the first pose hit no surface")
            return second
        ground = None
        if runs_ground_prior(self.config):
            with _timed(timings, Stage.DEPTH, Pass.REFINED):
                ground = self._ground_prior(frame, R_wc, centre)
            if ground is not None:
                rendered = replace(rendered, refined=ground_weighted(rendered.refined, ground))
        verified, floor = self._trusted(first)
        second = self._select(candidates, rendered, reference, timings, Pass.REFINED, top_k=self._full_budget()[0],
                              covisible=verified, covisible_min=floor)
        second.ground = ground
        self._solve(second, frame, prior, timings, matcher=self._budget_matcher())
        return second

    def _ground_prior(self, frame: Frame, R_wc: np.ndarray, centre: np.ndarray) -> GroundPrior | None:
        """The learned depth against the terrain seen from the first pass's pose (None: a
        depth that failed, which leaves the render's ranking)."""
        try:
            learned = self._depth(frame, _check_image(frame), _View(centre, attitude_from_camera_to_world(R_wc),
                                                                   "first"))
        except FrameError as exc:
            log.info("frame %d: no ground prior: %s", frame.stamp_ns, exc.reason)
            return None
        params = self.config.terrain
        small = _render_intrinsics(frame.intrinsics, params.render_scale)
        return ground_prior(learned, self.renderer.render(R_wc, centre, small), params)

    def _arbitrate(self, first: "_Pass", second: "_Pass") -> tuple["_Pass", str]:
        """The refined fix, unless it lands farther from the first than either could be
        wrong (refine.max_disagreement_m, or 3 sigmas of the first) with less support:
        two passes that disagree are settled by their inliers."""
        gap = float(np.hypot(*(second.pnp.camera_centre[:2] - first.pnp.camera_centre[:2])))
        sigma = float(np.sqrt(max(first.pnp.covariance[0, 0], first.pnp.covariance[1, 1])))
        limit = max(self.config.refine.max_disagreement_m, 3.0 * self.config.covariance.scale * sigma)
        if gap <= limit or second.pnp.num_inliers >= first.pnp.num_inliers:
            return second, ""
        return first, (f"refined fix {gap:.1f} m from the first (limit {limit:.1f} m) with fewer inliers "
                       f"({second.pnp.num_inliers} < {first.pnp.num_inliers}): first kept")

    def _record(self, p: "_Pass", result: LocalizationResult) -> None:
        result.num_selected = len(p.selected)
        result.num_reference = len(p.reference.features)
        result.reference_substitute = p.reference.substitute_note
        if p.covis is not None:
            result.mean_covis_all = float(np.mean(p.selection.covis))
            result.mean_covis_selected = float(np.mean(p.selection.covis[p.selection.indices]))
        result.num_matches = len(p.matches)
        result.num_correspondences = p.num_correspondences
        result.num_leaning = p.num_leaning
        result.leaning_fallback = p.leaning_fallback
        if p.pnp is not None:
            result.reached_pnp = True
            result.inlier_ratio = p.pnp.inlier_ratio
            result.num_inliers = p.pnp.num_inliers
            if p.pnp.success:
                result.reprojection_rmse_px = p.pnp.reprojection_rmse_px

    def prefetch(self, position: np.ndarray, attitude: Attitude, intrinsics: Intrinsics, sigma_m: float,
                 max_tiles: int = 1) -> int:
        """Detect up to ``max_tiles`` missing reference tiles of the patch a frame at
        ``position`` would use (deco_core.prefetch); the number detected."""
        position = np.asarray(position, float).reshape(3)
        if not np.all(np.isfinite(position)) or not self.refmap.contains(position[:2])[0]:
            return 0
        try:
            plan = self._plan(position, sigma_m, attitude, intrinsics)
        except ValueError:
            return 0
        return self.reference.prefetch(plan, max_tiles)

    # -- stages ----------------------------------------------------------------

    def _plan(self, position: np.ndarray, sigma_m: float, attitude: Attitude, intrinsics: Intrinsics):
        """The reference patch of a camera at ``position`` (ValueError: no usable footprint)."""
        return plan_patch(position, sigma_m, camera_to_world(attitude), attitude.yaw, intrinsics,
                          self.refmap.ground_height(position[:2]), self.refmap.gsd, self.config.patch)

    def _detect_query(self, image: np.ndarray, edge: int = 0, detector: Detector | None = None, turns: int = 0
                      ) -> Features | LazyFeatures:
        """The camera image's candidates, detected at a longer side of ``edge`` pixels
        (0: ``models.query_edge``; the reference tiles keep their own scale) on the image
        turned ``turns`` quarter turns (onto its patch's sheet, ReferencePatch.quarter_turns),
        in the image's own pixels; with a split detector, only the ones a pass selects
        are described."""
        edge = edge or self.config.models.query_edge
        detector = detector or self.detector
        h, w = image.shape[:2]
        resized, sx, sy = resize_long_edge(image, edge) if edge and edge != max(h, w) else (image, 1.0, 1.0)
        f = detector.detect_candidates(turn_image(resized, turns) if turns else resized)
        if not turns and resized is image:
            return f
        xy = unturned_xy(f.keypoints_xy, turns, (resized.shape[1], resized.shape[0])) if turns else f.keypoints_xy
        if resized is not image:
            xy = to_original_pixels(xy, sx, sy)
        return f.relocated(xy, (w, h), turns)

    def _render_view(self, frame: Frame, prior: np.ndarray) -> "_View":
        """The pose DSM renders are made from: the last fixes carried to this frame
        when tracking is on and that is tighter than the frame's prior and agrees with
        it (within 3 sigmas of both), else the prior."""
        if self.config.tracking.enabled:
            carried = self.track.predict(int(frame.stamp_ns), frame.attitude)
            if carried is not None and carried.sigma_m < frame.prior_sigma_m:
                gap = float(np.hypot(*(carried.position[:2] - prior[:2])))
                if gap <= 3.0 * (frame.prior_sigma_m + carried.sigma_m):
                    return _View(carried.position, carried.attitude, "track")
                log.info("frame %d: the tracked pose is %.0f m from the prior: track dropped", frame.stamp_ns, gap)
                self.track.reset()
        return _View(prior, frame.attitude, "prior")

    def _depth(self, frame: Frame, image: np.ndarray, view: "_View") -> np.ndarray:
        rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
        query = DepthQuery(rgb, frame.intrinsics, view.attitude, view.position, frame.depth)
        try:
            pred = self.depth_source.estimate(query)
        except ValueError as exc:
            raise FrameError(Status.DEPTH_FAILED, f"depth source {self.depth_source.name}: {exc}") from None
        depth = np.where(pred.valid, pred.values, np.nan).astype(np.float32)
        expected = (frame.intrinsics.height, frame.intrinsics.width)
        if depth.shape != expected:
            raise FrameError(Status.DEPTH_FAILED, f"depth map shape {depth.shape} != image {expected}")
        if not np.any(np.isfinite(depth) & (depth > 0)):
            raise FrameError(Status.DEPTH_FAILED, "depth map has no valid pixel")
        return depth

    def _covis_map(self, frame: Frame, depth: np.ndarray) -> tuple[CovisMap | None, str]:
        cfg = self.config
        intr = frame.intrinsics
        if cfg.gravity.source == "attitude" and frame.attitude is not None:
            return covisibility_map(depth, intr, gravity_from_attitude(frame.attitude), cfg.covis), "attitude"
        plane = dominant_plane_gravity(depth, intr)
        if plane.confidence < cfg.gravity.plane_min_confidence:
            log.info("dominant-plane confidence %.2f below %.2f: baseline ranking for this frame",
                     plane.confidence, cfg.gravity.plane_min_confidence)
            return None, "none"
        return covisibility_map(depth, intr, plane.gravity_cam, cfg.covis), "plane"

    def _checks_depth(self) -> bool:
        return self.config.depth_check.enabled and self.config.depth.source == "onnx"

    def _check_depth(self, frame: Frame, view: "_View", learned: CovisMap) -> DepthCheck:
        params = self.config.depth_check
        # compared on the coarse grid it was rendered on: the gate uses area statistics only
        rendered = self._rendered_covis(camera_to_world(view.attitude), view.position, frame.intrinsics,
                                        params.render_scale, full_size=False)
        if rendered is None:
            return DepthCheck(float("nan"), 0.0, False)
        return check_learned_map(learned, rendered, params)

    def _rendered_covis(self, R_wc: np.ndarray, centre: np.ndarray, intrinsics: Intrinsics,
                        scale: float, full_size: bool = True) -> CovisMap | None:
        """The co-visibility prior of the DSM seen from a pose, rendered at ``scale``
        of the image resolution (and brought back to it when ``full_size``); None when
        nothing is hit."""
        small = _render_intrinsics(intrinsics, scale)
        depth = self.renderer.render(R_wc, centre, small)
        if not np.any(np.isfinite(depth) & (depth > 0)):
            return None
        rendered = covisibility_map(depth, small, gravity_in_camera(R_wc), self.config.covis)
        return resize_covis_map(rendered, intrinsics.width, intrinsics.height) if full_size else rendered

    def _reported_covariance(self, cov: np.ndarray, reference_gsd: float) -> np.ndarray:
        c = self.config.covariance
        floor = (c.floor_ref_px * reference_gsd) ** 2
        return cov * c.scale**2 + np.diag([floor, floor, 0.0, 0.0, 0.0, 0.0])

    def _min_support(self, frame: Frame) -> int:
        """The fewest correspondences and inliers a fix of ``frame`` may have: down to
        gates.weak_inlier_margin fewer than gates.min_inliers where its attitude prior can
        vouch for a weak fix (_gate)."""
        return _weak_floor(self.config) if frame.attitude is not None else self.config.gates.min_inliers

    def _gate(self, pnp: PnPResult, prior: np.ndarray, prior_sigma_m: float, attitude: Attitude | None) -> None:
        g = self.config.gates
        if pnp.num_inliers < g.min_inliers:
            floor = g.min_inliers if attitude is None else _weak_floor(self.config)
            if pnp.num_inliers < floor:
                raise FrameError(Status.REJECTED_INLIERS,
                                 f"{pnp.num_inliers} inliers < {_support_text(floor, self.config)}")
            tilt = angle_between_deg(gravity_in_camera(pnp.R_cw.T), gravity_from_attitude(attitude))
            if tilt > g.weak_max_tilt_deg:
                raise FrameError(Status.REJECTED_INLIERS,
                                 f"{pnp.num_inliers} inliers < min_inliers={g.min_inliers}, and the fix's down "
                                 f"direction is {tilt:.1f} deg from the attitude prior's (gates.weak_max_tilt_deg "
                                 f"{g.weak_max_tilt_deg})")
            off = float(np.hypot(*(pnp.camera_centre[:2] - prior[:2])))
            if off > g.weak_max_prior_sigmas * prior_sigma_m:
                raise FrameError(Status.REJECTED_INLIERS,
                                 f"{pnp.num_inliers} inliers < min_inliers={g.min_inliers}, and the fix is {off:.1f} m "
                                 f"from the prior (gates.weak_max_prior_sigmas {g.weak_max_prior_sigmas} x "
                                 f"{prior_sigma_m:.1f} m)")
        if pnp.inlier_ratio < g.min_inlier_ratio:
            raise FrameError(Status.REJECTED_INLIER_RATIO,
                             f"inlier ratio {pnp.inlier_ratio:.3f} < min_inlier_ratio={g.min_inlier_ratio}")
        if pnp.reprojection_rmse_px > g.max_reprojection_rmse_px:
            raise FrameError(Status.REJECTED_REPROJECTION,
                             f"reprojection RMSE {pnp.reprojection_rmse_px:.2f} px > {g.max_reprojection_rmse_px}")
        if pnp.covariance is None:
            raise FrameError(Status.REJECTED_IMPLAUSIBLE, "degenerate inlier geometry: the pose covariance is singular")
        c = pnp.camera_centre
        dist = float(np.hypot(*(c[:2] - prior[:2])))
        limit = max(g.max_prior_distance_m, 3.0 * prior_sigma_m)
        if dist > limit:
            raise FrameError(Status.REJECTED_IMPLAUSIBLE, f"fix is {dist:.1f} m from the prior (limit {limit:.1f} m)")
        if abs(c[2] - prior[2]) > g.max_height_error_m:
            raise FrameError(Status.REJECTED_IMPLAUSIBLE,
                             f"fix height {c[2]:.1f} m differs from the prior's {prior[2]:.1f} m by more than "
                             f"{g.max_height_error_m} m")
        ground = self.refmap.dsm_height(c[:2])[0]
        if np.isfinite(ground) and c[2] < ground + 1.0:
            raise FrameError(Status.REJECTED_IMPLAUSIBLE,
                             f"fix height {c[2]:.1f} m is below the DSM surface ({ground:.1f} m)")


def _weak_floor(config: LocalizerConfig) -> int:
    """The fewest inliers of a weak fix (gates.weak_inlier_margin below gates.min_inliers)."""
    g = config.gates
    return max(4, g.min_inliers - g.weak_inlier_margin)


def _support_text(support: int, config: LocalizerConfig) -> str:
    g = config.gates
    if support == g.min_inliers:
        return f"min_inliers={g.min_inliers}"
    return f"{support} (gates.min_inliers {g.min_inliers} less gates.weak_inlier_margin {g.weak_inlier_margin})"


def _shift_sigmas(first: PnPResult, second: PnPResult) -> float:
    """How far ``second``'s camera centre lies from ``first``'s, in sigmas of the first
    fix's position covariance (Mahalanobis; infinite where it has none)."""
    shift = second.camera_centre - first.camera_centre
    cov = None if first.covariance is None else first.covariance[:3, :3]
    if cov is None or not np.all(np.isfinite(cov)):
        return float("inf")
    try:
        return float(np.sqrt(max(shift @ np.linalg.solve(cov, shift), 0.0)))
    except np.linalg.LinAlgError:
        return float("inf")


def _untraced(error: FrameError) -> FrameError:
    """A caught error without its traceback: the traceback holds the frames of the pass,
    which hold the error where it is kept (a pass's ``error``, raised again by
    ``_finish``), a cycle only the garbage collector frees, late, and with it the
    query's candidates and onnxruntime's feature maps (96 MB a 512 px query when the
    split graphs still made the 128-channel map): the shared arena grew by one map per
    cycle not yet collected, 1.2 GB over a 64-frame flight at 1 Hz."""
    return error.with_traceback(None)


def _check_image(frame: Frame) -> np.ndarray:
    img = frame.image
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8:
        raise FrameError(Status.BAD_INPUT, f"image must be a uint8 array, got {getattr(img, 'dtype', type(img))}")
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3) or img.size == 0:
        raise FrameError(Status.BAD_INPUT, f"image must be (H, W) or (H, W, 3) and non-empty, got shape {img.shape}")
    if img.shape[:2] != (frame.intrinsics.height, frame.intrinsics.width):
        raise FrameError(Status.BAD_INPUT, f"image is {img.shape[1]}x{img.shape[0]} but the intrinsics are "
                                           f"{frame.intrinsics.width}x{frame.intrinsics.height}")
    return img


def _strongest(reference: ReferencePatch, n: int) -> ReferencePatch:
    """The patch with only its ``n`` best features by detector score (0: all)."""
    if not n or len(reference.features) <= n:
        return reference
    return replace(reference, features=reference.features.subset(top_k(reference.features.scores, n)))


@contextmanager
def _timed(timings: dict, stage: Stage, run: Pass = Pass.FIRST):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage_key(stage, run)] = (time.perf_counter() - t0) * 1e3


def _finite_or_none(x: float):
    return float(x) if np.isfinite(x) else None
