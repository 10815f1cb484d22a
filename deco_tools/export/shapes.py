"""Shape entries that trace: under the legacy ONNX tracer `x.shape[i]` is a tensor,
in eager mode an int; building tensors from them with `torch.tensor` would bake the
traced size into the graph."""

from __future__ import annotations

import torch


def scalar(v: int | float | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return v.to(dtype) if isinstance(v, torch.Tensor) else torch.tensor(v, dtype=dtype)


def pair(a: int | float | torch.Tensor, b: int | float | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return torch.stack([scalar(a, dtype), scalar(b, dtype)])
