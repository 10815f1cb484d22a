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


class DsmRenderDepth:
    name = "dsm_render"

    def __init__(self, refmap: ReferenceMap, max_range_m: float = 2000.0):
        heights, west, north, gsd = refmap.dsm_heightfield()
        self._tracer = HeightfieldTracer(HeightRaster(heights, west, north, gsd))
        self.max_range_m = float(max_range_m)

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
        return self._tracer.cast(R_wc, centre, intrinsics, self.max_range_m).depth
