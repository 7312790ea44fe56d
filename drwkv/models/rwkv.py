"""Decision-RWKV backbones: RWKV v4, v5 and v6 blocks on the ``drwkv.ops`` WKV kernels.

Per layer: ``x += TimeMix(LN1 x); x += ChannelMix(LN2 x)``. Every block is written once as a function of
(tokens, recurrent state): the parallel training forward is that function from the zero state over the
whole sequence, and recurrent inference is the same function over one or two new tokens, carrying the
state. The state of a layer is ``(time-mix x_prev, wkv state, channel-mix x_prev)``: the token-shift
inputs of the last token and the WKV accumulator, a fixed size whatever the length of the episode.

Initialisation (``ModelConfig.init``):
- ``rwkv-lm`` follows RWKV-LM and depends on the real layer index: ``ratio_0_to_1 = layer / (L - 1)``,
  ``ratio_1_to_almost0 = 1 - layer / L``; decay speeds spread across channels, faster in deeper layers;
  token-shift mixes ramp across channels with the ratios as exponents; ln_x starts at
  ``((1 + layer) / L) ** 0.7``; v6's channel mix ramps with ``ratio_1_to_almost0 ** 3``.
- ``published`` is the published Decision-RWKV code's: every block gets the action dimension as its layer
  index (so all layers start alike, and ``act_dim >= L`` makes the ratios leave [0, 1]); ln_x weight 1
  (GroupNorm's default); v6's channel mix ramps with the ratio itself, not cubed; every v6 low-rank
  factor U(-1e-4, 1e-4).
Both give every Linear weight N(0, 0.02) (``drwkv.models.decision._init_weights``).

Mixes are stored as lerp weights towards the *current* token (``lerp(x_prev, x, mix)``) for every
version; RWKV-LM v6 stores ``maa = 1 - mix`` instead, which is the same function.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from drwkv import ops
from drwkv.ops import reference
from drwkv.mixed_precision import autocast_enabled
from drwkv.models.dropout import Dropout
from drwkv.models.recomputed import ReluSquareLinear, project_token_mix
from drwkv.models.window import TokenWindow, window_step
from drwkv.ops.norm_gate import group_norm_gate
from drwkv.ops.token_mix import token_mix, token_shift


def layer_ratios(layer: int, n_layers: int) -> tuple[float, float]:
    ratio_0_to_1 = layer / (n_layers - 1) if n_layers > 1 else 0.0
    ratio_1_to_almost0 = 1.0 - layer / n_layers
    return ratio_0_to_1, ratio_1_to_almost0


def channel_ramp(channels: int) -> torch.Tensor:
    """0, 1/C, ..., (C-1)/C: RWKV-LM's per-channel position used to spread mixes."""
    return torch.arange(channels, dtype=torch.float32) / channels


def decay_speeds(channels: int, ratio_0_to_1: float, low: float, span: float) -> torch.Tensor:
    """Raw decays from ``low`` (slow) to ``low + span`` (fast) across channels; deeper layers are faster."""
    position = torch.arange(channels, dtype=torch.float32) / max(channels - 1, 1)
    return low + span * position ** (0.7 + 1.3 * ratio_0_to_1)


def zigzag(channels: int) -> torch.Tensor:
    """0, 1, -1, 0, 1, -1, ...: RWKV-LM's per-channel perturbation of the bonus u."""
    return torch.tensor([(i + 1) % 3 - 1 for i in range(channels)], dtype=torch.float32)


class StackedLinear(nn.Module):
    """n bias-free Linear maps applied to n different inputs in one batched matmul: (n,M,in) -> (n,M,out).

    RWKV computes r, k, v (and g) from differently token-shifted inputs; one bmm instead of n Linear
    calls matters in the one-token step, where per-op overhead dominates.
    """

    def __init__(self, n: int, in_dim: int, out_dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        nn.init.normal_(self.weight, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.bmm(x, self.weight)


def wkv_function(version: int, impl: str):
    return getattr(ops if impl == "ops" else reference, f"wkv{version}")


# ----------------------------------------------------------------------------------------------------
# Channel mix (v4, v5 and v6 compute the same function; v4 uses hidden 4C, v5/v6 3.5C)
# ----------------------------------------------------------------------------------------------------
def channel_mix_projections(x, prev, mix, outputs: slice | None, first, rest):
    """``project_token_mix`` of a channel mix's token-shift mixes at every position, or only at
    ``outputs``: the channel mix is token-local, so a position needs nothing but its own input and the one
    before it. Returns the (M, ...) products, M = B*T or B*len(outputs)."""
    C = x.shape[-1]
    if outputs is None:
        return project_token_mix(x, prev, mix, None, first, rest)
    x_out, before = x[:, outputs], token_shift(x, prev)[:, outputs]
    # Each wanted position as a one-token sequence whose "previous token" is its real predecessor.
    return project_token_mix(x_out.reshape(-1, 1, C), before.reshape(-1, C), mix, None, first, rest)


class ChannelMix(nn.Module):
    def __init__(self, embed_dim: int, hidden: int, layer: int, n_layers: int, cubed: bool = False):
        """``cubed``: RWKV-LM x060 (v6) ramps the mixes with ratio_1_to_almost0 cubed as the exponent,
        v4/v5 with the ratio itself."""
        super().__init__()
        _, ratio_1_to_almost0 = layer_ratios(layer, n_layers)
        ramp = channel_ramp(embed_dim) ** (ratio_1_to_almost0**3 if cubed else ratio_1_to_almost0)
        self.mix = nn.Parameter(torch.stack([ramp, ramp]).view(2, 1, embed_dim))  # for k, r
        self.key = nn.Linear(embed_dim, hidden, bias=False)
        self.value = nn.Linear(hidden, embed_dim, bias=False)
        self.receptance = nn.Linear(embed_dim, embed_dim, bias=False)

    def forward(self, x, prev, outputs: slice | None = None):
        """Outputs at every position, or only at ``outputs`` (see ``channel_mix_projections``)."""
        B, T, C = x.shape
        # The key and receptance products of the two mixes, which are recomputed in backward, not saved.
        key, receptance = channel_mix_projections(x, prev, self.mix, outputs, self.key.weight.t(),
                                                  self.receptance.weight.t())
        out = torch.sigmoid(receptance) * ReluSquareLinear.apply(key, self.value.weight)
        return out.view(B, -1, C), x[:, -1]


# ----------------------------------------------------------------------------------------------------
# Time mix v4: channel-wise WKV
# ----------------------------------------------------------------------------------------------------
class TimeMix4(nn.Module):
    def __init__(self, config, layer: int):
        super().__init__()
        C = config.embed_dim
        ratio_0_to_1, ratio_1_to_almost0 = layer_ratios(layer, config.n_layers)
        ramp = channel_ramp(C)
        mix_k = ramp**ratio_1_to_almost0
        mix_v = ramp**ratio_1_to_almost0 + 0.3 * ratio_0_to_1
        mix_r = ramp ** (0.5 * ratio_1_to_almost0)
        self.mix = nn.Parameter(torch.stack([mix_k, mix_v, mix_r]).view(3, 1, C))
        self.time_decay = nn.Parameter(decay_speeds(C, ratio_0_to_1, low=-5.0, span=8.0))
        self.time_first = nn.Parameter(torch.full((C,), math.log(0.3)) + 0.5 * zigzag(C))
        self.kvr = StackedLinear(3, C, C)
        self.output = nn.Linear(C, C, bias=False)
        self.wkv = wkv_function(4, config.wkv_impl)

    def forward(self, x, prev, wkv_state):
        B, T, C = x.shape
        k, v, r = self.kvr(token_mix(x, prev, self.mix).view(3, B * T, C)).view(3, B, T, C).unbind(0)
        y, wkv_state = self.wkv(k, v, self.time_decay, self.time_first, wkv_state)
        return self.output(torch.sigmoid(r) * y), x[:, -1], wkv_state


# ----------------------------------------------------------------------------------------------------
# Time mix v5 and v6: multi-head matrix-valued WKV, SiLU gate, GroupNorm over heads
# ----------------------------------------------------------------------------------------------------
class MatrixTimeMix(nn.Module):
    """What v5 and v6 share: the bonus u, the r/k/v/g maps, GroupNorm and the gated output."""

    version: int

    def __init__(self, config, layer: int):
        super().__init__()
        C, N = config.embed_dim, config.head_size
        self.n_heads, self.head_size = C // N, N
        ratio_0_to_1, _ = layer_ratios(layer, config.n_layers)
        position = torch.arange(C, dtype=torch.float32) / max(C - 1, 1)
        u = ratio_0_to_1 * (1.0 - position) + 0.1 * zigzag(C)
        self.time_first = nn.Parameter(u.view(self.n_heads, N))
        self.rkvg = StackedLinear(4, C, C)
        # RWKV-LM divides the WKV output by 8 before a GroupNorm with eps 1e-5: the same as eps 64e-5.
        self.ln_x = nn.GroupNorm(self.n_heads, C, eps=64e-5)
        if config.init == "rwkv-lm":
            # RWKV-LM's ln_x scale starts at ((1 + layer) / L)^0.7: small in the first layers, 1 in the last.
            nn.init.constant_(self.ln_x.weight, ((1 + layer) / config.n_layers) ** 0.7)
        self.output = nn.Linear(C, C, bias=False)
        self.wkv = wkv_function(self.version, config.wkv_impl)

    def mixed_inputs(self, x, prev):
        """Returns r, k, v, g (each (B*T, C)) and the decay argument for the op; ``prev`` (B,C) or None is
        the token before x[:, 0]."""
        raise NotImplementedError

    def forward(self, x, prev, wkv_state):
        B, T, C = x.shape
        H, N = self.n_heads, self.head_size
        r, k, v, g, w = self.mixed_inputs(x, prev)
        y, wkv_state = self.wkv(r.view(B, T, H, N), k.view(B, T, H, N), v.view(B, T, H, N), w,
                                self.time_first, wkv_state)
        # ln_x(y) * silu(g) in one fused op (drwkv.ops.norm_gate); ln_x holds its parameters.
        y = group_norm_gate(y.reshape(B * T, C), g, self.ln_x.weight, self.ln_x.bias, H, self.ln_x.eps)
        return self.output(y).view(B, T, C), x[:, -1], wkv_state


class TimeMix5(MatrixTimeMix):
    version = 5

    def __init__(self, config, layer: int):
        super().__init__(config, layer)
        C = config.embed_dim
        ratio_0_to_1, ratio_1_to_almost0 = layer_ratios(layer, config.n_layers)
        ramp = channel_ramp(C)
        mix_r = ramp ** (0.5 * ratio_1_to_almost0)
        mix_k = ramp**ratio_1_to_almost0
        mix_v = ramp**ratio_1_to_almost0 + 0.3 * ratio_0_to_1
        mix_g = ramp ** (0.5 * ratio_1_to_almost0)
        self.mix = nn.Parameter(torch.stack([mix_r, mix_k, mix_v, mix_g]).view(4, 1, C))
        decay = decay_speeds(C, ratio_0_to_1, low=-6.0, span=5.0)
        self.time_decay = nn.Parameter(decay.view(self.n_heads, self.head_size))

    def mixed_inputs(self, x, prev):
        B, T, C = x.shape
        r, k, v, g = self.rkvg(token_mix(x, prev, self.mix).view(4, B * T, C)).unbind(0)
        return r, k, v, g, self.time_decay


class TimeMix6(MatrixTimeMix):
    """v6: the token-shift mixes and the decay are data-dependent, through low-rank (LoRA-like) maps."""

    version = 6

    def __init__(self, config, layer: int):
        super().__init__(config, layer)
        C, R, D = config.embed_dim, config.mix_lora_rank, config.decay_lora_rank
        ratio_0_to_1, ratio_1_to_almost0 = layer_ratios(layer, config.n_layers)
        ramp = channel_ramp(C)
        mix_x = ramp**ratio_1_to_almost0
        mix_w = ramp**ratio_1_to_almost0
        mix_r = ramp ** (0.5 * ratio_1_to_almost0)
        mix_k = ramp**ratio_1_to_almost0
        mix_v = ramp**ratio_1_to_almost0 + 0.3 * ratio_0_to_1
        mix_g = ramp ** (0.5 * ratio_1_to_almost0)
        self.mix_x = nn.Parameter(mix_x)
        self.mix = nn.Parameter(torch.stack([mix_w, mix_r, mix_k, mix_v, mix_g]).view(5, 1, C))
        # Zero first factor, small second (RWKV-LM): the model starts as v5-like static mixes/decays.
        self.mix_w1 = nn.Parameter(torch.zeros(C, 5 * R))
        self.mix_w2 = nn.Parameter(torch.empty(5, R, C).uniform_(-0.01, 0.01))
        self.time_decay = nn.Parameter(decay_speeds(C, ratio_0_to_1, low=-6.0, span=5.0))
        self.decay_w1 = nn.Parameter(torch.zeros(C, D))
        self.decay_w2 = nn.Parameter(torch.empty(D, C).uniform_(-0.01, 0.01))
        if config.init == "published":
            for factor in (self.mix_w1, self.mix_w2, self.decay_w1, self.decay_w2):
                nn.init.uniform_(factor, -1e-4, 1e-4)

    def mixed_inputs(self, x, prev):
        B, T, C = x.shape
        R = self.mix_w2.shape[1]
        # Data-dependent lerp weights: mix - tanh(lerp(x_prev, x, mix_x) W1) W2, one rank-R branch each
        # (mix - lora: RWKV-LM adds to maa = 1 - mix). The five branches run as one GEMM over the stacked
        # first factors (C, 5R) and one batched GEMM over the second factors (5, R, C); one token mix
        # then makes the five inputs (decay, r, k, v, g).
        # The token mixes are recomputed in backward, not saved (drwkv.models.recomputed).
        lora = torch.tanh(project_token_mix(x, prev, self.mix_x, None, self.mix_w1, None)[0])  # (B*T, 5R)
        lora = torch.bmm(lora.view(B * T, 5, R).transpose(0, 1), self.mix_w2)  # (5, B*T, C)
        xw_w1, rkvg = project_token_mix(x, prev, self.mix, lora.view(5, B, T, C), self.decay_w1, self.rkvg.weight)
        r, k, v, g = rkvg.unbind(0)
        lora_w = torch.tanh(xw_w1)
        if autocast_enabled():  # the base decay is added in float32, not rounded to bf16 inside addmm
            w = self.time_decay + lora_w @ self.decay_w2
        else:
            w = torch.addmm(self.time_decay, lora_w, self.decay_w2)
        return r, k, v, g, w.view(B, T, self.n_heads, self.head_size)


TIME_MIXES = {"drwkv4": TimeMix4, "drwkv5": TimeMix5, "drwkv6": TimeMix6}


# ----------------------------------------------------------------------------------------------------
# Block and backbone
# ----------------------------------------------------------------------------------------------------
def init_layer_index(config, layer: int) -> int:
    """The layer index the initial values are computed from: the real one, or (the published code) the
    action dimension for every layer."""
    return config.act_dim if config.init == "published" else layer


class RWKVBlock(nn.Module):
    def __init__(self, config, layer: int):
        super().__init__()
        C = config.embed_dim
        layer = init_layer_index(config, layer)
        self.ln1 = nn.LayerNorm(C)
        self.att = TIME_MIXES[config.kind](config, layer)
        self.ln2 = nn.LayerNorm(C)
        self.ffn = ChannelMix(C, config.channel_mix_dim, layer, config.n_layers,
                              cubed=config.kind == "drwkv6" and config.init == "rwkv-lm")
        self.drop = Dropout(config.rwkv_residual_dropout)

    def forward(self, x, state, outputs: slice | None = None):
        """``outputs``: return only these positions (the state is the same either way)."""
        att_prev, wkv_state, ffn_prev = state if state is not None else (None, None, None)
        out, att_prev, wkv_state = self.att(self.ln1(x), att_prev, wkv_state)
        x = x + self.drop(out)
        out, ffn_prev = self.ffn(self.ln2(x), ffn_prev, outputs)
        return (x if outputs is None else x[:, outputs]) + self.drop(out), (att_prev, wkv_state, ffn_prev)


class RWKVBackbone(nn.Module):
    def __init__(self, config):
        super().__init__()
        self.config = config
        self.blocks = nn.ModuleList(RWKVBlock(config, layer) for layer in range(config.n_layers))

    def forward(self, x, outputs: slice | None = None):
        """Outputs at every token, or only at the positions ``outputs`` (e.g. the state tokens): the last
        block's channel mix then runs on those positions alone."""
        return self.run(x, None, outputs)[0]

    def run(self, x, state, outputs: slice | None = None):
        """Feeds tokens x (B,T,C) from the per-layer ``state`` (None = zero state); returns (outputs, new
        state). ``outputs`` as in ``forward``: the new state is the same either way."""
        new_state = []
        last = len(self.blocks) - 1
        for layer, block in enumerate(self.blocks):
            x, layer_state = block(x, None if state is None else state[layer], outputs if layer == last else None)
            new_state.append(layer_state)
        return x, new_state

    def carried(self, state, reset: torch.Tensor):
        """``state`` detached from its graph (truncated backpropagation through time), with the rows where
        ``reset`` (B,) is True back at the initial state: those rows start a new episode."""
        p = state[0][1]
        fresh = self.initial_state(reset.shape[0], p.dtype, p.device)
        return [tuple(torch.where(reset.view(-1, *[1] * (t.dim() - 1)), f, t.detach()) for t, f in zip(layer, new))
                for layer, new in zip(state, fresh)]

    def initial_state(self, batch: int, dtype, device, window: int | None = None):
        """The zero recurrent state, or with ``window`` a TokenWindow: each step then re-runs the last
        ``window`` steps from the zero state (the published code's evaluation, matching training on
        zero-state segments) instead of carrying the state through the episode."""
        c = self.config
        if window is not None:
            return TokenWindow(window, batch, c.embed_dim, dtype, device)
        C = c.embed_dim
        if c.kind == "drwkv4":
            wkv = lambda: ops.wkv4_initial_state(batch, C, dtype, device)  # noqa: E731
        else:
            H, N = c.n_wkv_heads, c.head_size
            wkv = lambda: torch.zeros(batch, H, N, N, dtype=dtype, device=device)  # noqa: E731
        zeros = lambda: torch.zeros(batch, C, dtype=dtype, device=device)  # noqa: E731
        return [(zeros(), wkv(), zeros()) for _ in range(c.n_layers)]

    def step(self, x, state):
        """Feeds tokens x (B,T,C) from ``state`` (None = zero state); returns (outputs, new state)."""
        if isinstance(state, TokenWindow):
            return window_step(self, x, state)
        return self.run(x, state)
