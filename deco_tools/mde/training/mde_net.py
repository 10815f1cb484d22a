"""DECO-MDE: a small U-Net that predicts relative log-depth and a hit/sky logit
from an image and the direction of gravity.

A monocular network cannot tell a 60-degree view from a 90-degree one by appearance
alone, and a wrong guess tilts every normal; DECO has the IMU attitude anyway, so the
network gets it as a fourth input plane: the cosine between each pixel's ray and
the downward vertical (`ray_down_map`).

Plain 3x3 convolutions with batch norm (folded into the convolutions by the ONNX
export), five stride-2 encoder stages and a decoder with skip connections that ends
at half resolution; about 1.7 M parameters. The exported graph returns depth =
exp(log-depth) where the hit logit is positive and 0 elsewhere (sky, haze), which is
the "depth" contract of the `deco-mde` preset.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

ENCODER_WIDTHS = (24, 48, 96, 128, 160)
DECODER_WIDTHS = (128, 96, 48, 16)
INITIAL_LOG_DEPTH = 5.3   # log(200 m): the middle of the generator's ranges, to start near the targets


class ConvBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class DecoMDE(nn.Module):
    def __init__(self, encoder=ENCODER_WIDTHS, decoder=DECODER_WIDTHS) -> None:
        super().__init__()
        self.encoder = nn.ModuleList()
        c_in = 4
        for width in encoder:
            self.encoder.append(nn.Sequential(ConvBlock(c_in, width, 2), ConvBlock(width, width)))
            c_in = width
        skips = list(encoder[:-1])[::-1]
        self.decoder = nn.ModuleList()
        for width, skip in zip(decoder, skips):
            self.decoder.append(nn.Sequential(ConvBlock(c_in + skip, width), ConvBlock(width, width)))
            c_in = width
        self.head = nn.Conv2d(c_in, 2, 3, padding=1)
        with torch.no_grad():
            self.head.bias[0] = INITIAL_LOG_DEPTH

    def forward(self, image: torch.Tensor, ray_down: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image: (B, 3, H, W) normalised RGB, H and W multiples of 32; ray_down:
        (B, 1, H, W) from `deco_core.models.depth.ray_down_map`.
        Returns (log-depth, hit logit), each (B, 1, H, W)."""
        features = []
        x = torch.cat([image, ray_down], dim=1)
        for stage in self.encoder:
            x = stage(x)
            features.append(x)
        for stage, skip in zip(self.decoder, features[-2::-1]):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = stage(torch.cat([x, skip], dim=1))
        out = F.interpolate(self.head(x), size=image.shape[-2:], mode="bilinear", align_corners=False)
        return out[:, :1], out[:, 1:]


class DepthExport(nn.Module):
    """The graph that ships: normalised RGB -> depth (B, 1, H, W), 0 where no surface."""

    def __init__(self, net: DecoMDE) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor, ray_down: torch.Tensor) -> torch.Tensor:
        log_depth, hit = self.net(image, ray_down)
        return torch.exp(log_depth) * (hit > 0).to(log_depth.dtype)


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
