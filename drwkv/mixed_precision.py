"""bf16 mixed precision on the CPU: the autocast rule of drwkv's custom ops, the ``precision`` setting of
a run, and the check that the CPU can make bf16 fast.

Under ``torch.autocast("cpu", dtype=torch.bfloat16)`` the matrix products run in bf16, but a WKV
recurrence must not: its state sums thousands of decayed terms, and bf16's 8-bit mantissa would lose
them. So every training op of ``drwkv.ops`` (the WKV kernels, the token-shift mix, the GroupNorm + gate)
registers, in its own folder, the rule to cast its floating inputs to float32 and run with autocast off
(``drwkv.ops._registration.register_float32_autocast``). Its results come back in float32; autograd casts
their gradients back to each input's own dtype (bf16 for a matmul output, float32 for a parameter), so
training sees no dtype mismatch. The ops' wrappers accept mixed input dtypes while autocast is on, since
the rule casts them.

    with autocast_context("bf16"):        # or precision "fp32": a no-op context
        loss = model(...)                  # backward outside the context, as torch recommends
"""
from __future__ import annotations

import contextlib
import warnings

import torch

__all__ = ["PRECISIONS", "autocast_context", "autocast_enabled", "bf16_hardware", "check_precision",
           "warn_if_bf16_slow"]

PRECISIONS = ("fp32", "bf16")


def autocast_enabled() -> bool:
    """Whether CPU autocast is on here: the ops' wrappers then accept inputs of mixed dtypes."""
    return torch.is_autocast_enabled("cpu")


def check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")


def autocast_context(precision: str):
    """The context a forward pass runs in: bf16 autocast, or nothing for fp32."""
    check_precision(precision)
    if precision == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def bf16_hardware() -> str | None:
    """The CPU feature that makes bf16 matrix products fast ("AMX" or "AVX512-BF16"), or None."""
    if torch.cpu._is_amx_tile_supported():
        return "AMX"
    if torch.cpu._is_avx512_bf16_supported():
        return "AVX512-BF16"
    return None


_warned = False


def warn_if_bf16_slow(precision: str) -> None:
    """Says once per process that bf16 is emulated (correct, but slower than fp32) on this CPU."""
    global _warned
    check_precision(precision)
    if precision != "bf16" or _warned or bf16_hardware() is not None:
        return
    _warned = True
    warnings.warn("precision bf16: this CPU has neither AMX nor AVX512-BF16, so bf16 matrix products are "
                  "emulated; results stay correct but training will likely be slower than fp32",
                  RuntimeWarning, stacklevel=2)
