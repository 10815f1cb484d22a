"""Reference map: a georeferenced orthophoto + DSM (GeoTIFF or anything rasterio
reads), the local ENU frame the rest of the pipeline works in, pixel <-> world
transforms, DSM sampling, WGS84 conversion and resampling of map regions.

Local frame (this module owns it):
  * projected CRS (e.g. UTM): x = E - E0, y = N - N0, z = h - h0, where (E0, N0) is
    the orthophoto's centre rounded to whole metres and h0 = 0 (heights in the DSM's
    own vertical datum), unless ``origin=(E0, N0, h0)`` is given (scene folders pass
    their ``local_origin`` so that ground truth and map share one frame).
    The axes are the grid's: ``north`` (deco_core.north) is the rotation between them
    and true north at the origin; its change across a map of a few km is a few
    hundredths of a degree and is ignored.
  * geographic CRS (lon/lat degrees): a transverse Mercator projection (scale 1)
    centred on the orthophoto's centre, so x/y are metres East/North of that centre.
  * rasters without a CRS, or labelled geographic with coordinates outside
    [-180, 180] x [-90, 90] (local metres mislabelled as EPSG:4326), are refused with
    an error naming the file; ``crs_override`` says what they really are.
Heights (this module owns them): ``vertical_datum`` says what the DSM's heights are
(auto: orthometric when its CRS has an orthometric vertical part, else ellipsoidal).
``geoid_height_m`` is the geoid undulation N at the map (h = H + N): from the caller,
else from the vertical CRS's geoid grid when PROJ has it installed. WGS84 output is
ellipsoidal: an orthometric DSM's heights get N added, an ellipsoidal DSM's none, so N
only converts to AMSL there (``amsl_m``), never shifts the DSM. An orthometric DSM
without N puts every ellipsoidal altitude off by tens of metres: ``warnings`` says so;
an ellipsoidal DSM without N has no AMSL (``geoid_known`` is false).

Pixels follow OpenCV (centre of the top-left pixel = (0, 0)); rasterio's affine maps
pixel *corners*, hence the half-pixel shifts below.
"""

from __future__ import annotations

import logging
import os
import warnings
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
import rasterio
from affine import Affine
from pyproj import CRS, Transformer
from rasterio.env import set_gdal_config
from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
from rasterio.windows import Window

from deco_core.north import NorthAlignment, convergence_deg
from deco_core.rasterlayout import TILE_PX
from deco_core.tilecache import TileCache

log = logging.getLogger(__name__)

WHOLE_SHARE = 2
"""The rasters are held whole when both together fit in half of the map's memory
budget ``map.memory_budget_mb`` ..."""
TILE_CACHE_SHARE = 4
"""... else a raster is held whole where it fits in a quarter, and one larger is read
by windows through a tile cache of a quarter; ..."""
GDAL_CACHE_SHARE = 16
"""... GDAL's own block cache, which windowed reads pass through, holds a sixteenth
(its default, 5 % of the RAM, would hold decoded blocks beside ours; a GDAL_CACHEMAX
in the environment wins), and what is left is for the reference tiles detected in
flight (``ReferenceMap.tile_feature_budget_bytes``): every part inside the budget."""


PLAUSIBLE_HEIGHT_M = (-1000.0, 9000.0)
"""DSM heights outside this (the Dead Sea shore, the geoid's lowest undulation, Everest)
are no ground: an undeclared nodata value such as -9999 or -32768."""


class MapError(ValueError):
    """A reference raster that cannot be used, with the file and the reason."""


@dataclass(frozen=True)
class LocalFrame:
    """Local metric frame: working CRS (projected) plus an origin in it. Heights convert
    to ellipsoidal ones by adding ``geoid_height_m`` (0: the heights are ellipsoidal)."""

    crs: CRS
    origin_e: float
    origin_n: float
    origin_h: float = 0.0

    @cached_property
    def _to_wgs84(self) -> Transformer:
        return Transformer.from_crs(self.crs, CRS.from_epsg(4326), always_xy=True)

    @cached_property
    def _from_wgs84(self) -> Transformer:
        return Transformer.from_crs(CRS.from_epsg(4326), self.crs, always_xy=True)

    def to_wgs84(self, xyz: np.ndarray, geoid_height_m: float = 0.0) -> np.ndarray:
        """(N, 3) local -> (N, 3) latitude, longitude (degrees), ellipsoidal height (m)."""
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        lon, lat = self._to_wgs84.transform(xyz[:, 0] + self.origin_e, xyz[:, 1] + self.origin_n)
        return np.column_stack([lat, lon, xyz[:, 2] + self.origin_h + geoid_height_m])

    def from_wgs84(self, lat_lon_h: np.ndarray, geoid_height_m: float = 0.0) -> np.ndarray:
        llh = np.asarray(lat_lon_h, float).reshape(-1, 3)
        e, n = self._from_wgs84.transform(llh[:, 1], llh[:, 0])
        return np.column_stack([np.asarray(e) - self.origin_e, np.asarray(n) - self.origin_n,
                                llh[:, 2] - geoid_height_m - self.origin_h])

    @cached_property
    def north(self) -> NorthAlignment:
        """Grid against true north at the origin."""
        lat, lon, _ = self.to_wgs84(np.zeros(3))[0]
        return NorthAlignment(convergence_deg(self.crs, lat, lon))

    def describe(self) -> str:
        return f"{self.crs.to_string()} minus origin ({self.origin_e:.3f}, {self.origin_n:.3f}, {self.origin_h:.3f})"


def _bound_gdal_cache(cache_bytes: int) -> None:
    if "GDAL_CACHEMAX" not in os.environ:
        set_gdal_config("GDAL_CACHEMAX", max(1, cache_bytes >> 20))  # MB


class _Raster:
    """One raster file: georeferencing, and reads of whole or windowed data."""

    def __init__(self, path: Path, role: str, crs_override: str | None):
        self.path = Path(path)
        self.role = role
        if not self.path.exists():
            raise MapError(f"{role} {self.path} does not exist")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", NotGeoreferencedWarning)
                ds = rasterio.open(self.path)
        except NotGeoreferencedWarning:
            raise MapError(f"{role} {self.path} has no georeferencing (no geotransform / CRS)") from None
        except RasterioIOError as exc:
            raise MapError(f"{role} {self.path} cannot be read as a raster: {exc}") from None
        self._ds = ds
        if crs_override:
            self.crs = CRS.from_user_input(crs_override)
        elif ds.crs is None:
            raise MapError(f"{role} {self.path} has no CRS; pass crs_override (e.g. 'EPSG:32632') if you know it")
        else:
            self.crs = CRS.from_user_input(ds.crs)
        self.transform: Affine = ds.transform
        if self.transform.is_identity:
            raise MapError(f"{role} {self.path} has an identity geotransform: it is not georeferenced")
        if abs(self.transform.b) > 1e-12 or abs(self.transform.d) > 1e-12:
            raise MapError(f"{role} {self.path} has a rotated geotransform {tuple(self.transform)[:6]}, not supported")
        self.width, self.height, self.count = ds.width, ds.height, ds.count
        self.dtype = np.dtype(ds.dtypes[0])
        self.nodata = ds.nodata
        bounds = ds.bounds
        if self.crs.is_geographic and not (
            -180.5 <= bounds.left <= 360.5 and -180.5 <= bounds.right <= 360.5
            and -90.5 <= bounds.bottom <= 90.5 and -90.5 <= bounds.top <= 90.5
        ):
            raise MapError(
                f"{role} {self.path} is labelled geographic ({self.crs.to_string()}) but its bounds "
                f"{tuple(round(b, 3) for b in bounds)} are not degrees; it is probably in metres: "
                "pass crs_override with its real CRS"
            )
        self.nbytes = self.width * self.height * self.count * self.dtype.itemsize
        self.in_memory = False
        self._data: np.ndarray | None = None
        self.cache: TileCache | None = None

    def hold(self, whole: bool, cache_bytes: int) -> None:
        """Read the raster whole, or set it up to be read by windows through a tile
        cache of ``cache_bytes``."""
        self.in_memory = whole
        if whole:
            self._data = self._read(None)
            self._ds.close()
            return
        self.cache = TileCache(cache_bytes, self._load_tile)
        log.info("%s %s (%d MB) does not fit the map's memory budget: reading %d px tiles through a %d MB cache",
                 self.role, self.path, self.nbytes >> 20, TILE_PX, self.cache.budget_bytes >> 20)
        self._advise_layout()
        self._check_every_block()

    def _advise_layout(self) -> None:
        """One line when the file's layout makes windows slow: strips (a window reads
        every strip it cuts, whole) or no overviews (a coarse level reads every pixel)."""
        block_rows, block_cols = self._ds.block_shapes[0]
        striped = block_cols >= self.width and self.width > TILE_PX
        bare = not self._ds.overviews(1) and max(self.width, self.height) > 4 * TILE_PX
        if striped or bare:
            what = " and ".join(w for w, on in (("striped (not tiled)", striped), ("without overviews", bare)) if on)
            log.warning("%s %s is %s: windows read slower than from a tiled copy with overviews "
                        "(deco map tile %s OUT)", self.role, self.path, what, self.path)

    def _check_every_block(self) -> None:
        """A truncated file fails at load with its name instead of mid-flight. A
        GeoTIFF's every block of full resolution must lie inside the file (cheap: its
        offsets, not its pixels: a block whose compressed bytes are damaged, or an
        overview's, still fails when first read, with the file's name); any other
        format is read once, window by window (one block row)."""
        if self._ds.driver == "GTiff" and self._check_tiff_blocks():
            return
        rows = max(1, min(self.height, (64 << 20) // max(1, self.width * self.count * self.dtype.itemsize)))
        for r0 in range(0, self.height, rows):
            self._read(Window(0, r0, self.width, min(rows, self.height - r0)))

    def _check_tiff_blocks(self) -> bool:
        """False when GDAL does not report the blocks' offsets (then the pixels are read)."""
        file_size = self.path.stat().st_size
        block_rows, block_cols = self._ds.block_shapes[0]
        bands = (1,) if self._ds.interleaving != rasterio.enums.Interleaving.band else range(1, self.count + 1)
        for band in bands:
            for by in range(-(-self.height // block_rows)):
                for bx in range(-(-self.width // block_cols)):
                    offset = self._ds.get_tag_item(f"BLOCK_OFFSET_{bx}_{by}", "TIFF", bidx=band)
                    size = self._ds.get_tag_item(f"BLOCK_SIZE_{bx}_{by}", "TIFF", bidx=band)
                    if offset is None or size is None:
                        return False
                    if int(offset) + int(size) > file_size:
                        raise MapError(f"{self.role} {self.path} is truncated: its block ({bx}, {by}) of band "
                                       f"{band} ends at byte {int(offset) + int(size)}, past the file's end "
                                       f"({file_size} bytes)")
        return True

    def _load_tile(self, tile_row: int, tile_col: int) -> np.ndarray:
        r0, c0 = tile_row * TILE_PX, tile_col * TILE_PX
        return self._read(Window(c0, r0, min(TILE_PX, self.width - c0), min(TILE_PX, self.height - r0)))

    def _tiled_read(self, c0: int, r0: int, c1: int, r1: int) -> np.ndarray:
        """[r0:r1, c0:c1] (inside the raster) assembled from cached tiles."""
        out = np.empty((self.count, r1 - r0, c1 - c0), self.dtype)
        for tr in range(r0 // TILE_PX, (r1 - 1) // TILE_PX + 1):
            for tc in range(c0 // TILE_PX, (c1 - 1) // TILE_PX + 1):
                tile = self.cache.get(tr, tc)
                ty, tx = tr * TILE_PX, tc * TILE_PX
                ys, ye = max(r0, ty), min(r1, ty + tile.shape[1])
                xs, xe = max(c0, tx), min(c1, tx + tile.shape[2])
                out[:, ys - r0:ye - r0, xs - c0:xe - c0] = tile[:, ys - ty:ye - ty, xs - tx:xe - tx]
        return out

    def _read(self, window: Window | None, out_shape: tuple[int, int] | None = None) -> np.ndarray:
        try:
            if out_shape is None:
                data = self._ds.read(window=window)
            else:
                data = self._ds.read(window=window, out_shape=(self.count,) + out_shape,
                                     resampling=rasterio.enums.Resampling.average)
        except RasterioIOError as exc:
            raise MapError(f"{self.role} {self.path} is corrupt: reading failed with {exc}") from None
        return data

    def read_window(self, col0: int, row0: int, cols: int, rows: int, decimation: int = 1) -> np.ndarray:
        """Bands x rows x cols of [row0:row0+rows, col0:col0+cols] clipped to the
        raster, optionally averaged down by ``decimation``."""
        c0, r0 = max(0, col0), max(0, row0)
        c1, r1 = min(self.width, col0 + cols), min(self.height, row0 + rows)
        if c1 <= c0 or r1 <= r0:
            return np.zeros((self.count, 0, 0), dtype=self.dtype)
        if self._data is not None:
            data = self._data[:, r0:r1, c0:c1]
            if decimation > 1:
                out = (max(1, (r1 - r0) // decimation), max(1, (c1 - c0) // decimation))
                data = np.stack([cv2.resize(b, out[::-1], interpolation=cv2.INTER_AREA) for b in data])
            return data
        if decimation == 1:
            return self._tiled_read(c0, r0, c1, r1)
        # coarse reads come from the file's overviews, when it has them, through GDAL
        out_shape = (max(1, (r1 - r0) // decimation), max(1, (c1 - c0) // decimation))
        return self._read(Window(c0, r0, c1 - c0, r1 - r0), out_shape)

    def overview(self, max_side: int = 512) -> np.ndarray:
        step = max(1, int(np.ceil(max(self.width, self.height) / max_side)))
        return self.read_window(0, 0, self.width, self.height, step)

    def pixel_from_crs(self, e: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raster CRS coordinates to OpenCV pixel coordinates (col, row)."""
        inv = ~self.transform
        col = inv.a * e + inv.b * n + inv.c - 0.5
        row = inv.d * e + inv.e * n + inv.f - 0.5
        return col, row

    def crs_from_pixel(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = self.transform
        c = np.asarray(col, float) + 0.5
        r = np.asarray(row, float) + 0.5
        return t.a * c + t.b * r + t.c, t.d * c + t.e * r + t.f

    @property
    def gsd(self) -> float:
        return float(np.sqrt(abs(self.transform.a * self.transform.e)))


@dataclass(frozen=True)
class MapRegion:
    """A map region resampled onto a rotated metric grid.

    ``local_from_pixel`` is the 2x3 affine (patch px -> local x, y) of the chain
    patch px -> map px -> world.
    """

    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    valid: np.ndarray
    """(H, W) bool: inside the orthophoto."""
    local_from_pixel: np.ndarray
    gsd: float
    yaw_deg: float

    def local_xy(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        return uv @ self.local_from_pixel[:, :2].T + self.local_from_pixel[:, 2]

    def pixel_of(self, xy: np.ndarray) -> np.ndarray:
        return pixel_from_local(self.local_from_pixel, xy)


def pixel_from_local(local_from_pixel: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Inverse of a 2x3 patch px -> local xy affine, applied to (N, 2) points."""
    A = np.asarray(local_from_pixel, float)
    return (np.asarray(xy, float).reshape(-1, 2) - A[:, 2]) @ np.linalg.inv(A[:, :2]).T


def grid_affine(centre_xy, yaw_deg: float, gsd: float, width: int, height: int) -> np.ndarray:
    """2x3 affine patch px -> local xy for a grid whose up direction is ``yaw_deg``
    (clockwise from North) and whose centre is ``centre_xy``."""
    psi = np.radians(yaw_deg)
    right = np.array([np.cos(psi), -np.sin(psi)])
    up = np.array([np.sin(psi), np.cos(psi)])
    cu, cv_ = (width - 1) / 2.0, (height - 1) / 2.0
    A = np.column_stack([right * gsd, -up * gsd])
    b = np.asarray(centre_xy, float) - A @ [cu, cv_]
    return np.column_stack([A, b])


class ReferenceMap:
    """Orthophoto + DSM in one local frame."""

    def __init__(
        self,
        ortho_path: str | Path,
        dsm_path: str | Path,
        memory_budget_mb: float = 1024.0,
        crs_override: str | None = None,
        geoid_height_m: float = 0.0,
        origin: tuple[float, float, float] | None = None,
        vertical_datum: str = "auto",
    ):
        self.memory_budget_bytes = budget = int(memory_budget_mb * 2**20)
        self.ortho = _Raster(Path(ortho_path), "orthophoto", crs_override)
        self.dsm = _Raster(Path(dsm_path), "DSM", crs_override)
        together = self.ortho.nbytes + self.dsm.nbytes <= budget // WHOLE_SHARE
        if not together:
            _bound_gdal_cache(budget // GDAL_CACHE_SHARE)
        for raster in (self.ortho, self.dsm):
            raster.hold(together or raster.nbytes <= budget // TILE_CACHE_SHARE, budget // TILE_CACHE_SHARE)
        if self.ortho.count not in (1, 3, 4):
            raise MapError(f"orthophoto {self.ortho.path} has {self.ortho.count} bands; expected 1, 3 or 4")
        self.geoid_height_m = float(geoid_height_m)
        self.warnings: list[str] = []
        """Problems that do not stop the map from loading, for the caller to log."""
        self.frame = self._make_frame(origin)
        self._to_ortho = self._transformer(self.ortho.crs)
        self._to_dsm = self._transformer(self.dsm.crs)
        self._stretch = self._ortho_stretch()
        self._check_dsm()
        self.bounds_local = self._bounds_local()
        self._check_overlap()
        self.north = self.frame.north
        lat, lon, _ = self.frame.to_wgs84(np.zeros(3))[0]
        self.vertical_datum = self._vertical_datum(vertical_datum, lat, lon)

    # -- frame -----------------------------------------------------------------

    def _make_frame(self, origin) -> LocalFrame:
        centre_e, centre_n = self.ortho.crs_from_pixel((self.ortho.width - 1) / 2, (self.ortho.height - 1) / 2)
        if self.ortho.crs.is_projected:
            if origin is not None:
                return LocalFrame(self.ortho.crs, *(float(v) for v in origin))
            return LocalFrame(self.ortho.crs, float(np.round(centre_e)), float(np.round(centre_n)))
        if origin is not None:
            raise MapError(f"an explicit local origin needs a projected CRS; {self.ortho.path} is "
                           f"{self.ortho.crs.to_string()}")
        lon, lat = Transformer.from_crs(self.ortho.crs, CRS.from_epsg(4326), always_xy=True).transform(centre_e, centre_n)
        tmerc = CRS.from_proj4(f"+proj=tmerc +lat_0={lat:.9f} +lon_0={lon:.9f} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m")
        return LocalFrame(tmerc, 0.0, 0.0)

    def _vertical_datum(self, declared: str, lat: float, lon: float) -> str:
        """'ellipsoidal' or 'orthometric'; sets geoid_height_m from PROJ's grid or warns."""
        vertical = next((c for c in self.dsm.crs.sub_crs_list if c.is_vertical), None) if self.dsm.crs.is_compound \
            else None
        datum = declared if declared != "auto" else ("orthometric" if vertical is not None else "ellipsoidal")
        if datum == "ellipsoidal":
            return datum
        if self.geoid_height_m == 0.0 and vertical is not None:
            self.geoid_height_m = self._grid_undulation(vertical.name, lat, lon)
        if self.geoid_height_m == 0.0:
            what = f"orthometric ({vertical.name})" if vertical is not None else "declared orthometric"
            self.warnings.append(f"the DSM {self.dsm.path} is {what} and map.geoid_height_m is 0: ellipsoidal "
                                 "altitudes (NavSatFix, PX4) are off by the geoid undulation, tens of metres; set "
                                 "map.geoid_height_m to N at the map (h = H + N)")
        return datum

    def _grid_undulation(self, vertical_name: str, lat: float, lon: float) -> float:
        """N from PROJ's geoid grid for the DSM's vertical CRS; 0 when the grid is not
        installed (PROJ then falls back to a 'ballpark' transformation, H = h)."""
        transformer = Transformer.from_crs(self.dsm.crs, CRS.from_epsg(4979), always_xy=True)
        if "ballpark" in transformer.description.lower():
            return 0.0
        e, n = Transformer.from_crs(CRS.from_epsg(4326), self.dsm.crs.sub_crs_list[0], always_xy=True).transform(
            lon, lat)
        _, _, h = transformer.transform(e, n, 0.0)
        if not np.isfinite(h):
            return 0.0
        log.info("geoid undulation %.2f m at the map origin from the %s grid", h, vertical_name)
        return float(h)

    def _transformer(self, crs: CRS) -> Transformer | None:
        if crs == self.frame.crs:
            return None
        return Transformer.from_crs(self.frame.crs, crs, always_xy=True)

    def _local_to_raster_crs(self, raster: _Raster, x, y):
        e = np.asarray(x, float) + self.frame.origin_e
        n = np.asarray(y, float) + self.frame.origin_n
        t = self._to_ortho if raster is self.ortho else self._to_dsm
        if t is None:
            return e, n
        return t.transform(e, n)

    def _bounds_local(self) -> tuple[float, float, float, float]:
        return self._raster_bounds_local(self.ortho)

    @property
    def resident_bytes(self) -> int:
        """Memory of the rasters: those held whole (within the memory budget) and the
        tile cache budgets of those read by windows."""
        return sum(r._data.nbytes if r._data is not None else r.cache.budget_bytes for r in (self.ortho, self.dsm))

    @property
    def held_bytes(self) -> int:
        """The rasters' memory and, where one is read by windows, GDAL's block cache."""
        windowed = not (self.ortho.in_memory and self.dsm.in_memory)
        return self.resident_bytes + windowed * (self.memory_budget_bytes // GDAL_CACHE_SHARE)

    def tile_feature_budget_bytes(self, budget_bytes: int | None = None) -> int:
        """What a memory budget (default: the map's own) leaves for the reference tiles
        detected in flight beside ``held_bytes``."""
        budget = self.memory_budget_bytes if budget_bytes is None else int(budget_bytes)
        return max(0, budget - self.held_bytes)

    @property
    def gsd(self) -> float:
        """Orthophoto ground sample distance in metres (approximate for geographic maps)."""
        if self.ortho.crs.is_projected:
            return self.ortho.gsd
        x0, x1, y0, y1 = self.bounds_local
        return float(np.sqrt((x1 - x0) * (y1 - y0) / (self.ortho.width * self.ortho.height)))

    @property
    def dsm_cell_m(self) -> float:
        """The DSM's cell size in metres (a DEM such as Copernicus GLO-30 comes in
        degrees: 1 arc second is 30.9 m north-south, less east-west)."""
        d = self.dsm
        if not d.crs.is_geographic:
            return d.gsd * d.crs.axis_info[0].unit_conversion_factor if d.crs.axis_info else d.gsd
        _, lat = d.crs_from_pixel((d.width - 1) / 2, (d.height - 1) / 2)
        metres_per_degree = np.pi / 180.0 * 6_371_008.8
        t = d.transform
        return float(metres_per_degree * np.sqrt(abs(t.a * t.e) * np.cos(np.radians(float(lat)))))

    def contains(self, xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        x0, x1, y0, y1 = self.bounds_local
        return (xy[:, 0] >= x0 + margin_m) & (xy[:, 0] <= x1 - margin_m) & (xy[:, 1] >= y0 + margin_m) & (
            xy[:, 1] <= y1 - margin_m)

    # -- conversions -----------------------------------------------------------

    @property
    def geoid_known(self) -> bool:
        """N is known (given, or read from a geoid grid); 0 means unknown."""
        return self.geoid_height_m != 0.0

    @property
    def _dsm_to_ellipsoid_m(self) -> float:
        return self.geoid_height_m if self.vertical_datum == "orthometric" else 0.0

    def local_to_wgs84(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) local -> (N, 3) latitude, longitude (degrees), ellipsoidal height (m)."""
        return self.frame.to_wgs84(xyz, self._dsm_to_ellipsoid_m)

    def wgs84_to_local(self, lat_lon_h: np.ndarray) -> np.ndarray:
        return self.frame.from_wgs84(lat_lon_h, self._dsm_to_ellipsoid_m)

    def amsl_m(self, h_ellipsoidal: float) -> float:
        """Height above mean sea level (the geoid) of an ellipsoidal height: h - N."""
        return float(h_ellipsoidal) - self.geoid_height_m

    def ellipsoidal_m(self, amsl: float) -> float:
        """Ellipsoidal height of a height above mean sea level: H + N."""
        return float(amsl) + self.geoid_height_m

    def local_to_crs(self, xyz: np.ndarray) -> np.ndarray:
        """Local -> working CRS coordinates (E, N, h)."""
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        return xyz + [self.frame.origin_e, self.frame.origin_n, self.frame.origin_h]

    def crs_to_local(self, enh: np.ndarray) -> np.ndarray:
        """Working CRS coordinates (E, N, h) -> local."""
        return np.asarray(enh, float).reshape(-1, 3) - [self.frame.origin_e, self.frame.origin_n, self.frame.origin_h]

    def ortho_pixel_from_local(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        e, n = self._local_to_raster_crs(self.ortho, xy[:, 0], xy[:, 1])
        return np.column_stack(self.ortho.pixel_from_crs(np.asarray(e), np.asarray(n)))

    # -- DSM -------------------------------------------------------------------

    def _raster_bounds_local(self, raster: _Raster) -> tuple[float, float, float, float]:
        cc, rr = np.meshgrid([-0.5, raster.width - 0.5], [-0.5, raster.height - 0.5])
        e, n = raster.crs_from_pixel(cc.ravel(), rr.ravel())
        if raster.crs != self.frame.crs:
            e, n = Transformer.from_crs(raster.crs, self.frame.crs, always_xy=True).transform(e, n)
        x = np.asarray(e, float) - self.frame.origin_e
        y = np.asarray(n, float) - self.frame.origin_n
        return float(x.min()), float(x.max()), float(y.min()), float(y.max())

    def _check_overlap(self) -> None:
        """The DSM must lie under the orthophoto: one 10 km away, or labelled with
        another UTM zone, would load and then fail every frame."""
        ox0, ox1, oy0, oy1 = self.bounds_local
        dx0, dx1, dy0, dy1 = self._raster_bounds_local(self.dsm)
        overlap = max(0.0, min(ox1, dx1) - max(ox0, dx0)) * max(0.0, min(oy1, dy1) - max(oy0, dy0))
        share = overlap / max((ox1 - ox0) * (oy1 - oy0), 1e-9)
        if not np.isfinite(share) or share <= 0.0:
            centre = np.array([(ox0 + ox1) / 2 - (dx0 + dx1) / 2, (oy0 + oy1) / 2 - (dy0 + dy1) / 2])
            raise MapError(f"DSM {self.dsm.path} ({self.dsm.crs.to_string()}) does not overlap the orthophoto "
                           f"{self.ortho.path} ({self.ortho.crs.to_string()}): their centres are "
                           f"{np.hypot(*centre) / 1000:.1f} km apart; check both rasters' CRS")
        if share < 0.5:
            log.warning("DSM %s covers only %.0f%% of the orthophoto %s", self.dsm.path, 100 * share, self.ortho.path)

    def _check_dsm(self) -> None:
        # the whole raster when it is in memory: an overview averages a small hole away
        data = self.dsm.read_window(0, 0, self.dsm.width, self.dsm.height) if self.dsm.in_memory else \
            self.dsm.overview()
        band = data[0]
        valid = np.isfinite(band)
        if self.dsm.nodata is not None and np.isfinite(self.dsm.nodata):
            valid &= band != self.dsm.nodata
        n_valid = int(np.count_nonzero(valid))
        if n_valid == 0:
            raise MapError(f"DSM {self.dsm.path} holds no valid height (every value is nodata={self.dsm.nodata!r})")
        lo, hi = PLAUSIBLE_HEIGHT_M
        wrong = band[valid & ((band < lo) | (band > hi))]
        if wrong.size:
            values, counts = np.unique(wrong, return_counts=True)
            value = float(values[np.argmax(counts)])
            raise MapError(f"DSM {self.dsm.path}: {100 * wrong.size / n_valid:.2g} % of its heights are "
                           f"implausible (no ground lies outside [{lo:g}, {hi:g}] m), most often {value:g}: an "
                           f"undeclared nodata value? declare it (gdal_edit.py -a_nodata {value:g} FILE)")

    def _as_heights(self, data: np.ndarray) -> np.ndarray:
        """DSM values -> local z (float32, NaN on nodata)."""
        h = data[0].astype(np.float32)
        if self.dsm.nodata is not None and np.isfinite(self.dsm.nodata):
            h[data[0] == self.dsm.nodata] = np.nan
        h[~np.isfinite(h)] = np.nan
        return h - np.float32(self.frame.origin_h)

    def dsm_height(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear DSM height at local (N, 2) points; NaN where any of the four
        neighbours is nodata or the point is outside the DSM (no lift on holes)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        out = np.full(len(xy), np.nan)
        if len(xy) == 0:
            return out
        e, n = self._local_to_raster_crs(self.dsm, xy[:, 0], xy[:, 1])
        col, row = self.dsm.pixel_from_crs(np.asarray(e), np.asarray(n))
        finite = np.isfinite(col) & np.isfinite(row)
        if not finite.any():
            return out
        c0 = int(np.floor(col[finite].min()))
        r0 = int(np.floor(row[finite].min()))
        c1 = int(np.floor(col[finite].max())) + 2
        r1 = int(np.floor(row[finite].max())) + 2
        c0, r0 = max(c0, 0), max(r0, 0)
        c1, r1 = min(c1, self.dsm.width), min(r1, self.dsm.height)
        if c1 <= c0 or r1 <= r0:
            return out
        h = self._as_heights(self.dsm.read_window(c0, r0, c1 - c0, r1 - r0))
        lc, lr = col - c0, row - r0
        inside = finite & (lc >= 0) & (lr >= 0) & (lc <= h.shape[1] - 1) & (lr <= h.shape[0] - 1)
        if not inside.any():
            return out
        x, y = lc[inside], lr[inside]
        x0 = np.minimum(np.floor(x).astype(int), max(h.shape[1] - 2, 0))
        y0 = np.minimum(np.floor(y).astype(int), max(h.shape[0] - 2, 0))
        x1 = np.minimum(x0 + 1, h.shape[1] - 1)
        y1 = np.minimum(y0 + 1, h.shape[0] - 1)
        fx, fy = x - x0, y - y0
        top = h[y0, x0] * (1 - fx) + h[y0, x1] * fx
        bottom = h[y1, x0] * (1 - fx) + h[y1, x1] * fx
        # NaN in any neighbour propagates: nodata is rejected, not smoothed over.
        out[inside] = top * (1 - fy) + bottom * fy
        return out

    def ground_height(self, xy: np.ndarray, radius_m: float = 20.0) -> float:
        """Ground under a point: the lowest DSM height within ``radius_m`` (a roof
        would shrink a footprint planned on it), or the map's median height on nodata."""
        offsets = np.array([[dx, dy] for dx in (-radius_m, 0, radius_m) for dy in (-radius_m, 0, radius_m)], float)
        h = self.dsm_height(np.asarray(xy, float).reshape(2) + offsets)
        h = h[np.isfinite(h)]
        if h.size:
            return float(h.min())
        return float(np.nanmedian(self.dsm_heightfield(max_cells=250_000)[0]))

    def dsm_region(self, local_from_pixel: np.ndarray, width: int, height: int) -> np.ndarray:
        """DSM heights resampled (bilinear, NaN on nodata) onto a patch grid."""
        u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
        xy = np.column_stack([u.ravel(), v.ravel()]) @ local_from_pixel[:, :2].T + local_from_pixel[:, 2]
        return self.dsm_height(xy).reshape(height, width).astype(np.float32)

    def dsm_heightfield(self, max_cells: int = 16_000_000,
                        bounds: tuple[float, float, float, float] | None = None) -> tuple[np.ndarray, float, float, float]:
        """The DSM as a north-up local grid (heights, west, north, gsd) for ray casting,
        of the whole map or of the local ``bounds`` (x0, x1, y0, y1) only.

        A DSM in the frame's CRS is used on its own grid (area-averaged down when the
        part read has more than ``max_cells`` cells); any other DSM is resampled through
        world coordinates onto a grid of its approximate resolution over the bounds.
        """
        mx0, mx1, my0, my1 = self.bounds_local
        x0, x1, y0, y1 = bounds if bounds is not None else self.bounds_local
        if self._to_dsm is None:
            t = self.dsm.transform
            c0, r0, c1, r1 = 0, 0, self.dsm.width, self.dsm.height
            if bounds is not None:
                cols, rows = self.dsm.pixel_from_crs(np.array([x0, x1]) + self.frame.origin_e,
                                                     np.array([y1, y0]) + self.frame.origin_n)
                # clamped inside the DSM: a window beside it reads its nearest edge
                c0 = min(max(0, int(np.floor(cols[0]))), self.dsm.width - 1)
                r0 = min(max(0, int(np.floor(rows[0]))), self.dsm.height - 1)
                c1, r1 = min(self.dsm.width, int(np.ceil(cols[1])) + 1), min(self.dsm.height, int(np.ceil(rows[1])) + 1)
                c1, r1 = max(c1, c0 + 1), max(r1, r0 + 1)
            decimation = max(1, int(np.ceil(np.sqrt((c1 - c0) * (r1 - r0) / max_cells))))
            heights = self._as_heights(self.dsm.read_window(c0, r0, c1 - c0, r1 - r0, decimation))
            gsd = self.dsm.gsd * (c1 - c0) / heights.shape[1]
            return (heights, t.c + c0 * t.a - self.frame.origin_e, t.f + r0 * t.e - self.frame.origin_n,
                    float(gsd))
        x0, x1, y0, y1 = max(x0, mx0), min(x1, mx1), max(y0, my0), min(y1, my1)
        gsd = max(self.gsd, np.sqrt(max(x1 - x0, self.gsd) * max(y1 - y0, self.gsd) / max_cells))
        cols = max(1, int(np.ceil((x1 - x0) / gsd)))
        rows = max(1, int(np.ceil((y1 - y0) / gsd)))
        xs = x0 + (np.arange(cols) + 0.5) * gsd
        ys = y1 - (np.arange(rows) + 0.5) * gsd
        xx, yy = np.meshgrid(xs, ys)
        heights = self.dsm_height(np.column_stack([xx.ravel(), yy.ravel()])).reshape(rows, cols)
        return heights.astype(np.float32), x0, y1, float(gsd)

    # -- orthophoto ------------------------------------------------------------

    def _ortho_stretch(self) -> tuple[float, float] | None:
        """uint8 maps are used as they are; other dtypes get a 0.5-99.5 % stretch."""
        if self.ortho.dtype == np.uint8:
            return None
        sample = self.ortho.overview().astype(np.float64)
        finite = sample[np.isfinite(sample)]
        if finite.size == 0:
            raise MapError(f"orthophoto {self.ortho.path} holds no finite pixel")
        lo, hi = np.percentile(finite, [0.5, 99.5])
        return float(lo), float(max(hi, lo + 1e-6))

    def _to_rgb8(self, data: np.ndarray) -> np.ndarray:
        if self._stretch is not None:
            lo, hi = self._stretch
            data = np.clip((data.astype(np.float32) - lo) * (255.0 / (hi - lo)), 0, 255)
        data = data.astype(np.uint8)
        if data.shape[0] == 1:
            data = np.repeat(data, 3, axis=0)
        return np.ascontiguousarray(np.moveaxis(data[:3], 0, -1))

    def resample_region(self, local_from_pixel: np.ndarray, width: int, height: int, yaw_deg: float = 0.0) -> MapRegion:
        """Resample the orthophoto onto a grid (patch px -> local xy affine).

        Only the map window under the grid is read; when the grid is coarser than
        the map, the window is area-averaged first so the map does not alias.
        """
        A = np.asarray(local_from_pixel, float)
        gsd = float(np.sqrt(abs(np.linalg.det(A[:, :2]))))
        corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1], [(width - 1) / 2, (height - 1) / 2]])
        map_px = self.ortho_pixel_from_local(corners @ A[:, :2].T + A[:, 2])
        decimation = max(1, int(np.floor(gsd / self.gsd)))
        c0 = int(np.floor(map_px[:, 0].min())) - 2 * decimation
        r0 = int(np.floor(map_px[:, 1].min())) - 2 * decimation
        c1 = int(np.ceil(map_px[:, 0].max())) + 2 * decimation
        r1 = int(np.ceil(map_px[:, 1].max())) + 2 * decimation
        window = self.ortho.read_window(c0, r0, c1 - c0, r1 - r0, decimation)
        image = np.zeros((height, width, 3), np.uint8)
        valid = np.zeros((height, width), bool)
        if window.shape[1] == 0 or window.shape[2] == 0:
            return MapRegion(image, valid, A, gsd, yaw_deg)
        rgb = self._to_rgb8(window)
        alpha = (window[3] > 0) if window.shape[0] == 4 else None
        wc0, wr0 = max(c0, 0), max(r0, 0)
        # Window pixel (i, j) of the decimated read covers map pixels around
        # wc0 + (i + 0.5) * decimation - 0.5 (OpenCV centres).
        scale_c = (min(c1, self.ortho.width) - wc0) / rgb.shape[1]
        scale_r = (min(r1, self.ortho.height) - wr0) / rgb.shape[0]
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        if self._to_ortho is None:
            mx = self.ortho_pixel_from_local(np.column_stack([u.ravel(), v.ravel()]) @ A[:, :2].T + A[:, 2])
        else:
            mx = self._coarse_grid_pixels(A, width, height)
        map_x = ((mx[:, 0] - wc0 + 0.5) / scale_c - 0.5).reshape(height, width).astype(np.float32)
        map_y = ((mx[:, 1] - wr0 + 0.5) / scale_r - 0.5).reshape(height, width).astype(np.float32)
        image = cv2.remap(rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = np.ones(rgb.shape[:2], np.uint8) if alpha is None else alpha.astype(np.uint8)
        valid = cv2.remap(inside, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
        image[~valid] = 0
        return MapRegion(image, valid, A, gsd, yaw_deg)

    def _coarse_grid_pixels(self, A: np.ndarray, width: int, height: int, step: int = 32) -> np.ndarray:
        """Map pixels of every grid pixel through a non-affine CRS chain, evaluated on
        a coarse grid and bilinearly interpolated (the chain is smooth over a patch)."""
        gu = np.linspace(0, width - 1, max(2, width // step + 1))
        gv = np.linspace(0, height - 1, max(2, height // step + 1))
        uu, vv = np.meshgrid(gu, gv)
        coarse = self.ortho_pixel_from_local(np.column_stack([uu.ravel(), vv.ravel()]) @ A[:, :2].T + A[:, 2])
        Wu = _linear_weights(gu, width)
        Wv = _linear_weights(gv, height)
        return np.column_stack([(Wv @ coarse[:, k].reshape(len(gv), len(gu)) @ Wu.T).ravel() for k in range(2)])


def _linear_weights(knots: np.ndarray, n: int) -> np.ndarray:
    """(n, len(knots)) matrix of 1-D linear interpolation from knots to 0..n-1."""
    x = np.arange(n, dtype=float)
    i = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    f = (x - knots[i]) / (knots[i + 1] - knots[i])
    W = np.zeros((n, len(knots)))
    W[np.arange(n), i] = 1 - f
    W[np.arange(n), i + 1] = f
    return W
