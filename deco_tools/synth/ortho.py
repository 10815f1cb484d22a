"""Reference map rasters: the top-down orthophoto (roofs and ground only, as a true
orthophoto) and the DSM, written as GeoTIFFs; optional cross-domain degradation and
the real world's map errors (photogrammetric DSM, terrain DEM, misregistration,
nodata holes)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.transform import from_origin
from rasterio.windows import Window

from deco_core.conventional import ORTHO_KIND_TAG
from deco_core.rasterlayout import add_overviews, tiled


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
    punch_holes(dsm, holes, gsd, rng, np.nan, (3.0, 15.0))
    return dsm


def punch_holes(raster: np.ndarray, count: int, gsd: float, rng: np.random.Generator, value,
                radius_m: tuple[float, float]) -> None:
    """Set ``count`` elliptic blobs of ``raster`` (in place) to ``value``."""
    n = raster.shape[0]
    yy, xx = np.mgrid[0:n, 0:n]
    for _ in range(count):
        cy, cx = rng.uniform(0, n, 2)
        ry, rx = rng.uniform(*radius_m, 2) / gsd
        raster[((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 < 1.0] = value


PHOTOGRAMMETRIC_EDGE_M = 0.8      # dense matching smears height steps over about this
PHOTOGRAMMETRIC_NOISE_M = 0.12
TREE_HOLE_SHARE = 0.6             # crowns whose moving leaves the matcher gives up on


def photogrammetric_dsm(heights: np.ndarray, cell: float, gsd: float, size_m: float, trees, holes: int,
                        rng: np.random.Generator) -> np.ndarray:
    """A DSM as photogrammetry makes it: building edges smoothed, cells averaged to
    ``gsd``, a little noise, nodata under many tree crowns and in ragged bands along
    the borders (where too few photos overlap), plus ``holes`` random blobs."""
    n = int(round(size_m / gsd))
    smooth = cv2.GaussianBlur(heights.astype(np.float32), (0, 0), PHOTOGRAMMETRIC_EDGE_M / cell,
                              borderType=cv2.BORDER_REPLICATE)
    dsm = cv2.resize(smooth, (n, n), interpolation=cv2.INTER_AREA if gsd >= cell else cv2.INTER_LINEAR)
    noise = cv2.GaussianBlur(rng.normal(0.0, 1.0, (n, n)).astype(np.float32), (0, 0), 1.0)
    dsm += noise * np.float32(PHOTOGRAMMETRIC_NOISE_M / max(float(noise.std()), 1e-6))
    yy, xx = np.mgrid[0:n, 0:n]
    px = cell / gsd
    for tree in trees:
        if rng.random() < TREE_HOLE_SHARE:
            r = 0.8 * tree.radius * px
            dsm[((yy + 0.5 - tree.row * px) ** 2 + (xx + 0.5 - tree.col * px) ** 2) < r * r] = np.nan
    along = (np.arange(n) + 0.5) * gsd
    for side in range(4):
        knots = np.arange(0.0, size_m + 50.0, 50.0)
        width = np.interp(along, knots, rng.uniform(0.0, 1.0, len(knots))) * rng.uniform(5.0, 25.0) / gsd
        band = np.arange(n)[:, None] < width[None, :]       # rows from the north edge, per column
        dsm[np.rot90(band, side)] = np.nan
    punch_holes(dsm, holes, gsd, rng, np.nan, (3.0, 15.0))
    return dsm


TERRAIN_SMOOTH_CELLS = 1.0


def terrain_dem(terrain: np.ndarray, cell: float, gsd: float, size_m: float) -> np.ndarray:
    """The bare terrain averaged into ``gsd`` cells and smoothed, as a satellite DEM
    (Copernicus GLO-30) gives it: no building or tree. The grid covers the tile (its
    last row and column may reach beyond it: the terrain's edge is repeated there)."""
    n = int(np.ceil(size_m / gsd - 1e-9))
    cells = int(round(n * gsd / cell))
    pad = cells - terrain.shape[0]
    padded = np.pad(terrain.astype(np.float32), ((0, pad), (0, pad)), mode="edge") if pad > 0 else terrain[:cells, :cells]
    dem = cv2.resize(np.ascontiguousarray(padded, np.float32), (n, n), interpolation=cv2.INTER_AREA)
    return cv2.GaussianBlur(dem, (0, 0), TERRAIN_SMOOTH_CELLS, borderType=cv2.BORDER_REPLICATE)


def shift_ortho(rgb: np.ndarray, shift_m: tuple[float, float], gsd: float) -> np.ndarray:
    """The ortho's content moved by ``shift_m`` (east, north) metres, its georeference
    kept: a misregistration against the DSM."""
    h, w = rgb.shape[:2]
    M = np.float32([[1.0, 0.0, shift_m[0] / gsd], [0.0, 1.0, -shift_m[1] / gsd]])
    return cv2.warpAffine(rgb, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


ORTHO_NODATA = 0


def ortho_with_holes(rgb: np.ndarray, holes: int, gsd: float, rng: np.random.Generator) -> np.ndarray:
    """``holes`` nodata blobs (0 in every band, the GeoTIFF's nodata); no valid pixel
    keeps a 0."""
    out = np.maximum(rgb, ORTHO_NODATA + 1)
    mask = np.zeros(rgb.shape[:2], bool)
    punch_holes(mask, holes, gsd, rng, True, (4.0, 20.0))
    out[mask] = ORTHO_NODATA
    return out


def ortho_profile(width: int, height: int, geo: GeoFrame, gsd: float, nodata: int | None = None) -> dict:
    profile = tiled(dict(driver="GTiff", width=width, height=height, count=3, dtype="uint8", crs=geo.crs,
                         transform=geo.transform(gsd), compress="deflate", photometric="RGB", interleave="pixel"))
    if nodata is not None:
        profile["nodata"] = nodata
    return profile


def dsm_profile(width: int, height: int, geo: GeoFrame, gsd: float) -> dict:
    return tiled(dict(driver="GTiff", width=width, height=height, count=1, dtype="float32", crs=geo.crs,
                      transform=geo.transform(gsd), compress="deflate", nodata=float("nan"), predictor=3))


def write_ortho_window(dst, rgb: np.ndarray, row0: int = 0, col0: int = 0) -> None:
    h, w = rgb.shape[:2]
    dst.write(np.moveaxis(rgb, -1, 0), window=Window(col0, row0, w, h))


def write_dsm_window(dst, dsm_local: np.ndarray, geo: GeoFrame, row0: int = 0, col0: int = 0) -> None:
    """Heights are written ellipsoidal (local + origin height), NaN nodata."""
    h, w = dsm_local.shape
    dst.write((dsm_local + np.float32(geo.height)).astype(np.float32)[None], window=Window(col0, row0, w, h))


def finish_ortho(dst, conventional: bool = False) -> None:
    """A conventional ortho says so in the tag ORTHO_KIND (deco_core.conventional)."""
    dst.update_tags(AREA_OR_POINT="Area", **({ORTHO_KIND_TAG: "conventional"} if conventional else {}))
    add_overviews(dst)


def finish_dsm(dst, kind: str = "surface") -> None:
    """``kind`` (surface | terrain) goes into the tag DSM_KIND."""
    dst.update_tags(AREA_OR_POINT="Area", VERTICAL_DATUM="WGS84 ellipsoid", DSM_KIND=kind)
    add_overviews(dst)


def write_ortho(path: Path, rgb: np.ndarray, geo: GeoFrame, gsd: float, nodata: int | None = None,
                conventional: bool = False) -> None:
    h, w = rgb.shape[:2]
    with rasterio.open(path, "w", **ortho_profile(w, h, geo, gsd, nodata)) as dst:
        write_ortho_window(dst, rgb)
        finish_ortho(dst, conventional)


def write_dsm(path: Path, dsm_local: np.ndarray, geo: GeoFrame, gsd: float, kind: str = "surface") -> None:
    h, w = dsm_local.shape
    with rasterio.open(path, "w", **dsm_profile(w, h, geo, gsd)) as dst:
        write_dsm_window(dst, dsm_local, geo)
        finish_dsm(dst, kind)
