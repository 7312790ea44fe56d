"""What the WKV5/6 and WKV7 op tests share: values and gradients of one op call under a random linear loss
of both outputs, compared with the float64 reference at a tolerance scaled to the reference's magnitude."""
from __future__ import annotations

import torch


def values_and_grads(fn, inputs, seed=1):
    """(y, s) and the gradients of a random linear loss of both outputs w.r.t. every input."""
    leaves = [t.detach().clone().requires_grad_() for t in inputs]
    y, s = fn(*leaves)
    g = torch.Generator().manual_seed(seed)
    gy = torch.randn(y.shape, generator=g, dtype=torch.float64).to(y.dtype)
    gs = torch.randn(s.shape, generator=g, dtype=torch.float64).to(s.dtype)
    # T = 0 leaves the token inputs out of the graph: their gradients are zeros.
    grads = torch.autograd.grad((y * gy).sum() + (s * gs).sum(), leaves, allow_unused=True,
                                materialize_grads=True)
    return y.detach(), s.detach(), grads


def assert_close_scaled(actual, expected, rtol, what):
    """Compare with a tolerance relative to the expected tensor's magnitude (sums of many terms)."""
    expected = expected.to(actual.dtype)
    assert actual.shape == expected.shape, f"{what}: shape {tuple(actual.shape)} vs {tuple(expected.shape)}"
    if expected.numel() == 0:
        return
    scale = expected.abs().max().item() + 1e-30
    err = (actual - expected).abs().max().item()
    assert err <= rtol * scale, f"{what}: max error {err:.3g} vs scale {scale:.3g}"


def assert_outputs_close(got, want, rtol, grad_rtol, input_names):
    """Two ``values_and_grads`` results: y and the state within ``rtol``, every input's gradient (named by
    ``input_names``) within ``grad_rtol``, each relative to ``want``'s magnitude."""
    (y, s, grads), (y_ref, s_ref, g_ref) = got, want
    assert_close_scaled(y, y_ref, rtol, "y")
    assert_close_scaled(s, s_ref, rtol, "state")
    for name, g, gr in zip(input_names, grads, g_ref):
        assert_close_scaled(g, gr, grad_rtol, f"grad {name}")


def assert_matches_reference(op, reference, inputs64, dtype, rtol, grad_rtol, input_names):
    """``op`` on the float64 inputs cast to ``dtype`` against ``reference`` in float64; every result of
    ``op`` in ``dtype``."""
    want = values_and_grads(reference, inputs64)
    got = values_and_grads(op, [t.to(dtype) for t in inputs64])
    y, s, grads = got
    assert y.dtype == dtype and s.dtype == dtype and all(g.dtype == dtype for g in grads)
    assert_outputs_close(got, want, rtol, grad_rtol, input_names)
