"""What the inference benchmarks share (bench_inference.py's sweep, inference_ab.py's interleaved A/B): the
data sizes and kinds measured, rewinding a filled state between timed actions, order statistics, the CPU."""
from __future__ import annotations

STATE_DIM, ACT_DIM, WINDOW = 17, 6, 20  # HalfCheetah-sized observations and actions; CORL's K
RWKV_KINDS = ("drwkv4", "drwkv5", "drwkv6", "drwkv7")


def rewinder(backbone_state):
    """A function that puts ``backbone_state`` back as it is now (the fused step and DT's cache update it in
    place), so that every timed action follows the same history."""
    from drwkv.models.transformer import KVCache, TokenWindow

    if isinstance(backbone_state, KVCache):
        length = backbone_state.length  # later tokens are written past it and simply forgotten

        def rewind():
            backbone_state.length = length
    elif isinstance(backbone_state, TokenWindow):
        tokens = backbone_state.tokens  # appending replaces the tensor, never writes into it

        def rewind():
            backbone_state.tokens = tokens
    else:  # Decision-RWKV: the fused step updates the state tensors in place
        saved = [[t.clone() for t in layer] for layer in backbone_state]

        def rewind():
            import torch

            with torch.inference_mode():  # the Python path's state tensors are inference tensors
                for layer, kept in zip(backbone_state, saved):
                    for t, k in zip(layer, kept):
                        t.copy_(k)

    return rewind


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return "unknown CPU"


def median(xs):
    return quantile(xs, 0.5)


def quantile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]
