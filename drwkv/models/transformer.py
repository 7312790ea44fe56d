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

from drwkv.models.dropout import Dropout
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
        self.attn_drop = Dropout(dropout)  # on the attention weights, in training

    def _heads(self, x):
        """(B,T,C) -> q, k, v each (B, nh, T, hd)."""
        B, T, C = x.shape
        q, k, v = self.qkv(x).view(B, T, 3, self.n_heads, C // self.n_heads).permute(2, 0, 3, 1, 4)
        return q, k, v

    def _merge(self, y):
        B, nh, T, hd = y.shape
        return self.proj(y.transpose(1, 2).reshape(B, T, nh * hd))

    def forward(self, x, queries: slice | None = None):
        """Causal self-attention of x (B,T,C); with ``queries``, only the outputs at those positions (their
        keys and values still come from every token before them): (B, len(queries), C)."""
        if queries is None:
            q, k, v = self._heads(x)
            return self._merge(self._attend(q, k, v, None))
        B, T, C = x.shape
        nh = self.n_heads
        w_q, w_kv = self.qkv.weight.split([C, 2 * C])
        b_q, b_kv = self.qkv.bias.split([C, 2 * C])
        xq = x[:, queries]
        q = F.linear(xq, w_q, b_q).view(B, xq.shape[1], nh, C // nh).transpose(1, 2)
        k, v = F.linear(x, w_kv, b_kv).view(B, T, 2, nh, C // nh).permute(2, 0, 3, 1, 4)
        positions = torch.arange(T, device=x.device)
        allowed = positions[None, :] <= positions[queries][:, None]  # query i sees the keys up to its own token
        return self._merge(self._attend(q, k, v, allowed))

    def _attend(self, q, k, v, allowed: torch.Tensor | None):
        """Softmax attention, causal (``allowed`` None) or where ``allowed`` (Tq, Tk) is True."""
        if not (self.training and self.dropout > 0):
            if allowed is None:
                return F.scaled_dot_product_attention(q, k, v, is_causal=True)
            return F.scaled_dot_product_attention(q, k, v, attn_mask=allowed)
        # Training with dropout: what scaled_dot_product_attention computes then (on the CPU its fused
        # kernel takes no dropout, so it runs these same steps), with the weights' dropout mask drawn by
        # drwkv's cheaper Dropout.
        scores = torch.matmul(q * q.shape[-1] ** -0.5, k.transpose(-2, -1))
        if allowed is None:
            Tq, Tk = scores.shape[-2:]
            future = torch.ones(Tq, Tk, dtype=torch.bool, device=q.device).triu_(1)
        else:
            future = ~allowed
        weights = self.attn_drop(scores.masked_fill_(future, float("-inf")).softmax(dim=-1))
        return torch.matmul(weights, v)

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
        self.drop = Dropout(dropout)

    def forward(self, x, outputs: slice | None = None):
        """``outputs``: compute only these positions' outputs (attention over every token before them)."""
        a = self.attn(self.ln1(x), outputs)
        x = (x if outputs is None else x[:, outputs]) + self.drop(a)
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
        """Outputs at every token, or only at the positions ``outputs`` (e.g. the state tokens): the last
        block's queries, projection and MLP then run on those positions alone, as RWKV's last channel mix."""
        last = len(self.blocks) - 1
        for layer, block in enumerate(self.blocks):
            x = block(x, outputs if layer == last else None)
        return x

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
