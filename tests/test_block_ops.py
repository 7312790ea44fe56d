"""The fused block ops against their definitions in plain torch: GroupNorm + SiLU gate
(drwkv.norm_gate) and residual dropout (drwkv.dropout)."""
import pytest
import torch
import torch.nn.functional as F

from drwkv.dropout import residual_dropout
from drwkv.norm_gate import group_norm_gate

GN = torch.ops.drwkv.group_norm_gate_forward.default
RD = torch.ops.drwkv.residual_dropout_forward.default


def gn_inputs(M=37, C=12, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    make = lambda *shape, s=1.0, o=0.0: (torch.randn(*shape, generator=g, dtype=dtype) * s + o).requires_grad_()  # noqa: E731
    return make(M, C, s=3.0, o=1.0), make(M, C, s=2.0), make(C, o=1.0), make(C)


def gn_definition(y, g, weight, bias, groups, eps):
    return F.group_norm(y, groups, weight, bias, eps) * F.silu(g)


@pytest.mark.parametrize("groups", [1, 3, 12])
def test_group_norm_gate_matches_definition_and_gradcheck(groups):
    y, g, w, b = gn_inputs()
    torch.testing.assert_close(group_norm_gate(y, g, w, b, groups, 1e-5), gn_definition(y, g, w, b, groups, 1e-5))
    assert torch.autograd.gradcheck(lambda *a: group_norm_gate(*a, groups, 1e-3), (y, g, w, b))


def test_group_norm_gate_opcheck():
    y, g, w, b = gn_inputs(dtype=torch.float32)
    torch.library.opcheck(GN, (y, g, w, b, 3, 64e-5))


def test_group_norm_gate_float32_at_training_shape_and_threads():
    y, g, w, b = gn_inputs(M=3840, C=128, dtype=torch.float32)
    threads = torch.get_num_threads()
    grads = []
    for n in (1, 2):
        torch.set_num_threads(n)
        try:
            out = group_norm_gate(y, g, w, b, 2, 64e-5)
            grads.append(torch.autograd.grad((out * out.detach().cos()).sum(), (y, g, w, b)))
        finally:
            torch.set_num_threads(threads)
    for a, c in zip(*grads):
        assert torch.equal(a, c)
    ref = gn_definition(y.double(), g.double(), w.double(), b.double(), 2, 64e-5)
    expected = torch.autograd.grad((ref * ref.detach().cos()).sum(), (y, g, w, b))
    torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-5)
    for a, e in zip(grads[0], expected):
        torch.testing.assert_close(a, e, rtol=1e-4, atol=1e-3)


def test_group_norm_gate_under_bf16_autocast_runs_in_float32():
    y, g, w, b = gn_inputs(dtype=torch.float32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = group_norm_gate(y, g.bfloat16(), w, b, 3, 1e-5)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, gn_definition(y, g.bfloat16().float(), w, b, 3, 1e-5))
    out.sum().backward()
    assert y.grad.dtype == torch.float32 and w.grad.dtype == torch.float32


def test_group_norm_gate_falls_back_for_other_dtypes_and_checks_shapes():
    y, g, w, b = gn_inputs(dtype=torch.bfloat16)
    assert group_norm_gate(y, g, w, b, 3, 1e-5).dtype == torch.bfloat16
    y, g, w, b = gn_inputs()
    with pytest.raises(RuntimeError, match="multiple of groups"):
        GN(y, g, w, b, 5, 1e-5)
    with pytest.raises(RuntimeError, match="g must be"):
        GN(y, g[:3], w, b, 3, 1e-5)


# ----------------------------------------------------------------------------------------------------
# Residual dropout
# ----------------------------------------------------------------------------------------------------
def rd_inputs(shape=(8, 30, 64), dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(*shape, generator=g, dtype=dtype).requires_grad_() for _ in range(2))


@pytest.mark.parametrize("p", [0.1, 0.5])
def test_residual_dropout_is_x_plus_a_scaled_bernoulli_mask(p):
    x, out = rd_inputs(shape=(64, 60, 128), dtype=torch.float32)
    torch.manual_seed(0)
    result = residual_dropout(x, out, p, training=True)
    kept = (result - x).detach() != 0
    frac = kept.double().mean().item()
    n = kept.numel()
    assert abs(frac - (1 - p)) < 5 * (p * (1 - p) / n) ** 0.5  # five standard deviations
    torch.testing.assert_close((result - x)[kept], out[kept] / (1 - p))
    # Masks of neighbouring rows and channels are not correlated (the hash mixes the index).
    k = kept.double() - (1 - p)
    assert abs((k[:, 1:] * k[:, :-1]).mean().item()) < 5 * p * (1 - p) / (n**0.5)
    assert abs((k[..., 1:] * k[..., :-1]).mean().item()) < 5 * p * (1 - p) / (n**0.5)
    # The backward recomputes the forward's mask: d result / d out = mask / (1 - p), d result / d x = 1.
    grad_x, grad_out = torch.autograd.grad(result.sum(), (x, out))
    assert torch.equal(grad_x, torch.ones_like(x))
    torch.testing.assert_close(grad_out, kept.float() / (1 - p))


def test_residual_dropout_seeded_by_torch_and_independent_of_threads():
    x, out = rd_inputs(shape=(16, 50, 64), dtype=torch.float32)
    threads = torch.get_num_threads()
    results = []
    for n in (1, 2, 1):
        torch.set_num_threads(n)
        try:
            torch.manual_seed(3)
            results.append(residual_dropout(x, out, 0.1, training=True))
        finally:
            torch.set_num_threads(threads)
    assert torch.equal(results[0], results[1]) and torch.equal(results[0], results[2])
    assert not torch.equal(results[0], residual_dropout(x, out, 0.1, training=True))  # a new seed, a new mask


def test_residual_dropout_eval_or_zero_p_is_the_plain_sum_and_gradcheck():
    x, out = rd_inputs()
    assert torch.equal(residual_dropout(x, out, 0.1, training=False), x + out)
    assert torch.equal(residual_dropout(x, out, 0.0, training=True), x + out)
    x, out = rd_inputs(shape=(2, 3, 5))
    assert torch.autograd.gradcheck(lambda a, b: RD(a, b, 0.3, 12345), (x, out))


def test_residual_dropout_opcheck_autocast_and_fallback():
    x, out = rd_inputs(dtype=torch.float32)
    torch.library.opcheck(RD, (x, out, 0.2, 7))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        result = residual_dropout(x, out.bfloat16(), 0.2, training=True)
    assert result.dtype == torch.float32
    result.sum().backward()
    assert out.grad.dtype == torch.float32
    xb, ob = rd_inputs(dtype=torch.bfloat16)
    assert residual_dropout(xb, ob, 0.2, training=True).dtype == torch.bfloat16
    with pytest.raises(RuntimeError, match="p must be"):
        RD(x, out, 1.0, 0)
