"""Decision-RWKV7 (``drwkv7``): the recurrent step equals the parallel forward, the kernel and the
reference loop give the same model, x070's block and initialisation, gradients, checkpoints."""
import math

import pytest
import torch

from drwkv.models import load_model, make_model
from drwkv.models.rwkv7 import x070_channel_profiles
from modelgen import ACT_DIM, STATE_DIM, episode, small_model, step_through

pytestmark = pytest.mark.usefixtures("one_thread")


def test_recurrent_step_equals_the_parallel_forward_float64():
    model = small_model("drwkv7")
    inputs = episode(batch=2, steps=13)
    parallel = model(*inputs)
    stepped, _ = step_through(model, *inputs)
    assert stepped.shape == parallel.shape == (2, 13, ACT_DIM)
    torch.testing.assert_close(stepped, parallel, rtol=0, atol=1e-10)


def test_kernel_and_reference_loop_give_the_same_model():
    kernel = small_model("drwkv7", seed=3)
    loops = small_model("drwkv7", seed=3, wkv_impl="reference")
    inputs = episode(batch=2, steps=9)
    torch.testing.assert_close(kernel(*inputs), loops(*inputs), rtol=0, atol=1e-12)


def test_value_residual_reaches_every_later_layer():
    """The first layer's v feeds every later layer: changing only layer 0's value map changes the
    output through the residual even with the later layers' own value maps zeroed."""
    model = small_model("drwkv7", n_layers=3)
    inputs = episode(batch=1, steps=5)
    blocks = model.backbone.blocks
    assert not hasattr(blocks[0].att, "v0") and hasattr(blocks[1].att, "v0")
    with torch.no_grad():
        for block in blocks[1:]:
            block.att.rkv.weight[2].zero_()
            block.att.v0.fill_(30.0)  # sigmoid ~ 1: v is the first layer's v
        before = model(*inputs)
        blocks[0].att.rkv.weight[2].mul_(2.0)
        after = model(*inputs)
    assert not torch.allclose(before, after)


def test_x070_initialisation_values():
    """Spot values of RWKV-LM x070's init (RWKV-v7/train_temp/src/model.py) at C = 128, N = 64, L = 3."""
    model = make_model("drwkv7", STATE_DIM, ACT_DIM, embed_dim=128, n_layers=3)
    C, N, L = 128, 64, 3
    linear, zigzag = x070_channel_profiles(C, N)
    assert zigzag[0].item() == pytest.approx(-1.0) and zigzag[N - 1].item() == pytest.approx(1.0)
    assert linear[0].item() == pytest.approx(-0.5) and linear[-1].item() == pytest.approx(0.5)
    for layer, block in enumerate(model.backbone.blocks):
        att, ffn = block.att, block.ffn
        r01, r10 = layer / (L - 1), 1 - layer / L
        n = 100
        # mixes: our lerp weight towards the current token is 1 - x070's x_*, i.e. (n / C) ** (p * r10)
        for index, p in enumerate((0.2, 0.9, 0.7, 0.7, 0.9, 0.2)):
            assert att.mix[index, 0, n].item() == pytest.approx((n / C) ** (p * r10), rel=1e-5)
        assert ffn.mix[0, 0, n].item() == pytest.approx((n / C) ** (r10**4), rel=1e-5)
        w0 = -6 + 6 * (n / (C - 1)) ** (1 + r01**0.3) + 0.5 + 2.5 * zigzag[n].item()
        assert att.w0[n].item() == pytest.approx(w0, rel=1e-5)
        assert att.a0[n].item() == pytest.approx(-0.19 + 0.3 * zigzag[n].item() + 0.4 * linear[n].item(), rel=1e-5)
        if layer:
            assert att.v0[n].item() == pytest.approx(0.73 - 0.4 * linear[n].item(), rel=1e-5)
            assert att.v1.abs().sum() == 0
        assert att.k_k[n].item() == pytest.approx(0.71 - 0.1 * linear[n].item(), rel=1e-5)
        assert torch.all(att.k_a == 1.02) and torch.all(att.r_k == -0.04)
        assert att.ln_x.weight[0].item() == pytest.approx(((1 + layer) / L) ** 0.7)
        assert att.ln_x.eps == 64e-5
        # low-rank: first factors zero, second orthogonal with gain 0.1 (rank 32 at C = 128)
        for name in ("w", "a", "g"):
            first, second = getattr(att, f"{name}1"), getattr(att, f"{name}2")
            assert first.shape == (C, 32) and first.abs().sum() == 0
            torch.testing.assert_close(second @ second.t(), 0.01 * torch.eye(32), atol=1e-5, rtol=0)
        # r, v orthogonal gain 1, k gain 0.1; output and channel-mix value zero; channel-mix key 4C
        for index, gain in enumerate((1.0, 0.1, 1.0)):
            w = att.rkv.weight[index]
            torch.testing.assert_close(w.t() @ w, gain**2 * torch.eye(C), atol=1e-5, rtol=0)
        assert att.output.abs().sum() == 0 and ffn.value.weight.abs().sum() == 0
        assert ffn.key.weight.shape == (4 * C, C)
        torch.testing.assert_close(ffn.key.weight.t() @ ffn.key.weight, 4.0 * torch.eye(C), atol=1e-4, rtol=0)
    decay = -torch.nn.functional.softplus(-model.backbone.blocks[0].att.w0) - 0.5
    assert decay.max() < -0.5  # x070's soft clamp: every decay factor exp(-exp(w)) > 0.545
    assert math.exp(-math.exp(decay.max().item())) > 0.545


def test_gradients_reach_every_parameter_after_the_zero_initialised_maps_move():
    """x070 starts every block as the identity (output and channel-mix value zero) and every low-rank
    first factor at zero, which blocks the gradient of what lies behind them at initialisation; after
    a few optimiser steps every parameter gets a gradient."""
    model = small_model("drwkv7", dtype=torch.float32, perturb=False, dropout=0.1).train()
    states, actions, rtg, timesteps = episode(batch=4, steps=8, dtype=torch.float32, start=(0, 3, 6, 9))
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-2)
    for attempt in range(4):
        optimiser.zero_grad()
        loss = (model(states, actions, rtg, timesteps) - actions).square().mean()
        loss.backward()
        assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
        optimiser.step()
    names = {n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0}
    assert not names, f"parameters without gradient: {sorted(names)}"


def test_checkpoint_round_trip_and_another_kind_is_refused(tmp_path):
    model = small_model("drwkv7")
    model.save(tmp_path / "v7.pt")
    loaded = load_model(tmp_path / "v7.pt")
    inputs = episode(batch=2, steps=4)
    assert loaded.config.kind == "drwkv7"
    torch.testing.assert_close(loaded(*inputs), model(*inputs), rtol=0, atol=0)
    small_model("drwkv6").save(tmp_path / "v6.pt")
    with pytest.raises(ValueError, match="holds a 'drwkv6' model, not 'drwkv7'"):
        load_model(tmp_path / "v6.pt", kind="drwkv7")
    assert load_model(tmp_path / "v7.pt", kind="drwkv7").config.kind == "drwkv7"


def test_non_finite_observation_is_refused_before_the_state_is_touched():
    model = small_model("drwkv7")
    state = model.initial_state(1)
    before = [t.clone() for layer in state.backbone for t in layer]
    obs = torch.zeros(1, STATE_DIM, dtype=torch.float64)
    obs[0, 2] = float("nan")
    with pytest.raises(ValueError, match="states contain NaN or inf"):
        model.step(state, torch.ones(1, dtype=torch.float64), obs, torch.zeros(1, dtype=torch.long))
    after = [t for layer in state.backbone for t in layer]
    assert all(torch.equal(a, b) for a, b in zip(before, after))
