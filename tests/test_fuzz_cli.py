"""The CLI fuzz tier: every input kind mutated (tests/fuzz/mutate.py: random bytes,
truncations, bit flips, spliced chunks, wrong types and extreme numbers in parsed
YAML, JSON lines and CSV) and fed to every command that reads it, each run checked
against the rules of tests/fuzz/commands.py: exit 0, or exit 2 with one line naming
the input; no traceback; the user's files unchanged; no process left; bounded memory
and time.

Seeded and deterministic: FUZZ_SEED picks the mutants, FUZZ_CASES how many per
command and input, FUZZ_REPLAY_CASES for replay, which starts the node (slow tier)
(docs/testing.md: the longer run). The commands run in one worker process."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fuzz.commands import Target, Worker, cases, run_case, snapshot

SEED = int(os.environ.get("FUZZ_SEED", "32"))
CASES = int(os.environ.get("FUZZ_CASES", "6"))
REPLAY_CASES = int(os.environ.get("FUZZ_REPLAY_CASES", "1"))
"""Each replay that gets past its checks starts the node: a minute or more a case."""
REPO = Path(__file__).resolve().parents[1]
FAST = "--pipeline", "sift+mnn", "--depth", "dsm_render", "--frames", "1"
"""A mutant that stays valid localizes one frame without ONNX models."""
LOCALIZE = ("localize", "--scene", "{ws}/scene", "--out", "{out}", *FAST)
BOUNDS = ("--bounds", "691300", "5334670", "691400", "5334770", "--levels", "0", "--yaw-bins", "0",
          "--pipeline", "sift+mnn", "--workers", "1")
"""A small database: one sheet's tiles in a 100 m square, on one Dask worker."""

TARGETS = [
    Target("config", "config show", "config.yaml", "yaml", ("config", "show", "--config", "{ws}/config.yaml")),
    Target("config", "localize", "config.yaml", "yaml", (*LOCALIZE, "--config", "{ws}/config.yaml")),
    Target("config", "viz", "config.yaml", "yaml",
           ("viz", "--scene", "{ws}/scene", "--frame", "0", "--out", "{out}.png", "--config", "{ws}/config.yaml",
            "--pipeline", "sift+mnn", "--depth", "dsm_render")),
    Target("params", "config show", "params.yaml", "yaml", ("config", "show", "--params", "{ws}/params.yaml")),
    Target("scene-yaml", "localize", "scene/scene.yaml", "yaml", LOCALIZE),
    Target("scene-yaml", "bag build", "scene/scene.yaml", "yaml",
           ("bag", "build", "--scene", "{ws}/scene", "--out", "{out}", "--frames", "2")),
    Target("scene-yaml", "bench", "scene/scene.yaml", "yaml", ("bench", "--scene", "{ws}/scene", "--json", *FAST)),
    Target("frames", "localize", "scene/frames.jsonl", "jsonl", LOCALIZE),
    Target("frames", "bag build", "scene/frames.jsonl", "jsonl",
           ("bag", "build", "--scene", "{ws}/scene", "--out", "{out}", "--frames", "2")),
    Target("frames", "viz", "scene/frames.jsonl", "jsonl",
           ("viz", "--scene", "{ws}/scene", "--frame", "0", "--out", "{out}.png", "--pipeline", "sift+mnn",
            "--depth", "dsm_render")),
    Target("frames", "map build", "scene/frames.jsonl", "jsonl",
           ("map", "build", "--scene", "{ws}/scene", "--flight", "{ws}/scene", "--out", "{out}", *BOUNDS[:5],
            *BOUNDS[-4:])),
    Target("imu", "bag build", "scene/imu.csv", "csv",
           ("bag", "build", "--scene", "{ws}/scene", "--out", "{out}", "--frames", "2")),
    Target("dsm", "localize", "scene/reference/dsm.tif", "binary", LOCALIZE),
    Target("dsm", "map build", "scene/reference/dsm.tif", "binary",
           ("map", "build", "--scene", "{ws}/scene", "--out", "{out}", *BOUNDS)),
    Target("ortho", "localize", "scene/reference/ortho.tif", "binary", LOCALIZE),
    Target("mapdb", "localize", "mapdb/manifest.json", "jsonl", (*LOCALIZE, "--map-features", "{ws}/mapdb"),
           names=("{ws}/mapdb",)),
    Target("bag-metadata", "report", "bag/metadata.yaml", "yaml", ("report", "--replay", "{ws}/bag", "--out", "{out}"),
           names=("{ws}/bag",)),
]
SLOW_TARGETS = [
    Target("bag-metadata", "replay", "bag/metadata.yaml", "yaml",
           ("replay", "--bag", "{ws}/bag", "--out", "{out}", "--lockstep"), timeout_s=600, names=("{ws}/bag",)),
    Target("bag", "replay", "bag/bag.mcap", "binary",
           ("replay", "--bag", "{ws}/bag", "--out", "{out}", "--lockstep"), timeout_s=600, names=("{ws}/bag",)),
    Target("params", "replay", "params.yaml", "yaml",
           ("replay", "--bag", "{ws}/bag", "--out", "{out}", "--lockstep", "--params", "{ws}/params.yaml"),
           timeout_s=600),
    Target("fault-spec", "replay", None, "fault",
           ("replay", "--bag", "{ws}/bag", "--out", "{out}", "--lockstep", "--fault", "{mutant}"), timeout_s=600),
]


def _name(target: Target) -> str:
    return target.name


def _deco(*argv: str) -> None:
    subprocess.run([str(Path(sys.executable).with_name("deco")), *argv], check=True, capture_output=True)


@pytest.fixture(scope="module")
def template(scene, tmp_path_factory) -> Path:
    """The valid inputs every case starts from: the small scene (its text files copied,
    the images and rasters linked), a config, a node params file, a bag and a map
    database built from the scene."""
    src = scene.info.root
    ws = tmp_path_factory.mktemp("fuzz-template")
    (ws / "scene" / "reference").mkdir(parents=True)
    for name in ("scene.yaml", "frames.jsonl", "imu.csv"):
        shutil.copy(src / name, ws / "scene" / name)
    for name in ("frames", "depth", "classes"):
        (ws / "scene" / name).symlink_to(src / name)
    for name in ("ortho.tif", "dsm.tif"):
        (ws / "scene" / "reference" / name).symlink_to(src / "reference" / name)
    shutil.copy(REPO / "config" / "deco.yaml", ws / "config.yaml")
    params = (REPO / "config" / "deco_node.yaml").read_text()
    (ws / "params.yaml").write_text(params.replace('config_file: ""', f'config_file: "{ws / "config.yaml"}"'))
    _deco("bag", "build", "--scene", str(src), "--out", str(ws / "bag"), "--frames", "2")
    _deco("map", "build", "--scene", str(src), "--out", str(ws / "mapdb"), *BOUNDS)
    for lock in ws.glob("*.lock"):
        lock.unlink()
    return ws


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    yield w
    w.close()


def _run(target: Target, template: Path, worker: Worker, tmp_path: Path, scene_root: Path, count: int) -> None:
    cache_before = snapshot(scene_root)
    outcomes = [run_case(worker, case, template, tmp_path) for case in cases(target, template, SEED, count)]
    broken = [o.line() for o in outcomes if o.violations]
    print(f"fuzz {target.name}: seed {SEED}, {len(outcomes)} cases, "
          f"exit 0: {sum(o.rc == 0 for o in outcomes)}, exit 2: {sum(o.rc == 2 for o in outcomes)}, "
          f"broken: {len(broken)}")
    assert snapshot(scene_root) == cache_before, "the scene the workspace links to changed"
    assert not broken, "\n".join(broken)


@pytest.mark.models
@pytest.mark.parametrize("target", TARGETS, ids=_name)
def test_a_mutated_input_is_refused_in_one_line_or_run_and_changes_nothing(target, template, worker, tmp_path,
                                                                           scene):
    _run(target, template, worker, tmp_path, scene.info.root, CASES)


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.models
@pytest.mark.parametrize("target", SLOW_TARGETS, ids=_name)
def test_a_mutated_replay_input_is_refused_or_replayed_and_ends_its_node(target, template, worker, tmp_path, scene):
    _run(target, template, worker, tmp_path, scene.info.root, REPLAY_CASES)
