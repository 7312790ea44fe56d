"""The v5/v6 time mix's GroupNorm and SiLU gate as one fused op: ``group_norm_gate(y, g, weight, bias, groups, eps)``.

``GroupNorm(groups)(y) * silu(g)`` for y, g of shape (M, C): each row's C channels in ``groups`` groups of
consecutive channels, normalised by the group's mean and biased variance (``eps`` inside the square
root), scaled and shifted per channel. torch's GroupNorm kernels are written for images (few rows, many
pixels per channel); at the training shapes (M = B*T tokens of C = 128) its backward cost more than the
WKV forward. The C++ op (csrc/norm_gate/) makes one pass per row forward and one backward, and
recomputes the group statistics from y instead of storing them. Under CPU autocast it runs in float32
(its inputs are cast), like the WKV ops.
"""
from __future__ import annotations

import torch

from drwkv.mixed_precision import autocast_enabled
from drwkv.ops._contract import KERNEL_DTYPES, check_contract, check_rank_of
from drwkv.ops._registration import kernel, register_float32_autocast
from drwkv.ops.norm_gate import reference

__all__ = ["group_norm_gate"]


def _layout(op, y, g, weight, bias, groups) -> dict[str, tuple]:
    """The contract the C++ kernel checks (csrc/norm_gate/norm_gate.cpp): shapes from y's."""
    check_rank_of(op, "y", y, 2, "(M,C)")
    M, C = y.shape
    torch._check(groups > 0 and C % groups == 0, lambda: f"{op}: C = {C} must be a multiple of groups = {groups}")
    return {"y": (y, (M, C)), "g": (g, (M, C)), "weight": (weight, (C,)), "bias": (bias, (C,))}


@torch.library.register_fake("drwkv::group_norm_gate_forward")
def _forward_fake(y, g, weight, bias, groups, eps):
    check_contract("group_norm_gate_forward", _layout("group_norm_gate_forward", y, g, weight, bias, groups))
    return y.new_empty(y.shape)


@torch.library.register_fake("drwkv::group_norm_gate_backward")
def _backward_fake(y, g, weight, bias, groups, eps, grad_out):
    layout = _layout("group_norm_gate_backward", y, g, weight, bias, groups)
    check_contract("group_norm_gate_backward", {**layout, "grad_out": (grad_out, layout["y"][1])})
    return y.new_empty(y.shape), g.new_empty(g.shape), weight.new_empty(weight.shape), bias.new_empty(bias.shape)


def _setup_context(ctx, inputs, output):
    y, g, weight, bias, groups, eps = inputs
    ctx.save_for_backward(y, g, weight, bias)
    ctx.groups, ctx.eps = groups, eps


def _autograd_backward(ctx, grad_out):
    y, g, weight, bias = ctx.saved_tensors
    grad_y, grad_g, grad_weight, grad_bias = _backward(y, g, weight, bias, ctx.groups, ctx.eps, grad_out)
    return grad_y, grad_g, grad_weight, grad_bias, None, None


_forward = kernel("group_norm_gate_forward")
_backward = kernel("group_norm_gate_backward")
torch.library.register_autograd("drwkv::group_norm_gate_forward", _autograd_backward, setup_context=_setup_context)
register_float32_autocast("group_norm_gate_forward", "group_norm_gate_backward")


def group_norm_gate(y: torch.Tensor, g: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, groups: int,
                    eps: float) -> torch.Tensor:
    """``F.group_norm(y, groups, weight, bias, eps) * F.silu(g)`` for y, g (M, C)."""
    tensors = (y, g, weight, bias)
    if all(t.device.type == "cpu" for t in tensors) and (
            autocast_enabled() or (y.dtype in KERNEL_DTYPES and all(t.dtype == y.dtype for t in tensors))):
        return _forward(y, g, weight, bias, groups, eps)
    # Other dtypes and devices: the same function from torch ops.
    return reference.group_norm_gate(y, g, weight, bias, groups, eps)
