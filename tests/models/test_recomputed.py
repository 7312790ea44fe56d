"""The recomputing autograd functions: exact gradients (gradcheck in float64) and bit for bit the plain
composition's values and gradients in float32, including under bf16 autocast where they run there."""
import pytest
import torch
import torch.nn.functional as F

from drwkv.models.recomputed import MixedProjections, ReluSquareLinear, project_token_mix
from drwkv.ops.token_mix import token_mix


def _leaves(gen, dtype, *shapes):
    return [torch.randn(*s, generator=gen, dtype=dtype).requires_grad_() for s in shapes]


def _grads(out, inputs, seed=0):
    outs = [o for o in (out if isinstance(out, tuple) else (out,)) if o is not None]
    g = torch.Generator().manual_seed(seed)
    cotangents = [torch.randn(o.shape, generator=g, dtype=o.dtype) for o in outs]
    return torch.autograd.grad(outs, inputs, cotangents, allow_unused=True)


def test_relu_square_linear_gradcheck(gen):
    x, w = _leaves(gen, torch.float64, (7, 5), (3, 5))
    assert torch.autograd.gradcheck(ReluSquareLinear.apply, (x, w))


@pytest.mark.parametrize("autocast", [False, True])
def test_relu_square_linear_is_the_plain_composition_bit_for_bit(gen, autocast):
    x, w = _leaves(gen, torch.float32, (50, 24), (8, 24))
    with torch.autocast("cpu", torch.bfloat16, enabled=autocast):
        fused = ReluSquareLinear.apply(x * 1.0, w)  # a non-leaf input, as the key Linear's output is
        plain = F.linear(torch.relu(x * 1.0) ** 2, w)
    assert fused.dtype == plain.dtype and torch.equal(fused, plain)
    for a, b in zip(_grads(fused, (x, w)), _grads(plain, (x, w))):
        assert a.dtype == b.dtype and torch.equal(a, b)


def _plain_projections(x, prev, mix, lora, first, rest):
    B, T, C = x.shape
    mixed = token_mix(x, prev, mix, lora).view(-1, B * T, C)
    split = 0 if first is None else 1
    rest_product = None if rest is None else mixed[split] @ rest if rest.dim() == 2 else torch.bmm(mixed[split:], rest)
    return None if first is None else mixed[0] @ first, rest_product


def _projection_inputs(gen, dtype, n, with_lora, first, rest, B=2, T=6, C=4):
    x, prev, mix = _leaves(gen, dtype, (B, T, C), (B, C), (n, C))
    lora = _leaves(gen, dtype, (n, B, T, C))[0] if with_lora else None
    rest_shape = (C, 5) if rest == "mm" else (n - first, C, 5)
    weights = [_leaves(gen, dtype, (C, 3))[0] if first else None, _leaves(gen, dtype, rest_shape)[0] if rest else None]
    return [x, prev, mix, lora, *weights]


# (n, lora, first, rest): v6's time mix, its first mix, a bmm over every slice, and a channel mix's two mms
LAYOUTS = [(5, True, True, True), (1, False, True, False), (4, False, False, True), (3, True, False, True),
           (2, False, True, "mm"), (1, True, False, "mm")]


@pytest.mark.parametrize("n, with_lora, first, rest", LAYOUTS)
def test_mixed_projections_gradcheck(gen, n, with_lora, first, rest):
    inputs = _projection_inputs(gen, torch.float64, n, with_lora, first, rest)
    assert torch.autograd.gradcheck(lambda *a: tuple(o for o in MixedProjections.apply(*a) if o is not None),
                                    tuple(inputs))


@pytest.mark.parametrize("n, with_lora, first, rest", LAYOUTS)
def test_mixed_projections_are_the_plain_composition_bit_for_bit(gen, n, with_lora, first, rest):
    inputs = _projection_inputs(gen, torch.float32, n, with_lora, first, rest, B=3, T=40, C=16)
    leaves = [t for t in inputs if t is not None]
    fused, plain = MixedProjections.apply(*inputs), _plain_projections(*inputs)
    for a, b in zip(fused, plain):
        assert (a is None and b is None) or torch.equal(a, b)
    for a, b in zip(_grads(fused, leaves), _grads(plain, leaves)):
        assert torch.equal(a, b)


def test_mixed_projections_take_transposed_weights_as_autograd_does(gen):
    """Column-major weights (Linear weights' .t(), as a channel mix passes them) get autograd's products."""
    x, prev, mix, wk, wr = _leaves(gen, torch.float32, (2, 30, 16), (2, 16), (2, 16), (24, 16), (16, 16))
    fused = MixedProjections.apply(x, prev, mix, None, wk.t(), wr.t())
    plain = _plain_projections(x, prev, mix, None, wk.t(), wr.t())
    assert all(torch.equal(a, b) for a, b in zip(fused, plain))
    for a, b in zip(_grads(fused, (x, prev, mix, wk, wr)), _grads(plain, (x, prev, mix, wk, wr))):
        assert torch.equal(a, b)


def test_project_token_mix_under_autocast_is_the_plain_composition(gen):
    x, mix, first, rest = _leaves(gen, torch.float32, (2, 10, 8), (5, 8), (8, 4), (4, 8, 8))
    lora = _leaves(gen, torch.float32, (5, 2, 10, 8))[0]
    with torch.autocast("cpu", torch.bfloat16):
        got = project_token_mix(x, None, mix, lora, first, rest)
        want = _plain_projections(x, None, mix, lora, first, rest)
    for a, b in zip(got, want):
        assert a.dtype == torch.bfloat16 and torch.equal(a, b)
