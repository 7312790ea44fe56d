"""Property-based fuzz of bad input to drwkv.ops.wkv4/5/6: a clear ValueError or TypeError, never a crash.

Each example starts from a valid call and corrupts it (a non-tensor, a wrong rank or size, a mismatched or
non-float dtype, a non-dense layout, a non-CPU device via ``meta`` tensors, a state of the wrong shape).
The checks run in Python before any kernel, so the error must name the op and the corrupted argument.
"""
import re

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drwkv import ops

OPS = {
    # op: (function, argument names in call order, shape of each argument from the dimensions)
    "wkv4": (
        ops.wkv4,
        ("k", "v", "w", "u", "state"),
        lambda B, T, H, N: {"k": (B, T, H), "v": (B, T, H), "w": (H,), "u": (H,), "state": (B, 3, H)},
    ),
    "wkv5": (
        ops.wkv5,
        ("r", "k", "v", "w", "u", "state"),
        lambda B, T, H, N: {
            "r": (B, T, H, N), "k": (B, T, H, N), "v": (B, T, H, N),
            "w": (H, N), "u": (H, N), "state": (B, H, N, N),
        },
    ),
    "wkv6": (
        ops.wkv6,
        ("r", "k", "v", "w", "u", "state"),
        lambda B, T, H, N: {
            "r": (B, T, H, N), "k": (B, T, H, N), "v": (B, T, H, N),
            "w": (B, T, H, N), "u": (H, N), "state": (B, H, N, N),
        },
    ),
}

FLOAT_DTYPES = [torch.float32, torch.float64, torch.float16, torch.bfloat16]
NON_FLOAT_DTYPES = [torch.int32, torch.int64, torch.int8, torch.uint8, torch.bool, torch.complex64]
NON_TENSORS = [None, 0, 1.5, "k", [1.0, 2.0], (3,), np.ones(3, dtype=np.float32)]


def corrupt_shape(shape, draw):
    """A different shape: one more or one fewer dimension, or one size changed."""
    kind = draw(st.sampled_from(["add_dim", "drop_dim", "resize"]))
    if kind == "add_dim":
        where = draw(st.integers(0, len(shape)))
        return shape[:where] + (draw(st.integers(1, 3)),) + shape[where:]
    if kind == "drop_dim":
        where = draw(st.integers(0, len(shape) - 1))
        return shape[:where] + shape[where + 1 :]
    where = draw(st.integers(0, len(shape) - 1))
    size = draw(st.integers(0, 6).filter(lambda s: s != shape[where]))
    return shape[:where] + (size,) + shape[where + 1 :]


@st.composite
def bad_calls(draw, op_name):
    """(op name, function, kwargs, corrupted argument, expected exception type)."""
    fn, names, shapes_of = OPS[op_name]
    B, T, H, N = (draw(st.integers(1, 4)) for _ in range(4))
    dtype = draw(st.sampled_from(FLOAT_DTYPES))
    shapes = shapes_of(B, T, H, N)
    # A state of the right shape need not be passed (None means the zero state); it can still be corrupted.
    with_state = draw(st.booleans())
    args = {name: torch.randn(shapes[name]).to(dtype) for name in names if name != "state" or with_state}
    target = draw(st.sampled_from(names))
    kind = draw(
        st.sampled_from(["non_tensor", "shape", "dtype_mismatch", "non_float", "layout", "meta", "all_meta"])
    )
    expected = TypeError if kind in ("non_tensor", "dtype_mismatch", "non_float", "layout") else ValueError
    if kind == "non_tensor":
        value = draw(st.sampled_from(NON_TENSORS))
        if value is None and target == "state":
            value = 0  # state=None is valid: the zero state
        args[target] = value
    elif kind == "shape":
        args[target] = torch.randn(corrupt_shape(shapes[target], draw)).to(dtype)
    elif kind == "dtype_mismatch":
        other = draw(st.sampled_from([d for d in FLOAT_DTYPES if d != dtype]))
        args[target] = torch.randn(shapes[target]).to(other)
    elif kind == "non_float":
        args[target] = torch.zeros(shapes[target], dtype=draw(st.sampled_from(NON_FLOAT_DTYPES)))
    elif kind == "layout":
        args[target] = torch.randn(shapes[target]).to(dtype).to_sparse()
    elif kind == "meta":
        args[target] = torch.empty(shapes[target], dtype=dtype, device="meta")
    else:  # every tensor on the meta device: the check must not rely on comparing devices
        args = {name: torch.empty(shapes[name], dtype=dtype, device="meta") for name in names}
        target = names[0]  # the first argument checked is the one named
    return op_name, fn, args, target, expected


def call(fn, names, args):
    positional = [args[name] for name in names if name != "state"]
    return fn(*positional, state=args.get("state"))


def assert_clear_error(op_name, fn, args, target, expected):
    names = OPS[op_name][1]
    with pytest.raises((ValueError, TypeError)) as info:
        call(fn, names, args)
    message = str(info.value)
    assert info.type is expected, f"{info.type.__name__}: {message}"
    assert message.startswith(f"{op_name}: "), message
    assert re.search(rf"\b{target}\b", message), message


FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(bad_calls("wkv4"))
def test_wkv4_bad_input(case):
    assert_clear_error(*case)


@FUZZ
@given(bad_calls("wkv5"))
def test_wkv5_bad_input(case):
    assert_clear_error(*case)


@FUZZ
@given(bad_calls("wkv6"))
def test_wkv6_bad_input(case):
    assert_clear_error(*case)


@settings(max_examples=60, deadline=None)
@given(op_name=st.sampled_from(sorted(OPS)), data=st.data())
def test_several_corruptions_at_once(op_name, data):
    """Stacked corruptions still end in ValueError/TypeError naming the op."""
    fn, names, _ = OPS[op_name]
    _, _, args, first, _ = data.draw(bad_calls(op_name))
    for _ in range(data.draw(st.integers(1, 3))):
        _, _, more, target, _ = data.draw(bad_calls(op_name))
        # Stack onto the other arguments only, and never a bare change of dtype: two dtype changes can
        # cancel out (an fp16 `u` stacked onto fp16 inputs is a valid call), so the first corruption stays.
        if target == first or target not in more:
            continue
        new, old = more[target], args.get(target)
        if (isinstance(new, torch.Tensor) and isinstance(old, torch.Tensor) and new.shape == old.shape
                and new.layout == old.layout and new.device == old.device):
            continue
        args[target] = new
    with pytest.raises((ValueError, TypeError)) as info:
        call(fn, names, args)
    assert str(info.value).startswith(f"{op_name}: ")


@pytest.mark.parametrize("op_name", sorted(OPS))
def test_valid_calls_are_not_rejected(op_name):
    """The fuzz's starting point is valid: the same construction, uncorrupted, runs."""
    fn, names, shapes_of = OPS[op_name]
    shapes = shapes_of(2, 3, 2, 4)
    args = {name: torch.randn(shapes[name]) for name in names if name != "state"}
    y, state = call(fn, names, args)
    assert y.shape == shapes["v"] and state.shape == shapes["state"]


# --- the fake kernels (what torch.compile and opcheck trace with) check the same contract -------------
RAW = {name: (getattr(torch.ops.drwkv, f"{name}_forward").default,
              getattr(torch.ops.drwkv, f"{name}_backward").default) for name in OPS}


def fake_args(op_name, dtype=torch.float32, **changed):
    """Fake tensors for every argument of the raw forward op (``changed``: name -> other shape or dtype)."""
    from torch._subclasses.fake_tensor import FakeTensorMode

    _, names, shapes_of = OPS[op_name]
    shapes = shapes_of(2, 3, 2, 4)
    mode = FakeTensorMode()
    with mode:
        args = []
        for name in names:
            change = changed.get(name)
            shape = change if isinstance(change, tuple) else shapes[name]
            args.append(torch.empty(shape, dtype=change if isinstance(change, torch.dtype) else dtype))
    return mode, args, shapes


@pytest.mark.parametrize("op_name", sorted(OPS))
def test_fake_kernels_give_the_kernels_shapes(op_name):
    forward, backward = RAW[op_name]
    for dtype in (torch.float32, torch.float64):
        mode, args, shapes = fake_args(op_name, dtype)
        with mode:
            y, state = forward(*args)
            grads = backward(*args, torch.empty(shapes["v"], dtype=dtype),
                             torch.empty(shapes["state"], dtype=dtype))
        assert y.shape == shapes["v"] and state.shape == shapes["state"] and y.dtype == state.dtype == dtype
        assert [tuple(g.shape) for g in grads] == [tuple(a.shape) for a in args]


@pytest.mark.parametrize("op_name", sorted(OPS))
def test_fake_kernels_refuse_what_the_kernels_refuse(op_name):
    forward, backward = RAW[op_name]
    names = OPS[op_name][1]
    for name in names:
        for change in ((7,), torch.float16, torch.int64):
            mode, args, shapes = fake_args(op_name, **{name: change})
            with mode, pytest.raises(RuntimeError, match=rf"{op_name}(_forward)?: {name}\b"):
                forward(*args)
    mode, args, shapes = fake_args(op_name)
    with mode, pytest.raises(RuntimeError, match=rf"{op_name}_backward: grad_state must have shape"):
        backward(*args, torch.empty(shapes["v"]), torch.empty(1, 2))
