"""Shared fixtures, test tiers and ROS isolation.

Tiers (markers, registered in pytest.ini): ``models`` needs the exported ONNX models,
``ros`` starts ROS nodes or node processes, ``slow`` generates scenes beyond the small
cached one or runs the torch export environment. ``make test-fast`` runs what carries
none of them; ``make test`` runs everything.

ROS: every rclpy context and every node subprocess of this session runs on a ROS
domain of its own, discovered on this host only, so a replay or a node running beside
the tests cannot talk to them (and the reverse).
"""

import os

import pytest

os.environ["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from scenes import SMALL_OBLIQUE, SMALL_OBLIQUE_NAME  # noqa: E402


@pytest.fixture(scope="session")
def scene():
    """The small oblique scene (8 frames), generated once and cached by content."""
    from deco_tools.dataset import load_scene
    from deco_tools.scene_cache import cached_scene

    return load_scene(cached_scene(SMALL_OBLIQUE, SMALL_OBLIQUE_NAME))


@pytest.fixture(scope="session")
def refmap(scene):
    from deco_core.config import LocalizerConfig
    from deco_tools.evaluate import scene_reference_map

    return scene_reference_map(scene, LocalizerConfig())


class LocalizerFactory:
    """Localizers over the small scene's map that share their ONNX sessions: each
    detector, matcher and depth model is loaded once per test run."""

    def __init__(self, refmap):
        self.refmap = refmap
        self._detectors, self._matchers, self._depth, self._reference = {}, {}, {}, {}

    def __call__(self, config):
        from deco_core.localizer import Localizer, configured_detector, configured_matcher, session_config
        from deco_core.models.depth_factory import create_depth_source
        from deco_core.refcache import ReferenceFeatureCache

        m, sessions = config.models, session_config(config)
        n = config.covis.num_candidates
        det_key = (m.detector_name, m.detector_precision, m.splits_detector, n, m.detector_max_edge, sessions)
        if det_key not in self._detectors:
            self._detectors[det_key] = configured_detector(config)
        mat_key = (m.matcher_name, m.match_threshold, m.matcher_layers, m.matcher_precision, sessions)
        if mat_key not in self._matchers:
            self._matchers[mat_key] = configured_matcher(config)
        depth_key = (config.depth, sessions)
        if depth_key not in self._depth:
            self._depth[depth_key] = create_depth_source(config.depth, self.refmap, sessions)
        ref_key = (det_key, config.reference)
        if ref_key not in self._reference:
            self._reference[ref_key] = ReferenceFeatureCache(self.refmap, self._detectors[det_key],
                                                             config.reference.yaw_bin_deg,
                                                             enabled=config.reference.cache_features)
        return Localizer(config, self.refmap, self._detectors[det_key], self._matchers[mat_key],
                         self._depth[depth_key], self._reference[ref_key])


@pytest.fixture(scope="session")
def localizers(refmap):
    """``localizers(config)``: a Localizer on the small scene, models shared across tests."""
    return LocalizerFactory(refmap)
