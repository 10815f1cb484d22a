"""Assembling a localizer from its configuration: the one path the node, the CLI, the
bench, the sweep and the tests take.

``SharedSessions`` holds the models and caches of the localizers over one map, each
made once per identity: a key function of the configuration names everything that
changes the component, so two configurations that differ only in what the frame does
with it (gates, selection, refinement) share it. ``build_localizer`` wires one
localizer from them as the node runs it: the map feature database ``map.features``
when it is set, and a reference-tile cache that shares ``map.memory_budget_mb`` with
the rasters held in memory.
"""

from __future__ import annotations

from functools import partial
from typing import Callable

from deco_core.config import LocalizerConfig, full_budget_config, tracking_config
from deco_core.conventional import configure_for_ortho, ortho_kind
from deco_core.localizer import Localizer
from deco_core.mapdb import MapDatabase, detector_identity
from deco_core.models import pipelines
from deco_core.models.depth import DepthSource
from deco_core.models.depth_factory import create_depth_source
from deco_core.models.detectors import Detector, OnnxDetector, SiftDetector
from deco_core.models.dsm_render import DsmRenderDepth
from deco_core.models.matchers import Matcher, create_matcher
from deco_core.models.session import SessionConfig
from deco_core.refcache import ReferenceFeatureCache
from deco_core.refmap import ReferenceMap
from deco_core.terrain import configure_for_map, dsm_kind

def session_config(config: LocalizerConfig) -> SessionConfig:
    m = config.models
    return SessionConfig(providers=m.providers, intra_op_threads=m.intra_op_threads,
                         graph_optimization=m.graph_optimization, gpu_fp16=m.gpu_fp16,
                         engine_cache_dir=m.engine_cache_dir, spinning=m.thread_spinning,
                         memory_arena=m.memory_arena, shared_arena=m.shared_arena)


def configured_detector(config: LocalizerConfig) -> Detector:
    """The detector ``config.models`` names, with the configured candidates and max edge."""
    n = config.covis.num_candidates
    name = config.models.detector_name
    if pipelines.detector(name).backend == "opencv":
        return SiftDetector(n)
    return OnnxDetector.from_registry(name, n, session_config(config), max_edge=config.models.detector_max_edge,
                                      precision=config.models.detector_precision,
                                      split=config.models.splits_detector)


def configured_matcher(config: LocalizerConfig) -> Matcher:
    """The matcher ``config.models`` names, truncated and quantised as configured
    (create_matcher ignores both for mnn)."""
    m = config.models
    return create_matcher(m.matcher_name, m.match_threshold, session_config(config), layers=m.matcher_layers,
                          precision=m.matcher_precision)


def reference_cache(config: LocalizerConfig, refmap: ReferenceMap, detector: Detector) -> ReferenceFeatureCache:
    """The reference-tile cache the node runs: tiles from the map database
    ``map.features`` when it is set, those detected in flight capped by what
    ``map.memory_budget_mb`` leaves beside the rasters."""
    database = None
    if config.map.features:
        if not config.reference.cache_features:
            raise ValueError(f"map.features={config.map.features!r} needs reference.cache_features: true "
                             "(the database holds the cache's tiles)")
        database = MapDatabase.open(config.map.features, refmap,
                                    detector_identity(config.models, config.covis.num_candidates))
    return ReferenceFeatureCache(refmap, detector, config.reference.yaw_bin_deg,
                                 enabled=config.reference.cache_features, database=database,
                                 yaw_span_deg=config.reference.yaw_span_deg,
                                 max_bytes=refmap.tile_feature_budget_bytes(int(config.map.memory_budget_mb * 2**20)),
                                 detect_missing=config.map.detect_missing_tiles)


# -- identities: what makes two configurations' components the same ----------------


def detector_key(config: LocalizerConfig) -> tuple:
    m = config.models
    return (m.detector_name, m.detector_precision, m.splits_detector, config.covis.num_candidates,
            m.detector_max_edge, session_config(config))


def query_detector_key(config: LocalizerConfig) -> tuple:
    """A resized query (``models.query_edge``) is a new array every frame: a query
    detector wrapper is shared only between configurations that resize alike."""
    return detector_key(config) + (config.models.query_edge,)


def matcher_key(config: LocalizerConfig) -> tuple:
    m = config.models
    return (m.matcher_name, m.match_threshold, m.matcher_layers, m.matcher_precision, session_config(config))


def depth_key(config: LocalizerConfig) -> tuple:
    return (config.depth, session_config(config))


def reference_key(config: LocalizerConfig) -> tuple:
    r = config.reference
    return (detector_key(config), r.yaw_bin_deg, r.yaw_span_deg, r.cache_features, config.map.features,
            config.map.memory_budget_mb, config.map.detect_missing_tiles)


class SharedSessions:
    """The detectors, matchers, depth sources, DSM renderer and reference-tile caches of
    the localizers over one map, each made once per key and handed to every localizer
    that needs it. ``query_detector`` wraps the detector that detects the camera images
    (a run's detection memo, deco_tools.evaluate.MemoDetector); the map tiles are
    detected by the detector itself."""

    def __init__(self, refmap: ReferenceMap, query_detector: Callable[[Detector], Detector] | None = None):
        self.refmap = refmap
        self._wrap_query = query_detector
        self._detectors: dict[tuple, Detector] = {}
        self._query_detectors: dict[tuple, Detector] = {}
        self._matchers: dict[tuple, Matcher] = {}
        self._depth_sources: dict[tuple, DepthSource] = {}
        self._references: dict[tuple, ReferenceFeatureCache] = {}
        self._renderer: DsmRenderDepth | None = None

    def detector(self, config: LocalizerConfig) -> Detector:
        return _once(self._detectors, detector_key(config), lambda: configured_detector(config))

    def query_detector(self, config: LocalizerConfig) -> Detector:
        if self._wrap_query is None:
            return self.detector(config)
        return _once(self._query_detectors, query_detector_key(config),
                     lambda: self._wrap_query(self.detector(config)))

    def matcher(self, config: LocalizerConfig) -> Matcher:
        return _once(self._matchers, matcher_key(config), lambda: configured_matcher(config))

    def depth_source(self, config: LocalizerConfig) -> DepthSource:
        if config.depth.source == "dsm_render":
            return self.renderer()  # one index of the DSM per map
        return _once(self._depth_sources, depth_key(config),
                     lambda: create_depth_source(config.depth, self.refmap, session_config(config)))

    def renderer(self) -> DsmRenderDepth:
        """The DSM renderer of the map: the dsm_render depth source, the depth check's
        and the refined pass's renders."""
        if self._renderer is None:
            self._renderer = DsmRenderDepth(self.refmap)
        return self._renderer

    def reference(self, config: LocalizerConfig) -> ReferenceFeatureCache:
        return _once(self._references, reference_key(config),
                     lambda: reference_cache(config, self.refmap, self.detector(config)))


def build_localizer(config: LocalizerConfig, refmap: ReferenceMap, shared: SharedSessions | None = None) -> Localizer:
    """The localizer ``config`` describes over ``refmap``, wired as the node runs it
    (ONNX models from the export cache), configured for what its DSM and orthophoto
    are (deco_core.terrain, deco_core.conventional). ``shared``: the sessions and caches it shares
    with other localizers over the same map (default: its own)."""
    shared = shared or SharedSessions(refmap)
    if shared.refmap is not refmap:
        raise ValueError("the shared sessions belong to another reference map")
    config = configure_for_map(config, dsm_kind(refmap.dsm.path, refmap.dsm_cell_m, config.terrain))
    config = configure_for_ortho(config, ortho_kind(refmap.ortho.path, config.map))
    tracked = tracking_config(config)
    tracking = None if tracked is config else (shared.query_detector(tracked), shared.reference(tracked))
    return Localizer(config, refmap, shared.query_detector(config), shared.matcher(config), shared.reference(config),
                     depth_source=partial(shared.depth_source, config), renderer=shared.renderer,
                     tracking=tracking, full_matcher=partial(shared.matcher, full_budget_config(config)))


def _once(made: dict, key: tuple, make: Callable):
    if key not in made:
        made[key] = make()
    return made[key]
