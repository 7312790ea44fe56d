"""The fused recurrent step of a Decision-RWKV model (v4 to v7): one C++ op per action (``torch.ops.drwkv.rwkv_step``).

The Python step runs about 30 small PyTorch ops per layer, and at batch 1 nearly all of its time is per-op
dispatch. The op (csrc/rwkv_step/) runs the whole action - the embedding of a_{t-1}, R_t and s_t,
every block, the action head - on weights packed once into the layout its matmul kernel streams, and
updates the recurrent state in place. ``DecisionModel.step`` uses it by default where it applies; the
Python path stays the reference (``step(..., fused=False)``). The op is inference-only and takes float32 or
float64 weights: it has no autograd and no autocast rule.

The op receives the parameters on every call, in the order below (it checks each one's shape), and
compares their version counters and storage with those recorded at packing: any change - an optimiser
step, ``load_state_dict``, an in-place edit - re-packs before the step. Packing again after a dtype
change is this module's job (the op cannot change its buffer's dtype). One exception: torch's fused CPU
AdamW (``fused=True``) updates parameters without bumping their versions. drwkv's trainer bumps them
after each step; a training loop of your own with a fused optimiser must call
``torch.autograd.graph.increment_version`` on the parameters, or the step keeps the old weights.
"""
from __future__ import annotations

import torch
from torch import nn

from drwkv.ops._contract import KERNEL_DTYPES
from drwkv.ops._registration import kernel

__all__ = ["FusedStep", "fused_step_unavailable", "packing_order"]

_EMBEDDING = ("return_proj.weight", "return_proj.bias", "state_proj.weight", "state_proj.bias",
              "action_proj.weight", "action_proj.bias", "timestep.weight", "norm.weight", "norm.bias")
_HEAD = ("norm.weight", "norm.bias", "proj.weight", "proj.bias")
_TIME_MIX = {
    "drwkv4": ("att.mix", "att.time_decay", "att.time_first", "att.kvr.weight", "att.output.weight"),
    "drwkv5": ("att.mix", "att.time_decay", "att.time_first", "att.rkvg.weight", "att.ln_x.weight",
               "att.ln_x.bias", "att.output.weight"),
    "drwkv6": ("att.mix_x", "att.mix", "att.mix_w1", "att.mix_w2", "att.time_decay", "att.decay_w1",
               "att.decay_w2", "att.time_first", "att.rkvg.weight", "att.ln_x.weight", "att.ln_x.bias",
               "att.output.weight"),
    # x070: the value residual (v0, v1, v2) exists from layer 1 on; csrc/rwkv_step/pack.cpp reads the same order.
    "drwkv7": ("att.mix", "att.w0", "att.w1", "att.w2", "att.a0", "att.a1", "att.a2", "att.v0", "att.v1", "att.v2",
               "att.g1", "att.g2", "att.k_k", "att.k_a", "att.r_k", "att.rkv.weight", "att.ln_x.weight",
               "att.ln_x.bias", "att.output"),
}
_VALUE_RESIDUAL = ("att.v0", "att.v1", "att.v2")
_CHANNEL_MIX = ("ln2.weight", "ln2.bias", "ffn.mix", "ffn.key.weight", "ffn.value.weight", "ffn.receptance.weight")
_CHANNEL_MIX7 = _CHANNEL_MIX[:-1]  # x070's channel mix has no receptance gate
_VERSIONS = {"drwkv4": 4, "drwkv5": 5, "drwkv6": 6, "drwkv7": 7}

_pack = kernel("rwkv_pack")
_step = kernel("rwkv_step")


@torch.library.register_fake("drwkv::rwkv_step")
def _fake_step(params, packed, state, returns_to_go, observations, timesteps, actions, action_timesteps):
    """The contract of the inputs the C++ op checks (csrc/rwkv_step/step.cpp), sizes from the parameters
    in packing order; the per-parameter shapes are checked where the weights are packed."""
    dtype = params[0].dtype
    state_dim = params[_EMBEDDING.index("state_proj.weight")].shape[1]  # (C, S)
    act_dim = params[len(_EMBEDDING) + _HEAD.index("proj.weight")].shape[0]  # head.proj.weight (A, C)
    torch._check(packed.dtype == torch.uint8 and packed.dim() == 1,
                 lambda: "rwkv_step: packed must be the 1-D uint8 buffer rwkv_pack returns")
    torch._check(dtype in KERNEL_DTYPES, lambda: f"rwkv_step: parameters must be float32 or float64, got {dtype}")
    torch._check(observations.dim() == 2 and observations.shape[1] == state_dim,
                 lambda: f"step: states must be (B, {state_dim}), got {tuple(observations.shape)}")
    B = observations.shape[0]
    torch._check(tuple(returns_to_go.shape) in ((B,), (B, 1)),
                 lambda: f"step: returns_to_go must be (B,) with B={B}, got {tuple(returns_to_go.shape)}")
    torch._check(timesteps.dim() == 1 and timesteps.shape[0] == B,
                 lambda: f"step: timesteps must be (B,) with B={B}, got {tuple(timesteps.shape)}")
    torch._check((actions is None) == (action_timesteps is None),
                 lambda: "rwkv_step: actions and action_timesteps go together")
    if actions is not None:
        torch._check(tuple(actions.shape) == (B, act_dim),
                     lambda: f"push_action: actions must be (B, {act_dim}) with B={B}, got {tuple(actions.shape)}")
    for name, t in (("states", observations), ("returns_to_go", returns_to_go), ("actions", actions)):
        torch._check(t is None or t.dtype == dtype,
                     lambda: f"step: {name} must be {dtype} like the model, got {t.dtype}")
    return observations.new_empty((B, act_dim))


def packing_order(model) -> list[tuple[str, nn.Parameter]]:
    """(name, parameter) in the order rwkv_pack reads them: embedding, head, then each block."""
    kind = model.config.kind
    named = [(f"embedding.{n}", model.embedding.get_parameter(n)) for n in _EMBEDDING]
    named += [(f"head.{n}", model.head.get_parameter(n)) for n in _HEAD]
    for i, block in enumerate(model.backbone.blocks):
        time_mix = _TIME_MIX[kind]
        if kind == "drwkv7" and i == 0:
            time_mix = tuple(n for n in time_mix if n not in _VALUE_RESIDUAL)
        channel_mix = _CHANNEL_MIX7 if kind == "drwkv7" else _CHANNEL_MIX
        for n in ("ln1.weight", "ln1.bias", *time_mix, *channel_mix):
            named.append((f"backbone.blocks.{i}.{n}", block.get_parameter(n)))
    return named


def fused_step_unavailable(model) -> str | None:
    """Why ``model`` cannot take the fused step right now, or None if it can."""
    c = model.config
    if c.kind not in _VERSIONS:
        return f"the fused step is for Decision-RWKV kinds, not {c.kind!r}"
    if c.wkv_impl != "ops":
        return f"wkv_impl={c.wkv_impl!r} asks for the Python reference loops"
    p = model.embedding.timestep.weight
    if p.device.type != "cpu" or p.dtype not in KERNEL_DTYPES:
        return f"the fused step runs on CPU in float32/float64, the model is {p.dtype} on {p.device}"
    if model.training and any(m.p > 0 for m in model.modules() if isinstance(m, nn.Dropout)):
        return "dropout is active (model.train()); call model.eval()"
    return None


def _low_rank_sizes(config, blocks) -> dict[str, int]:
    """The ranks of the low-rank maps (0 where a kind has none): v6's mix and decay from the config; v7's
    decay (w), a, g and value residual (none in a 1-layer model) from the weights."""
    sizes = dict.fromkeys(("mix", "decay", "iclr", "gate", "value"), 0)
    if config.kind == "drwkv6":
        sizes.update(mix=config.mix_lora_rank, decay=config.decay_lora_rank)
    elif config.kind == "drwkv7":
        att = blocks[0].att
        sizes.update(decay=att.w1.shape[1], iclr=att.a1.shape[1], gate=att.g1.shape[1],
                     value=blocks[1].att.v1.shape[1] if len(blocks) > 1 else 0)
    return sizes


class FusedStep:
    """The packed weights of one model, and the call into the op."""

    def __init__(self, model):
        c = model.config
        self.params = [p for _, p in packing_order(model)]
        blocks = model.backbone.blocks
        heads, head_size = (c.n_wkv_heads, c.head_size) if c.kind != "drwkv4" else (0, 0)
        ranks = _low_rank_sizes(c, blocks)
        self.dims = [_VERSIONS[c.kind], c.n_layers, c.embed_dim, heads, head_size,
                     blocks[0].ffn.key.weight.shape[0],  # the channel mix's hidden size, from the weights
                     ranks["mix"], ranks["decay"], c.state_dim, c.act_dim, c.max_ep_len,
                     ranks["iclr"], ranks["gate"], ranks["value"]]
        self.scalars = [float(model.head.max_action), model.embedding.norm.eps, model.head.norm.eps]
        for block in blocks:
            group_eps = block.att.ln_x.eps if c.kind != "drwkv4" else 0.0
            self.scalars += [block.ln1.eps, block.ln2.eps, group_eps]
        self.packed: torch.Tensor | None = None
        self.dtype: torch.dtype | None = None

    def __call__(self, backbone_state, returns_to_go, states, timesteps, actions=None, action_timesteps=None):
        """a_t (B, A); ``backbone_state`` (per layer: token-shift input, WKV state, token-shift input) is
        updated in place. ``actions``/``action_timesteps``: the pending a_{t-1} and its timestep, or None."""
        dtype = self.params[0].dtype
        if dtype != self.dtype:
            self.packed, self.dtype = _pack(self.params, self.dims, self.scalars), dtype
        if states.dtype != dtype:  # e.g. float32 observations for a float64 model
            states, returns_to_go = states.to(dtype), returns_to_go.to(dtype)
        flat = [t for layer in backbone_state for t in layer]
        return _step(self.params, self.packed, flat, returns_to_go, states, timesteps, actions, action_timesteps)
