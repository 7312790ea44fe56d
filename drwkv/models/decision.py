"""The decision model: trajectory embedding -> backbone (DT or RWKV) -> action head.

Two ways to run the same weights:

- ``model(states, actions, returns_to_go, timesteps, padding_mask)``: the parallel (training) forward
  over K steps, returning the action predicted at every state token, (B, K, act_dim).
- Recurrent inference, one action at a time::

      state = model.initial_state(batch_size)               # dt: window=K for the last K steps only
      actions, state = model.step(state, rtg, obs, t)        # feeds R_t and s_t, predicts a_t
      state = model.push_action(state, actions)              # feeds a_t

  For Decision-RWKV the state has a fixed size; for DT it is a key/value cache (or a token window).
  Stepping through an episode gives the actions of the parallel forward over it (tests/models/test_models.py).
  Decision-RWKV steps run as one fused C++ op per action (``drwkv.ops.rwkv_step``) wherever it applies (CPU,
  float32/float64, no active dropout); ``step(..., fused=False)`` runs the Python reference path.
  States are updated in place: always continue with the state a call returns.

Padding convention: padded steps go on the RIGHT (real steps first), marked 0 in ``padding_mask``.
All backbones are causal, so positions after the real ones cannot influence them; padded inputs are also
replaced by zeros, so even NaN garbage there cannot leak in. Left padding is rejected: for a recurrent
model it would change the state the real steps start from.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from drwkv.models.config import ModelConfig
from drwkv.models.embedding import ActionHead, TrajectoryEmbedding
from drwkv.ops.rwkv_step import FusedStep, fused_step_unavailable
from drwkv.models.rwkv import RWKVBackbone
from drwkv.models.rwkv7 import RWKV7Backbone
from drwkv.models.transformer import CausalSelfAttention, TransformerBackbone

CHECKPOINT_FORMAT = "drwkv.models/1"


@dataclass
class InferenceState:
    """What ``step``/``push_action`` carry between calls.

    ``backbone``: the RWKV per-layer states (fixed size) or DT's cache/window; ``timesteps``: the
    timestep of the step whose action is awaited or pending; ``pending_action``: the action a_t pushed
    after that step, fed to the backbone (as a token) together with R_{t+1}, s_{t+1} by the next
    ``step`` - one backbone call per action instead of two, the same result. ``owner`` identifies the
    model whose ``initial_state`` made it. The backbone state is updated in place (the fused RWKV step,
    DT's cache); always continue with the state a call returns, and branch a history with
    ``copy.deepcopy(state)`` (the copy still belongs to the same model).
    """

    backbone: Any
    timesteps: torch.Tensor | None = None
    awaiting_action: bool = False
    pending_action: torch.Tensor | None = None
    owner: object = None

    def numel(self) -> int:
        """Number of numbers held (fixed for Decision-RWKV, growing with the history for a DT cache)."""
        if isinstance(self.backbone, list):
            held = sum(t.numel() for layer in self.backbone for t in layer)
        else:
            held = self.backbone.numel()
        return held + (0 if self.pending_action is None else self.pending_action.numel())

    def __deepcopy__(self, memo):
        fields = {f.name: copy.deepcopy(getattr(self, f.name), memo) for f in dataclasses.fields(self) if f.name != "owner"}
        return InferenceState(**fields, owner=self.owner)


class DecisionModel(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        c = config
        self.embedding = TrajectoryEmbedding(c.state_dim, c.act_dim, c.embed_dim, c.max_ep_len, c.dropout)
        backbones = {"dt": TransformerBackbone, "drwkv7": RWKV7Backbone}
        self.backbone = backbones.get(c.kind, RWKVBackbone)(c)
        self.head = ActionHead(c.embed_dim, c.act_dim, c.max_action)
        self.apply(_init_weights)
        self._fused: FusedStep | None = None  # packed on the first fused step
        self._state_owner = object()  # marks the states this model makes (a copy of the model gets its own)
        # load_state_dict(assign=True) may put new Parameter objects in place: pack from those.
        self.register_load_state_dict_post_hook(_drop_packed_weights)

    def _apply(self, fn, *args, **kwargs):
        # .to(), .double(), ...: parameters may change dtype, device or identity; pack again from them.
        self._fused = None
        return super()._apply(fn, *args, **kwargs)

    # ------------------------------------------------------------------------------------------------
    # Parallel forward (training, and recomputing a history)
    # ------------------------------------------------------------------------------------------------
    def forward(self, states, actions, returns_to_go, timesteps, padding_mask=None):
        tokens = self._tokens(states, actions, returns_to_go, timesteps, padding_mask)
        return self.head(self.backbone(tokens, outputs=slice(1, None, 3)))  # actions are read at s_t tokens

    def forward_from(self, state, states, actions, returns_to_go, timesteps, padding_mask=None):
        """The parallel forward of a Decision-RWKV model started from a recurrent ``state`` (per-layer
        states as this method returns them, or None for the zero state) instead of the zero state:
        truncated backpropagation through time over consecutive segments of an episode. Returns
        (actions (B, K, act_dim), the state after the segment's last token)."""
        if self.config.kind == "dt":
            raise ValueError("forward_from: 'dt' has no recurrent state to carry across segments")
        tokens = self._tokens(states, actions, returns_to_go, timesteps, padding_mask)
        out, state = self.backbone.run(tokens, state, outputs=slice(1, None, 3))
        return self.head(out), state

    def carried_state(self, state, reset: torch.Tensor):
        """``state`` (from ``forward_from``) detached, with the rows where ``reset`` (B,) is True zeroed."""
        return self.backbone.carried(state, reset)

    def _tokens(self, states, actions, returns_to_go, timesteps, padding_mask):
        states, actions, returns_to_go, timesteps = self._check_sequence(
            states, actions, returns_to_go, timesteps
        )
        if padding_mask is not None:
            mask = self._check_padding(padding_mask, timesteps.shape)
            states = torch.where(mask[..., None], states, 0.0)
            actions = torch.where(mask[..., None], actions, 0.0)
            returns_to_go = torch.where(mask[..., None], returns_to_go, 0.0)
            timesteps = torch.where(mask, timesteps, 0)
        return self.embedding(states, actions, returns_to_go, timesteps)

    # ------------------------------------------------------------------------------------------------
    # Recurrent inference
    # ------------------------------------------------------------------------------------------------
    def initial_state(self, batch_size: int, window: int | None = None) -> InferenceState:
        """The empty history. ``window``: keep the last ``window`` steps (e.g. the training context K) and
        re-run the backbone over them from scratch each step; None keeps DT's cache of everything or
        carries the RWKV state through the episode."""
        p = next(self.parameters())
        return InferenceState(self.backbone.initial_state(batch_size, p.dtype, p.device, window),
                              owner=self._state_owner)

    @torch.inference_mode()
    def step(self, state: InferenceState, returns_to_go, states, timesteps, fused: bool | None = None):
        """Feeds R_t and s_t; returns (a_t (B, act_dim), state). Inputs (B,), (B, state_dim), (B,).

        ``fused``: None (default) takes the fused C++ step when it applies (Decision-RWKV carrying its
        state, not a window; CPU, float32/float64, ``wkv_impl="ops"``, no active dropout), True requires it,
        False runs the Python reference path. Non-finite inputs raise ValueError before the state is touched.
        """
        self._check_owner(state, "step")
        if state.awaiting_action:
            raise RuntimeError("step: the previous step's action has not been pushed (call push_action first)")
        B, S = states.shape if states.dim() == 2 else (None, None)
        if S != self.config.state_dim:
            raise ValueError(f"step: states must be (B, {self.config.state_dim}), got {tuple(states.shape)}")
        if returns_to_go.shape not in ((B,), (B, 1)) or timesteps.shape != (B,):
            raise ValueError(
                f"step: returns_to_go and timesteps must be (B,) with B={B}, got "
                f"{tuple(returns_to_go.shape)} and {tuple(timesteps.shape)}"
            )
        pending, pending_t = state.pending_action, state.timesteps if state.pending_action is not None else None
        use_fused = self._takes_fused_step(fused)
        if use_fused and not isinstance(state.backbone, list):  # a TokenWindow: re-run by the Python path
            if fused:
                raise ValueError("step(fused=True): the fused step carries the state; this state is a token window")
            use_fused = False
        if use_fused:
            # The op checks timesteps and finiteness, before it touches the state.
            actions = self._fused(state.backbone, returns_to_go, states, timesteps, pending, pending_t)
            return actions, InferenceState(state.backbone, timesteps, awaiting_action=True, owner=state.owner)
        _check_timesteps(timesteps)
        for name, x in (("states", states), ("returns_to_go", returns_to_go), ("pending actions", pending)):
            if x is not None and not torch.isfinite(x).all():
                raise ValueError(f"step: {name} contain NaN or inf")
        tokens = self.embedding.return_and_state(returns_to_go.view(B, 1), states, timesteps)
        if pending is not None:
            tokens = torch.cat([self.embedding.action(pending, pending_t), tokens], dim=1)
        out, backbone = self.backbone.step(tokens, state.backbone)
        return self.head(out[:, -1]), InferenceState(backbone, timesteps, awaiting_action=True, owner=state.owner)

    @torch.inference_mode()
    def push_action(self, state: InferenceState, actions) -> InferenceState:
        """Feeds a_t (B, act_dim), the action actually taken at the last ``step`` (copied: the caller may
        reuse its tensor)."""
        self._check_owner(state, "push_action")
        if not state.awaiting_action:
            raise RuntimeError("push_action: no step is waiting for its action (call step first)")
        if actions.shape != (state.timesteps.shape[0], self.config.act_dim):
            raise ValueError(
                f"push_action: actions must be (B, {self.config.act_dim}) with B={state.timesteps.shape[0]}, "
                f"got {tuple(actions.shape)}"
            )
        dtype = self._fused.dtype if self._fused is not None else self.embedding.timestep.weight.dtype
        return InferenceState(state.backbone, state.timesteps, pending_action=actions.to(dtype, copy=True),
                              owner=state.owner)

    def _check_owner(self, state: InferenceState, op: str) -> None:
        if not isinstance(state, InferenceState):
            raise TypeError(f"{op}: state must be an InferenceState from initial_state, got {type(state).__name__}")
        if state.owner is not self._state_owner:
            raise ValueError(f"{op}: the state was made by another model; start from this model's initial_state")

    def _takes_fused_step(self, fused: bool | None) -> bool:
        if fused is False:
            return False
        if self._fused is not None and not self.training:  # the common case, decided without a scan
            return True
        reason = fused_step_unavailable(self)
        if reason is not None:
            if fused:
                raise ValueError(f"step(fused=True): {reason}")
            return False
        if self._fused is None:
            self._fused = FusedStep(self)
        return True

    # ------------------------------------------------------------------------------------------------
    # Checkpoints
    # ------------------------------------------------------------------------------------------------
    def save(self, path) -> None:
        torch.save({"format": CHECKPOINT_FORMAT, "config": self.config.to_dict(),
                    "state_dict": self.state_dict()}, path)

    # ------------------------------------------------------------------------------------------------
    # Input checks
    # ------------------------------------------------------------------------------------------------
    def _check_sequence(self, states, actions, returns_to_go, timesteps):
        c = self.config
        if states.dim() != 3 or states.shape[-1] != c.state_dim:
            raise ValueError(f"states must be (B, K, {c.state_dim}), got {tuple(states.shape)}")
        B, K, _ = states.shape
        if actions.shape != (B, K, c.act_dim):
            raise ValueError(
                f"actions must be (B, K, {c.act_dim}) = {(B, K, c.act_dim)}, got {tuple(actions.shape)}"
            )
        if returns_to_go.shape == (B, K):
            returns_to_go = returns_to_go.unsqueeze(-1)
        if returns_to_go.shape != (B, K, 1):
            raise ValueError(
                f"returns_to_go must be (B, K) or (B, K, 1) = {(B, K)}, got {tuple(returns_to_go.shape)}"
            )
        if timesteps.shape != (B, K):
            raise ValueError(f"timesteps must be (B, K) = {(B, K)}, got {tuple(timesteps.shape)}")
        _check_timesteps(timesteps)
        return states, actions, returns_to_go, timesteps

    @staticmethod
    def _check_padding(padding_mask, shape):
        if padding_mask.shape != shape:
            raise ValueError(f"padding_mask must be (B, K) = {tuple(shape)}, got {tuple(padding_mask.shape)}")
        mask = padding_mask.bool()
        if (mask[:, 1:] & ~mask[:, :-1]).any():
            raise ValueError(
                "padding_mask: padding must be on the right (real steps first, then padded ones); "
                "left padding would change a recurrent model's state"
            )
        return mask


# RWKV parameters that RWKV-LM trains without weight decay whatever their shape: the decays, the bonus,
# the token-shift mixes and the low-rank factors of v6's data-dependent mixes and decay, and of v7's
# decay, in-context learning rate, value residual and gate (w1 ... g2).
RWKV_NO_DECAY = frozenset({"time_decay", "time_first", "mix", "mix_x", "mix_w1", "mix_w2", "decay_w1", "decay_w2",
                           "w1", "w2", "a1", "a2", "v1", "v2", "g1", "g2"})
WEIGHT_DECAY_SCOPES = ("matrices", "all")


def weight_decay_groups(model: nn.Module, weight_decay: float, scope: str = "matrices") -> list[dict]:
    """AdamW parameter groups. ``matrices``: decay the weight matrices only - not biases, norms, the
    timestep embedding, nor RWKV's decay/bonus/mix/LoRA parameters (RWKV-LM's rule). ``all``: decay every
    parameter, as CORL's DT does (``AdamW(model.parameters())``)."""
    if scope not in WEIGHT_DECAY_SCOPES:
        raise ValueError(f"weight decay scope must be one of {WEIGHT_DECAY_SCOPES}, got {scope!r}")
    decay, no_decay = [], []
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        matrix = param.dim() >= 2 and "timestep" not in name and name.rsplit(".", 1)[-1] not in RWKV_NO_DECAY
        (decay if scope == "all" or matrix else no_decay).append(param)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def _drop_packed_weights(module, incompatible_keys) -> None:
    module._fused = None


def _check_timesteps(timesteps):
    if timesteps.dtype not in (torch.int64, torch.int32):
        raise TypeError(f"timesteps must be an integer tensor (int64), got {timesteps.dtype}")
    if timesteps.numel() and int(timesteps.min()) < 0:
        raise ValueError(f"timesteps must be >= 0, got minimum {int(timesteps.min())}")


def _init_weights(module: nn.Module) -> None:
    """GPT-style init (CORL's DT) for every Linear/Embedding; RWKV's own parameters (decays, mixes,
    LoRA factors, and the StackedLinear maps, whose constructor draws this same N(0, 0.02)) keep the
    values their constructors gave them. DT's fused q/k/v map is
    Xavier-uniform, as CORL's nn.MultiheadAttention initialises its in_proj (``apply`` visits the
    attention after its Linear children, so this overrides their GPT init). A Linear marked
    ``keeps_init`` (drwkv7's x070 maps) keeps its constructor's values too."""
    if getattr(module, "keeps_init", False):
        return
    if isinstance(module, CausalSelfAttention):
        nn.init.xavier_uniform_(module.qkv.weight)
        nn.init.zeros_(module.qkv.bias)
    elif isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Embedding):
        nn.init.normal_(module.weight, std=0.02)
