"""The node's memory on a large map (issue 29 items 5 and 6): the map's rasters, GDAL's
block cache and the reference tiles detected in flight share one budget; with a
database no tile is detected in flight unless told; onnxruntime plans no per-shape
memory block; a lost track leaves no
reference cycle holding the query's detections."""

import gc
from dataclasses import replace

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper
from scenes import SMALL_SEQUENCE, SMALL_SEQUENCE_NAME
from test_mapdb import LEVEL, SIFT, _map, _with_features, gap_db, rasters  # noqa: F401 - fixtures
from test_out_of_core import _big_map

from deco_core.assembly import build_localizer
from deco_core.config import LocalizerConfig, MapConfig, from_dict
from deco_core.models.features import LazyFeatures
from deco_core.models.session import SessionConfig, create_session
from deco_core.refmap import ReferenceMap
from deco_core.refpatch import PatchPlan
from deco_tools.dataset import load_scene
from deco_tools.evaluate import PriorNoise, frame_from_record, scene_reference_map
from deco_tools.scene_cache import cached_scene

MB = 2**20


def test_the_rasters_and_the_tiles_detected_in_flight_fit_one_budget(tmp_path):
    ortho, dsm = _big_map(tmp_path)  # a 4.8 MiB orthophoto, a 6.5 MiB DSM
    # each raster fits 16 MiB, but not both in half of it nor one in a quarter: both are read by windows
    windowed = ReferenceMap(ortho, dsm, memory_budget_mb=16.0)
    assert not windowed.ortho.in_memory and not windowed.dsm.in_memory
    # the orthophoto fits a quarter of 21 MiB and is held whole, the DSM does not
    mixed = ReferenceMap(ortho, dsm, memory_budget_mb=21.0)
    assert mixed.ortho.in_memory and not mixed.dsm.in_memory
    whole = ReferenceMap(ortho, dsm, memory_budget_mb=24.0)
    assert whole.ortho.in_memory and whole.dsm.in_memory
    assert whole.held_bytes == whole.resident_bytes == whole.ortho.nbytes + whole.dsm.nbytes
    for refmap in (windowed, mixed, whole):
        budget = refmap.memory_budget_bytes
        assert refmap.held_bytes + refmap.tile_feature_budget_bytes() == budget
        assert refmap.tile_feature_budget_bytes() >= budget * 7 // 16
    np.testing.assert_array_equal(mixed.dsm.read_window(10, 20, 600, 700), whole.dsm.read_window(10, 20, 600, 700))


def test_the_default_budget_holds_a_600_m_map_whole_and_reads_a_4_km2_one_by_windows():
    budget = int(MapConfig().memory_budget_mb * MB)
    demo = 3000 * 3000 * 3 + 1500 * 1500 * 4  # 600 m at 0.2 m/px, its DSM at 0.4 m in float32
    big = 10_500 * 10_500 * 3 + 5250 * 5250 * 4  # 2.1 km
    assert demo <= budget // 2 < big


def _identity_model(path) -> str:
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "identity",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 19)]), str(path))
    return str(path)


def test_sessions_plan_no_memory_block_per_input_shape(tmp_path):
    session = create_session(_identity_model(tmp_path / "id.onnx"), SessionConfig())
    assert not session.get_session_options().enable_mem_pattern
    assert session.get_session_options().enable_cpu_mem_arena


def test_with_a_database_the_node_detects_no_tile_in_flight_unless_told(scene, rasters, gap_db):
    refmap = _map(scene, rasters)
    plan = PatchPlan(np.array([12.0, -30.0]), 180.0, refmap.gsd * 2 ** (LEVEL / 2), 300, 220, np.zeros((4, 2)))
    node = build_localizer(_with_features(SIFT, gap_db), refmap).reference
    # bins 15 and 330 deg only: nothing within 30 deg of 180 holds the patch
    patch = node.patch(plan)
    assert patch.substitute.tiles_answered == 0 and len(patch.features) == 0
    assert node.prefetch(plan) == 0 and node.tiles_detected == 0
    told = replace(SIFT, map=replace(SIFT.map, detect_missing_tiles=True))
    detecting = build_localizer(_with_features(told, gap_db), refmap).reference
    assert detecting is not node and detecting.prefetch(plan) == 1 and detecting.tiles_detected == 1


@pytest.mark.models
def test_a_lost_track_leaves_no_cycle_holding_the_query_detections():
    """A caught FrameError kept with its traceback held the frames of the pass, and
    through them the query's LazyFeatures and onnxruntime's dense map (96 MB each) until
    the garbage collector came: the shared arena grew by one map each time."""
    scene = load_scene(cached_scene(SMALL_SEQUENCE, SMALL_SEQUENCE_NAME))
    refmap = scene_reference_map(scene, LocalizerConfig())
    # no tracked frame passes: every frame after the first loses the track and relocalizes
    loc = build_localizer(from_dict({"tracking": {"min_inliers": 100000}}), refmap)
    gc.collect()
    gc.disable()
    gc.set_debug(gc.DEBUG_SAVEALL)
    try:
        results = [loc.localize(frame_from_record(r, PriorNoise(sigma_m=10.0))) for r in scene.frames[:4]]
        gc.collect()
        held = [o for o in gc.garbage if isinstance(o, LazyFeatures)]
    finally:
        gc.set_debug(0)
        gc.garbage.clear()
        gc.enable()
    assert any(r.track_lost for r in results)
    assert held == []
