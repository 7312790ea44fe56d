"""ModelConfig.init: "rwkv-lm" (RWKV-LM's layer-dependent values) and "published" (the published
Decision-RWKV code's), each detail checked against its formula."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from drwkv.lifelong import PRESETS as LIFELONG_PRESETS
from drwkv.models import make_model
from drwkv.models.rwkv import channel_ramp, decay_speeds, layer_ratios
from drwkv.training.config import PRESETS as TRAIN_PRESETS

C, L, ACT = 64, 12, 3  # the published D4RL depth; hopper's action dimension


def model(kind: str, init: str, n_layers: int = L):
    torch.manual_seed(0)
    return make_model(kind, state_dim=11, act_dim=ACT, embed_dim=C, n_layers=n_layers, head_size=16, init=init)


@pytest.mark.parametrize("kind", ["drwkv4", "drwkv5", "drwkv6"])
def test_published_builds_every_block_with_the_action_dimension_as_its_layer_index(kind):
    blocks = model(kind, "published").backbone.blocks
    ratio_0_to_1, _ = layer_ratios(ACT, L)
    low, span = (-5.0, 8.0) if kind == "drwkv4" else (-6.0, 5.0)
    expected = decay_speeds(C, ratio_0_to_1, low=low, span=span)
    for block in blocks:  # all alike, and equal to the formula at layer index = act_dim
        assert torch.allclose(block.att.time_decay.detach().reshape(-1), expected)
        assert torch.equal(block.att.mix.detach(), blocks[0].att.mix.detach())
        assert torch.equal(block.ffn.mix.detach(), blocks[0].ffn.mix.detach())
    ours = model(kind, "rwkv-lm").backbone.blocks
    assert not torch.equal(ours[0].att.time_decay, ours[-1].att.time_decay)  # rwkv-lm: by the real layer


@pytest.mark.parametrize("kind", ["drwkv5", "drwkv6"])
def test_published_ln_x_weight_is_one(kind):
    for block in model(kind, "published").backbone.blocks:
        assert torch.equal(block.att.ln_x.weight.detach(), torch.ones(C))
    ours = model(kind, "rwkv-lm").backbone.blocks
    for layer, block in enumerate(ours):
        assert torch.allclose(block.att.ln_x.weight.detach(), torch.full((C,), ((1 + layer) / L) ** 0.7))


def test_published_v6_channel_mix_exponent_is_the_ratio_not_its_cube():
    _, ratio_1_to_almost0 = layer_ratios(ACT, L)
    ramp = channel_ramp(C)
    block = model("drwkv6", "published").backbone.blocks[0]
    assert torch.allclose(block.ffn.mix.detach()[0, 0], ramp**ratio_1_to_almost0)
    layer = 5
    _, ours_ratio = layer_ratios(layer, L)
    ours = model("drwkv6", "rwkv-lm").backbone.blocks[layer]
    assert torch.allclose(ours.ffn.mix.detach()[0, 0], ramp ** (ours_ratio**3))


def test_published_v6_low_rank_factors_are_uniform_1e_4():
    att = model("drwkv6", "published").backbone.blocks[0].att
    for factor in (att.mix_w1, att.mix_w2, att.decay_w1, att.decay_w2):
        values = factor.detach()
        assert values.abs().max() <= 1e-4 and values.abs().max() > 5e-5 and values.std() > 0
    ours = model("drwkv6", "rwkv-lm").backbone.blocks[0].att
    assert torch.count_nonzero(ours.mix_w1) == 0 and ours.mix_w2.detach().abs().max() > 1e-3


@pytest.mark.parametrize("init", ["rwkv-lm", "published"])
@pytest.mark.parametrize("kind", ["drwkv4", "drwkv5", "drwkv6"])
def test_every_linear_weight_is_normal_0_02(kind, init):
    weights = torch.cat([m.weight.detach().reshape(-1) for m in model(kind, init).modules() if isinstance(m, nn.Linear)])
    assert abs(float(weights.mean())) < 1e-3 and float(weights.std()) == pytest.approx(0.02, rel=0.03)


def test_the_paper_presets_use_the_published_init_and_others_do_not():
    assert TRAIN_PRESETS["paper"]["init"] == "published" and LIFELONG_PRESETS["paper"]["init"] == "published"
    assert "init" not in TRAIN_PRESETS["corl"] and "init" not in TRAIN_PRESETS["quick"]


def test_a_bad_init_is_refused():
    with pytest.raises(ValueError, match="init must be one of"):
        model("drwkv6", "xavier")
