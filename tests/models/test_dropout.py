"""drwkv's Dropout (the cheaper mask) and DT's training-mode attention: the same function as before."""
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from drwkv.models import load_model, make_model
from drwkv.models.dropout import Dropout, keep_mask
from drwkv.models.transformer import CausalSelfAttention, TransformerBlock

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_keep_fraction_and_scale_match_nn_dropout(p):
    torch.manual_seed(0)
    x = torch.randn(200_000)
    y = Dropout(p)(x)
    kept = y != 0
    n = x.numel()
    sigma = (p * (1 - p) / n) ** 0.5
    assert abs(kept.float().mean().item() - (1 - p)) < 5 * sigma
    # kept elements are x * (1 / (1 - p)) rounded to float32: exactly nn.Dropout's numbers
    reference = F.dropout(x, p, training=True)
    ref_kept = reference != 0
    scale = reference[ref_kept] / x[ref_kept]
    torch.testing.assert_close(y[kept], x[kept] * torch.tensor(1 / (1 - p)), rtol=0, atol=0)
    assert torch.equal(reference[ref_kept], x[ref_kept] * torch.tensor(1 / (1 - p))), scale.unique()


def test_masks_are_independent_uniform_and_seeded_by_torch():
    torch.manual_seed(1)
    a = keep_mask((400, 500), 0.5).numpy()
    b = keep_mask((400, 500), 0.5).numpy()
    torch.manual_seed(1)
    again = keep_mask((400, 500), 0.5).numpy()
    assert np.array_equal(a, again) and not np.array_equal(a, b)
    n = a.size
    for u, v in [(a.ravel()[:-1], a.ravel()[1:]),            # neighbours within a mask
                 (a[:, :-1].ravel(), a[:, 1:].ravel()),
                 (a.ravel(), b.ravel())]:                     # two successive masks
        corr = np.corrcoef(u.astype(float), v.astype(float))[0, 1]
        assert abs(corr) < 5 / n**0.5
    # no position is favoured: the keep rate of each column of 400 rows stays within binomial bounds
    rates = np.stack([keep_mask((400, 50), 0.2).numpy() for _ in range(50)]).mean(axis=(0, 1))
    assert np.all(np.abs(rates - 0.8) < 5 * (0.16 / 20_000) ** 0.5)


def test_dropout_is_an_nn_dropout_with_its_modes():
    x = torch.randn(4, 7, 9)
    d = Dropout(0.3)
    assert isinstance(d, nn.Dropout) and d.p == 0.3
    assert torch.equal(d.eval()(x), x)
    assert torch.equal(Dropout(0.0).train()(x), x)
    assert torch.equal(Dropout(1.0).train()(x), torch.zeros_like(x))
    torch.manual_seed(3)
    y = Dropout(0.3).train()(x)
    torch.manual_seed(3)
    z = Dropout(0.3, inplace=True).train()(x.clone())
    assert torch.equal(y, z)
    assert Dropout(0.3).train()(x.double()).dtype == torch.float64


def test_dropout_gradient_is_the_same_mask_and_scale():
    x = torch.randn(64, 60, 128, requires_grad=True)
    g = torch.randn(64, 60, 128)
    torch.manual_seed(5)
    y = Dropout(0.1).train()(x)
    y.backward(g)
    torch.manual_seed(5)
    keep = keep_mask(x.shape, 0.1)
    factor = torch.where(keep, torch.tensor(1 / 0.9), torch.tensor(0.0))
    assert torch.equal(y, x.detach() * factor)
    assert torch.equal(x.grad, g * factor)


def test_bf16_uses_nn_dropouts_bf16_rounded_scale():
    x = torch.randn(10_000).bfloat16()
    reference = F.dropout(x, 0.1, training=True)
    kept = reference != 0
    bf16_scale = torch.tensor(1 / 0.9).bfloat16()
    assert torch.equal(reference[kept], x[kept] * bf16_scale)  # what nn.Dropout does in bf16
    y = Dropout(0.1).train()(x)
    assert y.dtype == torch.bfloat16
    assert torch.equal(y[y != 0], x[y != 0] * bf16_scale)


# --- DT: the training-mode attention is the function it was -------------------------------------------
def test_training_attention_equals_torch_math_attention_with_the_same_dropout_mask():
    torch.manual_seed(0)
    B, T, C, H = 3, 12, 32, 2
    attn = CausalSelfAttention(C, H, dropout=0.2).train()
    x = torch.randn(B, T, C, requires_grad=True)
    torch.manual_seed(11)
    y = attn(x)
    g = torch.randn_like(y)
    y.backward(g)
    ours = [x.grad.clone()] + [p.grad.clone() for p in attn.parameters()]

    torch.manual_seed(11)
    keep = keep_mask((B, H, T, T), 0.2)
    x2 = x.detach().clone().requires_grad_()
    for p in attn.parameters():
        p.grad = None
    q, k, v = attn._heads(x2)
    out, _ = torch.ops.aten._scaled_dot_product_attention_math(q, k, v, None, 0.2, True, keep)
    reference = attn._merge(out)
    reference.backward(g)
    theirs = [x2.grad] + [p.grad for p in attn.parameters()]
    torch.testing.assert_close(y, reference, rtol=1e-5, atol=1e-6)
    for a, b in zip(ours, theirs):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("outputs", [None, slice(1, None, 3)])
def test_transformer_block_in_training_equals_a_reference_block(outputs):
    # The reference: CORL's pre-LN block written out, with explicit softmax attention over the whole
    # sequence, fed the masks the block's three dropouts draw (attention weights, attention residual, MLP
    # residual, in that order); with ``outputs`` only those positions' rows are computed and kept.
    torch.manual_seed(0)
    B, T, C, H, p = 2, 9, 16, 2, 0.25
    rows = torch.arange(T) if outputs is None else torch.arange(T)[outputs]
    Tq = len(rows)
    block = TransformerBlock(C, H, dropout=p).train()
    x = torch.randn(B, T, C, requires_grad=True)
    torch.manual_seed(4)
    y = block(x, outputs)
    y.square().sum().backward()
    ours = [x.grad.clone()] + [q.grad.clone() for q in block.parameters()]

    torch.manual_seed(4)
    masks = [keep_mask(s, p).float() / (1 - p) for s in ((B, H, Tq, T), (B, Tq, C), (B, Tq, C))]
    x2 = x.detach().clone().requires_grad_()
    for q in block.parameters():
        q.grad = None
    h = block.ln1(x2)
    qkv = h @ block.attn.qkv.weight.T + block.attn.qkv.bias
    q_, k_, v_ = (t.reshape(B, T, H, C // H).transpose(1, 2) for t in qkv.split(C, dim=-1))
    scores = q_ @ k_.transpose(-1, -2) / (C // H) ** 0.5
    scores = (scores + torch.full((T, T), float("-inf")).triu(1))[:, :, rows]
    att = torch.softmax(scores, dim=-1) * masks[0]
    a = (att @ v_).transpose(1, 2).reshape(B, Tq, C) @ block.attn.proj.weight.T + block.attn.proj.bias
    x3 = x2[:, rows] + a * masks[1]
    m = block.mlp[2](F.gelu(block.mlp[0](block.ln2(x3))))
    reference = x3 + m * masks[2]
    reference.square().sum().backward()
    theirs = [x2.grad] + [q.grad for q in block.parameters()]
    torch.testing.assert_close(y, reference, rtol=1e-5, atol=1e-5)
    for a_, b_ in zip(ours, theirs):
        torch.testing.assert_close(a_, b_, rtol=1e-4, atol=1e-5)


def test_dt_without_dropout_trains_through_sdpa_as_before():
    torch.manual_seed(0)
    attn = CausalSelfAttention(16, 2, dropout=0.0).train()
    x = torch.randn(2, 5, 16)
    q, k, v = attn._heads(x)
    expected = attn._merge(F.scaled_dot_product_attention(q, k, v, is_causal=True))
    assert torch.equal(attn(x), expected)


def test_a_dt_checkpoint_saved_before_the_change_gives_the_same_outputs_and_gradients():
    # Written by the code of main at 629aabd (nn.Dropout, dropout inside scaled_dot_product_attention,
    # three separate timestep adds): a 2-layer, 2-head, 16-wide DT with perturbed weights.
    model = load_model(FIXTURES / "dt_checkpoint_v1.pt").eval()
    expected = torch.load(FIXTURES / "dt_checkpoint_v1_expected.pt", weights_only=True)
    i = expected["inputs"]
    states = i["states"].clone().requires_grad_()
    pred = model(states, i["actions"], i["returns_to_go"], i["timesteps"], padding_mask=i["padding_mask"])
    (pred - i["actions"]).square().sum().backward()
    torch.testing.assert_close(pred, expected["actions"], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(states.grad, expected["states_grad"], rtol=1e-5, atol=1e-6)
    for name, param in model.named_parameters():
        torch.testing.assert_close(param.grad, expected["param_grads"][name], rtol=1e-5, atol=1e-6, msg=name)


def test_dt_dropout_modules_are_drwkv_dropouts():
    model = make_model("dt", 5, 3, embed_dim=16, n_layers=1, n_heads=2)
    drops = [m for m in model.modules() if isinstance(m, nn.Dropout)]
    assert drops and all(isinstance(m, Dropout) for m in drops)


@pytest.mark.parametrize("dropout", [0.0, 0.2])
def test_dt_last_block_on_the_output_positions_alone_is_the_full_forward_there(dropout):
    # The backbone computes the last block's queries, projection and MLP at the output positions only;
    # the result there is the full forward's. In training with dropout the masks differ (they are drawn
    # at the smaller shape), so that case compares in eval mode, where dropout is off.
    torch.manual_seed(0)
    model = make_model("dt", 5, 3, embed_dim=32, n_layers=3, n_heads=2, dropout=dropout, context_len=7)
    model.train(dropout == 0.0)
    backbone = model.backbone
    x = torch.randn(3, 21, 32, requires_grad=True)
    for outputs in (slice(1, None, 3), slice(18, None), slice(0, 5)):
        full = backbone(x)
        x_grad, = torch.autograd.grad(full[:, outputs].square().sum(), x)
        part = backbone(x, outputs=outputs)
        part_grad, = torch.autograd.grad(part.square().sum(), x)
        torch.testing.assert_close(part, full[:, outputs], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(part_grad, x_grad, rtol=1e-5, atol=1e-6)


def test_dt_with_dropout_under_bf16_autocast_matches_float32_with_the_same_masks():
    # The masks depend only on torch's generator and the shapes, so the same seed gives fp32 and bf16
    # the same masks: the two training-mode forwards then differ by bf16 rounding alone.
    from drwkv.mixed_precision import autocast_context
    from drwkv.training.trainer import masked_action_loss

    torch.manual_seed(0)
    model = make_model("dt", 11, 3, embed_dim=64, n_layers=2, n_heads=2, dropout=0.1, context_len=10).train()
    g = torch.Generator().manual_seed(1)
    states, actions = torch.randn(8, 10, 11, generator=g), torch.rand(8, 10, 3, generator=g) * 2 - 1
    rtg, timesteps = torch.randn(8, 10, generator=g), torch.randint(0, 90, (8, 1), generator=g) + torch.arange(10)
    mask = torch.ones(8, 10, dtype=torch.bool)
    results = {}
    for precision in ("fp32", "bf16"):
        model.zero_grad(set_to_none=True)
        torch.manual_seed(42)
        with autocast_context(precision):
            predicted = model(states, actions, rtg, timesteps, padding_mask=mask)
            loss = masked_action_loss(predicted, actions, mask)
        loss.backward()
        grads = torch.cat([p.grad.flatten() for p in model.parameters()])
        assert grads.dtype == torch.float32 and torch.isfinite(grads).all()
        results[precision] = predicted.detach().float(), grads
    (out32, g32), (out16, g16) = results["fp32"], results["bf16"]
    assert (out16 - out32).abs().max().item() <= 0.02
    assert ((g16 - g32).norm() / g32.norm()).item() <= 0.03


def test_the_backward_keeps_a_bool_mask_and_gives_the_factors_gradient():
    """The mask is saved as bools (a quarter of a float32 factor's memory) and the gradient is exactly
    grad * factor, as autograd's x * factor would give."""
    import torch

    from drwkv.models.dropout import Dropout

    drop = Dropout(0.3).train()
    x = torch.randn(4, 50, 16, dtype=torch.float64, requires_grad=True)
    saved = []
    with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t) or t, lambda t: t):
        torch.manual_seed(5)
        y = drop(x)
    assert [t.dtype for t in saved] == [torch.bool] and saved[0].shape == x.shape
    factor = saved[0].to(torch.float64) * (1 / 0.7)  # 0, or the scale where kept
    assert torch.equal(y, x.detach() * factor)
    grad = torch.randn_like(y)
    y.backward(grad)
    assert torch.equal(x.grad, grad * factor)
