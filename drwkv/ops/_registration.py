"""How an op's Python side tells torch about a C++ op: the float32 autocast rule, and autograd through
an op whose backward is another op of the library. The schemas and CPU kernels are registered in C++
(csrc/ops.cpp); the fake kernels are registered by each op's module with ``torch.library.register_fake``.
"""
from __future__ import annotations

import torch

from drwkv.ops import _extension  # noqa: F401  (loads the C++ library, which defines torch.ops.drwkv)


def register_float32_autocast(*op_names: str) -> None:
    """Under CPU autocast these ops cast their floating inputs to float32 and run with autocast off
    (see drwkv.mixed_precision for why no drwkv op may run in bf16). List forward and backward: a
    backward is reached under autocast by double backward, or by an opcheck that calls it directly."""
    for name in op_names:
        torch.library.register_autocast(f"drwkv::{name}", "cpu", torch.float32)


def _save_inputs(ctx, inputs, output):
    ctx.save_for_backward(*inputs)


def register_backward_op(forward_name: str, backward_name: str) -> None:
    """Autograd for an op whose inputs are all tensors and whose backward op takes (inputs..., one
    gradient per output) and returns one gradient per input."""
    backward_op = getattr(torch.ops.drwkv, backward_name).default

    def backward(ctx, *grad_outputs):
        return backward_op(*ctx.saved_tensors, *grad_outputs)

    torch.library.register_autograd(f"drwkv::{forward_name}", backward, setup_context=_save_inputs)


def kernel(name: str):
    """The CPU op ``torch.ops.drwkv.<name>`` (its default overload)."""
    return getattr(torch.ops.drwkv, name).default
