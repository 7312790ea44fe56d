"""Decision-RWKV7 backbone: RWKV-7 ("x070") blocks on the ``drwkv.ops.wkv7`` kernel.

Per layer: ``x += TimeMix7(LN1 x); x += ChannelMix7(LN2 x)``, as in RWKV-LM's x070. The time mix:
- token-shift mixes for r, w, k, v, a and g (static lerps, no data-dependent mix as in v6);
- r, k, v linear; the decay ``w = -softplus(-(w0 + tanh(x_w W1) W2)) - 0.5`` (soft-clamped below -0.5);
- the value residual: layers after the first move v towards the first layer's v of the same token,
  ``v += (v_first - v) * sigmoid(v0 + (x_v V1) V2)``;
- the in-context learning rate ``a = sigmoid(a0 + (x_a A1) A2)`` and the gate ``g = sigmoid(x_g G1) G2``;
- the removal key ``kk = normalise_per_head(k * k_k)``, then ``k <- k * (1 + (a - 1) * k_a)``;
- ``wkv7(r, w, k, v, -kk, kk * a)``; GroupNorm over heads; plus the bonus ``(r * k * r_k).sum * v`` per
  head; times g; the output projection.
The channel mix is ``W_v relu(W_k x_k)^2`` (no receptance gate), hidden 4C.

The recurrent state of a layer is ``(time-mix x_prev, wkv state, channel-mix x_prev)``, the same shapes as
v5/v6 (``drwkv.models.rwkv.RWKVBackbone`` does the state handling); v_first is not state: it is the first
layer's v of the tokens being fed, recomputed by every call.

Initialisation (RWKV-LM ``RWKV-v7/train_temp/src/model.py``, ``RWKV_Tmix_x070``/``RWKV_CMix_x070`` and
``generate_init_weight``, which overrides the constructors' weight matrices when training from scratch),
with ``ratio_0_to_1 = layer / (L - 1)``, ``ratio_1_to_almost0 = 1 - layer / L`` and ``ddd = i / C``:
- mixes ``1 - ddd ** (p * ratio_1_to_almost0)``, p = 0.2 (r, g), 0.9 (w, a), 0.7 (k, v), stored here as
  their complements (lerp weights towards the current token, as every drwkv block); channel mix
  ``ratio_1_to_almost0 ** 4``;
- ``w0 = -6 + 6 (n / (C-1)) ** (1 + ratio_0_to_1 ** 0.3) + 0.5 + 2.5 zigzag``, ``a0 = -0.19 + 0.3 zigzag +
  0.4 linear``, ``v0 = 0.73 - 0.4 linear``, with ``linear = n / (C-1) - 0.5`` and the per-head
  ``zigzag = z |z|``, ``z = ((n mod N) - (N-1)/2) / ((N-1)/2)``;
- ``k_k = 0.71 - 0.1 linear``, ``k_a = 1.02``, ``r_k = -0.04``; ln_x weight ``((1 + layer) / L) ** 0.7``,
  eps 64e-5;
- low-rank first factors zero, second factors orthogonal with gain 0.1 (times sqrt(rows/cols) when taller
  than wide); ranks ``max(32, round(f / 32) * 32)`` with f = 1.8 sqrt(C) (w, a), 1.3 sqrt(C) (v),
  0.6 C ** 0.8 (g);
- receptance and value orthogonal (gain 1), key orthogonal gain 0.1, output zero; channel-mix key
  orthogonal gain 1, value zero.
``init="published"`` changes only the layer index the ratios use (the action dimension for every layer),
as for the other kinds; there is no published Decision-RWKV7.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from drwkv.models.dropout import Dropout
from drwkv.models.recomputed import ReluSquareLinear
from drwkv.models.rwkv import (RWKVBackbone, StackedLinear, channel_mix_projections, init_layer_index,
                               layer_ratios, wkv_function)
from drwkv.ops.token_mix import token_mix


def lora_rank(factor: float) -> int:
    """RWKV-LM x070's suggested low-rank size: ``factor`` rounded to a multiple of 32, at least 32."""
    return max(32, int(round(factor / 32) * 32))


def orthogonal(rows: int, cols: int, gain: float) -> torch.Tensor:
    """A (rows, cols) orthogonal matrix scaled as RWKV-LM's ortho_init: gain * sqrt(rows / cols) when taller
    than wide."""
    w = torch.empty(rows, cols)
    nn.init.orthogonal_(w, gain=gain * (math.sqrt(rows / cols) if rows > cols else 1.0))
    return w


def x070_channel_profiles(C: int, N: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``linear`` (n / (C-1) - 0.5) and the per-head ``zigzag`` (z |z|) of RWKV-LM x070's init."""
    n = torch.arange(C, dtype=torch.float64)
    linear = n / (C - 1) - 0.5 if C > 1 else torch.zeros(C, dtype=torch.float64)
    half = (N - 1) / 2 if N > 1 else 1.0
    z = ((n % N) - (N - 1) / 2) / half
    return linear.float(), (z * z.abs()).float()


class TimeMix7(nn.Module):
    """x070's time mix. ``layer`` is the block's position (layer 0 sets v_first); ``init_layer`` the index
    the initial values are computed from."""

    def __init__(self, config, layer: int, init_layer: int):
        super().__init__()
        C, N = config.embed_dim, config.head_size
        self.n_heads, self.head_size, self.first = C // N, N, layer == 0
        ratio_0_to_1, ratio_1_to_almost0 = layer_ratios(init_layer, config.n_layers)
        ddd = torch.arange(C, dtype=torch.float32) / C
        powers = torch.tensor([0.2, 0.9, 0.7, 0.7, 0.9, 0.2]) * ratio_1_to_almost0  # r, w, k, v, a, g
        self.mix = nn.Parameter(ddd.pow(powers[:, None]).view(6, 1, C))
        linear, zigzag = x070_channel_profiles(C, N)
        position = torch.arange(C, dtype=torch.float32) / max(C - 1, 1)
        self.w0 = nn.Parameter(-6 + 6 * position ** (1 + ratio_0_to_1**0.3) + 0.5 + 2.5 * zigzag)
        self.a0 = nn.Parameter(-0.19 + 0.3 * zigzag + 0.4 * linear)
        ranks = {"w": lora_rank(1.8 * C**0.5), "a": lora_rank(1.8 * C**0.5), "g": lora_rank(0.6 * C**0.8)}
        if not self.first:  # the value residual (RWKV-LM also creates it, unused, in layer 0)
            self.v0 = nn.Parameter(0.73 - 0.4 * linear)
            ranks["v"] = lora_rank(1.3 * C**0.5)
        for name, rank in ranks.items():
            setattr(self, f"{name}1", nn.Parameter(torch.zeros(C, rank)))
            setattr(self, f"{name}2", nn.Parameter(orthogonal(rank, C, 0.1)))
        self.k_k = nn.Parameter(0.71 - 0.1 * linear)
        self.k_a = nn.Parameter(torch.full((C,), 1.02))
        self.r_k = nn.Parameter(torch.full((self.n_heads, N), -0.04))
        self.rkv = StackedLinear(3, C, C)  # (3, in, out): x @ W
        with torch.no_grad():
            for i, gain in enumerate((1.0, 0.1, 1.0)):  # receptance, key, value
                self.rkv.weight[i] = orthogonal(C, C, gain).t()
        self.output = nn.Parameter(torch.zeros(C, C))  # (in, out), zero: the block starts as the identity
        self.ln_x = nn.GroupNorm(self.n_heads, C, eps=64e-5)
        nn.init.constant_(self.ln_x.weight, ((1 + init_layer) / config.n_layers) ** 0.7)
        self.wkv = wkv_function(7, config.wkv_impl)

    def forward(self, x, prev, wkv_state, v_first):
        """x (B,T,C), prev (B,C) or None, wkv_state (B,H,N,N) or None, v_first (B,T,C) (None in layer 0).
        Returns (out, x[:, -1], wkv_state, v_first)."""
        B, T, C = x.shape
        H, N = self.n_heads, self.head_size
        xr, xw, xk, xv, xa, xg = token_mix(x, prev, self.mix).view(6, B * T, C).unbind(0)
        r, k, v = self.rkv(torch.stack([xr, xk, xv])).unbind(0)
        w = -F.softplus(-(self.w0 + torch.tanh(xw @ self.w1) @ self.w2)) - 0.5
        if self.first:
            v_first = v
        else:
            v = v + (v_first - v) * torch.sigmoid(self.v0 + (xv @ self.v1) @ self.v2)
        a = torch.sigmoid(self.a0 + (xa @ self.a1) @ self.a2)
        g = torch.sigmoid(xg @ self.g1) @ self.g2
        kk = F.normalize((k * self.k_k).view(B * T, H, N), dim=-1).view(B * T, C)
        k = k * (1 + (a - 1) * self.k_a)
        shape = (B, T, H, N)
        y, wkv_state = self.wkv(r.view(shape), w.view(shape), k.view(shape), v.view(shape), (-kk).view(shape),
                                (kk * a).view(shape), wkv_state)
        y = self.ln_x(y.reshape(B * T, C))
        bonus = (r.view(-1, H, N) * k.view(-1, H, N) * self.r_k).sum(-1, keepdim=True) * v.view(-1, H, N)
        out = ((y + bonus.view(B * T, C)) * g) @ self.output
        return out.view(B, T, C), x[:, -1], wkv_state, v_first


class ChannelMix7(nn.Module):
    """x070's channel mix: ``W_v relu(W_k lerp(x_prev, x, mix))^2``, no receptance gate."""

    def __init__(self, embed_dim: int, hidden: int, init_layer: int, n_layers: int):
        super().__init__()
        _, ratio_1_to_almost0 = layer_ratios(init_layer, n_layers)
        ddd = torch.arange(embed_dim, dtype=torch.float32) / embed_dim
        self.mix = nn.Parameter(ddd.pow(ratio_1_to_almost0**4).view(1, 1, embed_dim))
        self.key = nn.Linear(embed_dim, hidden, bias=False)
        self.value = nn.Linear(hidden, embed_dim, bias=False)
        with torch.no_grad():
            self.key.weight.copy_(orthogonal(hidden, embed_dim, 1.0))
            self.value.weight.zero_()
        self.key.keeps_init = self.value.keeps_init = True  # not the Decision models' N(0, 0.02)

    def forward(self, x, prev, outputs: slice | None = None):
        """Outputs at every position, or only at ``outputs`` (the mix is token-local)."""
        B, T, C = x.shape
        key = channel_mix_projections(x, prev, self.mix, outputs, self.key.weight.t(), None)[0]
        out = ReluSquareLinear.apply(key, self.value.weight)
        return out.view(B, -1, C), x[:, -1]


class RWKV7Block(nn.Module):
    def __init__(self, config, layer: int):
        super().__init__()
        C = config.embed_dim
        init_layer = init_layer_index(config, layer)
        self.ln1 = nn.LayerNorm(C)
        self.att = TimeMix7(config, layer, init_layer)
        self.ln2 = nn.LayerNorm(C)
        self.ffn = ChannelMix7(C, config.channel_mix_dim, init_layer, config.n_layers)
        self.drop = Dropout(config.rwkv_residual_dropout)

    def forward(self, x, state, v_first, outputs: slice | None = None):
        """Returns (x, state, v_first); ``outputs``: return only these positions (same state)."""
        att_prev, wkv_state, ffn_prev = state if state is not None else (None, None, None)
        out, att_prev, wkv_state, v_first = self.att(self.ln1(x), att_prev, wkv_state, v_first)
        x = x + self.drop(out)
        out, ffn_prev = self.ffn(self.ln2(x), ffn_prev, outputs)
        x = (x if outputs is None else x[:, outputs]) + self.drop(out)
        return x, (att_prev, wkv_state, ffn_prev), v_first


class RWKV7Backbone(RWKVBackbone):
    """RWKVBackbone's state handling (initial state, carrying, windows, steps) over x070 blocks, which
    pass the first layer's v down the stack."""

    def __init__(self, config):
        nn.Module.__init__(self)
        self.config = config
        self.blocks = nn.ModuleList(RWKV7Block(config, layer) for layer in range(config.n_layers))

    def run(self, x, state, outputs: slice | None = None):
        new_state, v_first = [], None
        last = len(self.blocks) - 1
        for layer, block in enumerate(self.blocks):
            x, layer_state, v_first = block(x, None if state is None else state[layer], v_first,
                                            outputs if layer == last else None)
            new_state.append(layer_state)
        return x, new_state
