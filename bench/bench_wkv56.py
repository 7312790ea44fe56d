"""WKV5/WKV6 benchmarks: the C++ kernels against the chunked pure-PyTorch form (bench/torch_wkv6.py)
and the per-token reference (drwkv/ops/wkv5/, wkv6/ reference.py), forward and forward+backward, in one run.

    python -m pytest bench/bench_wkv56.py -q          # prints a ratio table at the end

On a machine shared with other jobs wall-clock times swing with the load; a contention-robust cross
check is the single-thread CPU time of every implementation:

    DRWKV_BENCH_THREADS=1 python -m pytest bench/bench_wkv56.py -q --benchmark-timer=time.thread_time

Shapes: training (B=64, T=60, C=128 -> H=2, N=64) and long (B=8, T=2048, C=512 -> H=8, N=64). At the long
shape the per-token reference is timed on its first REF_TOKENS["long"] tokens and scaled linearly to T
(its cost per token is constant); everything else runs on the full shapes. The chunked form is timed
in several (chunk, sub-chunk) configurations and the best one counts. Ratios use each benchmark's
minimum time (the least disturbed round on a shared machine). Also measured: the v6 forward FLOP rate
at the long shape (4 N^2 flops per token and head) against a large float32 torch.mm.
Not part of the test run (pytest's testpaths is tests/).
"""
from __future__ import annotations

import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_wkv6 as chunked  # noqa: E402

from drwkv import ops  # noqa: E402
from drwkv.ops import reference  # noqa: E402

SHAPES = {"train": (64, 60, 2, 64), "long": (8, 2048, 8, 64)}
REF_TOKENS = {"train": 60, "long": 128}
# (chunk, sub-chunk) configurations of the chunked form: the fastest ones in a sweep on this machine
# (at the long shape each forward+backward takes tens of seconds, so only the best one is kept).
CHUNK_CONFIGS = {"train": [(32, 4), (16, 8), (16, 4), (64, 8)], "long": [(64, 8)]}
MM_SIZE = 2048
# rounds per (shape, implementation): enough for a stable minimum without making the run long.
ROUNDS = {("train", "kernel"): 30, ("long", "kernel"): 5, ("train", "chunked"): 5, ("long", "chunked"): 2,
          ("train", "reference"): 3, ("long", "reference"): 3}

RESULTS: dict = {}  # (op, shape, impl, mode) -> seconds (minimum), impl "chunked c/s" per config

if os.environ.get("DRWKV_BENCH_THREADS"):
    torch.set_num_threads(int(os.environ["DRWKV_BENCH_THREADS"]))


def make_inputs(op, shape, T=None, requires_grad=False):
    B, T_full, H, N = SHAPES[shape]
    T = T or T_full
    g = torch.Generator().manual_seed(0)
    r, k, v = (torch.randn(B, T, H, N, generator=g) * 0.5 for _ in range(3))
    # decays from "forget within a few steps" to "remember the whole sequence", as in trained models
    w = torch.rand((B, T, H, N) if op == "wkv6" else (H, N), generator=g) * 4 - 3
    u = torch.randn(H, N, generator=g) * 0.5
    s = torch.randn(B, H, N, N, generator=g) * 0.5
    return [t.requires_grad_(requires_grad) for t in (r, k, v, w, u, s)]


def implementation(op, impl):
    if impl == "kernel":
        return getattr(ops, op)
    if impl == "reference":
        return getattr(reference, op)
    c, s = map(int, impl.split()[1].split("/"))
    fn = getattr(chunked, op)
    return lambda *a: fn(*a, chunk=c, sub=s)


def run_benchmark(benchmark, op, shape, impl, mode):
    fn = implementation(op, impl)
    T = REF_TOKENS[shape] if impl == "reference" else None
    inputs = make_inputs(op, shape, T, requires_grad=(mode == "fwd+bwd"))
    if mode == "fwd":

        def call():
            with torch.no_grad():
                fn(*inputs)

    else:

        def call():
            y, s = fn(*inputs)
            torch.autograd.grad((y.sum() + s.sum()), inputs)

    rounds = ROUNDS[(shape, impl.split()[0])]
    benchmark.pedantic(call, rounds=rounds, iterations=1, warmup_rounds=1 if rounds > 2 else 0)
    seconds = benchmark.stats.stats.min
    if impl == "reference":
        seconds *= SHAPES[shape][1] / REF_TOKENS[shape]
    RESULTS[(op, shape, impl, mode)] = seconds


CASES = [
    (op, shape, impl, mode)
    for op in ("wkv5", "wkv6")
    for shape in ("train", "long")
    for impl in ["kernel", "reference"] + [f"chunked {c}/{s}" for c, s in CHUNK_CONFIGS[shape]]
    for mode in ("fwd", "fwd+bwd")
]


@pytest.mark.parametrize("op,shape,impl,mode", CASES, ids=["-".join(c).replace(" ", "") for c in CASES])
def test_wkv56(benchmark, op, shape, impl, mode):
    benchmark.group = f"{op} {shape} {mode}"
    run_benchmark(benchmark, op, shape, impl, mode)


def test_torch_mm_float32(benchmark):
    benchmark.group = "flop rate"
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(MM_SIZE, MM_SIZE, generator=g), torch.randn(MM_SIZE, MM_SIZE, generator=g)
    benchmark.pedantic(lambda: torch.mm(a, b), rounds=10, iterations=1, warmup_rounds=2)
    RESULTS["mm"] = benchmark.stats.stats.min


INTERLEAVED_ROUNDS = int(os.environ.get("DRWKV_BENCH_INTERLEAVED_ROUNDS", "8"))
INTERLEAVED: dict = {}  # (op, mode) -> {impl: [seconds per round]}


@pytest.mark.parametrize("op", ["wkv5", "wkv6"])
@pytest.mark.parametrize("mode", ["fwd", "fwd+bwd"])
def test_interleaved_training_shape(benchmark, op, mode):
    """Kernel, best chunked configuration and reference called in turn, round after round, at the
    training shape: on a shared machine every implementation then sees the same load, so these ratios
    are fairer than ones between benchmarks run minutes apart. pytest-benchmark times whole rounds;
    each implementation's call is timed with perf_counter inside the round."""
    import time

    impls = ["kernel", f"chunked {CHUNK_CONFIGS['train'][0][0]}/{CHUNK_CONFIGS['train'][0][1]}", "reference"]
    calls = {}
    for impl in impls:
        fn = implementation(op, impl)
        inputs = make_inputs(op, "train", requires_grad=(mode == "fwd+bwd"))
        if mode == "fwd":
            calls[impl] = (lambda fn=fn, inputs=inputs: fn(*inputs))
        else:
            calls[impl] = (
                lambda fn=fn, inputs=inputs: torch.autograd.grad(sum(o.sum() for o in fn(*inputs)), inputs)
            )
    times = {impl: [] for impl in impls}

    def one_round():
        for impl in impls[1:]:
            start = time.perf_counter()
            with torch.set_grad_enabled(mode == "fwd+bwd"):
                calls[impl]()
            times[impl].append(time.perf_counter() - start)
        start = time.perf_counter()
        with torch.set_grad_enabled(mode == "fwd+bwd"):
            calls["kernel"]()
        times["kernel"].append(time.perf_counter() - start)

    benchmark.group = f"interleaved {op} train {mode}"
    benchmark.pedantic(one_round, rounds=INTERLEAVED_ROUNDS, iterations=1, warmup_rounds=1)
    for impl in impls:  # the warm-up round is not counted
        times[impl] = times[impl][1:]
    INTERLEAVED[(op, mode)] = times


def ratio_table() -> list[str]:
    timer = getattr(ratio_table, "timer", "time.perf_counter")
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    lines = [f"WKV5/WKV6 ratios (minimum times, {torch.get_num_threads()} threads, timer {timer}, "
             f"load average {load})"]
    head = "op   shape mode     kernel ms  best chunked ms (c/sub)  reference ms  x chunked  x reference"
    lines.append(head)
    for op in ("wkv5", "wkv6"):
        for shape in ("train", "long"):
            for mode in ("fwd", "fwd+bwd"):
                kern = RESULTS.get((op, shape, "kernel", mode))
                refr = RESULTS.get((op, shape, "reference", mode))
                chunks = {
                    key[2]: t for key, t in RESULTS.items()
                    if isinstance(key, tuple) and key[:2] == (op, shape) and key[3] == mode
                    and key[2].startswith("chunked")
                }
                if kern is None:
                    continue
                best = min(chunks.items(), key=lambda kv: kv[1]) if chunks else None
                ref_note = " (scaled)" if shape == "long" else ""
                lines.append(
                    f"{op} {shape:5s} {mode:8s} {kern * 1e3:9.2f}  "
                    + (f"{best[1] * 1e3:12.1f} ({best[0].split()[1]:>5s})" if best else f"{'-':>20s}")
                    + (f"  {refr * 1e3:12.1f}{ref_note}" if refr else f"  {'-':>12s}")
                    + (f"  {best[1] / kern:9.1f}" if best else f"  {'-':>9s}")
                    + (f"  {refr / kern:11.1f}" if refr else "")
                )
    if INTERLEAVED:
        import statistics

        lines.append("interleaved rounds at the training shape (same load for all): kernel ms, ratios min / median")
        for (op, mode), times in sorted(INTERLEAVED.items()):
            kern = times["kernel"]
            parts = [f"{op} {mode:8s} kernel {min(kern) * 1e3:7.2f} / {statistics.median(kern) * 1e3:7.2f}"]
            for impl, ts in times.items():
                if impl != "kernel":
                    parts.append(
                        f"x {impl}: {min(ts) / min(kern):6.1f} / {statistics.median(ts) / statistics.median(kern):6.1f}"
                    )
            lines.append("  ".join(parts))
    kern = RESULTS.get(("wkv6", "long", "kernel", "fwd"))
    mm = RESULTS.get("mm")
    if kern and mm:
        B, T, H, N = SHAPES["long"]
        kernel_rate = 4 * N * N * B * T * H / kern
        mm_rate = 2 * MM_SIZE**3 / mm
        lines.append(
            f"v6 forward (long) {kernel_rate / 1e9:.1f} GFLOP/s vs torch.mm {MM_SIZE}^2 float32 "
            f"{mm_rate / 1e9:.1f} GFLOP/s = {100 * kernel_rate / mm_rate:.0f}%"
        )
    return lines


@pytest.fixture(scope="module", autouse=True)
def print_ratio_table(request):
    yield
    ratio_table.timer = request.config.getoption("benchmark_timer", None) or "time.perf_counter"
    lines = ratio_table()
    # straight to the terminal: pytest captures sys.stdout while fixtures tear down
    sys.__stdout__.write("\n" + "\n".join(lines) + "\n")
    sys.__stdout__.flush()
    out = os.environ.get("DRWKV_BENCH_TABLE")
    if out:
        with open(out, "w") as f:
            f.write("\n".join(lines) + "\n")
