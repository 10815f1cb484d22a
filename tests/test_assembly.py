"""The one assembly path (deco_core.assembly): shared sessions are shared exactly when
a configuration leaves the component alone, and the shared path wires what the node
runs (byte-capped tile cache, the map database of map.features). SIFT + MNN: no
exported model is needed."""

from dataclasses import replace

import pytest

from deco_core.assembly import SharedSessions, build_localizer
from deco_core.config import load_config
from deco_core.models.dsm_render import DsmRenderDepth
from deco_core.models.session import ModelLoadError
from deco_tools.mapbuild import BuildRequest, build_database

SIFT = load_config(overrides={"mode": "baseline", "models": {"pipeline": "sift+mnn", "query_edge": 0},
                              "covis": {"top_k": 1024}, "reference": {"max_keypoints": 2048}})


def _with(config, **sections):
    return replace(config, **{name: replace(getattr(config, name), **values) for name, values in sections.items()})


def test_configurations_differing_in_what_a_frame_does_share_every_session(refmap):
    shared = SharedSessions(refmap)
    a = build_localizer(SIFT, refmap, shared)
    b = build_localizer(_with(SIFT, gates={"min_inliers": 30}, reference={"max_keypoints": 1024}), refmap, shared)
    assert b.detector is a.detector and b.matcher is a.matcher and b.reference is a.reference
    assert a.reference.detector is a.detector
    # what changes a component gets its own: K x multiplier candidates
    c = build_localizer(_with(SIFT, covis={"top_k": 512}), refmap, shared)
    assert c.detector is not a.detector and c.reference is not a.reference and c.matcher is a.matcher
    d = build_localizer(_with(SIFT, reference={"yaw_bin_deg": 30.0}), refmap, shared)
    assert d.detector is a.detector and d.reference is not a.reference
    # an assembly of its own shares nothing
    assert build_localizer(SIFT, refmap).detector is not a.detector


def test_the_depth_source_and_the_renderer_are_shared_and_loaded_only_when_run(refmap):
    shared = SharedSessions(refmap)
    baseline = build_localizer(SIFT, refmap, shared)
    assert baseline._depth_source is None
    deco = build_localizer(_with(SIFT.with_mode("deco"), depth={"source": "dsm_render"}), refmap, shared)
    assert isinstance(deco.depth_source, DsmRenderDepth)
    assert deco.depth_source is shared.renderer() is deco.renderer is baseline.renderer
    assert baseline.depth_source is shared.renderer()  # asked for a DECO frame: the configured source


def test_a_query_detector_wrapper_wraps_once_per_detector_and_query_size(refmap):
    wrapped = []

    class Wrapper:
        def __init__(self, detector):
            self.detector, self.name = detector, detector.name
            wrapped.append(self)

    shared = SharedSessions(refmap, query_detector=Wrapper)
    a = build_localizer(SIFT, refmap, shared)
    b = build_localizer(_with(SIFT, gates={"min_inliers": 30}), refmap, shared)
    c = build_localizer(_with(SIFT, models={"query_edge": 512}), refmap, shared)
    assert len(wrapped) == 2 and a.detector is b.detector is wrapped[0] and c.detector is wrapped[1]
    # the map tiles are detected by the detector itself
    assert a.reference.detector is a.detector.detector is c.detector.detector


def test_the_tile_cache_shares_the_memory_budget_with_the_rasters(refmap):
    mb = 4 * refmap.resident_bytes / 2**20
    roomy = build_localizer(_with(SIFT, map={"memory_budget_mb": mb}), refmap)
    assert roomy.reference.max_bytes == refmap.tile_feature_budget_bytes(int(mb * 2**20)) == int(mb * 2**20) - refmap.held_bytes
    assert build_localizer(_with(SIFT, map={"memory_budget_mb": 16.0}), refmap).reference.max_bytes == max(
        0, (16 << 20) - refmap.held_bytes)
    assert roomy.reference.database is None


def test_map_features_opens_the_database_in_the_shared_path(scene, refmap, tmp_path):
    out = tmp_path / "db"
    info = scene.info
    build_database(BuildRequest(scene.ortho_path, scene.dsm_path, out, SIFT,
                                (info.origin_easting, info.origin_northing, info.origin_height), levels=(3,),
                                yaw_bins=(0,), progress=False))
    shared = SharedSessions(refmap)
    lazy = build_localizer(SIFT, refmap, shared)
    with_db = build_localizer(_with(SIFT, map={"features": str(out)}), refmap, shared)
    assert with_db.reference.database is not None and lazy.reference.database is None
    assert with_db.detector is lazy.detector and with_db.reference is not lazy.reference
    with pytest.raises(ValueError, match="needs reference.cache_features"):
        build_localizer(_with(SIFT, map={"features": str(out)}, reference={"cache_features": False}), refmap, shared)


def test_shared_sessions_of_another_map_are_refused(refmap):
    other = SharedSessions(object())
    with pytest.raises(ValueError, match="another reference map"):
        build_localizer(SIFT, refmap, other)


def test_a_depth_model_the_configuration_never_runs_is_never_loaded(refmap, tmp_path):
    model = tmp_path / "random.onnx"
    model.write_bytes(bytes(range(256)) * 20)
    onnx = {"source": "onnx", "onnx_model": str(model), "onnx_preset": "depth-anything-v2"}
    # the default's first pass ranks by score: nothing runs the network, so a bad file is not even opened
    unused = build_localizer(_with(SIFT.with_mode("deco"), depth=onnx), refmap, SharedSessions(refmap))
    assert unused._depth_source is None
    with pytest.raises(ModelLoadError, match="random.onnx: onnxruntime cannot load it"):
        build_localizer(_with(SIFT.with_mode("deco"), depth=onnx, refine={"first_pass": "depth"}), refmap,
                        SharedSessions(refmap))
