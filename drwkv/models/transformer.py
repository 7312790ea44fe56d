"""Decision Transformer backbone: a GPT-style pre-LN causal transformer (CORL's DT), with two ways to
step one action at a time.

- ``KVCache``: every token's keys and values are kept, so a step costs O(history) and the actions equal
  the parallel forward over the whole history.
- ``TokenWindow``: only the embedded tokens of the last K steps are kept and the transformer is re-run
  over them each step, so the actions equal the parallel forward on that K-step window - the context
  the model was trained on, and how CORL evaluates DT. (A sliding window of cached keys/values would not
  be that: beyond the first layer a cached key still carries attention to tokens that have left the
  window.) Cost O(K^2) per step, independent of the history.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from drwkv.models.window import TokenWindow, window_step


class KVCache:
    """Keys and values of every token seen so far, per layer, in buffers that grow by doubling (so
    appending is amortised O(1) instead of a full copy per token)."""

    def __init__(self, n_layers: int, batch: int, n_heads: int, head_dim: int, dtype, device, capacity=192):
        shape = (batch, n_heads, capacity, head_dim)
        self.keys = [torch.zeros(shape, dtype=dtype, device=device) for _ in range(n_layers)]
        self.values = [torch.zeros(shape, dtype=dtype, device=device) for _ in range(n_layers)]
        self.length = 0  # tokens stored (the same in every layer once a step has passed all layers)

    def append(self, layer: int, k: torch.Tensor, v: torch.Tensor):
        """Stores the new tokens' k, v (B,nh,T,hd) after the first ``length`` and returns all of them."""
        start, stop = self.length, self.length + k.shape[2]
        if stop > self.keys[layer].shape[2]:
            self.keys[layer] = self._grown(self.keys[layer], stop)
            self.values[layer] = self._grown(self.values[layer], stop)
        self.keys[layer][:, :, start:stop] = k
        self.values[layer][:, :, start:stop] = v
        return self.keys[layer][:, :, :stop], self.values[layer][:, :, :stop]

    def _grown(self, buffer: torch.Tensor, needed: int) -> torch.Tensor:
        B, nh, capacity, hd = buffer.shape
        bigger = buffer.new_zeros(B, nh, max(2 * capacity, needed), hd)
        bigger[:, :, : self.length] = buffer[:, :, : self.length]
        return bigger

    def numel(self) -> int:
        return sum(t.numel() for t in self.keys + self.values)


class CausalSelfAttention(nn.Module):
    def __init__(self, embed_dim: int, n_heads: int, dropout: float):
        super().__init__()
        self.n_heads = n_heads
        self.qkv = nn.Linear(embed_dim, 3 * embed_dim)
        self.proj = nn.Linear(embed_dim, embed_dim)
        self.dropout = dropout

    def _heads(self, x):
        """(B,T,C) -> q, k, v each (B, nh, T, hd)."""
        B, T, C = x.shape
        q, k, v = self.qkv(x).view(B, T, 3, self.n_heads, C // self.n_heads).permute(2, 0, 3, 1, 4)
        return q, k, v

    def _merge(self, y):
        B, nh, T, hd = y.shape
        return self.proj(y.transpose(1, 2).reshape(B, T, nh * hd))

    def forward(self, x):
        q, k, v = self._heads(x)
        p = self.dropout if self.training else 0.0
        return self._merge(F.scaled_dot_product_attention(q, k, v, is_causal=True, dropout_p=p))

    def step(self, x, cache: KVCache, layer: int):
        """Attention of the new tokens x (B,T,C) over the cache plus themselves (causally)."""
        q, k, v = self._heads(x)
        past = cache.length
        keys, values = cache.append(layer, k, v)
        T = x.shape[1]
        # New token i sees every cached token and the new tokens up to itself.
        allowed = torch.ones(T, past + T, dtype=torch.bool, device=x.device).tril_(past)
        return self._merge(F.scaled_dot_product_attention(q, keys, values, attn_mask=allowed))


class TransformerBlock(nn.Module):
    def __init__(self, embed_dim: int, n_heads: int, dropout: float):
        super().__init__()
        self.ln1 = nn.LayerNorm(embed_dim)
        self.attn = CausalSelfAttention(embed_dim, n_heads, dropout)
        self.ln2 = nn.LayerNorm(embed_dim)
        self.mlp = nn.Sequential(
            nn.Linear(embed_dim, 4 * embed_dim), nn.GELU(), nn.Linear(4 * embed_dim, embed_dim)
        )
        self.drop = nn.Dropout(dropout)

    def forward(self, x):
        x = x + self.drop(self.attn(self.ln1(x)))
        return x + self.drop(self.mlp(self.ln2(x)))

    def step(self, x, cache: KVCache, layer: int):
        x = x + self.drop(self.attn.step(self.ln1(x), cache, layer))
        return x + self.drop(self.mlp(self.ln2(x)))


class TransformerBackbone(nn.Module):
    def __init__(self, config):
        super().__init__()
        self.config = config
        self.blocks = nn.ModuleList(
            TransformerBlock(config.embed_dim, config.n_heads, config.dropout) for _ in range(config.n_layers)
        )

    def forward(self, x, outputs: slice | None = None):
        """Outputs at every token, or only at the positions ``outputs``."""
        for block in self.blocks:
            x = block(x)
        return x if outputs is None else x[:, outputs]

    def initial_state(self, batch: int, dtype, device, window: int | None = None):
        c = self.config
        if window is None:
            return KVCache(c.n_layers, batch, c.n_heads, c.embed_dim // c.n_heads, dtype, device)
        return TokenWindow(window, batch, c.embed_dim, dtype, device)

    def step(self, x, state):
        """Feeds the next tokens x (B,T,C); returns (their outputs (B,T,C), state)."""
        if isinstance(state, TokenWindow):
            return window_step(self, x, state)
        for layer, block in enumerate(self.blocks):
            x = block.step(x, state, layer)
        state.length += x.shape[1]
        return x, state
