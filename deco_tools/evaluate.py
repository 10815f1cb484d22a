"""Running the localizer over a scene folder: frames with priors, results, metrics.

Priors are the ground truth perturbed deterministically per frame (a horizontal
offset of fixed length in a seeded random direction, and a yaw error of fixed size
and seeded sign), so baseline and DECO see exactly the same inputs; or, with
``PriorNoise.source`` "scene", the position prior each frame recorded (the GNSS an ODM
project's photos had: docs/real-maps.md), the yaw error drawn as before.
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from pyproj import CRS

from deco_core.attitude import Attitude
from deco_core.config import LocalizerConfig
from deco_tools.dataset import FrameRecord, Scene
from deco_core.localizer import Frame, LocalizationResult
from deco_core.models.features import fresh_view
from deco_tools.metrics import FrameOutcome, Summary, summarize
from deco_core.refmap import MapError, ReferenceMap
from deco_core.stages import Pass, Stage, stage_key


def scene_reference_map(scene: Scene, config: LocalizerConfig) -> ReferenceMap:
    """The scene's map in the scene's own local frame, so ground truth and fixes compare directly."""
    info = scene.info
    refmap = ReferenceMap(
        scene.ortho_path, scene.dsm_path,
        memory_budget_mb=config.map.memory_budget_mb,
        crs_override=config.map.crs_override or None,
        geoid_height_m=config.map.geoid_height_m,
        origin=(info.origin_easting, info.origin_northing, info.origin_height),
    )
    if not config.map.crs_override and refmap.frame.crs != CRS.from_user_input(info.crs):
        raise MapError(f"{scene.ortho_path} is in {refmap.frame.crs.to_string()}, but {info.root / 'scene.yaml'} "
                       f"says crs {info.crs}: the ground truth would not be in the map's frame")
    return refmap


YAW_MODES = ("per_frame", "constant")
PRIOR_SOURCES = ("truth", "scene")


@dataclass(frozen=True)
class PriorNoise:
    offset_m: float = 0.0
    """Horizontal distance of the prior from the true camera centre."""
    yaw_deg: float = 0.0
    """Yaw error added to the attitude prior (the IMU's: the truth, unless the scene
    records the IMU's own errors as ``prior_attitude``)."""
    sigma_m: float = 10.0
    """The uncertainty the prior claims (sizes the reference patch)."""
    seed: int = 0
    yaw_mode: str = "per_frame"
    """per_frame: the yaw error's sign is drawn per frame (frames as independent
    trials); constant: one sign for the whole flight, the slowly varying heading bias
    of a real IMU (what a tracker, carrying the heading from frame to frame, meets)."""
    source: str = "truth"
    """truth: the position prior is the truth moved by ``offset_m``, claiming ``sigma_m``;
    scene: the position and sigma each frame recorded (FrameRecord.prior), which every
    frame run must have (``require_recorded_priors``)."""

    def __post_init__(self) -> None:
        if self.offset_m < 0 or self.yaw_deg < 0 or self.sigma_m <= 0:
            raise ValueError(f"prior offset and yaw error must be >= 0 and sigma > 0, got {self}")
        if self.yaw_mode not in YAW_MODES:
            raise ValueError(f"yaw_mode must be one of {', '.join(YAW_MODES)}, got {self.yaw_mode!r}")
        if self.source not in PRIOR_SOURCES:
            raise ValueError(f"prior source must be one of {', '.join(PRIOR_SOURCES)}, got {self.source!r}")
        if self.source == "scene" and self.offset_m > 0:
            raise ValueError(f"a prior offset ({self.offset_m:g} m) moves the truth; the scene's recorded priors "
                             "have their own error (--prior-offset-m applies to --prior-source truth)")


class MemoDetector:
    """One query detector shared by the rows of a run (bench, sweep): an image seen
    again is not detected again (the detector is deterministic; only the selection
    differs between rows), and ``last_seconds`` is what its detection took when it
    ran, so a row that reused it can be charged that. A split detector's descriptions
    are each row's own (fresh_view). Images are known by their content, not their
    array: each row resizes the camera image itself (models.query_edge, and
    tracking.query_edge for a tracked frame), so the same pixels come in new arrays.
    The last ``keep`` images are remembered (a frame detected at several sizes is
    several images)."""

    def __init__(self, detector, keep: int = 1):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.detector = detector
        self.name = detector.name
        self.keep = keep
        self._memo: OrderedDict[tuple, tuple[object, float]] = OrderedDict()
        self.last_seconds = 0.0
        self._reused: list[float] = []

    def detect(self, image):
        return self.detector.detect(image)

    def detect_candidates(self, image):
        key = (image.shape, image.dtype.str, hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest())
        hit = self._memo.get(key)
        if hit is None:
            t0 = time.perf_counter()
            features = self.detector.detect_candidates(image)
            hit = self._memo[key] = (features, time.perf_counter() - t0)
            while len(self._memo) > self.keep:
                self._memo.popitem(last=False)
            self._reused.append(0.0)
        else:
            self._memo.move_to_end(key)
            self._reused.append(hit[1])
        self.last_seconds = hit[1]
        return fresh_view(hit[0])

    def pop_reused(self) -> list[float]:
        """Per detection asked for since the last call, in order: the seconds its
        detection took when it was reused from the memo, 0 when it ran."""
        out, self._reused = self._reused, []
        return out


TRACK_DETECT_KEY = stage_key(Stage.DETECT, Pass.TRACK)
DETECT_KEYS = (TRACK_DETECT_KEY, stage_key(Stage.DETECT, Pass.RETRACK), stage_key(Stage.DETECT, Pass.ESCALATE),
               stage_key(Stage.DETECT))
"""A frame's detections in the order the localizer asks for them."""


def charge_reused_detections(result: LocalizationResult, detector, track_detector=None) -> LocalizationResult:
    """A row that reused another row's detection is charged what that detection took,
    in its detect stage and its total, so that each row's times are those it would
    have alone (a detector without a memo charges nothing). ``track_detector``: the
    tracked frames' own (tracking.detector), when it is not ``detector``."""
    timings = result.timings_ms
    own = track_detector is not None and track_detector is not detector
    for memo, keys in ((detector, [k for k in DETECT_KEYS if not (own and k == TRACK_DETECT_KEY)]),
                       (track_detector if own else None, [TRACK_DETECT_KEY])):
        if not isinstance(memo, MemoDetector):
            continue
        for key, seconds in zip([k for k in keys if k in timings], memo.pop_reused()):
            timings[key] += seconds * 1e3
            timings[stage_key(Stage.TOTAL)] += seconds * 1e3
    return result


def require_recorded_priors(scene: Scene, records) -> None:
    """Refuses (ValueError naming frames.jsonl) ``records`` of ``scene`` of which some
    have no recorded position prior, which --prior-source scene needs."""
    missing = [r.id for r in records if getattr(r, "prior", None) is None]
    if missing:
        ids = ", ".join(map(str, missing[:5])) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise ValueError(f"{scene.info.root / 'frames.jsonl'}: frame(s) {ids} have no 'prior' (the recorded position "
                         "prior --prior-source scene takes; `deco map import-odm --gnss-prior` writes one)")


def noisy_prior(record: FrameRecord, noise: PriorNoise = PriorNoise()) -> tuple[np.ndarray, Attitude]:
    """The prior position and attitude of a frame: the truth displaced (seeded per frame
    id), or the recorded position with source "scene"; the yaw error either way."""
    rng = np.random.default_rng([noise.seed, record.id])
    angle = rng.uniform(0.0, 2.0 * np.pi)
    sign = rng.choice([-1.0, 1.0])
    if noise.yaw_mode == "constant":
        sign = np.random.default_rng([noise.seed]).choice([-1.0, 1.0])
    if noise.source == "scene":
        prior = np.array(_recorded(record).position_enu, dtype=float)
    else:
        prior = record.position_enu + noise.offset_m * np.array([np.cos(angle), np.sin(angle), 0.0])
    att = getattr(record, "prior_attitude", None) or record.attitude   # the IMU's, errors included, where recorded
    return prior, Attitude(att.yaw + sign * noise.yaw_deg, att.pitch, att.roll)


def prior_sigma_m(record: FrameRecord, noise: PriorNoise = PriorNoise()) -> float:
    """The uncertainty a frame's position prior claims."""
    return _recorded(record).sigma_m if noise.source == "scene" else noise.sigma_m


def _recorded(record: FrameRecord):
    if getattr(record, "prior", None) is None:
        raise ValueError(f"frame {record.id} has no recorded 'prior' in frames.jsonl (--prior-source scene)")
    return record.prior


def frame_from_record(record: FrameRecord, noise: PriorNoise = PriorNoise(), with_depth: bool = False) -> Frame:
    prior, attitude = noisy_prior(record, noise)
    return Frame(
        image=record.load_image(),
        intrinsics=record.intrinsics,
        stamp_ns=record.stamp_ns,
        attitude=attitude,
        prior_position=prior,
        prior_sigma_m=prior_sigma_m(record, noise),
        depth=record.load_depth() if with_depth else None,
    )


def outcome(result: LocalizationResult, record: FrameRecord) -> FrameOutcome:
    cov_xy = None if result.covariance is None else np.asarray(result.covariance)[:2, :2]
    est = None if result.position_enu is None else tuple(result.position_enu[:2])
    return FrameOutcome(
        success=result.success,
        estimate_xy=est,
        truth_xy=tuple(record.position_enu[:2]),
        reached_pnp=result.reached_pnp,
        inlier_ratio=result.inlier_ratio,
        covariance_xy=cov_xy,
    )


def horizontal_error(result: LocalizationResult, record: FrameRecord) -> float | None:
    if result.position_enu is None:
        return None
    return float(np.hypot(*(result.position_enu[:2] - record.position_enu[:2])))


def summarize_results(results: list[LocalizationResult], scene: Scene) -> Summary:
    by_stamp = {r.stamp_ns: r for r in scene.frames}
    return summarize([outcome(res, by_stamp[res.stamp_ns]) for res in results])


def stage_medians(results: list[LocalizationResult]) -> dict[str, float]:
    stages: dict[str, list[float]] = {}
    for r in results:
        for k, v in r.timings_ms.items():
            stages.setdefault(k, []).append(v)
    return {k: float(np.median(v)) for k, v in stages.items()}


def tracked_stage_medians(results: list[LocalizationResult]) -> dict[str, float]:
    """Stage medians with the tracked frames apart: theirs under "track." keys (their
    total as "track.total"), the other frames' as ``stage_medians`` gives them, less a
    relocalized frame's lost track attempt (its total includes it)."""
    track = f"{Pass.TRACK.value}."
    tracked = stage_medians([r for r in results if r.tracking == "tracked"])
    others = stage_medians([r for r in results if r.tracking != "tracked"])
    return {**{k: v for k, v in others.items() if not k.startswith(track)},
            **{k if k.startswith(track) else track + k: v for k, v in tracked.items()}}
