"""The K-step token window: a policy that re-runs its backbone over the last K steps at every action.

DT is evaluated this way (CORL), and so was Decision-RWKV in the published code: every action comes from a
parallel forward over the window, started from scratch (the zero state for RWKV), exactly the context the
model saw in training. Cost O(K) tokens per action for RWKV (O(K^2) for DT), independent of the history.
(A sliding window of DT's cached keys/values would not be that: beyond the first layer a cached key still
carries attention to tokens that have left the window.)
"""
from __future__ import annotations

import torch


class TokenWindow:
    """The embedded tokens of the last ``steps`` steps up to the newest state token (3*steps - 1 tokens
    once full: the window's own last action is not known when its action is predicted)."""

    def __init__(self, steps: int, batch: int, embed_dim: int, dtype, device):
        if steps < 1:
            raise ValueError(f"window must be at least 1 step, got {steps}")
        self.steps = steps
        self.tokens = torch.zeros(batch, 0, embed_dim, dtype=dtype, device=device)

    def append(self, new: torch.Tensor, keep: int) -> torch.Tensor:
        tokens = torch.cat([self.tokens, new], dim=1)
        self.tokens = tokens[:, max(0, tokens.shape[1] - keep) :]
        return self.tokens

    def numel(self) -> int:
        return self.tokens.numel()


def window_step(backbone, x: torch.Tensor, window: TokenWindow):
    """Appends the new tokens x (B,T,C) and re-runs ``backbone``'s parallel forward over the window, which
    ends at s_t: R_{t-K+1} .. s_t, the K-step window without its unknown a_t. Returns the outputs at the
    new tokens and the window."""
    tokens = window.append(x, keep=3 * window.steps - 1)
    return backbone(tokens, outputs=slice(tokens.shape[1] - x.shape[1], None)), window
