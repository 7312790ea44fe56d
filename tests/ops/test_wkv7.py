"""WKV7 kernel against the per-token reference: values and gradients (every input, the state included,
over several backward chunks), registration (opcheck, torch.compile, autocast), state carrying,
threads, extreme decays, head sizes, layouts, and bad input (shapes, dtypes, non-finite values)."""
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drwkv import ops
from drwkv.ops.wkv7 import reference
from wkvcheck import assert_matches_reference, assert_outputs_close, values_and_grads

RAW = torch.ops.drwkv.wkv7_forward.default
INPUT_NAMES = ("r", "w", "k", "v", "a", "b", "state")


def make_inputs(B, T, H, N, dtype=torch.float64, seed=0, w_range=(-3.0, 1.0), state=True, iclr=1.0):
    """Random (r, w, k, v, a, b, state) shaped as RWKV-7 uses them: a = -kk, b = kk * iclr with kk a
    unit vector per head, and a non-zero initial state."""
    g = torch.Generator().manual_seed(seed)
    r, k, v = (torch.randn(B, T, H, N, generator=g, dtype=dtype) * 0.5 for _ in range(3))
    lo, hi = w_range
    w = torch.rand(B, T, H, N, generator=g, dtype=dtype) * (hi - lo) + lo
    kk = torch.nn.functional.normalize(torch.randn(B, T, H, N, generator=g, dtype=dtype), dim=-1)
    a, b = -kk, kk * torch.rand(B, T, H, N, generator=g, dtype=dtype) * iclr
    s = torch.randn(B, H, N, N, generator=g, dtype=dtype) * 0.5 if state else None
    return r, w, k, v, a, b, s


# ----------------------------------------------------------------------------------------------------
# Gradients: finite differences in float64, every input including a non-zero initial state
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(2, 4, 2, 3), (1, 3, 1, 1), (1, 6, 1, 4), (1, 2, 1, 16)])
def test_gradcheck_every_input(shape):
    inputs = [t.requires_grad_() for t in make_inputs(*shape)]
    assert torch.autograd.gradcheck(ops.wkv7, inputs, eps=1e-6, atol=1e-7, rtol=1e-5)


def test_gradcheck_across_backward_chunks():
    """T = 150 spans three of the backward's 64-step chunks (checkpoints, recompute, chunk borders)."""
    inputs = [t.requires_grad_() for t in make_inputs(1, 150, 1, 2, w_range=(-2.0, 0.0))]
    assert torch.autograd.gradcheck(ops.wkv7, inputs, eps=1e-6, atol=1e-7, rtol=1e-5, fast_mode=True)


# ----------------------------------------------------------------------------------------------------
# Against the reference on many shapes, float32 and float64
# ----------------------------------------------------------------------------------------------------
SHAPES = [
    (1, 1, 1, 1),
    (2, 5, 3, 3),
    (3, 17, 2, 5),
    (2, 33, 2, 16),
    (1, 20, 2, 32),
    (2, 12, 2, 64),
    (1, 6, 1, 128),
    (1, 7, 2, 48),
    (1, 130, 1, 64),  # three backward chunks
]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "x".join(map(str, s)))
def test_matches_reference(dtype, shape):
    rtol = 1e-11 if dtype == torch.float64 else 3e-5
    inputs = make_inputs(*shape, seed=sum(shape))
    assert_matches_reference(ops.wkv7, reference.wkv7, inputs, dtype, rtol, rtol * 10, INPUT_NAMES)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(B=st.integers(1, 3), T=st.integers(0, 80), H=st.integers(1, 3), N=st.sampled_from([1, 2, 5, 8, 16, 32]),
       w_lo=st.floats(-8.0, 0.0), iclr=st.floats(0.0, 1.0), seed=st.integers(0, 2**16))
def test_fuzz_against_reference(B, T, H, N, w_lo, iclr, seed):
    """Random shapes (T = 0 included), decays from near 1 to near 0, removal strengths 0..1."""
    inputs = make_inputs(B, T, H, N, seed=seed, w_range=(w_lo, w_lo + 4.0), iclr=iclr)
    assert_matches_reference(ops.wkv7, reference.wkv7, inputs, torch.float64, 1e-10, 1e-9, INPUT_NAMES)


def test_zero_state_default():
    r, w, k, v, a, b, _ = make_inputs(2, 6, 2, 8, state=False)
    y, s = ops.wkv7(r, w, k, v, a, b)
    y0, s0 = ops.wkv7(r, w, k, v, a, b, torch.zeros(2, 2, 8, 8, dtype=torch.float64))
    y_ref, s_ref = reference.wkv7(r, w, k, v, a, b)
    assert torch.equal(y, y0) and torch.equal(s, s0)
    torch.testing.assert_close(y, y_ref)
    torch.testing.assert_close(s, s_ref)


# ----------------------------------------------------------------------------------------------------
# Registration: opcheck, torch.compile, autocast
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_opcheck(dtype):
    inputs = [t.to(dtype).requires_grad_() for t in make_inputs(2, 5, 2, 4)]
    torch.library.opcheck(RAW, tuple(inputs))


def test_torch_compile_fullgraph_forward_and_backward():
    torch._dynamo.reset()

    def twice(r, w, k, v, a, b, s):
        y1, s1 = ops.wkv7(r, w, k, v, a, b, s)
        y2, s2 = ops.wkv7(r, w, k, v, a, b, s1)
        return (y1 * y2).sum() + s2.square().sum()

    args = make_inputs(2, 6, 2, 4, dtype=torch.float32)
    eager_in = [t.clone().requires_grad_() for t in args]
    comp_in = [t.clone().requires_grad_() for t in args]
    out_eager = twice(*eager_in)
    out_comp = torch.compile(twice, fullgraph=True)(*comp_in)
    torch.testing.assert_close(out_comp, out_eager)
    for a, b in zip(torch.autograd.grad(out_comp, comp_in), torch.autograd.grad(out_eager, eager_in)):
        torch.testing.assert_close(a, b)


def test_autocast_bf16_runs_in_float32():
    """Under CPU bf16 autocast, bf16 and float32 inputs mix; the op runs in float32 and returns float32,
    and gradients come back in each input's dtype."""
    inputs = [t.to(torch.float32) for t in make_inputs(1, 5, 1, 8)]
    mixed = [t.to(torch.bfloat16) if i in (0, 2, 3) else t for i, t in enumerate(inputs)]
    leaves = [t.clone().requires_grad_() for t in mixed]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y, s = ops.wkv7(*leaves)
    assert y.dtype == torch.float32 and s.dtype == torch.float32
    y32, _ = ops.wkv7(*[t.float() for t in mixed])
    torch.testing.assert_close(y, y32)
    grads = torch.autograd.grad(y.sum(), leaves)
    assert [g.dtype for g in grads] == [t.dtype for t in mixed]


def test_half_precision_inputs_computed_in_float32():
    inputs = [t.to(torch.bfloat16) for t in make_inputs(1, 4, 1, 8)]
    y, s = ops.wkv7(*inputs)
    y32, s32 = ops.wkv7(*[t.float() for t in inputs])
    assert y.dtype == torch.bfloat16 and torch.equal(y, y32.to(torch.bfloat16))
    assert torch.equal(s, s32.to(torch.bfloat16))


# ----------------------------------------------------------------------------------------------------
# State carrying, recurrent steps, threads
# ----------------------------------------------------------------------------------------------------
def test_split_sequence_equals_one_call_including_gradients():
    inputs = make_inputs(2, 11, 2, 6)
    whole = values_and_grads(ops.wkv7, inputs)

    def in_two_parts(r, w, k, v, a, b, s0, cut=4):
        first = [x[:, :cut] for x in (r, w, k, v, a, b)]
        second = [x[:, cut:] for x in (r, w, k, v, a, b)]
        ya, sa = ops.wkv7(*first, s0)
        yb, sb = ops.wkv7(*second, sa)  # the gradient flows through sa
        return torch.cat([ya, yb], dim=1), sb

    split = values_and_grads(in_two_parts, inputs)
    torch.testing.assert_close(split[0], whole[0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(split[1], whole[1], rtol=1e-12, atol=1e-12)
    for name, a, b in zip(INPUT_NAMES, split[2], whole[2]):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12, msg=f"grad {name}")


def test_recurrent_steps_equal_one_call():
    """T = 1 calls under no_grad (the inference step), carrying the state, equal one call."""
    inputs = make_inputs(3, 7, 2, 64, dtype=torch.float32)
    y_all, s_all = ops.wkv7(*inputs)
    s, ys = inputs[-1], []
    with torch.no_grad():
        for t in range(7):
            y, s = ops.wkv7(*(x[:, t:t + 1] for x in inputs[:-1]), s)
            ys.append(y)
    torch.testing.assert_close(torch.cat(ys, dim=1), y_all, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(s, s_all, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("N", [64, 7])
def test_bitwise_equal_for_one_and_two_threads(N):
    # 3 x 3 pairs (an uneven split over threads), enough work for the parallel path, and (T = 100 > 64)
    # more than one backward chunk.
    T = 100 if N == 64 else 1400
    assert 9 * T * N * N >= 2**16
    inputs = make_inputs(3, T, 3, N, dtype=torch.float32, w_range=(-3.0, -0.5))
    before = torch.get_num_threads()
    try:
        results = []
        for threads in (1, 2):
            torch.set_num_threads(threads)
            results.append(values_and_grads(ops.wkv7, inputs))
    finally:
        torch.set_num_threads(before)
    for a, b in zip([results[0][0], results[0][1], *results[0][2]], [results[1][0], results[1][1], *results[1][2]]):
        assert torch.equal(a, b)


# ----------------------------------------------------------------------------------------------------
# Extreme decays, long sequences, layouts
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_extreme_decays_stay_finite_and_exact(dtype):
    """w in [-8, 4] (d from 1 - 3e-4 to 2e-24), plus w = 60 and 200, where exp(w) overflows float32 and d
    is 0: the kernel never divides by d, and the decay gradient -exp(w - exp(w)) stays finite."""
    inputs = list(make_inputs(2, 200, 2, 16, w_range=(-8.0, 4.0)))
    w = inputs[1]
    w.view(-1)[:4] = torch.tensor([-8.0, 4.0, 60.0, 200.0], dtype=w.dtype)
    y, s, grads = got = values_and_grads(ops.wkv7, [t.to(dtype) for t in inputs])
    for t in (y, s, *grads):
        assert torch.isfinite(t).all()
    rtol = 1e-10 if dtype == torch.float64 else 1e-4
    assert_outputs_close(got, values_and_grads(reference.wkv7, inputs), rtol, rtol * 10, INPUT_NAMES)


def test_long_sequence_T5000():
    """T = 5000: 128-step backward chunks (the chunk grows as sqrt(T)) and 40 checkpoints."""
    inputs = make_inputs(1, 5000, 2, 3, w_range=(-6.0, 0.0))
    assert_matches_reference(ops.wkv7, reference.wkv7, inputs, torch.float64, 1e-10, 1e-9, INPUT_NAMES)


def test_non_contiguous_inputs():
    B, T, H, N = 2, 6, 3, 8
    contiguous = make_inputs(B, T, H, N)

    def scrambled(t):  # same values, other storage order: (B,T,H,N) as (B,H,T,N), states as (B,H,j,i)
        if t.shape == (B, T, H, N):
            return t.transpose(1, 2).contiguous().transpose(1, 2)
        return t.transpose(2, 3).contiguous().transpose(2, 3)

    views = [scrambled(t) for t in contiguous]
    assert not any(t.is_contiguous() for t in views)
    y, s, grads = values_and_grads(ops.wkv7, views)
    y_c, s_c, grads_c = values_and_grads(ops.wkv7, contiguous)
    assert torch.equal(y, y_c) and torch.equal(s, s_c)
    for a, b in zip(grads, grads_c):
        assert torch.equal(a, b)


def test_empty_sequence_returns_initial_state():
    inputs = make_inputs(2, 0, 2, 4)
    y, s = ops.wkv7(*inputs)
    assert y.shape == (2, 0, 2, 4)
    assert torch.equal(s, inputs[-1])


# ----------------------------------------------------------------------------------------------------
# Bad input: one-line errors that name the argument
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("where", INPUT_NAMES)
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_input_is_refused_naming_it(where, bad):
    inputs = dict(zip(INPUT_NAMES, make_inputs(2, 5, 2, 4, dtype=torch.float32)))
    inputs[where].view(-1)[3] = bad
    for fn in (ops.wkv7, RAW):
        with pytest.raises(ValueError, match=rf"^wkv7: {where} has a non-finite value \(NaN or infinity\)$"):
            fn(*inputs.values())


@pytest.mark.parametrize("where", INPUT_NAMES)
def test_wrong_shape_is_refused_naming_it(where):
    inputs = dict(zip(INPUT_NAMES, make_inputs(2, 5, 2, 4)))
    inputs[where] = inputs[where][..., :3]
    # r sets (B,T,H,N): a narrowed r makes w the first argument that disagrees with it.
    expected = r"w must be \(B,T,H,N\) like r" if where == "r" else f"{where} must be"
    for fn in (ops.wkv7, RAW):
        with pytest.raises(ValueError, match=f"^wkv7: {expected}") as info:
            fn(*inputs.values())
        assert "\n" not in str(info.value).strip()


def test_wrong_rank_and_dtype_are_refused():
    inputs = list(make_inputs(2, 5, 2, 4))
    with pytest.raises(ValueError, match=r"^wkv7: r must be \(B,T,H,N\), got \(5, 2, 4\)"):
        ops.wkv7(inputs[0][0], *inputs[1:])
    with pytest.raises(TypeError, match="^wkv7: k has dtype torch.float32 but r has torch.float64"):
        ops.wkv7(inputs[0], inputs[1], inputs[2].float(), *inputs[3:])
    with pytest.raises(TypeError, match="^wkv7: a must be float32, float64, float16 or bfloat16, got torch.int64"):
        ops.wkv7(*inputs[:4], inputs[4].long(), *inputs[5:])
    with pytest.raises(TypeError, match="^wkv7: b must be a torch.Tensor, got list"):
        ops.wkv7(*inputs[:5], [1.0], inputs[6])
    with pytest.raises(TypeError, match="wkv7: k has dtype Float but r has Double"):
        RAW(inputs[0], inputs[1], inputs[2].float(), *inputs[3:])


@pytest.mark.parametrize("where", INPUT_NAMES)
def test_fake_kernels_refuse_what_the_kernel_refuses(where):
    """Tracing (FakeTensorMode, as torch.compile and opcheck use) refuses a wrong shape or dtype, naming
    the argument; a correct call gives the kernel's output shapes."""
    from torch._subclasses.fake_tensor import FakeTensorMode

    inputs = make_inputs(2, 5, 2, 4, dtype=torch.float32)
    with FakeTensorMode() as mode:
        fake = [mode.from_tensor(t) for t in inputs]
        y, s = RAW(*fake)
        assert y.shape == (2, 5, 2, 4) and s.shape == (2, 2, 4, 4)
        index = INPUT_NAMES.index(where)
        for bad in (fake[index][..., :3], fake[index].to(torch.float16)):
            changed = list(fake)
            changed[index] = bad
            # r sets (B,T,H,N): a narrowed r makes w the first argument that disagrees with it.
            named = "(r|w)" if where == "r" else where
            with pytest.raises(RuntimeError, match=rf"wkv7_forward: {named}\b"):
                RAW(*changed)
        grads = (torch.empty(2, 5, 2, 4), torch.empty(2, 2, 4, 3))
        with pytest.raises(RuntimeError, match="wkv7_backward: grad_state must have shape"):
            torch.ops.drwkv.wkv7_backward.default(*fake, *grads)
