"""`deco bag build` never deletes what it did not write, and streams its messages to disk."""

import subprocess
import sys

import pytest

from deco_ros.ground.bag import BagOptions, bag_metadata, build_bag


def _deco(*args):
    return subprocess.run([sys.executable, "-m", "deco_tools.cli", *args], capture_output=True, text=True, timeout=300)


def test_an_existing_folder_is_refused_and_a_scene_is_never_replaced(scene, tmp_path):
    keep = tmp_path / "notes"
    keep.mkdir()
    (keep / "mine.txt").write_text("not a bag")
    with pytest.raises(ValueError, match="exists and is not empty; pass --force"):
        build_bag(scene.info.root, keep, BagOptions(frames=1))
    with pytest.raises(ValueError, match="is not a bag written by deco bag build"):
        build_bag(scene.info.root, keep, BagOptions(frames=1), force=True)
    assert (keep / "mine.txt").read_text() == "not a bag"
    run = _deco("bag", "build", "--scene", str(scene.info.root), "--out", str(scene.info.root), "--force", "--frames", "1")
    assert run.returncode == 2 and "not a bag written by deco bag build" in run.stderr and "Traceback" not in run.stderr
    assert (scene.info.root / "scene.yaml").is_file() and (scene.info.root / "frames.jsonl").is_file()


def test_force_replaces_a_bag_it_wrote_and_an_empty_folder_is_used(scene, tmp_path):
    out = tmp_path / "bag"
    out.mkdir()
    build_bag(scene.info.root, out, BagOptions(frames=1))
    assert bag_metadata(out)
    with pytest.raises(ValueError, match="pass --force"):
        build_bag(scene.info.root, out, BagOptions(frames=1))
    summary = build_bag(scene.info.root, out, BagOptions(frames=2), force=True)
    assert summary.frames == 2 and bag_metadata(out)


def test_bag_build_streams_memory_does_not_grow_with_the_frames(scene, tmp_path):
    """Each message is built when written: 8 frames peak no higher than 2 (plus slack)."""
    import tracemalloc

    def peak(frames: int, name: str) -> float:
        tracemalloc.start()
        build_bag(scene.info.root, tmp_path / name, BagOptions(frames=frames))
        value = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return value

    peak(2, "warm")  # imports and caches allocate once
    two, eight = peak(2, "two"), peak(8, "eight")
    one_image = 640 * 480 * 3
    assert eight < two + 2 * one_image, (two, eight)
