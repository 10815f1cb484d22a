"""Maps out of core, measured (issue 29 item 2; docs/performance.md, "Maps out of
core"): a map of ``--tiles`` x ``--tiles`` copies of a scene's reference tile (mirrored
in turn, so that neighbours meet seamlessly; the centre one is the scene's own), written
row of tiles by row of tiles as the project writes rasters (512 px tiles, overviews),
with the scene's first ``--frames`` frames flown over its centre; then the peak memory
(resident set of the process and all its children, sampled) of building its database
for that flight, opening it, and localizing the flight.

    python -m deco_tools.outofcore_bench make SCENE OUT [--tiles 17] [--frames 10]
    python -m deco_tools.outofcore_bench measure OUT/scene [--db DIR | --no-db] [--frames N] [--json FILE]

The content outside the flown tile repeats it: what the memory measures is the map's
size, not what the map shows."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import rasterio
import yaml
from rasterio.windows import Window

from deco_core.rasterlayout import TILE_PX, add_overviews, tiled


def _mirrored(tile: np.ndarray, rows_off: int, cols_off: int) -> np.ndarray:
    """The tile flipped up-down an odd number of rows from the centre, left-right an
    odd number of columns from it."""
    out = tile[:, ::-1] if rows_off % 2 else tile
    return out[:, :, ::-1] if cols_off % 2 else out


def _write_mosaic(src: Path, dst: Path, tiles: int) -> None:
    centre = tiles // 2
    with rasterio.open(src) as ds:
        tile = ds.read()
        # zstd at level 1: a tenth of deflate's time to write gigabytes, on two shared cores
        profile = tiled({**ds.profile, "width": ds.width * tiles, "height": ds.height * tiles, "compress": "zstd",
                         "ZSTD_LEVEL": 1, "NUM_THREADS": "2"})
        t = ds.transform
        profile["transform"] = rasterio.Affine(t.a, t.b, t.c - centre * ds.width * t.a, t.d, t.e,
                                               t.f - centre * ds.height * t.e)
        tags = ds.tags()
    _, h, w = tile.shape
    with rasterio.open(dst, "w", **profile) as out:
        for r0 in range(0, out.height, TILE_PX):
            rows = np.arange(r0, min(r0 + TILE_PX, out.height))
            band = np.empty((tile.shape[0], len(rows), out.width), tile.dtype)
            for tile_row in np.unique(rows // h):
                at = rows // h == tile_row
                for tile_col in range(tiles):
                    mirrored = _mirrored(tile, int(tile_row) - centre, tile_col - centre)
                    band[:, at, tile_col * w:(tile_col + 1) * w] = mirrored[:, rows[at] % h]
            out.write(band, window=Window(0, r0, out.width, len(rows)))
        out.update_tags(**tags)
        add_overviews(out)


def make(scene: Path, out: Path, tiles: int, frames: int) -> Path:
    """``out``/scene: the scene's first ``frames`` frames over the map of tiles."""
    if tiles < 1 or tiles % 2 == 0:
        raise SystemExit(f"--tiles must be odd, got {tiles}")
    folder = out / "scene"
    (folder / "reference").mkdir(parents=True, exist_ok=True)
    meta = yaml.safe_load((scene / "scene.yaml").read_text())
    for role in ("ortho", "dsm"):
        _write_mosaic(scene / meta["reference"][role], folder / "reference" / f"{role}.tif", tiles)
        meta["reference"][role] = f"reference/{role}.tif"
    lines = (scene / "frames.jsonl").read_text().splitlines()[:frames]
    (folder / "frames.jsonl").write_text("\n".join(lines) + "\n")
    for sub in ("frames", "depth", "classes"):
        link = folder / sub
        if not link.exists():
            link.symlink_to((scene / sub).resolve())
    shutil.copyfile(scene / "imu.csv", folder / "imu.csv")
    meta["reference"]["map_tiles"] = tiles
    (folder / "scene.yaml").write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=None, width=100))
    return folder


def peak_rss(command: list[str]) -> tuple[int, float, int]:
    """(peak resident bytes of the process and its children together, seconds, exit code)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(command)
    root = psutil.Process(proc.pid)
    peak = 0
    stop = threading.Event()

    def sample() -> None:
        nonlocal peak
        while not stop.is_set():
            try:
                total = sum(p.memory_info().rss for p in [root, *root.children(recursive=True)])
            except psutil.Error:
                total = 0
            peak = max(peak, total)
            stop.wait(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    rc = proc.wait()
    stop.set()
    sampler.join()
    return peak, time.perf_counter() - t0, rc


_OPEN = """
import sys
from deco_core.assembly import build_localizer
from deco_core.config import load_config
from deco_tools.dataset import load_scene
from deco_tools.evaluate import scene_reference_map
scene = load_scene(sys.argv[1])
config = load_config(overrides={"map": {"features": sys.argv[2]}} if sys.argv[2] else None)
localizer = build_localizer(config, scene_reference_map(scene, config))
print("opened", localizer.refmap.ortho.width, localizer.refmap.ortho.height)
"""


def measure(scene: Path, db: Path | None, report: Path | None, frames: int = 0) -> dict:
    """``db`` None: no build, and the localizer detects the reference tiles in flight."""
    deco = str(Path(sys.executable).with_name("deco"))
    with rasterio.open(scene / "reference" / "ortho.tif") as o, rasterio.open(scene / "reference" / "dsm.tif") as d:
        sizes = {"ortho_px": [o.width, o.height], "dsm_px": [d.width, d.height],
                 "km": [round(o.width * o.res[0] / 1000, 2), round(o.height * o.res[1] / 1000, 2)]}
    features = ["--map-features", str(db)] if db else []
    steps = {
        "build": [deco, "map", "build", "--scene", str(scene), "--flight", str(scene), "--out", str(db),
                  "--workers", "1", "--force"],
        "open": [sys.executable, "-c", _OPEN, str(scene), str(db or "")],
        "localize": [deco, "localize", "--scene", str(scene), *features, "--out",
                     str(scene.parent / "localize.jsonl"), "--force", *(["--frames", str(frames)] if frames else [])],
    }
    if db is None:
        del steps["build"]
    results = {"scene": str(scene), **sizes, "machine": f"{os.cpu_count()} vCPU", "steps": {}}
    for name, command in steps.items():
        peak, seconds, rc = peak_rss(command)
        results["steps"][name] = {"peak_rss_mb": round(peak / 2**20), "seconds": round(seconds, 1), "rc": rc,
                                  "command": " ".join(command)}
        print(json.dumps({name: results["steps"][name]}), flush=True)
        if rc:
            break
    if report:
        report.write_text(json.dumps(results, indent=2) + "\n")
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deco_tools.outofcore_bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="step", required=True)
    p = sub.add_parser("make")
    p.add_argument("scene", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--tiles", type=int, default=17)
    p.add_argument("--frames", type=int, default=10)
    p = sub.add_parser("measure")
    p.add_argument("scene", type=Path)
    p.add_argument("--db", type=Path, help="database folder to build (default: beside the scene)")
    p.add_argument("--no-db", action="store_true", help="no build: open and localize without a database")
    p.add_argument("--frames", type=int, default=0, help="localize only the first N frames (0: all)")
    p.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if args.step == "make":
        print(make(args.scene, args.out, args.tiles, args.frames))
    else:
        measure(args.scene, None if args.no_db else args.db or args.scene.parent / "features", args.json,
                args.frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
