"""The WKV4 C++ op (torch.ops.drwkv.wkv4_*) through drwkv.ops.wkv4, against drwkv/ops/wkv4/reference.py."""
import math

import pytest
import torch

from drwkv import ops
from drwkv.ops import reference

F32_TOL = dict(rtol=1e-4, atol=1e-5)
F64_TOL = dict(rtol=1e-10, atol=1e-12)


def random_state(gen, B, C, dtype=torch.float64):
    """A non-zero state: aa any sign, bb > 0 (it is a sum of exponentials), pp any exponent."""
    aa = torch.randn(B, C, generator=gen, dtype=torch.float64)
    bb = torch.rand(B, C, generator=gen, dtype=torch.float64) + 0.1
    pp = torch.randn(B, C, generator=gen, dtype=torch.float64) * 2
    return torch.stack([aa, bb, pp], dim=1).to(dtype)


def random_inputs(gen, B, T, C, dtype=torch.float64, k_scale=2.0, state=True):
    def randn(*shape, scale=1.0):
        return (torch.randn(*shape, generator=gen, dtype=torch.float64) * scale).to(dtype)

    k, v, w, u = randn(B, T, C, scale=k_scale), randn(B, T, C), randn(C), randn(C)
    return k, v, w, u, (random_state(gen, B, C, dtype) if state else None)


def leaves(tensors):
    return [None if t is None else t.detach().clone().requires_grad_() for t in tensors]


def run_with_grads(fn, inputs, grad_y, grad_state):
    """Calls fn(k, v, w, u, state=...) and back-propagates (grad_y, grad_state); returns outputs and grads."""
    xs = leaves(inputs)
    y, s = fn(*xs[:4], state=xs[4])
    torch.autograd.backward([y, s], [grad_y, grad_state])
    return y.detach(), s.detach(), [None if x is None else x.grad for x in xs]


def compare_with_reference(inputs, gen, tol):
    k, v = inputs[0], inputs[1]
    B, T, C = k.shape
    gy = torch.randn(B, T, C, generator=gen, dtype=torch.float64).to(k.dtype)
    gs = torch.randn(B, 3, C, generator=gen, dtype=torch.float64).to(k.dtype)
    y, s, grads = run_with_grads(ops.wkv4, inputs, gy, gs)
    y_ref, s_ref, grads_ref = run_with_grads(reference.wkv4, inputs, gy, gs)
    torch.testing.assert_close(y, y_ref, **tol)
    torch.testing.assert_close(s, s_ref, **tol)
    for name, g, g_ref in zip(("k", "v", "w", "u", "state"), grads, grads_ref):
        if g_ref is None:
            continue
        # gw and gu are sums over B*T terms: scale the absolute tolerance by the sum's size.
        scale = math.sqrt(B * T) if name in ("w", "u") else 1.0
        torch.testing.assert_close(g, g_ref, rtol=tol["rtol"], atol=tol["atol"] * scale, msg=name)


@pytest.mark.parametrize("with_state", [True, False], ids=["random-state", "zero-state"])
def test_gradcheck_every_input_float64(gen, with_state):
    inputs = random_inputs(gen, 2, 5, 3, state=with_state)
    xs = leaves(inputs)
    if with_state:
        assert torch.autograd.gradcheck(lambda k, v, w, u, s: ops.wkv4(k, v, w, u, state=s), xs)
    else:
        assert torch.autograd.gradcheck(lambda k, v, w, u: ops.wkv4(k, v, w, u), xs[:4])


def test_gradcheck_with_empty_state_as_input(gen):
    """The zero state (pp = -1e38) as a differentiable input: gradients exist and are finite."""
    k, v, w, u, _ = random_inputs(gen, 2, 4, 3)
    state = ops.wkv4_initial_state(2, 3, torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(lambda s: ops.wkv4(k, v, w, u, state=s), (state,))
    y, s = ops.wkv4(k, v, w, u, state=state)
    (y.sum() + s.sum()).backward()
    assert torch.isfinite(state.grad).all()


# T = 260 spans three of the backward's 128-step segments (replayed from checkpoints).
SHAPES = [(1, 1, 1), (1, 1, 128), (2, 7, 5), (3, 16, 64), (1, 40, 65), (4, 9, 131), (2, 3, 200), (5, 12, 33),
          (1, 260, 3)]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "x".join(map(str, s)))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_matches_reference(gen, shape, dtype):
    inputs = random_inputs(gen, *shape, dtype=dtype)
    compare_with_reference(inputs, gen, F64_TOL if dtype == torch.float64 else F32_TOL)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_matches_reference_from_zero_state(gen, dtype):
    inputs = random_inputs(gen, 3, 10, 17, dtype=dtype, state=False)
    compare_with_reference(inputs, gen, F64_TOL if dtype == torch.float64 else F32_TOL)


def test_empty_sequence_keeps_the_state(gen):
    k, v, w, u, state = random_inputs(gen, 2, 0, 5)
    y, s = ops.wkv4(k, v, w, u, state=state)
    assert y.shape == (2, 0, 5)
    assert torch.equal(s, state)


def test_opcheck(gen):
    k, v, w, u, state = leaves(random_inputs(gen, 2, 6, 7))
    torch.library.opcheck(torch.ops.drwkv.wkv4_forward.default, (k, v, w, u, state))
    with torch.no_grad():
        y, s = ops.wkv4(k, v, w, u, state=state)
    args = [t.detach() for t in (k, v, w, u, state)] + [torch.randn_like(y), torch.randn_like(s)]
    torch.library.opcheck(torch.ops.drwkv.wkv4_backward.default, tuple(args))


def test_torch_compile_fullgraph_forward_and_backward(gen):
    inputs = random_inputs(gen, 2, 8, 6, dtype=torch.float32)

    def loss_fn(k, v, w, u, state):
        y, s = ops.wkv4(k * 1.5, v, w, u, state=state)
        return (y * y).sum() + s[:, 0].sum()

    # aot_eager traces through Dynamo (fullgraph: no graph breaks) and AOTAutograd (the fake kernels and
    # the registered backward) without Inductor's C++ code generation, which would dominate the test's time.
    compiled = torch.compile(loss_fn, fullgraph=True, backend="aot_eager")
    xs, xs_eager = leaves(inputs), leaves(inputs)
    loss = compiled(*xs)
    loss_eager = loss_fn(*xs_eager)
    loss.backward()
    loss_eager.backward()
    torch.testing.assert_close(loss, loss_eager)
    for x, x_eager in zip(xs, xs_eager):
        torch.testing.assert_close(x.grad, x_eager.grad)


def test_split_sequence_equals_one_call(gen):
    k, v, w, u, state = leaves(random_inputs(gen, 3, 23, 70))
    y, s = ops.wkv4(k, v, w, u, state=state)
    gy, gs = torch.randn_like(y), torch.randn_like(s)
    torch.autograd.backward([y, s], [gy, gs])
    one_call_grads = [t.grad.clone() for t in (k, v, w, u, state)]
    for t in (k, v, w, u, state):
        t.grad = None

    y1, s1 = ops.wkv4(k[:, :9], v[:, :9], w, u, state=state)
    y2, s2 = ops.wkv4(k[:, 9:], v[:, 9:], w, u, state=s1)  # the gradient flows back through s1
    assert torch.equal(torch.cat([y1, y2], dim=1), y)  # same per-lane arithmetic: bitwise equal
    assert torch.equal(s2, s)
    torch.autograd.backward([y1, y2, s2], [gy[:, :9], gy[:, 9:], gs])
    for name, t, g in zip(("k", "v", "w", "u", "state"), (k, v, w, u, state), one_call_grads):
        torch.testing.assert_close(t.grad, g, **F64_TOL, msg=name)


def test_recurrent_steps_equal_one_call(gen):
    """T = 1 calls under no_grad (the inference step), carrying the state, equal one call."""
    k, v, w, u, _ = random_inputs(gen, 2, 12, 9, dtype=torch.float32)
    with torch.no_grad():
        y, s = ops.wkv4(k, v, w, u)
        state, steps = None, []
        for t in range(12):
            y_t, state = ops.wkv4(k[:, t : t + 1], v[:, t : t + 1], w, u, state=state)
            steps.append(y_t)
    assert torch.equal(torch.cat(steps, dim=1), y)
    assert torch.equal(state, s)


def test_results_do_not_depend_on_thread_count(gen, restore_num_threads):
    # Large enough to run in parallel (the kernel stays on one thread for tiny calls); C = 200 leaves a
    # partial channel block.
    inputs = random_inputs(gen, 7, 40, 200, dtype=torch.float32)
    gy = torch.randn(7, 40, 200, generator=gen)
    gs = torch.randn(7, 3, 200, generator=gen)
    results = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        y, s, grads = run_with_grads(ops.wkv4, inputs, gy, gs)
        results.append([y, s, *grads])
    for name, a, b in zip(("y", "state", "gk", "gv", "gw", "gu", "gstate"), *results):
        assert torch.equal(a, b), name


@pytest.mark.parametrize("w_value", [-20.0, 0.0, 5.0], ids=["decay~1", "decay-e^-1", "decay~0"])
def test_extreme_values_are_finite_and_accurate(gen, w_value):
    """k and u in [-60, 60] (exp(60) overflows nothing here: every exp is max-shifted)."""
    B, T, C = 2, 30, 40
    k = (torch.rand(B, T, C, generator=gen, dtype=torch.float64) * 120 - 60).float()
    v = torch.randn(B, T, C, generator=gen)
    w = torch.full((C,), w_value) + torch.randn(C, generator=gen) * 0.1
    u = (torch.rand(C, generator=gen) * 120 - 60).float()
    gy, gs = torch.randn(B, T, C, generator=gen), torch.randn(B, 3, C, generator=gen)
    y, s, grads = run_with_grads(ops.wkv4, (k, v, w, u, None), gy, gs)
    for name, t in zip(("y", "state", "gk", "gv", "gw", "gu"), (y, s, *grads[:4])):
        assert torch.isfinite(t).all(), name
    # The same inputs in float64 through the reference: the float32 kernel stays accurate.
    y_ref, s_ref, grads_ref = run_with_grads(
        reference.wkv4, [t.double() for t in (k, v, w, u)] + [None], gy.double(), gs.double()
    )
    torch.testing.assert_close(y.double(), y_ref, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(grads[1].double(), grads_ref[1], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(grads[0].double(), grads_ref[0], rtol=1e-3, atol=1e-3)


def test_large_k_with_random_state_gradient_is_finite(gen):
    k, v, w, u, state = random_inputs(gen, 2, 10, 8, dtype=torch.float32, k_scale=40.0)
    state[:, 2] = 60.0
    y, s, grads = run_with_grads(ops.wkv4, (k, v, w, u, state), torch.ones(2, 10, 8), torch.ones(2, 3, 8))
    assert all(torch.isfinite(t).all() for t in (y, s, *grads))


@pytest.mark.slow
def test_long_sequence_t5000(gen):
    """No compile-time length limit; the reference agrees over 5000 steps, gradients included."""
    inputs = random_inputs(gen, 1, 5000, 4, dtype=torch.float64)
    compare_with_reference(inputs, gen, dict(rtol=1e-9, atol=1e-11))


def test_nan_in_gives_nan_out(gen):
    k, v, w, u, state = random_inputs(gen, 2, 10, 5, dtype=torch.float32)
    for name, poison in (("k", k), ("v", v)):
        bad = poison.clone()
        bad[1, 4, 2] = float("nan")
        args = {"k": k, "v": v, "w": w, "u": u}
        args[name] = bad
        y, s = ops.wkv4(args["k"], args["v"], w, u, state=state)
        assert torch.isnan(y[1, 4:, 2]).all(), name  # from the poisoned step on, in that lane
        assert torch.isnan(s[1, 0, 2]), name  # aa (bb does not see v)
        clean = torch.ones_like(y, dtype=torch.bool)
        clean[1, 4:, 2] = False
        assert torch.isfinite(y[clean]).all(), name  # and nowhere else
    bad_w = w.clone()
    bad_w[3] = float("nan")
    y, _ = ops.wkv4(k, v, bad_w, u, state=state)
    assert torch.isnan(y[:, 1:, 3]).all()  # w decays what came before: y_0 does not see it
    bad_state = state.clone()
    bad_state[0, 1, 0] = float("nan")
    y, _ = ops.wkv4(k, v, w, u, state=bad_state)
    assert torch.isnan(y[0, :, 0]).all()


def test_non_contiguous_inputs(gen):
    k, v, w, u, state = random_inputs(gen, 3, 11, 70)
    k_nc = k.transpose(1, 2).contiguous().transpose(1, 2)  # (B,T,C) with strides of (B,C,T)
    v_nc = torch.stack([v, v], dim=-1)[..., 0]
    w_nc = torch.repeat_interleave(w, 2)[::2]
    u_nc = torch.repeat_interleave(u, 3)[1::3]
    state_nc = state.permute(2, 0, 1).contiguous().permute(1, 2, 0)
    assert not any(t.is_contiguous() for t in (k_nc, v_nc, w_nc, u_nc, state_nc))
    gy = torch.randn(3, 70, 11, generator=gen, dtype=torch.float64).transpose(1, 2)  # non-contiguous too
    gs = torch.randn(3, 3, 70, generator=gen, dtype=torch.float64)
    expected = run_with_grads(ops.wkv4, (k, v, w, u, state), gy.contiguous(), gs)
    got = run_with_grads(ops.wkv4, (k_nc, v_nc, w_nc, u_nc, state_nc), gy, gs)
    assert torch.equal(got[0], expected[0]) and torch.equal(got[1], expected[1])
    for g, g_expected in zip(got[2], expected[2]):
        assert torch.equal(g, g_expected)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_precisions_run_in_float32(gen, dtype):
    k, v, w, u, state = random_inputs(gen, 2, 6, 10, dtype=torch.float32)
    y32, s32 = ops.wkv4(k, v, w, u, state=state)
    y, s = ops.wkv4(*(t.to(dtype) for t in (k, v, w, u)), state=state.to(dtype))
    assert y.dtype == dtype and s.dtype == dtype
    # Only the inputs' rounding differs from the float32 call.
    y_rounded, _ = ops.wkv4(*(t.to(dtype).float() for t in (k, v, w, u)), state=state.to(dtype).float())
    torch.testing.assert_close(y, y_rounded.to(dtype))
    assert (y.float() - y32).abs().max() < 0.2


def test_direct_op_calls_reject_bad_input_with_runtime_error(gen):
    """The C++ side checks too: torch.ops calls that bypass drwkv.ops get an error, not a crash."""
    k, v, w, u, state = random_inputs(gen, 2, 4, 3, dtype=torch.float32)
    forward = torch.ops.drwkv.wkv4_forward
    backward = torch.ops.drwkv.wkv4_backward
    bad_calls = {
        "k rank": lambda: forward(k[0], v, w, u, state),
        "v shape": lambda: forward(k, v[:, :2], w, u, state),
        "w shape": lambda: forward(k, v, w[:2], u, state),
        "u rank": lambda: forward(k, v, w, u[None], state),
        "state shape": lambda: forward(k, v, w, u, state[:, :2]),
        "dtype mismatch": lambda: forward(k, v.double(), w, u, state),
        "int tensors": lambda: forward(*(t.int() for t in (k, v, w, u, state))),
        "grad_y shape": lambda: backward(k, v, w, u, state, k[:, :1], state),
        "grad_state dtype": lambda: backward(k, v, w, u, state, k, state.double()),
    }
    for name, call in bad_calls.items():
        with pytest.raises(RuntimeError, match="wkv4"):  # name shows in the traceback on failure
            call()
