"""`dsm_render` depth source: z-depth of the reference DSM rendered at the prior
camera pose, the embedded default that needs no monocular-depth weights.

The DSM is a 2.5D surface, so its walls are exactly the facades DECO must filter; the
render is only as right as the prior pose: errors of a few metres and degrees shift
the prior by a few pixels, which the 5x5 morphology and the sampling at keypoints
tolerate. Rays are those of an undistorted pinhole with the given camera matrix.
"""

from __future__ import annotations

import numpy as np

from deco_core.camera import Intrinsics
from deco_core.heightfield import HeightfieldTracer, HeightRaster
from deco_core.models.depth import DepthPrediction, DepthQuery
from deco_core.refmap import ReferenceMap


HEIGHTFIELD_CELLS = 16_000_000
"""Cells of the heightfield a render traces (64 MB of heights and as much of index)."""


class DsmRenderDepth:
    """A DSM that fits ``HEIGHTFIELD_CELLS`` is traced whole; a larger one (a map of
    many km2, read by windows) in a window of three times ``max_range_m`` around the
    camera, at the resolution those cells give, read again when the camera has moved
    half the range from where it was read: the window always holds the range around
    the camera."""

    name = "dsm_render"

    def __init__(self, refmap: ReferenceMap, max_range_m: float = 2000.0):
        self.refmap = refmap
        self.max_range_m = float(max_range_m)
        x0, x1, y0, y1 = refmap.bounds_local
        self._window_m = 3.0 * self.max_range_m
        self._whole = (refmap.dsm.width * refmap.dsm.height <= HEIGHTFIELD_CELLS
                       or max(x1 - x0, y1 - y0) <= self._window_m)
        self._tracer: HeightfieldTracer | None = None
        self._window_centre: np.ndarray | None = None
        if self._whole:
            self._tracer = HeightfieldTracer(HeightRaster(*refmap.dsm_heightfield(HEIGHTFIELD_CELLS)))

    def _tracer_at(self, centre: np.ndarray) -> HeightfieldTracer:
        if self._whole:
            return self._tracer
        xy = np.asarray(centre, float)[:2]
        if self._window_centre is None or np.abs(xy - self._window_centre).max() > self.max_range_m / 2:
            half = self._window_m / 2
            self._tracer = None  # the old index goes before the new one is built
            self._tracer = HeightfieldTracer(HeightRaster(*self.refmap.dsm_heightfield(
                HEIGHTFIELD_CELLS, (xy[0] - half, xy[0] + half, xy[1] - half, xy[1] + half))))
            self._window_centre = xy
        return self._tracer

    def estimate(self, query: DepthQuery) -> DepthPrediction:
        """Depth at the image's resolution, rendered at the query's attitude and position."""
        if query.attitude is None or query.position is None:
            raise ValueError("dsm_render needs a prior camera attitude and position to render the DSM from")
        depth = self.render(query.camera_to_world(), query.position, query.intrinsics)
        valid = np.isfinite(depth) & (depth > 0)
        return DepthPrediction(np.where(valid, depth, 0).astype(np.float32), "depth", valid, relative=False)

    def render(self, R_wc: np.ndarray, centre: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """(H, W) z-depth of the DSM seen by a camera, NaN where no surface is hit
        within ``max_range_m``."""
        centre = np.asarray(centre, float).reshape(3)
        return self._tracer_at(centre).cast(R_wc, centre, intrinsics, self.max_range_m).depth
