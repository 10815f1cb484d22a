"""Contact sheet of generated scenes: sample frames, the orthophoto, a DSM hillshade
and the surface-class overlay (``python -m deco_tools.synth.preview OUT.png DIR...``)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import rasterio

from deco_tools.dataset import load_scene

_CLASS_TINT = np.array([[200, 200, 255], [0, 0, 0], [255, 60, 40]], np.float32)  # sky, top, wall (RGB)


def class_overlay(rgb: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Walls tinted red, sky tinted blue, top surfaces unchanged."""
    out = rgb.astype(np.float32)
    for c in (0, 2):
        m = classes == c
        out[m] = 0.45 * out[m] + 0.55 * _CLASS_TINT[c]
    return out.astype(np.uint8)


def hillshade(dsm: np.ndarray, gsd: float, azimuth_deg: float = 315.0, altitude_deg: float = 45.0) -> np.ndarray:
    """RGB hillshade tinted by height (viridis), nodata black."""
    valid = np.isfinite(dsm)
    z = np.where(valid, dsm, np.nanmin(dsm))
    gy, gx = np.gradient(z, gsd)
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    shade = np.clip(np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect), 0, 1)
    lo, hi = np.percentile(z[valid], [1, 99.5])
    level = np.clip((z - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
    tint = cv2.applyColorMap(level, cv2.COLORMAP_VIRIDIS)[..., ::-1].astype(np.float32)
    img = (tint * (0.35 + 0.65 * shade[..., None])).astype(np.uint8)
    img[~valid] = 0
    return img


def contact_sheet(scene_dirs: list[Path], out_png: Path, tile: int = 232, frames_per_scene: int = 3) -> None:
    rows = []
    for d in scene_dirs:
        scene = load_scene(d)
        picks = np.linspace(0, len(scene.frames) - 1, frames_per_scene).round().astype(int)
        cells = []
        for i in picks:
            f = scene.frames[int(i)]
            cells.append(_fit(f.load_image(), tile))
        f = scene.frames[int(picks[0])]
        cells.append(_fit(class_overlay(f.load_image(), f.load_classes()), tile))
        with rasterio.open(scene.ortho_path) as o:
            cells.append(_fit(np.moveaxis(o.read(out_shape=(3, tile, tile)), 0, -1), tile))
        with rasterio.open(scene.dsm_path) as ds:
            step = max(1, ds.width // (2 * tile))
            dsm = ds.read(1)[::step, ::step]
            cells.append(_fit(hillshade(dsm, ds.transform.a * step), tile))
        gen = scene.info.generator
        cross = gen.get("options", {}).get("cross_domain", False)
        label = f"{gen.get('preset', '?')}{' cross-domain' if cross else ''}, seed {gen.get('seed', '?')}"
        row = np.hstack(cells)
        cv2.putText(row, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
        rows.append(row)
    sheet = np.vstack(rows)
    sheet = (sheet // 8) * 8 + 4  # 32 levels per channel keep the PNG small (docs < 1 MB)
    cv2.imwrite(str(out_png), sheet[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])


def _fit(img: np.ndarray, tile: int) -> np.ndarray:
    """Letterbox into a tile x 3/4 tile cell."""
    out = np.zeros((tile * 3 // 4, tile, 3), np.uint8)
    h, w = img.shape[:2]
    s = min(out.shape[0] / h, out.shape[1] / w)
    sh, sw = max(1, int(h * s)), max(1, int(w * s))
    small = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
    y0, x0 = (out.shape[0] - sh) // 2, (out.shape[1] - sw) // 2
    out[y0:y0 + sh, x0:x0 + sw] = small
    return out


if __name__ == "__main__":
    if len(sys.argv) < 3:
        print("usage: python -m deco_tools.synth.preview OUT.png SCENE_DIR...", file=sys.stderr)
        sys.exit(2)
    contact_sheet([Path(p) for p in sys.argv[2:]], Path(sys.argv[1]))
