"""The layout of the map GeoTIFFs the project writes: 512 x 512 tiles and averaged
overviews, so that a map of any size is read by windows (deco_core.refmap) and its
coarse levels from the overviews; and the tiled copy of a raster a user brings
(``deco map tile``)."""

from __future__ import annotations

from pathlib import Path

import rasterio
from rasterio.enums import Resampling
from rasterio.errors import RasterioIOError
from rasterio.windows import Window

TILE_PX = 512
"""Side of the tiles the project writes, and of the windows deco_core.refmap caches."""
SMALLEST_OVERVIEW_PX = 256


class RasterError(ValueError):
    """A raster that cannot be copied, with the file and the reason."""


def tiled(profile: dict) -> dict:
    """``profile`` with 512 x 512 tiles (BigTIFF when the file may pass 4 GB)."""
    return {**profile, "tiled": True, "blockxsize": TILE_PX, "blockysize": TILE_PX, "BIGTIFF": "IF_SAFER"}


def kind_tag(path: str | Path, tag: str, kinds: tuple[str, ...]) -> str | None:
    """The kind a GeoTIFF's metadata ``tag`` names (DSM_KIND, ORTHO_KIND: the map maker
    says what the raster is), or None when it names none of ``kinds``."""
    with rasterio.open(path) as ds:
        value = ds.tags().get(tag, "").strip().lower()
    return value if value in kinds else None


def overview_factors(width: int, height: int) -> list[int]:
    """2, 4, 8, ... while the overview's longer side keeps 256 px or more."""
    factors, f = [], 2
    while max(width, height) // f >= SMALLEST_OVERVIEW_PX:
        factors.append(f)
        f *= 2
    return factors


def add_overviews(dst) -> None:
    """Averaged overviews in a GeoTIFF open for writing (none for a small raster)."""
    factors = overview_factors(dst.width, dst.height)
    if factors:
        dst.build_overviews(factors, Resampling.average)
        dst.update_tags(ns="rio_overview", resampling="average")


def tile_copy(src: Path, dst: Path, force: bool = False) -> tuple[int, int]:
    """A tiled, compressed copy of ``src`` with overviews, written row of tiles by
    row of tiles (bounded memory); returns its (width, height)."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and not force:
        raise RasterError(f"{dst} exists; pass --force to replace it")
    if dst.resolve() == src.resolve():
        raise RasterError(f"{dst} is the input itself; name another file")
    try:
        ds = rasterio.open(src)
    except RasterioIOError as exc:
        raise RasterError(f"{src} cannot be read as a raster: {exc}") from None
    with ds:
        profile = tiled({**ds.profile, "driver": "GTiff", "compress": "deflate"})
        for key in ("interleave", "photometric", "jpeg_quality"):
            profile.pop(key, None)
        if ds.dtypes[0].startswith("float"):
            profile["predictor"] = 3
        partial = dst.with_name(dst.name + ".partial")
        try:
            try:
                out = rasterio.open(partial, "w", **profile)
            except RasterioIOError as exc:
                raise RasterError(f"{partial} cannot be written: {exc}") from None
            with out:
                for r0 in range(0, ds.height, TILE_PX):
                    window = Window(0, r0, ds.width, min(TILE_PX, ds.height - r0))
                    try:
                        rows = ds.read(window=window)
                    except RasterioIOError as exc:
                        raise RasterError(f"{src} is corrupt: reading rows {r0}.. failed with {exc}") from None
                    try:
                        out.write(rows, window=window)
                    except RasterioIOError as exc:
                        raise RasterError(f"{partial}: writing rows {r0}.. failed with {exc}") from None
                out.update_tags(**ds.tags())
                add_overviews(out)
        except BaseException:
            partial.unlink(missing_ok=True)
            raise
        partial.replace(dst)
        return ds.width, ds.height
