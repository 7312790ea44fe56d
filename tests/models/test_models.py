"""Decision models: recurrent stepping equals the parallel forward, padding is inert, gradients reach every
parameter, training lowers the loss, checkpoints round-trip exactly.

Equivalence tests run in float64 on small models (embedding 32, 2 layers, training context 4 steps) over
episodes of 11 steps, longer than that context, with weights perturbed away from their initial values
so that every path (e.g. v6's zero-initialised LoRA factors) takes part.
"""
from __future__ import annotations

import math

import pytest
import torch

from drwkv.models import KINDS, load_model, make_model
from modelgen import ACT_DIM, RWKV_KINDS, SMALL, STATE_DIM, episode, small_model, step_through

pytestmark = pytest.mark.usefixtures("one_thread")


# ----------------------------------------------------------------------------------------------------
# Recurrent inference == parallel forward
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_stepping_an_episode_equals_the_parallel_forward(kind):
    model = small_model(kind)
    inputs = episode(batch=2, steps=11)
    parallel = model(*inputs)
    stepped, _ = step_through(model, *inputs)
    assert stepped.shape == parallel.shape == (2, 11, ACT_DIM)
    torch.testing.assert_close(stepped, parallel, rtol=0, atol=1e-11)


@pytest.mark.parametrize("kind", KINDS)
def test_window_step_equals_the_parallel_forward_on_the_last_k_steps(kind):
    """DT's evaluation, and DRWKV's --eval-mode window: every action re-runs the last K steps from scratch."""
    K = 4
    model = small_model(kind)
    states, actions, rtg, timesteps = episode(batch=2, steps=11)
    stepped, state = step_through(model, states, actions, rtg, timesteps, window=K)
    for t in range(11):
        lo = max(0, t - K + 1)
        window = model(states[:, lo : t + 1], actions[:, lo : t + 1], rtg[:, lo : t + 1], timesteps[:, lo : t + 1])
        torch.testing.assert_close(stepped[:, t], window[:, -1], rtol=0, atol=1e-11)
    # and beyond the first K steps the window differs from the full-history cache (it really forgets)
    full, _ = step_through(model, states, actions, rtg, timesteps)
    assert (full[:, K:] - stepped[:, K:]).abs().max() > 1e-6
    # 3K - 1 window tokens and the pending action (kept as the action, embedded by the next step)
    assert state.numel() == 2 * ((3 * K - 1) * SMALL["embed_dim"] + ACT_DIM)


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_rwkv_state_has_a_fixed_size_and_dt_cache_grows(kind):
    model = small_model(kind)
    short = step_through(model, *episode(batch=1, steps=2))[1]
    long = step_through(model, *episode(batch=1, steps=11))[1]
    assert short.numel() == long.numel()
    dt = small_model("dt")
    # every token is cached, but the last action's: it waits to be fed with the next step's tokens
    assert step_through(dt, *episode(batch=1, steps=2))[1].backbone.length == 5
    assert step_through(dt, *episode(batch=1, steps=11))[1].backbone.length == 32


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_ops_kernels_and_reference_loops_give_the_same_model(kind):
    fast = small_model(kind)
    slow = small_model(kind, perturb=False, wkv_impl="reference")
    slow.load_state_dict(fast.state_dict())
    inputs = episode(batch=2, steps=7)
    torch.testing.assert_close(fast(*inputs), slow(*inputs), rtol=0, atol=1e-11)
    torch.testing.assert_close(step_through(fast, *inputs)[0], step_through(slow, *inputs)[0], rtol=0, atol=1e-11)


# ----------------------------------------------------------------------------------------------------
# Padding
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_padded_positions_never_change_real_outputs(kind):
    model = small_model(kind)
    states, actions, rtg, timesteps = episode(batch=2, steps=6)
    mask = torch.tensor([[1, 1, 1, 1, 1, 1], [1, 1, 1, 1, 0, 0]])
    out = model(states, actions, rtg, timesteps, padding_mask=mask)
    # the padded row's real part equals that row run alone without padding
    alone = model(states[1:, :4], actions[1:, :4], rtg[1:, :4], timesteps[1:, :4])
    torch.testing.assert_close(out[1, :4], alone[0], rtol=0, atol=1e-12)
    # garbage (even NaN and huge values, huge timesteps) in padded positions changes nothing real
    pad = ~mask.bool()
    garbage = [x.clone() for x in (states, actions, rtg, timesteps)]
    garbage[0][pad] = float("nan")
    garbage[1][pad] = 1e30
    garbage[2][pad] = -float("inf")
    garbage[3][pad] = 10**9
    out_garbage = model(*garbage, padding_mask=mask)
    assert torch.equal(out_garbage[mask.bool()], out[mask.bool()])
    assert torch.isfinite(out_garbage).all()


def test_left_padding_is_rejected():
    model = small_model("drwkv6")
    mask = torch.tensor([[0, 0, 1, 1]])
    with pytest.raises(ValueError, match="padding must be on the right"):
        model(*episode(batch=1, steps=4), padding_mask=mask)


# ----------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_backbone_outputs_at_chosen_positions_equal_the_full_forward_there(kind):
    # The training forward asks the backbone for the state tokens only; RWKV then runs its last channel
    # mix on those positions alone, which must give the same values and gradients as slicing afterwards.
    model = small_model(kind)
    tokens = torch.randn(3, 12, SMALL["embed_dim"], dtype=torch.float64, requires_grad=True)
    wanted = slice(1, None, 3)
    full = model.backbone(tokens)[:, wanted]
    chosen = model.backbone(tokens, outputs=wanted)
    torch.testing.assert_close(chosen, full)
    weights = torch.randn_like(full)
    grads = [torch.autograd.grad((out * weights).sum(), [tokens, *model.parameters()], allow_unused=True)
             for out in (full, chosen)]
    for a, b in zip(*grads):
        if a is not None or b is not None:
            torch.testing.assert_close(a, b)


# drwkv7 starts every block as the identity (x070's zero output maps): tests/models/test_wkv7_model.py checks
# that its gradients reach every parameter after a few optimiser steps.
@pytest.mark.parametrize("kind", [k for k in KINDS if k != "drwkv7"])
def test_gradients_reach_every_parameter(kind):
    # float32 through the C++ backward kernels, dropout on (train mode). v6's LoRA first factors start
    # at exactly zero (as in RWKV-LM), which blocks the gradient of what lies behind them (the second
    # factors and mix_x) at initialisation; one optimiser step later every parameter gets a gradient.
    model = small_model(kind, dtype=torch.float32, perturb=False, dropout=0.1).train()
    states, actions, rtg, timesteps = episode(batch=4, steps=8, dtype=torch.float32, start=(0, 3, 6, 9))
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    for attempt in range(2):
        optimiser.zero_grad()
        loss = (model(states, actions, rtg, timesteps) - actions).square().mean()
        loss.backward()
        names = {n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0}
        assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
        if attempt == 0:
            assert all(n.endswith(("mix_w2", "decay_w2", "mix_x")) for n in names), names
            optimiser.step()
        else:
            assert not names, f"parameters without gradient: {sorted(names)}"


@pytest.mark.parametrize("kind", KINDS)
def test_models_learn_a_small_synthetic_task(kind):
    # Target: a_t = tanh(W s_t + 0.5 * a_{t-1}), a tiny policy with memory of the last action.
    torch.manual_seed(0)
    W = torch.randn(STATE_DIM, ACT_DIM) * 0.7
    model = small_model(kind, dtype=torch.float32, perturb=False, dropout=0.0).train()
    optimiser = torch.optim.AdamW(model.parameters(), lr=3e-3)

    def batch(n=32, k=5):
        s = torch.randn(n, k, STATE_DIM)
        a = torch.zeros(n, k, ACT_DIM)
        prev = torch.zeros(n, ACT_DIM)
        for t in range(k):
            prev = torch.tanh(s[:, t] @ W + 0.5 * prev)
            a[:, t] = prev
        return s, a, torch.randn(n, k), torch.randint(0, 50, (n, 1)) + torch.arange(k)

    losses = []
    for _ in range(150):
        s, a, rtg, t = batch()
        loss = (model(s, a, rtg, t) - a).square().mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert last < 0.35 * first, (first, last)


# ----------------------------------------------------------------------------------------------------
# Checkpoints, initialisation, inputs
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_save_and_load_round_trip_exactly(kind, tmp_path):
    model = small_model(kind)
    model.save(tmp_path / "model.pt")
    loaded = load_model(tmp_path / "model.pt").eval()
    assert loaded.config == model.config
    for (n1, p1), (n2, p2) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert n1 == n2 and p1.dtype == p2.dtype and torch.equal(p1, p2)
    inputs = episode(batch=2, steps=5)
    assert torch.equal(model(*inputs), loaded(*inputs))


def test_load_rejects_other_files(tmp_path):
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a drwkv.models checkpoint"):
        load_model(tmp_path / "other.pt")


# drwkv7's x070 initialisation: tests/models/test_wkv7_model.py::test_x070_initialisation_values.
@pytest.mark.parametrize("kind", [k for k in RWKV_KINDS if k != "drwkv7"])
def test_rwkv_initialisation_depends_on_the_layer_index(kind):
    model = make_model(kind, STATE_DIM, ACT_DIM, n_layers=3)
    decays = [block.att.time_decay.detach().flatten() for block in model.backbone.blocks]
    mixes = [block.att.mix.detach() for block in model.backbone.blocks]
    C = decays[0].numel()
    low, high = (-5.0, 3.0) if kind == "drwkv4" else (-6.0, -1.0)
    for layer, decay in enumerate(decays):
        ratio_0_to_1 = layer / 2
        # RWKV-LM: low + span * (n / (C-1)) ** (0.7 + 1.3 * layer / (L-1)), slow to fast across channels
        n = C // 2
        expected = low + (high - low) * (n / (C - 1)) ** (0.7 + 1.3 * ratio_0_to_1)
        assert decay[0].item() == pytest.approx(low) and decay[-1].item() == pytest.approx(high)
        assert decay[n].item() == pytest.approx(expected, rel=1e-5)
        assert torch.all(decay[1:] >= decay[:-1])
    assert not torch.equal(decays[0], decays[1]) and not torch.equal(mixes[1], mixes[2])
    # the key mix of layer l is (c / C) ** (1 - l / L)
    key = {"drwkv4": 0, "drwkv5": 1, "drwkv6": 2}[kind]  # position of k in the stacked mixes
    ramp = torch.arange(128) / 128
    for layer in range(3):
        torch.testing.assert_close(mixes[layer][key, 0], ramp ** (1 - layer / 3))


def test_default_config_follows_corl():
    model = make_model("drwkv6", 17, 6)
    c = model.config
    assert (c.embed_dim, c.n_layers, c.dropout, c.head_size, c.n_wkv_heads) == (128, 3, 0.1, 64, 2)
    assert model.backbone.blocks[0].att.mix_w1.shape == (128, 5 * 32)
    assert model.backbone.blocks[0].att.decay_w1.shape == (128, 64)


def test_timesteps_beyond_the_table_use_its_last_row_and_negative_ones_are_rejected():
    model = small_model("drwkv5", max_ep_len=8)
    states, actions, rtg, timesteps = episode(batch=1, steps=6, start=(5,))  # timesteps 5 .. 10
    clamped = timesteps.clamp(max=7)
    assert torch.equal(model(states, actions, rtg, timesteps), model(states, actions, rtg, clamped))
    with pytest.raises(ValueError, match="timesteps must be >= 0"):
        model(states, actions, rtg, timesteps - 6)


@pytest.mark.parametrize("kind", ["dt", "drwkv4"])
def test_returns_to_go_may_carry_a_trailing_unit_axis(kind):
    model = small_model(kind)
    states, actions, rtg, timesteps = episode(batch=2, steps=3)
    assert torch.equal(model(states, actions, rtg, timesteps), model(states, actions, rtg[..., None], timesteps))


def test_bad_inputs_get_clear_errors():
    model = small_model("drwkv6")
    states, actions, rtg, timesteps = episode(batch=2, steps=3)
    with pytest.raises(ValueError, match=r"states must be \(B, K, 5\)"):
        model(states[..., :4], actions, rtg, timesteps)
    with pytest.raises(ValueError, match="actions must be"):
        model(states, actions[:, :2], rtg, timesteps)
    with pytest.raises(ValueError, match="returns_to_go must be"):
        model(states, actions, rtg[:, :2], timesteps)
    with pytest.raises(TypeError, match="integer tensor"):
        model(states, actions, rtg, timesteps.double())
    with pytest.raises(ValueError, match="unknown model config keys|kind must be"):
        make_model("gpt", STATE_DIM, ACT_DIM)
    with pytest.raises(ValueError, match="divisible by head_size"):
        make_model("drwkv5", STATE_DIM, ACT_DIM, embed_dim=48, head_size=32)
    with pytest.raises(ValueError, match="window must be at least 1 step"):
        model.initial_state(1, window=0)
    state = model.initial_state(2)
    with pytest.raises(RuntimeError, match="call step first"):
        model.push_action(state, actions[:, 0])
    _, state = model.step(state, rtg[:, 0], states[:, 0], timesteps[:, 0])
    with pytest.raises(RuntimeError, match="call push_action first"):
        model.step(state, rtg[:, 1], states[:, 1], timesteps[:, 1])
    with pytest.raises(ValueError, match="push_action: actions must be"):
        model.push_action(state, actions[:, 0, :2])
    with pytest.raises(ValueError, match=r"step: states must be \(B, 5\)"):
        model.step(model.initial_state(2), rtg[:, 0], states[:, 0, :2], timesteps[:, 0])


def test_dt_handles_histories_longer_than_its_training_context_and_table():
    # A 40-step episode with max_ep_len 16: the cache keeps going, clamped timesteps included.
    model = small_model("dt", max_ep_len=16)
    inputs = episode(batch=1, steps=40, start=(0,))
    stepped, _ = step_through(model, *inputs)
    torch.testing.assert_close(stepped, model(*inputs), rtol=0, atol=1e-11)
    assert math.isfinite(stepped.abs().max().item())
