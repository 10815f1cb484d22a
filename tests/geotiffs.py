"""Small real GeoTIFFs for the reference-map tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import from_origin

UTM32 = "EPSG:32632"
# A tile of central Munich in UTM 32N: far from the origin on purpose.
E0, N0 = 691_000.0, 5_334_000.0


def height_function(e: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Smooth, non-planar terrain so bilinear sampling can be checked in closed form
    (planar within a cell is exact only for affine functions: keep it affine)."""
    return 500.0 + 0.05 * (e - E0) - 0.02 * (n - N0)


def write_raster(path: Path, data: np.ndarray, transform, crs, nodata=None) -> Path:
    data = np.asarray(data)
    if data.ndim == 2:
        data = data[None]
    profile = dict(driver="GTiff", width=data.shape[2], height=data.shape[1], count=data.shape[0],
                   dtype=data.dtype, transform=transform)
    if crs is not None:
        profile["crs"] = crs
    if nodata is not None:
        profile["nodata"] = nodata
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(data)
    return path


def ortho_pattern(width: int, height: int) -> np.ndarray:
    """RGB pattern whose colour encodes the pixel position (for resampling checks)."""
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    r = (cols % 256).astype(np.uint8)
    g = (rows % 256).astype(np.uint8)
    b = ((cols // 8 + rows // 8) % 2 * 255).astype(np.uint8)
    return np.stack([r, g, b])


def utm_tile(directory: Path, gsd: float = 0.5, size: int = 200, dsm_gsd: float = 2.0, dsm_nodata=None,
             dsm_dtype=np.float32, dsm_crs: str = UTM32) -> tuple[Path, Path]:
    """Ortho at ``gsd`` and a DSM on its own coarser grid, both UTM 32N (the DSM's
    CRS may add a vertical part, e.g. 'EPSG:32632+5773')."""
    ortho = write_raster(directory / "ortho.tif", ortho_pattern(size, size), from_origin(E0, N0 + size * gsd, gsd, gsd), UTM32)
    extent = size * gsd
    n_dsm = int(extent / dsm_gsd) + 2
    west, north = E0 - dsm_gsd, N0 + extent + dsm_gsd
    cols, rows = np.meshgrid(np.arange(n_dsm), np.arange(n_dsm))
    e = west + (cols + 0.5) * dsm_gsd
    n = north - (rows + 0.5) * dsm_gsd
    heights = height_function(e, n).astype(dsm_dtype)
    if dsm_nodata is not None:
        heights[5:8, 5:8] = dsm_nodata
    dsm = write_raster(directory / "dsm.tif", heights, from_origin(west, north, dsm_gsd, dsm_gsd), dsm_crs,
                       nodata=dsm_nodata)
    return ortho, dsm
