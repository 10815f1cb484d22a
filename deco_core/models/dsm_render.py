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
from deco_core.models.depth import DepthPrediction
from deco_core.refmap import ReferenceMap
from deco_core.synth.raycast import HeightfieldTracer, HeightRaster


class DsmRenderDepth:
    name = "dsm_render"

    def __init__(self, refmap: ReferenceMap, max_range_m: float = 2000.0):
        heights, west, north, gsd = refmap.dsm_heightfield()
        self._tracer = HeightfieldTracer(HeightRaster(heights, west, north, gsd))
        self.max_range_m = float(max_range_m)

    def estimate(self, image: np.ndarray, intrinsics: np.ndarray, prior_pose: np.ndarray | None = None) -> DepthPrediction:
        """Depth at the image's resolution; ``prior_pose`` (4x4 or 3x4 world->camera in
        the map's local frame) is required."""
        if prior_pose is None:
            raise ValueError("dsm_render needs a prior pose (world->camera) to render the DSM from")
        M = np.asarray(prior_pose, float)
        R_cw, t = M[:3, :3], M[:3, 3]
        h, w = image.shape[:2]
        intr = Intrinsics.from_matrix(intrinsics, w, h)
        depth = self._tracer.cast(R_cw.T, -R_cw.T @ t, intr, self.max_range_m).depth
        valid = np.isfinite(depth) & (depth > 0)
        return DepthPrediction(np.where(valid, depth, 0).astype(np.float32), "depth", valid, relative=False)
