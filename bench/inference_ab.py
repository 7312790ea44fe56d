"""bench_inference.py's interleaved A/B: the inference targets' contenders timed in turns in one process,
each Decision-RWKV step against its FLOP floor, and actions per second at batch 1 and batch 64.

The FLOP floor of a step is 2 x the multiply-adds of the matmuls one action needs (a_{t-1}, R_t, s_t
through every layer; the last channel mix only at s_t, whose output is read) at the fp32 rate of torch.mm
(512 x 512, one thread; the fastest of the run) timed in the same turns. The WKV recurrences themselves
(v5-v7: a few N^2 per token and head) are not counted, for every kind alike.
"""
from __future__ import annotations

import time

from tqdm import tqdm

from inference_setup import ACT_DIM, RWKV_KINDS, STATE_DIM, WINDOW, median, rewinder

THROUGHPUT_BATCHES = (1, 64)
MATMUL_SIZE = 512
# The goals per kind: the batch-1 step at most this many times its FLOP floor, and at most this
# fraction of DT's KV-cache step, both at the shortest history.
FLOOR_GOAL = {"drwkv4": 5, "drwkv5": 5, "drwkv6": 5, "drwkv7": 10}
DT_CACHE_GOAL = {"drwkv4": 0.5, "drwkv5": 0.5, "drwkv6": 0.5, "drwkv7": 0.2}


def action_flops(model) -> int:
    """The FLOP floor's numerator: 2 x the multiply-adds of the matmuls of one steady-state action."""
    c = model.config
    C, L, S, A, F = c.embed_dim, c.n_layers, c.state_dim, c.act_dim, c.channel_mix_dim
    if c.kind == "drwkv7":  # r, k, v, output; the low-rank w, a, g and (from layer 1) value-residual maps
        ranks = [sum(p.shape[1] for n, p in block.att.named_parameters() if n in ("w1", "a1", "g1", "v1"))
                 for block in model.backbone.blocks]
        time_mix = sum(4 * C * C + 2 * r * C for r in ranks)
        channel_mix = 2 * C * F
    else:
        per_layer = {"drwkv4": 4 * C * C, "drwkv5": 5 * C * C,
                     "drwkv6": 5 * C * C + 2 * 5 * c.mix_lora_rank * C + 2 * c.decay_lora_rank * C}[c.kind]
        time_mix = L * per_layer
        channel_mix = 2 * C * F + C * C
    tokens = 3  # a_{t-1}, R_t, s_t
    macs = tokens * time_mix + ((L - 1) * tokens + 1) * channel_mix + (S + A + 1) * C + C * A
    return 2 * macs


def _observation(t, batch=1):
    import torch

    g = torch.Generator().manual_seed(t)
    return torch.randn(batch, STATE_DIM, generator=g), torch.randn(batch, generator=g), torch.full((batch,), t)


def _filled(model, steps, window=None, keep=(), fused=None, batch=1):
    """The state after `steps` steps of history, and copies of it after each step count in `keep`."""
    import copy

    state, kept = model.initial_state(batch, window=window), {}
    for t in range(steps):
        obs, rtg, timestep = _observation(t, batch)
        action, state = model.step(state, rtg, obs, timestep, fused=fused)
        state = model.push_action(state, action)
        if t + 1 in keep:
            kept[t + 1] = copy.deepcopy(state)  # later steps will not touch it (it stays the model's)
    return state, kept


def _action_after(model, state, steps, fused=None):
    """One timed action after `steps` steps of history (the state rewound before each)."""
    rewind = rewinder(state.backbone)
    obs, rtg, timestep = _observation(steps, state.timesteps.shape[0])

    def act():
        rewind()
        start = time.perf_counter()
        action, after = model.step(state, rtg, obs, timestep, fused=fused)
        model.push_action(after, action)
        return time.perf_counter() - start

    return act


def _contenders(short: int, long: int, window_history: int):
    """Every timed contender (name -> one timed call), each kind's FLOPs, and DT's full-recompute call."""
    import torch

    from drwkv.models import make_model

    contenders, flops = {}, {}
    for kind in RWKV_KINDS:
        model = make_model(kind, STATE_DIM, ACT_DIM).eval()
        flops[kind] = action_flops(model)
        state, kept = _filled(model, long, keep={short, window_history})
        contenders[f"{kind}-step@{short}"] = _action_after(model, kept[short], short)
        contenders[f"{kind}-step@{window_history}"] = _action_after(model, kept[window_history], window_history)
        contenders[f"{kind}-step@{long}"] = _action_after(model, state, long)
        python_state, _ = _filled(model, short, fused=False)
        contenders[f"{kind}-python@{short}"] = _action_after(model, python_state, short, fused=False)
        wide, _ = _filled(model, short, batch=THROUGHPUT_BATCHES[-1])
        contenders[f"{kind}-step-batch{THROUGHPUT_BATCHES[-1]}@{short}"] = _action_after(model, wide, short)
    dt = make_model("dt", STATE_DIM, ACT_DIM).eval()
    contenders[f"dt-cache@{short}"] = _action_after(dt, _filled(dt, short)[0], short)
    contenders[f"dt-window@{window_history}"] = _action_after(dt, _filled(dt, window_history, WINDOW)[0],
                                                              window_history)
    a = torch.randn(MATMUL_SIZE, MATMUL_SIZE)

    def matmul():
        start = time.perf_counter()
        torch.mm(a, a)
        return time.perf_counter() - start

    contenders[f"torch.mm {MATMUL_SIZE}"] = matmul
    g = torch.Generator().manual_seed(0)
    h = window_history
    history = (torch.randn(1, h, STATE_DIM, generator=g), torch.rand(1, h, ACT_DIM, generator=g) * 2 - 1,
               torch.randn(1, h, generator=g), torch.arange(h).unsqueeze(0))

    def recompute():
        with torch.inference_mode():
            dt(*history)[:, -1]

    return contenders, flops, recompute


def run_interleaved(short: int, long: int, window_history: int, timed_actions: int, threads: int) -> dict:
    """The targets' comparisons, timed A/B in one process: the contenders take turns, so a busy spell
    of a shared machine slows all of them alike (ratios across the separate processes of the sweep
    carry that noise). Returns the median latency (ms) of each contender, and each kind's FLOPs."""
    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    contenders, flops, recompute = _contenders(short, long, window_history)
    # Turns are blocks of consecutive actions (as deployment runs one model in a loop: its weights stay
    # in cache); the first actions of a block, which reload the weights another contender evicted, are
    # not timed. The slow recompute takes one action per turn.
    block, warm_up = 25, 5
    times = {name: [] for name in contenders}
    full = f"dt-full@{window_history}"
    times[full] = []
    turns = max(1, timed_actions // (block - warm_up))
    for _ in tqdm(range(turns), desc="interleaved turns", leave=False):
        for name, act in contenders.items():
            for i in range(block):
                elapsed = act()
                if i >= warm_up:
                    times[name].append(elapsed)
        recompute()
        start = time.perf_counter()
        recompute()
        times[full].append(time.perf_counter() - start)
    medians = {name: 1e3 * median(ts) for name, ts in times.items()}
    # The floor's rate is the machine's: the fastest torch.mm of the run. A busy machine preempts a
    # 2-6 ms matmul far more often than a 0.2 ms action, so its median would flatter every ratio.
    return {"medians": medians, "flops": flops, "matmul_ms": 1e3 * min(times[f"torch.mm {MATMUL_SIZE}"])}


def _floor_us(result: dict, kind: str) -> float:
    rate = 2 * MATMUL_SIZE**3 / (result["matmul_ms"] / 1e3)  # FLOP/s
    return 1e6 * result["flops"][kind] / rate


def interleaved_targets(result: dict, short: int, long: int, window_history: int) -> list[tuple[str, bool, str]]:
    medians = result["medians"]
    out = []
    for kind in RWKV_KINDS:
        floor_us = _floor_us(result, kind)
        ratio = 1e3 * medians[f"{kind}-step@{short}"] / floor_us
        goal = FLOOR_GOAL[kind]
        out.append((f"{kind}-step at {short} steps within {goal}x of its FLOP floor ({floor_us:.1f} us)",
                    ratio <= goal, f"{ratio:.1f}x"))
    for kind in RWKV_KINDS:
        ratio = medians[f"{kind}-step@{short}"] / medians[f"dt-cache@{short}"]
        goal = DT_CACHE_GOAL[kind]
        out.append((f"{kind}-step / dt-cache at {short} steps <= {goal}", ratio <= goal, f"{ratio:.2f}x"))
    for kind in RWKV_KINDS:
        ratio = medians[f"{kind}-step@{long}"] / medians[f"{kind}-step@{short}"]
        out.append((f"{kind}-step: latency at {long} steps / at {short} steps <= 1.2", ratio <= 1.2, f"{ratio:.2f}x"))
    for kind in RWKV_KINDS:
        ratio = medians[f"dt-full@{window_history}"] / medians[f"{kind}-step@{window_history}"]
        out.append((f"dt-full / {kind}-step at {window_history} steps >= 20", ratio >= 20, f"{ratio:.0f}x"))
    ratio = medians[f"drwkv6-step@{window_history}"] / medians[f"dt-window@{window_history}"]
    out.append((f"drwkv6-step / dt-window (K={WINDOW}) at {window_history} steps <= 1", ratio <= 1.0, f"{ratio:.2f}"))
    return out


def interleaved_tables(result: dict, short: int, long: int) -> str:
    """The fused step against its floor and the Python path; actions per second at batch 1 and 64."""
    medians, flops = result["medians"], result["flops"]
    rate = 2 * MATMUL_SIZE**3 / (result["matmul_ms"] / 1e3)
    big = THROUGHPUT_BATCHES[-1]
    lines = [f"torch.mm {MATMUL_SIZE}x{MATMUL_SIZE} float32, one thread, fastest of the run: {rate / 1e9:.1f} GFLOP/s (the floor's rate)", "",
             "| kind | FLOPs/action | floor (us) | fused step (us) | x floor | Python step (us) | speed-up "
             f"| actions/s, batch 1 | actions/s, batch {big} |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for kind in RWKV_KINDS:
        floor_us = _floor_us(result, kind)
        fused, python = medians[f"{kind}-step@{short}"], medians[f"{kind}-python@{short}"]
        wide = medians[f"{kind}-step-batch{big}@{short}"]
        lines.append(f"| {kind} | {flops[kind] / 1e6:.2f}M | {floor_us:.1f} | {1e3 * fused:.0f} | "
                     f"{1e3 * fused / floor_us:.1f} | {1e3 * python:.0f} | {python / fused:.1f}x | "
                     f"{1e3 / fused:,.0f} | {1e3 * big / wide:,.0f} |")
    lines.append(f"| dt-cache@{short} | | | {1e3 * medians[f'dt-cache@{short}']:.0f} | | | | "
                 f"{1e3 / medians[f'dt-cache@{short}']:,.0f} | |")
    return "\n".join(lines) + "\n"
