"""Small decision models and random episodes shared by the model, recipe and drwkv7 tests.

The models are small (embedding 32, 2 layers, training context 4 steps) and, by default, have their weights
perturbed away from the initial values so that every path (e.g. v6's zero-initialised LoRA factors) takes part.
"""
from __future__ import annotations

import torch

from drwkv.models import KINDS, make_model

STATE_DIM, ACT_DIM = 5, 3
SMALL = dict(embed_dim=32, n_layers=2, n_heads=2, head_size=16, mix_lora_rank=8, decay_lora_rank=8,
             context_len=4, max_ep_len=64, dropout=0.0)
RWKV_KINDS = [k for k in KINDS if k != "dt"]


def small_model(kind, seed=0, dtype=torch.float64, perturb=True, **overrides):
    torch.manual_seed(seed)
    model = make_model(kind, STATE_DIM, ACT_DIM, **{**SMALL, **overrides}).to(dtype).eval()
    if perturb:
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.05 * torch.randn_like(p))
    return model


def episode(batch, steps, seed=1, dtype=torch.float64, start=(0, 5)):
    """Random inputs; episodes of the batch start at different timesteps (positions are absolute)."""
    g = torch.Generator().manual_seed(seed)
    states = torch.randn(batch, steps, STATE_DIM, generator=g, dtype=dtype)
    actions = torch.rand(batch, steps, ACT_DIM, generator=g, dtype=dtype) * 2 - 1
    rtg = torch.randn(batch, steps, generator=g, dtype=dtype)
    timesteps = torch.arange(steps).repeat(batch, 1) + torch.tensor(start[:batch]).unsqueeze(1)
    return states, actions, rtg, timesteps


def step_through(model, states, actions, rtg, timesteps, **initial):
    state = model.initial_state(states.shape[0], **initial)
    predicted = []
    for t in range(states.shape[1]):
        a, state = model.step(state, rtg[:, t], states[:, t], timesteps[:, t])
        predicted.append(a)
        state = model.push_action(state, actions[:, t])
    return torch.stack(predicted, dim=1), state
