"""Training and held-out sets for DECO-MDE, rendered by the scene generator.

A set is a list of `SceneSpec`s; each scene becomes one ``.npz`` shard with the
frames at network resolution: RGB resized exactly as `OnnxDepthSource` resizes it,
z-depth (NaN where nothing was hit), gravity in the camera frame (from the recorded
attitude) and the ground-truth normals of DECO's own definition (`covis.surface_normals`, computed at the rendered resolution and then
sampled), so the network is taught the normals DECO will compute from it.
Shards live in ``$XDG_CACHE_HOME/deco/mde/<set>-<key>``, keyed by the specs, the
network size and the generator's and this module's source code.
"""

from __future__ import annotations

import hashlib
import json
import logging
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from deco_core import covis
from deco_tools import scene_cache
from deco_core.attitude import gravity_from_attitude
from deco_tools.dataset import load_scene
from deco_core.models.depth import resize_for_network
from deco_tools.synth.options import SynthOptions

LOG = logging.getLogger(__name__)
NETWORK_SIZE = (288, 384)   # (H, W) the network is trained at: 640x480 frames shrink to it
FRAMES_PER_SCENE = 30
TRAIN_SEED_BASE = 1000      # training scenes use seeds 1000..; held-out sets use seeds below 1000
_PRESET_CYCLE = ("oblique", "nadir", "oblique", "mixed")
_TRAJECTORY_CYCLE = ("random", "lawnmower", "orbit")
# every second block of four scenes is suburban: open flat ground (pitches, lawns, wide roads) is where
# a city-only model invents walls (issue 13), so half the views of every preset see it
_DISTRICT_CYCLE = ("city", "suburban")


@dataclass(frozen=True)
class SceneSpec:
    """One generated scene of a set (a subset of `SynthOptions`)."""

    seed: int
    preset: str
    trajectory: str
    frames: int
    sun_azimuth_deg: float
    sun_elevation_deg: float
    fx_factor: float
    cross_domain: bool
    district: str = ""   # empty: the preset's own (suburban for the suburban preset, else city)

    def options(self) -> SynthOptions:
        return SynthOptions(preset=self.preset, frames=self.frames, seed=self.seed, trajectory=self.trajectory,
                            sun_azimuth_deg=self.sun_azimuth_deg, sun_elevation_deg=self.sun_elevation_deg,
                            fx_factor=self.fx_factor, cross_domain=self.cross_domain, district=self.district)


def training_specs(n_scenes: int, frames: int = FRAMES_PER_SCENE) -> list[SceneSpec]:
    """Deterministic variety: presets, districts, trajectories, sun, focal length, and
    every third scene cross-domain (which changes only its reference rasters, not its frames)."""
    specs = []
    for i in range(n_scenes):
        rng = np.random.default_rng([TRAIN_SEED_BASE, i])
        specs.append(SceneSpec(
            seed=TRAIN_SEED_BASE + i, preset=_PRESET_CYCLE[i % len(_PRESET_CYCLE)],
            trajectory=_TRAJECTORY_CYCLE[i % len(_TRAJECTORY_CYCLE)], frames=frames,
            sun_azimuth_deg=round(float(rng.uniform(0.0, 360.0)), 1),
            sun_elevation_deg=round(float(rng.uniform(25.0, 72.0)), 1),
            fx_factor=round(float(rng.choice([0.8, 1.0, 1.2])), 2), cross_domain=(i % 3 == 2),
            district=_DISTRICT_CYCLE[(i // len(_PRESET_CYCLE)) % len(_DISTRICT_CYCLE)]))
    return specs


HELD_OUT: dict[str, SceneSpec] = {
    "oblique": SceneSpec(101, "oblique", "lawnmower", 40, 135.0, 48.0, 1.2, False),
    "nadir": SceneSpec(201, "nadir", "lawnmower", 40, 135.0, 48.0, 1.2, False),
    "cross-domain": SceneSpec(301, "oblique", "lawnmower", 40, 135.0, 48.0, 1.2, True),
    "suburban": SceneSpec(611, "suburban", "lawnmower", 40, 135.0, 48.0, 1.2, False, "suburban"),
    "suburban-nadir": SceneSpec(612, "nadir", "lawnmower", 40, 135.0, 48.0, 1.2, False, "suburban"),
}


def held_out_scene(name: str) -> Path:
    """The held-out scene folder (generated into the scene cache when missing)."""
    if name not in HELD_OUT:
        raise KeyError(f"unknown held-out set {name!r}; known: {', '.join(HELD_OUT)}")
    return scene_cache.cached_scene(HELD_OUT[name].options(), name=f"mde-heldout-{name}")


def set_key(specs: list[SceneSpec]) -> str:
    h = hashlib.sha256(json.dumps([asdict(s) for s in specs] + [NETWORK_SIZE]).encode())
    h.update(scene_cache.scene_key(SynthOptions()).encode())  # the generator's source code
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:16]


def mde_cache_root() -> Path:
    return scene_cache.cache_root().parent / "mde"


def shard_from_scene(scene_dir: Path, size: tuple[int, int] = NETWORK_SIZE) -> dict[str, np.ndarray]:
    """Arrays of one scene at network resolution (see the module docstring)."""
    h, w = size
    scene = load_scene(scene_dir)
    images, depths, normals, Ks, gravity = [], [], [], [], []
    for record in scene.frames:
        K = record.intrinsics
        rows = np.minimum(((np.arange(h) + 0.5) * K.height / h).astype(int), K.height - 1)
        cols = np.minimum(((np.arange(w) + 0.5) * K.width / w).astype(int), K.width - 1)
        depth = record.load_depth()
        n, _ = covis.surface_normals(depth, K)
        images.append(resize_for_network(record.load_image(), h, w))
        depths.append(depth[rows][:, cols])
        normals.append(n[rows][:, cols].astype(np.float16))
        Ks.append(K.scaled(w, h).K.astype(np.float32))
        gravity.append(gravity_from_attitude(record.attitude).astype(np.float32))
    return {"images": np.stack(images), "depth": np.stack(depths).astype(np.float32),
            "normals": np.stack(normals), "K": np.stack(Ks), "gravity": np.stack(gravity)}


def build_set(name: str, specs: list[SceneSpec], workers: int = 1) -> Path:
    """The set's folder of shards, rendering the scenes that are missing in `workers`
    processes (resumable: finished shards stay, so an interrupted build goes on)."""
    root = mde_cache_root() / f"{name}-{set_key(specs)}"
    root.mkdir(parents=True, exist_ok=True)
    (root / "specs.json").write_text(json.dumps([asdict(s) for s in specs], indent=1))
    missing = [s for s in specs if not shard_path(root, s).exists()]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        for done, spec in enumerate(pool.map(_render_shard, [root] * len(missing), missing), 1):
            LOG.info("%s: scene %d/%d rendered (seed %d, %s, %s), %.0f s", name, done, len(missing), spec.seed,
                     spec.preset, spec.trajectory, time.perf_counter() - t0)
    return root


def shard_path(root: Path, spec: SceneSpec) -> Path:
    return root / f"scene-{spec.seed}.npz"


def _render_shard(root: Path, spec: SceneSpec) -> SceneSpec:
    from deco_tools.synth.generate import generate_scene

    with tempfile.TemporaryDirectory(prefix="deco-mde-") as tmp:
        generate_scene(spec.options(), tmp)
        arrays = shard_from_scene(Path(tmp))
    partial = shard_path(root, spec).with_suffix(".tmp.npz")
    np.savez(partial, **arrays)
    partial.rename(shard_path(root, spec))
    return spec
