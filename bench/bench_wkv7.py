"""WKV7 benchmark: the C++ kernel (``drwkv.ops.wkv7``) against the best pure-PyTorch form we have, a
chunked UT form (below), forward and forward+backward, at the training shape (B 64, T 60, H 2, N 64)
and a long shape (B 1, T 4096, H 4, N 64), in one run.

    python bench/bench_wkv7.py                 # all threads torch uses; --threads 1 for one core
    python bench/bench_wkv7.py --rounds 20     # more rounds: a steadier minimum on a loaded machine

Implementations are timed in interleaved rounds (kernel, chunked, kernel, ...) and each one's minimum
counts, so a burst of load from other jobs hits both alike; report the ratios, which hold within a
run, rather than the absolute times. FLOP rates count 4 N^2 per token and head for the forward and
twice that for the backward (12 N^2 for forward+backward), against a float32 torch.mm of 2048^2.
Not part of the test run (pytest's testpaths is tests/).

The chunked form. Inside a chunk of C tokens starting from state S0, with the cumulative decays
g_t = prod_{s<=t} d_s, the removal reads sa_t = S_{t-1}^T a_t solve one unit-triangular system,
SA = (I - L_ab)^-1 (A~ S0 + L_ak V) with L_ab[t,s] = (g_{t-1} a_t).(b_s / g_s) and L_ak likewise with k
(s < t); then Y = (R~ + M_rb P) S0 + (M_rb Q + M_rk V) and S_C = (diag(g_C) + B^T P) S0 + B^T Q + K^T V
with SA = P S0 + Q. All of this runs for every chunk at once; only the chunk-to-chunk state pass (two
batched matmuls per chunk) is a Python loop. The factors b / g_s grow like 1 / (decay over a chunk):
with x070's decay clamp (w <= -0.5, d >= 0.545) and C = 16 they stay below 2e4, which float32 holds;
the benchmark's decays respect that clamp. Without it this form is unsafe; the kernel is exact anyway.
"""
from __future__ import annotations

import argparse
import datetime
import platform
import subprocess
import time

import torch

from drwkv import ops
from drwkv.ops.wkv7 import reference

SHAPES = {"train": (64, 60, 2, 64), "long": (1, 4096, 4, 64)}
CHUNKS = (16, 32)


def wkv7_chunked(r, w, k, v, a, b, state=None, chunk: int = 16):
    """Chunked WKV7, same arguments and results as ``drwkv.ops.wkv7``; decays must respect x070's clamp."""
    B, T, H, N = r.shape
    if state is None:
        state = r.new_zeros(B, H, N, N)
    pad = (-T) % chunk
    log_d = -torch.exp(w)
    if pad:  # padding tokens change nothing: zero vectors and decay 1 (log decay 0)
        r, k, v, a, b, log_d = (torch.nn.functional.pad(x, (0, 0, 0, 0, 0, pad)) for x in (r, k, v, a, b, log_d))
    n_chunks, C = (T + pad) // chunk, chunk

    def chunks(x):  # (B, T, H, N) -> (B, H, n_chunks, C, N)
        return x.view(B, n_chunks, C, H, N).permute(0, 3, 1, 2, 4)

    r, k, v, a, b, log_d = (chunks(x) for x in (r, k, v, a, b, log_d))
    lg = log_d.cumsum(-2)
    g, g_prev, g_last = torch.exp(lg), torch.exp(lg - log_d), torch.exp(lg[..., -1:, :])
    a_t, r_t, b_t, k_t = a * g_prev, r * g, b / g, k / g
    strict = torch.ones(C, C, dtype=torch.bool).tril(-1)
    inclusive = torch.ones(C, C, dtype=torch.bool).tril()
    L_ab = (a_t @ b_t.transpose(-1, -2)).masked_fill(~strict, 0)
    L_ak = (a_t @ k_t.transpose(-1, -2)).masked_fill(~strict, 0)
    M_rb = (r_t @ b_t.transpose(-1, -2)).masked_fill(~inclusive, 0)
    M_rk = (r_t @ k_t.transpose(-1, -2)).masked_fill(~inclusive, 0)
    lhs = torch.eye(C, dtype=r.dtype) - L_ab
    P = torch.linalg.solve_triangular(lhs, a_t, upper=False, unitriangular=True)
    Q = torch.linalg.solve_triangular(lhs, L_ak @ v, upper=False, unitriangular=True)
    Ry, Yc = r_t + M_rb @ P, M_rb @ Q + M_rk @ v  # y = Ry S0 + Yc
    b_hat, k_hat = b * (g_last / g), k * (g_last / g)
    A_c = torch.diag_embed(g_last.squeeze(-2)) + b_hat.transpose(-1, -2) @ P  # S_C = A_c S0 + U_c
    U_c = b_hat.transpose(-1, -2) @ Q + k_hat.transpose(-1, -2) @ v
    S, ys = state, []
    for c in range(n_chunks):
        ys.append(Ry[:, :, c] @ S + Yc[:, :, c])
        S = A_c[:, :, c] @ S + U_c[:, :, c]
    y = torch.stack(ys, dim=2).permute(0, 2, 3, 1, 4).reshape(B, n_chunks * C, H, N)[:, :T]
    return y, S


def make_inputs(B, T, H, N, dtype=torch.float32, seed=0):
    """RWKV-7-like inputs: x070's decay range (w in [-6, -0.5]), a = -kk, b = kk * iclr, a random state."""
    g = torch.Generator().manual_seed(seed)
    r, k, v = (torch.randn(B, T, H, N, generator=g) * 0.5 for _ in range(3))
    w = torch.rand(B, T, H, N, generator=g) * -5.5 - 0.5
    kk = torch.nn.functional.normalize(torch.randn(B, T, H, N, generator=g), dim=-1)
    a, b = -kk, kk * torch.rand(B, T, H, N, generator=g)
    s = torch.randn(B, H, N, N, generator=g) * 0.5
    return [t.to(dtype) for t in (r, w, k, v, a, b, s)]


def step(fn, inputs, backward: bool):
    if not backward:
        with torch.no_grad():
            fn(*inputs)
        return
    leaves = [t.detach().requires_grad_() for t in inputs]
    y, s = fn(*leaves)
    (y.sum() + s.sum()).backward()


def check_agreement() -> str:
    """The chunked form and the kernel against the per-token reference, float64, before timing."""
    inputs = make_inputs(2, 37, 2, 16, dtype=torch.float64)
    y_ref, s_ref = reference.wkv7(*inputs)
    worst = 0.0
    for fn in (ops.wkv7, wkv7_chunked):
        y, s = fn(*inputs)
        worst = max(worst, (y - y_ref).abs().max().item(), (s - s_ref).abs().max().item())
    assert worst < 1e-10, f"an implementation disagrees with the reference: {worst:.2e}"
    return f"{worst:.1e}"


def mm_rate(size: int = 2048, rounds: int = 5) -> float:
    a, b = torch.randn(size, size), torch.randn(size, size)
    best = min(timed(lambda: torch.mm(a, b)) for _ in range(rounds))
    return 2 * size**3 / best


def timed(f) -> float:
    start = time.perf_counter()
    f()
    return time.perf_counter() - start


def measure(shape: str, rounds: int) -> dict:
    inputs = make_inputs(*SHAPES[shape])
    impls = {"kernel": ops.wkv7, **{f"chunked C={c}": (lambda *x, c=c: wkv7_chunked(*x, chunk=c)) for c in CHUNKS}}
    best: dict = {}
    for backward in (False, True):
        for name, fn in impls.items():
            step(fn, inputs, backward)  # warm-up
        for _ in range(rounds):
            for name, fn in impls.items():
                t = timed(lambda: step(fn, inputs, backward))
                key = (name, backward)
                best[key] = min(best.get(key, float("inf")), t)
    return best


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return platform.processor() or "unknown"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--rounds", type=int, default=10)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(f"# {datetime.datetime.utcnow():%Y-%m-%d %H:%M} UTC, {cpu_name()}, {torch.get_num_threads()} threads, "
          f"torch {torch.__version__}, load average {' '.join(load)}")
    print(f"agreement with the per-token reference (float64): max abs error {check_agreement()}")
    mm = mm_rate()
    print(f"torch.mm float32 2048^2: {mm / 1e9:.1f} GFLOP/s\n")
    print("| shape | mode | kernel | best chunked PyTorch | kernel speed-up | kernel GFLOP/s | share of torch.mm |")
    print("|---|---|---|---|---|---|---|")
    for shape, (B, T, H, N) in SHAPES.items():
        # The long shape's chunked forward+backward takes seconds: fewer rounds there.
        best = measure(shape, args.rounds if shape == "train" else max(2, args.rounds // 4))
        for backward in (False, True):
            kernel = best[("kernel", backward)]
            name, chunked = min(((n, t) for (n, bw), t in best.items() if bw == backward and n != "kernel"),
                                key=lambda p: p[1])
            flops = B * T * H * N * N * (12 if backward else 4)
            rate = flops / kernel
            mode = "fwd+bwd" if backward else "fwd"
            print(f"| {shape} {B}x{T}x{H}x{N} | {mode} | {kernel * 1e3:.2f} ms | {chunked * 1e3:.2f} ms ({name}) | "
                  f"{chunked / kernel:.1f}x | {rate / 1e9:.1f} | {rate / mm:.0%} |")


if __name__ == "__main__":
    main()
