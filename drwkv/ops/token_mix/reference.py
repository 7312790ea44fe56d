"""The token-shift mix in plain PyTorch ops: its definition, and the path the op takes for the dtypes and
devices the C++ kernel does not take (autograd differentiates it)."""
from __future__ import annotations

import torch


def token_shift(x: torch.Tensor, prev: torch.Tensor | None) -> torch.Tensor:
    """The previous token's input at every position, (B,T,C): x shifted one token back, ``prev`` (B,C)
    first (None = zeros)."""
    first = x.new_zeros(x.shape[0], 1, x.shape[2]) if prev is None else prev.unsqueeze(1)
    return torch.cat([first, x[:, :-1]], dim=1)


def token_mix(x: torch.Tensor, prev: torch.Tensor | None, mix: torch.Tensor,
              lora: torch.Tensor | None = None) -> torch.Tensor:
    """``s + (x - s) * (mix - lora)`` with s = token_shift(x, prev): x (B,T,C), mix (n,C), lora (n,B,T,C)
    or None; (n, B, T, C)."""
    C = x.shape[2]
    s = token_shift(x, prev)
    weight = mix.view(-1, 1, 1, C) if lora is None else mix.view(-1, 1, 1, C) - lora
    return s + (x - s) * weight
