"""The GroupNorm + SiLU gate in plain PyTorch ops: its definition, and the path the op takes for the
dtypes and devices the C++ kernel does not take."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def group_norm_gate(y: torch.Tensor, g: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, groups: int,
                    eps: float) -> torch.Tensor:
    """``F.group_norm(y, groups, weight, bias, eps) * F.silu(g)`` for y, g (M, C)."""
    return F.group_norm(y, groups, weight, bias, eps) * F.silu(g)
