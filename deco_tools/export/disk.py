"""DISK as one exportable graph: image -> top-K keypoints, scores, descriptors.

Same keypoint rule as kornia's DISK (strict local maxima of the heatmap in a 5x5
window, windows running off the image excluded, score strictly above 0), written
as shifted maxima plus a border mask so it traces with a dynamic image size;
zero padding to a multiple of 16 is computed from the runtime shape; top-K is fixed
at export and replaces kornia's variable-length selection.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class DISKExport(nn.Module):
    """Outputs for a (1, 3, H, W) RGB image in [0, 1]: keypoints (K, 2) integer pixel
    xy, scores (K,) heatmap logits, descriptors (K, 128) L2-normalised, valid (K,)."""

    def __init__(self, disk: nn.Module, num_keypoints: int, window: int = 5) -> None:
        super().__init__()
        self.net = disk
        self.num_keypoints = num_keypoints
        self.window = window

    def forward(self, image: torch.Tensor):
        h, w = image.shape[2], image.shape[3]
        x = F.pad(image, [0, (16 - w % 16) % 16, 0, (16 - h % 16) % 16], value=0.0)
        out = self.net.unet(x)[:, :, :h, :w]
        dim = self.net.desc_dim
        heat = out[0, dim]  # (H, W)
        dense = out[0, :dim].reshape(dim, -1)

        r = self.window // 2
        padded = F.pad(heat[None, None], [r, r, r, r], value=float("-inf"))[0, 0]
        neighbour_max = torch.full_like(heat, float("-inf"))
        for dy in range(self.window):
            for dx in range(self.window):
                if dy == r and dx == r:
                    continue
                neighbour_max = torch.maximum(neighbour_max, padded[dy : dy + h, dx : dx + w])
        rows = torch.arange(h)[:, None]
        cols = torch.arange(w)[None, :]
        inside = (rows >= r) & (rows < h - r) & (cols >= r) & (cols < w - r)
        keep = (heat > neighbour_max) & inside & (heat > 0)
        ranked = torch.where(keep, heat, torch.full_like(heat, float("-inf"))).reshape(-1)
        top = torch.topk(ranked, self.num_keypoints)
        idx = top.indices
        valid = top.values > float("-inf")
        kx = idx % w
        ky = torch.div(idx, w, rounding_mode="trunc")
        keypoints = torch.stack([kx, ky], dim=1).to(heat.dtype)
        scores = heat.reshape(-1)[idx]
        desc = F.normalize(dense[:, idx].t(), p=2.0, dim=1)
        return keypoints, scores, desc, valid
