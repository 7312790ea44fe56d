"""Dropout with a cheaper mask: the same distribution as ``nn.Dropout``, drawn faster on the CPU.

``torch.nn.Dropout`` draws its mask with ``bernoulli_``, which on CPUs without MKL's vector RNG path
(every non-Intel CPU, e.g. AMD EPYC) draws one element at a time from torch's mt19937; at the training
shape (64 x 60 x 128) that costs more than the layer's matrix products. ``Dropout`` here keeps each
element with probability 1 - p exactly as ``nn.Dropout`` does and scales the kept ones by 1 / (1 - p),
but draws the mask as raw 32-bit words from numpy's PCG64 (a vectorised generator), compared with
round((1 - p) * 2^32): the keep probability is within 1.2e-10 of 1 - p, every element independent.

Randomness still comes from torch's generator only: each call draws one 64-bit seed from it
(``torch.randint``) and seeds its PCG64 from that. So ``torch.manual_seed`` fixes the masks, a saved
``torch.get_rng_state`` resumes them, and the masks do not depend on the thread count. The masks are
not the ones ``nn.Dropout`` would draw from the same seed (a different stream), so exact training
numbers differ from a run with ``nn.Dropout``; their distribution is the same.

It is an ``nn.Dropout`` (same ``p``, ``inplace``, ``train()`` / ``eval()`` behaviour, no state in
checkpoints); tensors that are not on the CPU take ``nn.Dropout``'s own path.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

__all__ = ["Dropout", "keep_mask"]

_SEED_BOUND = 2**62  # torch.randint's high must fit an int64; 62 bits of seed are plenty for SeedSequence


def _keep_words(numel: int, p: float) -> np.ndarray:
    """``numel`` numpy bools, each True (kept) with probability 1 - p, independently; seeded from torch's
    default generator."""
    with torch.profiler.record_function("drwkv::dropout_mask"):  # numpy's time shows in torch's profiler
        seed = int(torch.randint(0, _SEED_BOUND, (), dtype=torch.int64))
        words = np.random.PCG64(seed).random_raw((numel + 1) // 2)  # uint64: two 32-bit words each
        threshold = np.uint32(min(round((1.0 - p) * 2**32), 2**32 - 1))
        return words.view(np.uint32)[:numel] < threshold


def keep_mask(shape, p: float) -> torch.Tensor:
    """A bool mask of ``shape``, each element True (kept) with probability 1 - p, independently."""
    shape = tuple(int(n) for n in shape)
    return torch.from_numpy(_keep_words(int(np.prod(shape, dtype=np.int64)), p)).view(shape)


class Dropout(nn.Dropout):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.p
        if not self.training or p == 0.0 or p == 1.0 or x.device.type != "cpu" or not x.is_floating_point():
            return super().forward(x)
        # x times (0 or the scale rounded to x's dtype): nn.Dropout's numbers for the same mask, in one pass
        # (its bf16 path, too, multiplies by the bf16-rounded scale).
        mask = keep_mask(x.shape, p)
        if self.inplace:
            return x.mul_(_factor(mask, p, x.dtype))
        return MaskedScale.apply(x, mask, p)


def _factor(mask: torch.Tensor, p: float, dtype: torch.dtype) -> torch.Tensor:
    """0 where dropped, the scale 1 / (1 - p) rounded to ``dtype`` where kept."""
    scale = torch.tensor(1.0 / (1.0 - p), dtype=dtype)
    return torch.where(mask, scale, torch.zeros((), dtype=dtype))


class MaskedScale(torch.autograd.Function):
    """``x * factor`` that keeps the bool mask for the backward, not the float factor: a quarter of the
    memory in float32 (an eighth in float64), which at long contexts is DT's largest saved tensor (its
    attention weights' dropout); the gradient is ``grad * factor``, the same numbers."""

    @staticmethod
    def forward(ctx, x, mask, p):
        ctx.save_for_backward(mask)
        ctx.p = p
        return x * _factor(mask, p, x.dtype)

    @staticmethod
    def backward(ctx, grad):
        (mask,) = ctx.saved_tensors
        return grad * _factor(mask, ctx.p, grad.dtype), None, None
