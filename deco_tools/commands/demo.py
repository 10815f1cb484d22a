"""The offline half of `deco demo` (the command itself lives in deco_ros.ground.commands.demo,
which adds the live-node replay).

Builds (once, cached by content) an oblique synthetic scene flown as a lawnmower
survey, localizes every frame with the baseline and with DECO from priors displaced
by 10 m and 5 degrees of yaw, prints the side-by-side table and writes the panel of
one frame.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2

from deco_core.config import LocalizerConfig
from deco_tools.bench import BenchRun, format_table, run_scene
from deco_tools.dataset import load_scene
from deco_tools.evaluate import PriorNoise, frame_from_record, horizontal_error, scene_reference_map
from deco_core.assembly import build_localizer
from deco_tools.scene_cache import cached_scene
from deco_tools.synth.options import SynthOptions
from deco_tools.viz import panel

DEMO_SCENE = SynthOptions(preset="oblique", frames=30, seed=7, trajectory="lawnmower", altitude_min_m=90.0,
                          altitude_max_m=160.0)
DEMO_SCENE_NAME = "demo-oblique"
DEMO_PRIOR = PriorNoise(offset_m=10.0, yaw_deg=5.0, sigma_m=10.0)


def run_offline_demo(config: LocalizerConfig, depths: tuple[str, ...], out: Path, frames: int = 0) -> Path:
    """Table and panel into ``out`` (the first ``frames`` frames; 0: all); returns the
    demo scene folder."""
    out.mkdir(parents=True, exist_ok=True)
    print("demo scene: oblique, 30 frames, lawnmower (generated once, then cached) ...", file=sys.stderr)
    scene_dir = cached_scene(DEMO_SCENE, DEMO_SCENE_NAME)
    rows = run_scene(scene_dir, BenchRun(config, depths, DEMO_PRIOR, frames))
    print(format_table(rows))
    (out / "bench.json").write_text(json.dumps({"runs": rows}, indent=2))
    scene = load_scene(scene_dir)
    record = scene.frames[len(scene.frames) // 2]
    localizer = build_localizer(config, scene_reference_map(scene, config))
    frame = frame_from_record(record, DEMO_PRIOR)
    base = localizer.localize(frame, mode="baseline", debug=True)
    deco = localizer.localize(frame, mode="deco", debug=True)
    image = panel(frame.image, base, deco, localizer.reference, (horizontal_error(base, record), horizontal_error(deco, record)))
    cv2.imwrite(str(out / "panel.png"), image[..., ::-1])
    print(f"\nscene {scene_dir}\nwrote {out / 'bench.json'} and {out / 'panel.png'}")
    return scene_dir
