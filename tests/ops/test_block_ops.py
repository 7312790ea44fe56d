"""The fused GroupNorm + SiLU gate (drwkv.ops.norm_gate) against its definition in plain torch."""
import pytest
import torch
import torch.nn.functional as F

from drwkv.ops.norm_gate import group_norm_gate

GN = torch.ops.drwkv.group_norm_gate_forward.default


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


def gn_fake_inputs(mode, changed=None):
    """Fake (traced) y, g, weight, bias of M=6, C=12; ``changed``: name -> other shape or dtype."""
    shapes = {"y": (6, 12), "g": (6, 12), "weight": (12,), "bias": (12,)}
    changed = changed or {}
    with mode:
        return [torch.empty(changed[n] if isinstance(changed.get(n), tuple) else s,
                            dtype=changed[n] if isinstance(changed.get(n), torch.dtype) else torch.float32)
                for n, s in shapes.items()]


@pytest.mark.parametrize("name", ["y", "g", "weight", "bias"])
@pytest.mark.parametrize("change", [(5,), torch.float16, torch.int64])
def test_group_norm_gate_fake_refuses_what_the_kernel_refuses(name, change):
    from torch._subclasses.fake_tensor import FakeTensorMode

    with pytest.raises(RuntimeError):
        GN(*gn_fake_inputs(torch.device("cpu"), {name: change}), 3, 1e-5)
    mode = FakeTensorMode()
    args = gn_fake_inputs(mode, {name: change})
    with mode, pytest.raises(RuntimeError, match=rf"group_norm_gate_forward: {name}\b"):
        GN(*args, 3, 1e-5)


def test_group_norm_gate_fakes_give_the_shapes_and_check_groups():
    from torch._subclasses.fake_tensor import FakeTensorMode

    mode = FakeTensorMode()
    y, g, w, b = gn_fake_inputs(mode)
    backward = torch.ops.drwkv.group_norm_gate_backward.default
    with mode:
        out = GN(y, g, w, b, 3, 1e-5)
        grads = backward(y, g, w, b, 3, 1e-5, torch.empty(6, 12))
        with pytest.raises(RuntimeError, match="group_norm_gate_forward: C = 12 must be a multiple of groups = 5"):
            GN(y, g, w, b, 5, 1e-5)
        with pytest.raises(RuntimeError, match="group_norm_gate_backward: grad_out must have shape"):
            backward(y, g, w, b, 3, 1e-5, torch.empty(6, 11))
    assert out.shape == (6, 12) and [tuple(t.shape) for t in grads] == [(6, 12), (6, 12), (12,), (12,)]
