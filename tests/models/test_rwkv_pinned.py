"""The Decision-RWKV blocks stay the same function.

1. Checkpoints saved by the code before the DRWKV6 GEMM fusion (tests/fixtures/make_rwkv_pinned.py, run at
   commit 629aabd) load and give the outputs and gradients recorded then: the parallel forward and every
   parameter's gradient (float64), and the fused and Python recurrent steps (float32).
2. The v6 time mix and the block against a straightforward implementation written here: one Linear per
   branch, token shift by concatenation, torch's GroupNorm, SiLU and dropout-free residuals.
"""
from __future__ import annotations

import io
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from drwkv.ops import reference
from drwkv.models import load_model, make_model

PINNED = Path(__file__).resolve().parents[1] / "fixtures" / "rwkv_pinned.pt"
KINDS = ("drwkv4", "drwkv5", "drwkv6")

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def pinned():
    return torch.load(PINNED, weights_only=False)


@pytest.mark.parametrize("kind", KINDS)
def test_old_checkpoint_gives_the_pinned_forward_and_gradients(pinned, kind):
    x, rec = pinned["inputs"], pinned["kinds"][kind]
    model = load_model(io.BytesIO(rec["checkpoint"])).double().eval()
    pred = model(x["states"].double(), x["actions"].double(), x["rtg"].double(), x["timesteps"], x["mask"])
    torch.testing.assert_close(pred.detach(), rec["forward"], rtol=1e-10, atol=1e-12)
    (pred * x["weights"].double()).sum().backward()
    names = {n for n, _ in model.named_parameters()}
    assert names == set(rec["grads"])  # same parameter names (and so the same checkpoint format)
    for name, p in model.named_parameters():
        torch.testing.assert_close(p.grad.float(), rec["grads"][name], rtol=1e-5, atol=1e-7, msg=name)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("fused", [True, False])
def test_old_checkpoint_gives_the_pinned_recurrent_steps(pinned, kind, fused):
    x, rec = pinned["inputs"], pinned["kinds"][kind]
    model = load_model(io.BytesIO(rec["checkpoint"])).eval()
    state = model.initial_state(x["states"].shape[0])
    acts = []
    for t in range(3):
        a, state = model.step(state, x["rtg"][:, t], x["states"][:, t], x["timesteps"][:, t], fused=fused)
        acts.append(a)
        state = model.push_action(state, x["actions"][:, t])
    torch.testing.assert_close(torch.stack(acts, 1), rec["steps_fused" if fused else "steps_python"],
                               rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------------------------------
# A straightforward v6 block
# ----------------------------------------------------------------------------------------------------
def shift(x, prev):
    return torch.cat([prev.unsqueeze(1), x[:, :-1]], dim=1)


def time_mix6(att, x, prev, state):
    B, T, C = x.shape
    H, N = att.n_heads, att.head_size
    R = att.mix_w2.shape[1]
    s = shift(x, prev)
    xx = s + (x - s) * att.mix_x
    hidden = torch.tanh(xx @ att.mix_w1)
    branches = []
    for i in range(5):  # decay, r, k, v, g: one low-rank branch and one lerp each
        lora = hidden[..., i * R:(i + 1) * R] @ att.mix_w2[i]
        branches.append(s + (x - s) * (att.mix[i, 0] - lora))
    xw, xr, xk, xv, xg = branches
    W = att.rkvg.weight  # (4, C, C): x @ W[i]
    r, k, v, g = xr @ W[0], xk @ W[1], xv @ W[2], xg @ W[3]
    w = att.time_decay + torch.tanh(xw @ att.decay_w1) @ att.decay_w2
    y, state = reference.wkv6(*(t.reshape(B, T, H, N) for t in (r, k, v, w)), att.time_first, state)
    y = F.group_norm(y.reshape(B * T, C), H, att.ln_x.weight, att.ln_x.bias, att.ln_x.eps).view(B, T, C)
    return (y * F.silu(g)) @ att.output.weight.t(), x[:, -1], state


def channel_mix(ffn, x, prev):
    s = shift(x, prev)
    xk = s + (x - s) * ffn.mix[0]
    xr = s + (x - s) * ffn.mix[1]
    return torch.sigmoid(xr @ ffn.receptance.weight.t()) * (torch.relu(xk @ ffn.key.weight.t()) ** 2
                                                            @ ffn.value.weight.t())


def block6(block, x, state):
    att_prev, wkv, ffn_prev = state
    out, _, wkv = time_mix6(block.att, F.layer_norm(x, x.shape[-1:], block.ln1.weight, block.ln1.bias,
                                                    block.ln1.eps), att_prev, wkv)
    x = x + out
    h = F.layer_norm(x, x.shape[-1:], block.ln2.weight, block.ln2.bias, block.ln2.eps)
    return x + channel_mix(block.ffn, h, ffn_prev), wkv


def test_v6_block_matches_a_straightforward_implementation_with_gradients():
    torch.manual_seed(0)
    model = make_model("drwkv6", 5, 3, embed_dim=32, n_layers=2, head_size=16, mix_lora_rank=4,
                       decay_lora_rank=8, dropout=0.1).double()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    block = model.backbone.blocks[1]
    block.eval()  # no dropout: the same function as the reference
    B, T, C = 3, 7, 32
    x = torch.randn(B, T, C, dtype=torch.float64, requires_grad=True)
    state = (torch.randn(B, C, dtype=torch.float64), torch.randn(B, 2, 16, 16, dtype=torch.float64) * 0.1,
             torch.randn(B, C, dtype=torch.float64))
    out, (_, wkv, _) = block(x, state)
    ref, ref_wkv = block6(block, x, state)
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(wkv, ref_wkv, rtol=1e-10, atol=1e-12)
    params = [x, *block.parameters()]
    weight = torch.randn_like(out)
    grads = torch.autograd.grad((out * weight).sum() + wkv.square().sum(), params)
    expected = torch.autograd.grad((ref * weight).sum() + ref_wkv.square().sum(), params)
    for (name, _), a, e in zip([("x", None), *block.named_parameters()], grads, expected):
        torch.testing.assert_close(a, e, rtol=1e-9, atol=1e-11, msg=name)


@pytest.mark.parametrize("kind", KINDS)
def test_training_mode_with_dropout_is_a_random_mask_of_the_residual_branches(kind):
    """Dropout on the residual branches: in training mode outputs differ from eval, are repeatable under
    one torch seed, and with p = 0 equal eval mode exactly."""
    torch.manual_seed(0)
    model = make_model(kind, 5, 3, embed_dim=32, n_layers=2, head_size=16, mix_lora_rank=4, decay_lora_rank=8,
                       dropout=0.0, rwkv_dropout=0.3).double()
    tokens = torch.randn(2, 9, 32, dtype=torch.float64)
    evaluated = model.eval().backbone(tokens)
    model.train()
    torch.manual_seed(1)
    a = model.backbone(tokens)
    torch.manual_seed(1)
    b = model.backbone(tokens)
    assert torch.equal(a, b) and not torch.allclose(a, evaluated)
    for block in model.backbone.blocks:
        block.drop.p = 0.0
    torch.testing.assert_close(model.backbone(tokens), evaluated, rtol=0, atol=0)
