"""Losses of DECO-MDE: DECO consumes normals, not absolute depth, so the depth terms
are scale-invariant and a normal term compares the normals DECO will compute."""

from __future__ import annotations

import torch
import torch.nn.functional as F

SI_VARIANCE_WEIGHT = 0.85   # Eigen et al.: 1 = fully scale-invariant, 0 = plain log-L2
GRADIENT_SCALES = 4


def scale_invariant_log(pred_log: torch.Tensor, gt_log: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """sqrt(E[d^2] - w E[d]^2) per image, d = log-depth error on `mask`, averaged."""
    d = torch.where(mask, pred_log - gt_log, torch.zeros_like(pred_log))
    n = mask.flatten(1).sum(1).clamp(min=1)
    mean = d.flatten(1).sum(1) / n
    mean_sq = (d * d).flatten(1).sum(1) / n
    return torch.sqrt((mean_sq - SI_VARIANCE_WEIGHT * mean * mean).clamp(min=1e-8)).mean()


def gradient_matching(pred_log: torch.Tensor, gt_log: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Multi-scale L1 of the gradients of the log-depth error (shift-invariant in log
    space, i.e. scale-invariant in depth): sharp depth edges and planar slopes."""
    total = pred_log.new_zeros(())
    d = torch.where(mask, pred_log - gt_log, torch.zeros_like(pred_log))
    m = mask.to(pred_log.dtype)
    for scale in range(GRADIENT_SCALES):
        step = 2 ** scale
        ds, ms = d[..., ::step, ::step], m[..., ::step, ::step]
        mx = ms[..., :, 1:] * ms[..., :, :-1]
        my = ms[..., 1:, :] * ms[..., :-1, :]
        gx = (ds[..., :, 1:] - ds[..., :, :-1]).abs() * mx
        gy = (ds[..., 1:, :] - ds[..., :-1, :]).abs() * my
        total = total + (gx.sum() + gy.sum()) / (mx.sum() + my.sum()).clamp(min=1)
    return total / GRADIENT_SCALES


def normals_from_log_depth(log_depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals (B, 3, H, W) facing the camera, by central differences of the
    back-projected cloud as in `deco_core.covis.surface_normals` (step 1 px here, at
    network resolution), and where they are defined (B, 1, H, W)."""
    _, _, H, W = log_depth.shape
    z = torch.exp(log_depth - log_depth.detach().flatten(1).median(1).values.view(-1, 1, 1, 1))
    u = torch.arange(W, dtype=z.dtype, device=z.device).view(1, 1, 1, W)
    v = torch.arange(H, dtype=z.dtype, device=z.device).view(1, 1, H, 1)
    fx, fy = K[:, 0, 0].view(-1, 1, 1, 1), K[:, 1, 1].view(-1, 1, 1, 1)
    cx, cy = K[:, 0, 2].view(-1, 1, 1, 1), K[:, 1, 2].view(-1, 1, 1, 1)
    points = torch.cat([z * (u - cx) / fx, z * (v - cy) / fy, z], dim=1)
    tu = F.pad(points[..., :, 2:] - points[..., :, :-2], (1, 1, 0, 0))
    tv = F.pad(points[..., 2:, :] - points[..., :-2, :], (0, 0, 1, 1))
    n = -torch.cross(tu, tv, dim=1)
    norm = n.norm(dim=1, keepdim=True)
    inner = torch.zeros_like(norm, dtype=torch.bool)
    inner[..., 1:-1, 1:-1] = True
    return n / norm.clamp(min=1e-12), inner & (norm > 1e-12)


def normal_consistency(predicted: tuple[torch.Tensor, torch.Tensor], gt_normals: torch.Tensor,
                       gt_valid: torch.Tensor) -> torch.Tensor:
    """Mean (1 - cos) between predicted normals (``normals_from_log_depth``) and the
    ground-truth ones where both exist."""
    n, ok = predicted
    mask = (ok & gt_valid).to(n.dtype)
    cos = (n * torch.nan_to_num(gt_normals)).sum(1, keepdim=True)
    return ((1.0 - cos) * mask).sum() / mask.sum().clamp(min=1)


def covisibility(predicted: tuple[torch.Tensor, torch.Tensor], gt_normals: torch.Tensor, gt_valid: torch.Tensor,
                 gravity: torch.Tensor) -> torch.Tensor:
    """Mean L1 between the co-visibility maps a = |cos(n, g_c)| (eq. 6) of the predicted
    and the true normals: the normal term also weighs the horizontal direction of a
    normal, which DECO ignores; this one weighs only the tilt that decides top or wall,
    so a ground plane predicted as a slope costs as much as DECO would lose on it."""
    n, ok = predicted
    g = gravity / gravity.norm(dim=1, keepdim=True).clamp(min=1e-12)
    g = g.view(-1, 3, 1, 1).to(n.dtype)
    a_pred = (n * g).sum(1, keepdim=True).abs()
    a_true = (torch.nan_to_num(gt_normals) * g).sum(1, keepdim=True).abs()
    mask = (ok & gt_valid).to(n.dtype)
    return ((a_pred - a_true).abs() * mask).sum() / mask.sum().clamp(min=1)


def hit_loss(hit_logit: torch.Tensor, hit: torch.Tensor) -> torch.Tensor:
    return F.binary_cross_entropy_with_logits(hit_logit, hit.to(hit_logit.dtype))
