"""Reference map rasters: the top-down orthophoto (roofs and ground only, as a real
orthophoto) and the DSM, written as GeoTIFFs; optional cross-domain degradation."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.transform import from_origin


@dataclass(frozen=True)
class GeoFrame:
    """Where the local tile sits in the CRS."""

    crs: str
    easting: float              # local origin in the CRS
    northing: float
    height: float               # ellipsoidal height of the local origin
    west: float                 # tile extent in local metres
    north: float
    size_m: float

    def transform(self, gsd: float):
        return from_origin(self.easting + self.west, self.northing + self.north, gsd, gsd)


def resample_texture(lit: np.ndarray, tex_gsd: float, gsd: float, size_m: float) -> np.ndarray:
    """Texture grid -> ``gsd`` grid covering the tile (area averaging when coarser)."""
    n = int(round(size_m / gsd))
    interp = cv2.INTER_AREA if gsd >= tex_gsd else cv2.INTER_LINEAR
    return cv2.resize(lit, (n, n), interpolation=interp)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)


def cross_domain(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Another source and time: colour/brightness shift, blur and resampling, JPEG."""
    gain = rng.uniform(0.8, 1.2, 3) * rng.uniform(0.85, 1.15)
    gamma = rng.uniform(0.8, 1.25)
    out = np.clip(rgb, 0, 1) ** gamma * gain + rng.uniform(-0.04, 0.04, 3)
    out = cv2.GaussianBlur(out.astype(np.float32), (0, 0), rng.uniform(0.6, 1.2))
    h, w = out.shape[:2]
    s = rng.uniform(0.6, 0.8)  # captured coarser, delivered resampled
    out = cv2.resize(cv2.resize(out, (int(w * s), int(h * s)), interpolation=cv2.INTER_AREA), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    ok, buf = cv2.imencode(".jpg", to_uint8(out)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(35, 60))])
    if not ok:
        raise RuntimeError("JPEG encoding of the cross-domain orthophoto failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()


def dsm_from_heights(heights: np.ndarray, cell: float, gsd: float, size_m: float, holes: int,
                     rng: np.random.Generator) -> np.ndarray:
    """Point-sample the top heights at the DSM pixel centres (so the DSM is the exact
    surface there) and punch ``holes`` nodata blobs (NaN)."""
    n = int(round(size_m / gsd))
    centres = (np.arange(n) + 0.5) * gsd
    idx = np.clip(np.floor(centres / cell).astype(int), 0, heights.shape[0] - 1)
    dsm = heights[np.ix_(idx, idx)].astype(np.float32)
    yy, xx = np.mgrid[0:n, 0:n]
    for _ in range(holes):
        cy, cx = rng.uniform(0, n, 2)
        ry, rx = rng.uniform(3.0, 15.0, 2) / gsd
        dsm[((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 < 1.0] = np.nan
    return dsm


def write_ortho(path: Path, rgb: np.ndarray, geo: GeoFrame, gsd: float) -> None:
    h, w = rgb.shape[:2]
    profile = dict(driver="GTiff", width=w, height=h, count=3, dtype="uint8", crs=geo.crs,
                   transform=geo.transform(gsd), compress="deflate", tiled=True, blockxsize=256,
                   blockysize=256, photometric="RGB", interleave="pixel")
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(np.moveaxis(rgb, -1, 0))
        dst.update_tags(AREA_OR_POINT="Area")


def write_dsm(path: Path, dsm_local: np.ndarray, geo: GeoFrame, gsd: float) -> None:
    """Heights are written ellipsoidal (local + origin height), NaN nodata."""
    h, w = dsm_local.shape
    profile = dict(driver="GTiff", width=w, height=h, count=1, dtype="float32", crs=geo.crs,
                   transform=geo.transform(gsd), compress="deflate", tiled=True, blockxsize=256,
                   blockysize=256, nodata=float("nan"), predictor=3)
    with rasterio.open(path, "w", **profile) as dst:
        dst.write((dsm_local + np.float32(geo.height)).astype(np.float32)[None])
        dst.update_tags(AREA_OR_POINT="Area", VERTICAL_DATUM="WGS84 ellipsoid")
