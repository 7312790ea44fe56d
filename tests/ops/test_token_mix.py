"""The fused token-shift mix (drwkv.ops.token_mix) against its definition written with plain torch ops."""
import pytest
import torch

from drwkv.ops.token_mix import token_mix


def definition(x, prev, mix, lora):
    s = torch.cat([prev.unsqueeze(1), x[:, :-1]], dim=1)
    weight = mix.view(-1, 1, 1, x.shape[-1]) - (0 if lora is None else lora)
    return torch.lerp(s, x, weight)


def inputs(B=3, T=5, C=7, n=4, lora=True, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    make = lambda *shape: torch.randn(*shape, generator=g, dtype=dtype).requires_grad_()  # noqa: E731
    return make(B, T, C), make(B, C), make(n, C), make(n, B, T, C) if lora else None


@pytest.mark.parametrize("lora", [False, True])
def test_matches_definition_and_gradcheck(lora):
    x, prev, mix, l = inputs(lora=lora)
    torch.testing.assert_close(token_mix(x, prev, mix, l), definition(x, prev, mix, l))
    assert torch.autograd.gradcheck(token_mix, (x, prev, mix, l))


@pytest.mark.parametrize("lora", [False, True])
def test_opcheck(lora):
    x, prev, mix, l = inputs(lora=lora, dtype=torch.float32)
    torch.library.opcheck(torch.ops.drwkv.token_mix_forward.default, (x, prev, mix, l))


def test_no_prev_is_a_zero_token_and_t1_step():
    x, prev, mix, l = inputs(T=1)
    torch.testing.assert_close(token_mix(x, None, mix, l), definition(x, torch.zeros_like(prev), mix, l))
    torch.testing.assert_close(token_mix(x, prev, mix, l), definition(x, prev, mix, l))


def test_float32_gradients_match_and_do_not_depend_on_threads():
    x, prev, mix, l = inputs(B=16, T=200, C=64, n=5, dtype=torch.float32)
    threads = torch.get_num_threads()
    grads = []
    for n_threads in (1, 2):
        torch.set_num_threads(n_threads)
        try:
            out = token_mix(x, prev, mix, l)
            grads.append(torch.autograd.grad((out * out.detach().cos()).sum(), (x, prev, mix, l)))
        finally:
            torch.set_num_threads(threads)
    for a, b in zip(*grads):
        assert torch.equal(a, b)
    ref = definition(x, prev, mix, l)
    expected = torch.autograd.grad((ref * ref.detach().cos()).sum(), (x, prev, mix, l))
    for a, b in zip(grads[0], expected):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_non_kernel_dtype_falls_back_to_torch_ops():
    x, prev, mix, l = inputs(dtype=torch.bfloat16)
    out = token_mix(x, prev, mix, l)
    assert out.dtype == torch.bfloat16 and out.shape == (4, 3, 5, 7)


def test_bad_shapes_raise():
    x, prev, mix, l = inputs()
    with pytest.raises(RuntimeError, match="lora must be"):
        token_mix(x, prev, mix, l[:, :2])
    with pytest.raises(RuntimeError, match="prev must be"):
        token_mix(x, prev[:2], mix, l)


def fake_inputs(mode, changed=None, lora=True):
    """Fake (traced) x, prev, mix, lora of B=3, T=5, C=7, n=4; ``changed``: name -> other shape or dtype."""
    shapes = {"x": (3, 5, 7), "prev": (3, 7), "mix": (4, 7), "lora": (4, 3, 5, 7)}
    changed = changed or {}
    with mode:
        args = []
        for name, shape in shapes.items():
            change = changed.get(name)
            if name == "lora" and not lora:
                args.append(None)
                continue
            args.append(torch.empty(change if isinstance(change, tuple) else shape,
                                    dtype=change if isinstance(change, torch.dtype) else torch.float32))
    return args


@pytest.mark.parametrize("name", ["x", "prev", "mix", "lora"])
@pytest.mark.parametrize("change", [(2, 2), torch.float16, torch.int64])
def test_fake_kernel_refuses_what_the_kernel_refuses(name, change):
    from torch._subclasses.fake_tensor import FakeTensorMode

    forward = torch.ops.drwkv.token_mix_forward.default
    real = [t for t in fake_inputs(torch.device("cpu"), {name: change})]
    with pytest.raises(RuntimeError):
        forward(*real)
    mode = FakeTensorMode()
    args = fake_inputs(mode, {name: change})
    with mode, pytest.raises(RuntimeError, match=rf"token_mix_forward: {name}\b"):
        forward(*args)


@pytest.mark.parametrize("lora", [False, True])
def test_fake_kernels_give_the_kernels_shapes(lora):
    from torch._subclasses.fake_tensor import FakeTensorMode

    mode = FakeTensorMode()
    x, prev, mix, l = fake_inputs(mode, lora=lora)
    with mode:
        out = torch.ops.drwkv.token_mix_forward.default(x, prev, mix, l)
        grads = torch.ops.drwkv.token_mix_backward.default(x, prev, mix, l, torch.empty(4, 3, 5, 7))
        with pytest.raises(RuntimeError, match=r"token_mix_backward: grad_out must have shape"):
            torch.ops.drwkv.token_mix_backward.default(x, prev, mix, l, torch.empty(4, 3, 5))
    assert out.shape == (4, 3, 5, 7)
    assert [tuple(g.shape) for g in grads] == [(3, 5, 7), (3, 7), (4, 7), (4, 3, 5, 7) if lora else (0,)]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_inplace_backward_is_the_backward_with_grad_lora_over_grad_out(dtype):
    x, prev, mix, l = (t.detach() for t in inputs(B=3, T=40, C=16, n=5, dtype=dtype))
    grad_out = torch.randn(5, 3, 40, 16, generator=torch.Generator().manual_seed(1), dtype=dtype)
    want = torch.ops.drwkv.token_mix_backward.default(x, prev, mix, l, grad_out)
    buffer = grad_out.clone()
    got = torch.ops.drwkv.token_mix_backward_inplace.default(x, prev, mix, l, buffer)
    assert all(torch.equal(a, b) for a, b in zip(got, want[:3])) and torch.equal(buffer, want[3])


def test_inplace_backward_opcheck_and_refusals():
    x, prev, mix, l = (t.detach() for t in inputs(dtype=torch.float32))
    op = torch.ops.drwkv.token_mix_backward_inplace.default
    torch.library.opcheck(op, (x, prev, mix, l, torch.randn(4, 3, 5, 7)))
    with pytest.raises(RuntimeError, match=r"token_mix_backward_inplace: grad_out must be contiguous"):
        op(x, prev, mix, l, torch.randn(4, 3, 7, 5).transpose(2, 3))
    with pytest.raises(RuntimeError, match=r"token_mix_backward_inplace: grad_out must be \(n,B,T,C\)"):
        op(x, prev, mix, l, torch.randn(4, 3, 5, 6))
