"""WKV5/WKV6 kernels against the per-token reference: values, gradients (every input, the state
included), op registration, torch.compile, state carrying, threads, extreme decays, long sequences,
odd head sizes, non-contiguous inputs and NaN propagation."""
import pytest
import torch

from drwkv import ops
from drwkv.ops import reference
from wkvcheck import assert_matches_reference, assert_outputs_close, values_and_grads

OPS = {"wkv5": (ops.wkv5, reference.wkv5), "wkv6": (ops.wkv6, reference.wkv6)}
RAW_OPS = {"wkv5": torch.ops.drwkv.wkv5_forward.default, "wkv6": torch.ops.drwkv.wkv6_forward.default}


def make_inputs(name, B, T, H, N, dtype=torch.float64, seed=0, w_range=(-3.0, 1.0), state=True):
    """Random (r, k, v, w, u, state) with a non-zero initial state."""
    g = torch.Generator().manual_seed(seed)
    r, k, v = (torch.randn(B, T, H, N, generator=g, dtype=dtype) * 0.5 for _ in range(3))
    w_shape = (B, T, H, N) if name == "wkv6" else (H, N)
    lo, hi = w_range
    w = torch.rand(w_shape, generator=g, dtype=dtype) * (hi - lo) + lo
    u = torch.randn(H, N, generator=g, dtype=dtype) * 0.5
    s = torch.randn(B, H, N, N, generator=g, dtype=dtype) * 0.5 if state else None
    return r, k, v, w, u, s


INPUT_NAMES = ("r", "k", "v", "w", "u", "state")


# ----------------------------------------------------------------------------------------------------
# Gradients: finite differences in float64, every input including a non-zero initial state
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
@pytest.mark.parametrize("shape", [(2, 4, 2, 3), (1, 3, 1, 1), (1, 5, 1, 4)])
def test_gradcheck_every_input(name, shape):
    fn, _ = OPS[name]
    inputs = [t.requires_grad_() for t in make_inputs(name, *shape)]
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
def test_decay_gradient_exact_at_first_and_last_step(name):
    """The decay gradient at the first and last step (which RWKV-LM's CUDA zeroes) with a non-zero
    initial state and a final-state gradient, compared with autograd through the reference."""
    inputs = make_inputs(name, 2, 3, 2, 4, seed=5)
    fn, ref = OPS[name]
    _, _, g_kernel = values_and_grads(fn, inputs)
    _, _, g_ref = values_and_grads(ref, inputs)
    dw, dw_ref = g_kernel[3], g_ref[3]
    if name == "wkv6":
        assert dw[:, 0].abs().max() > 1e-3 and dw[:, -1].abs().max() > 1e-3
    torch.testing.assert_close(dw, dw_ref, rtol=1e-10, atol=1e-12)


# ----------------------------------------------------------------------------------------------------
# Against the reference on many shapes, float32 and float64
# ----------------------------------------------------------------------------------------------------
SHAPES = [
    (1, 1, 1, 1),
    (2, 5, 3, 3),
    (3, 17, 2, 5),
    (2, 9, 1, 7),
    (2, 33, 2, 16),
    (1, 20, 2, 32),
    (2, 12, 2, 64),
    (1, 6, 1, 128),
    (1, 7, 2, 48),
    (2, 3, 1, 24),
]


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "x".join(map(str, s)))
def test_matches_reference(name, dtype, shape):
    fn, ref = OPS[name]
    inputs64 = make_inputs(name, *shape, seed=hash(shape) % 1000)
    rtol = 1e-11 if dtype == torch.float64 else 2e-5
    assert_matches_reference(fn, ref, inputs64, dtype, rtol, rtol * 10, INPUT_NAMES)


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
def test_zero_state_default(name):
    fn, ref = OPS[name]
    r, k, v, w, u, _ = make_inputs(name, 2, 6, 2, 8, state=False)
    y, s = fn(r, k, v, w, u)
    y0, s0 = fn(r, k, v, w, u, torch.zeros(2, 2, 8, 8, dtype=torch.float64))
    y_ref, s_ref = ref(r, k, v, w, u)
    assert torch.equal(y, y0) and torch.equal(s, s0)
    torch.testing.assert_close(y, y_ref)
    torch.testing.assert_close(s, s_ref)


# ----------------------------------------------------------------------------------------------------
# Registration: opcheck and torch.compile
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_opcheck(name, dtype):
    inputs = [t.to(dtype).requires_grad_() for t in make_inputs(name, 2, 5, 2, 4)]
    torch.library.opcheck(RAW_OPS[name], tuple(inputs))


def test_torch_compile_fullgraph_forward_and_backward():
    torch._dynamo.reset()

    def both(r, k, v, w5, w6, u, s):
        y5, s5 = ops.wkv5(r, k, v, w5, u, s)
        y6, s6 = ops.wkv6(r, k, v, w6, u, s5)
        return (y5 * y6).sum() + s6.square().sum()

    r, k, v, w6, u, s = make_inputs("wkv6", 2, 6, 2, 4, dtype=torch.float32)
    w5 = make_inputs("wkv5", 2, 6, 2, 4, dtype=torch.float32)[3]
    args = (r, k, v, w5, w6, u, s)
    eager_in = [t.clone().requires_grad_() for t in args]
    comp_in = [t.clone().requires_grad_() for t in args]
    out_eager = both(*eager_in)
    out_comp = torch.compile(both, fullgraph=True)(*comp_in)
    torch.testing.assert_close(out_comp, out_eager)
    g_eager = torch.autograd.grad(out_eager, eager_in)
    g_comp = torch.autograd.grad(out_comp, comp_in)
    for a, b in zip(g_comp, g_eager):
        torch.testing.assert_close(a, b)


# ----------------------------------------------------------------------------------------------------
# State carrying, recurrent steps, threads
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
def test_split_sequence_equals_one_call_including_gradients(name):
    fn, _ = OPS[name]
    r, k, v, w, u, s0 = make_inputs(name, 2, 11, 2, 6)
    whole = values_and_grads(fn, (r, k, v, w, u, s0))

    def in_two_parts(r, k, v, w, u, s0, cut=4):
        wa, wb = (w[:, :cut], w[:, cut:]) if name == "wkv6" else (w, w)
        ya, sa = fn(r[:, :cut], k[:, :cut], v[:, :cut], wa, u, s0)
        yb, sb = fn(r[:, cut:], k[:, cut:], v[:, cut:], wb, u, sa)  # gradient flows through sa
        return torch.cat([ya, yb], dim=1), sb

    split = values_and_grads(in_two_parts, (r, k, v, w, u, s0))
    torch.testing.assert_close(split[0], whole[0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(split[1], whole[1], rtol=1e-12, atol=1e-12)
    for input_name, a, b in zip(INPUT_NAMES, split[2], whole[2]):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12, msg=f"grad {input_name}")


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
def test_recurrent_steps_equal_one_call(name):
    """T = 1 calls under no_grad (the inference step), carrying the state, equal one call."""
    fn, _ = OPS[name]
    r, k, v, w, u, s = make_inputs(name, 3, 7, 2, 64, dtype=torch.float32)
    y_all, s_all = fn(r, k, v, w, u, s)
    ys = []
    with torch.no_grad():
        for t in range(7):
            wt = w[:, t : t + 1] if name == "wkv6" else w
            y, s = fn(r[:, t : t + 1], k[:, t : t + 1], v[:, t : t + 1], wt, u, s)
            ys.append(y)
    torch.testing.assert_close(torch.cat(ys, dim=1), y_all.detach(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(s, s_all.detach(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
@pytest.mark.parametrize("N", [64, 7])
def test_bitwise_equal_for_one_and_two_threads(name, N):
    fn, _ = OPS[name]
    # 3 x 3 pairs (an uneven split over threads) and enough work (pairs * T * N^2 >= 2^16) for the
    # kernels' parallel path.
    T = 40 if N == 64 else 300
    assert 9 * T * N * N >= 2**16
    inputs = make_inputs(name, 3, T, 3, N, dtype=torch.float32)
    before = torch.get_num_threads()
    try:
        results = []
        for threads in (1, 2):
            torch.set_num_threads(threads)
            results.append(values_and_grads(fn, inputs))
    finally:
        torch.set_num_threads(before)
    (y1, s1, g1), (y2, s2, g2) = results
    assert torch.equal(y1, y2) and torch.equal(s1, s2)
    for a, b in zip(g1, g2):
        assert torch.equal(a, b)


# ----------------------------------------------------------------------------------------------------
# Extreme decays, long sequences, odd head sizes, layouts, NaN
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_extreme_decays_stay_finite_and_exact(name, dtype):
    """w in [-8, 4]: decays from exp(-exp(-8)) ~ 1 - 3e-4 (almost no forgetting over 200 steps) to
    exp(-exp(4)) ~ 2e-24 (everything forgotten at once), including the end points."""
    fn, ref = OPS[name]
    inputs = list(make_inputs(name, 2, 200, 2, 16, w_range=(-8.0, 4.0)))
    w = inputs[3]
    w.view(-1)[0], w.view(-1)[1] = -8.0, 4.0
    y, s, grads = got = values_and_grads(fn, [t.to(dtype) for t in inputs])
    for t in (y, s, *grads):
        assert torch.isfinite(t).all()
    rtol = 1e-10 if dtype == torch.float64 else 1e-4
    assert_outputs_close(got, values_and_grads(ref, inputs), rtol, rtol * 10, INPUT_NAMES)


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
def test_long_sequence_T5000(name):
    fn, ref = OPS[name]
    inputs = make_inputs(name, 1, 5000, 2, 3, w_range=(-6.0, 0.0))
    assert_matches_reference(fn, ref, inputs, torch.float64, 1e-10, 1e-9, INPUT_NAMES)


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
@pytest.mark.parametrize("N", [1, 3, 5, 7, 9, 15, 17, 33])
def test_odd_head_sizes(name, N):
    fn, ref = OPS[name]
    inputs = make_inputs(name, 2, 5, 2, N, seed=N)
    y, s, grads = values_and_grads(fn, inputs)
    y_ref, s_ref, g_ref = values_and_grads(ref, inputs)
    torch.testing.assert_close(y, y_ref)
    torch.testing.assert_close(s, s_ref)
    for a, b in zip(grads, g_ref):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
def test_non_contiguous_inputs(name):
    fn, _ = OPS[name]
    B, T, H, N = 2, 6, 3, 8
    contiguous = make_inputs(name, B, T, H, N)

    def scrambled(t):
        # Same values, transposed storage: (B,T,H,N) stored as (B,H,T,N), states as (B,H,j,i).
        if t.dim() == 4 and t.shape == (B, T, H, N):
            return t.transpose(1, 2).contiguous().transpose(1, 2)
        if t.dim() == 4:
            return t.transpose(2, 3).contiguous().transpose(2, 3)
        return t.t().contiguous().t()

    views = [scrambled(t) for t in contiguous]
    assert not any(t.is_contiguous() for t in views)
    y, s, grads = values_and_grads(fn, views)
    y_c, s_c, grads_c = values_and_grads(fn, contiguous)
    assert torch.equal(y, y_c) and torch.equal(s, s_c)
    for a, b in zip(grads, grads_c):
        assert torch.equal(a, b)
    # strided slices (every other token) too
    r, k, v, w, u, st = make_inputs(name, B, 2 * T, H, N)
    w_sl = w[:, ::2] if name == "wkv6" else w
    y_sl, _ = fn(r[:, ::2], k[:, ::2], v[:, ::2], w_sl, u, st)
    w_c = w_sl.contiguous()
    y_ref, _ = fn(r[:, ::2].contiguous(), k[:, ::2].contiguous(), v[:, ::2].contiguous(), w_c, u, st)
    assert torch.equal(y_sl, y_ref)


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
@pytest.mark.parametrize("where", ["r", "k", "v", "w", "state"])
def test_nan_in_gives_nan_out(name, where):
    fn, _ = OPS[name]
    inputs = dict(zip(INPUT_NAMES, make_inputs(name, 2, 5, 2, 4, dtype=torch.float32)))
    t = inputs[where]
    if where == "w" and name == "wkv5":
        t[0, 1] = float("nan")  # head 0
    elif where == "state":
        t[0, 0, 1, 2] = float("nan")  # batch 0, head 0
    else:
        t[0, 1, 0, 1] = float("nan")  # batch 0, step 1, head 0
    y, s = fn(*inputs.values())
    assert torch.isnan(y).any() or torch.isnan(s).any()
    if where in ("r",):
        assert torch.isnan(y[0, 1, 0]).all()
    if where in ("k", "v", "w", "state"):
        assert torch.isnan(s[0, 0]).any()
    # untouched pairs stay finite (batch 1, head 1 never sees the NaN)
    assert torch.isfinite(y[1, :, 1]).all() and torch.isfinite(s[1, 1]).all()


@pytest.mark.parametrize("name", ["wkv5", "wkv6"])
def test_empty_sequence_returns_initial_state(name):
    fn, _ = OPS[name]
    r, k, v, w, u, s = make_inputs(name, 2, 0, 2, 4)
    y, s_out = fn(r, k, v, w, u, s)
    assert y.shape == (2, 0, 2, 4)
    assert torch.equal(s_out, s)
