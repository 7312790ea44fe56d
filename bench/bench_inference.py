"""Per-action inference latency (batch 1) and peak memory against the length of the history kept.

Methods (default model size: embedding 128, 3 layers; Decision-RWKV head size 64):

    drwkv4-step, ..., drwkv7-step           recurrent step, fused C++ op (the default): O(1) per action
    drwkv4-python, ..., drwkv7-python       the same step on the Python reference path (fused=False)
    dt-cache                                Decision Transformer with a key/value cache: O(history)
    dt-window                               DT re-run over the last K=20 steps (CORL's evaluation): O(K^2)
    dt-full                                 DT recomputing its full history each action: O(history^2)
    drwkv6-parallel                         Decision-RWKV6 recomputing its full history in parallel: O(history)

Every (method, history) point runs in a fresh Python process, which builds the model, fills the history
the way deployment would (the recurrent methods step through it action by action; the recompute methods
just hold the trajectory), times the next actions, and reports its peak resident set size
(``getrusage(RUSAGE_SELF).ru_maxrss``: what the OS gave the process, not an allocator counter).

    nice -n 10 python bench/bench_inference.py            # all points -> bench/results/inference.{csv,png,md}
    python bench/bench_inference.py --lengths 10 100 --methods drwkv6-step dt-window

Each point runs ``--rounds`` times (rounds interleaved); the table keeps the lowest median latency and
the highest peak RSS of its rounds. Latency is the median wall-clock time of one action (step +
push_action for the recurrent methods, one forward for the recompute methods); CPU time of the process
is recorded too, as a check on how much a busy machine inflated the wall clock. The DT full recompute is quadratic: at long histories it is timed
with few repetitions (``repeats`` in the CSV), never extrapolated.

The interleaved A/B part (inference_ab.py: one process, contenders taking turns) also reports each
Decision-RWKV step against its FLOP floor and actions per second at batch 1 and batch 64.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from inference_ab import interleaved_tables, interleaved_targets, run_interleaved
from inference_setup import ACT_DIM, RWKV_KINDS, STATE_DIM, WINDOW, cpu_name, median, quantile, rewinder

METHODS = [*(f"{kind}-step" for kind in RWKV_KINDS), *(f"{kind}-python" for kind in RWKV_KINDS),
           "dt-cache", "dt-window", "dt-full", "drwkv6-parallel"]
LENGTHS = [10, 30, 100, 300, 1000, 3000, 10000]
RESULTS = Path(__file__).resolve().parent / "results"


# ----------------------------------------------------------------------------------------------------
# One point, in its own process
# ----------------------------------------------------------------------------------------------------
def run_point(method: str, history: int, threads: int, timed_actions: int, budget_s: float) -> dict:
    import resource

    import torch

    from drwkv.models import make_model

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    kind = method.split("-")[0]
    model = make_model(kind, STATE_DIM, ACT_DIM).eval()
    rss_model_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    def observation(t):
        g = torch.Generator().manual_seed(t)
        return torch.randn(1, STATE_DIM, generator=g), torch.randn(1, generator=g), torch.tensor([t])

    wall, cpu, state_numel = [], [], 0
    if method.endswith(("-step", "-python", "-cache", "-window")):
        fused = False if method.endswith("-python") else None
        state = model.initial_state(1, window=WINDOW if method == "dt-window" else None)
        for t in range(history):
            obs, rtg, timestep = observation(t)
            action, state = model.step(state, rtg, obs, timestep, fused=fused)
            state = model.push_action(state, action)
        state_numel = state.numel()
        # Time the action that follows exactly `history` steps, repeatedly: the state (updated in place)
        # is rewound to the filled history before each, outside the timed part.
        rewind = rewinder(state.backbone)
        obs, rtg, timestep = observation(history)
        for _ in range(timed_actions):
            rewind()
            w0, c0 = time.perf_counter(), time.thread_time()
            action, after = model.step(state, rtg, obs, timestep, fused=fused)
            model.push_action(after, action)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.thread_time() - c0)
    else:  # recompute the whole history (the current step included) for every action
        g = torch.Generator().manual_seed(0)
        states = torch.randn(1, history, STATE_DIM, generator=g)
        actions = torch.rand(1, history, ACT_DIM, generator=g) * 2 - 1
        actions[:, -1] = 0  # the action being predicted is not known yet
        rtg = torch.randn(1, history, generator=g)
        timesteps = torch.arange(history).unsqueeze(0)
        with torch.inference_mode():
            model(states[:, :2], actions[:, :2], rtg[:, :2], timesteps[:, :2])  # warm-up
            start = time.perf_counter()
            while not wall or (len(wall) < timed_actions and time.perf_counter() - start < budget_s):
                w0, c0 = time.perf_counter(), time.thread_time()
                model(states, actions, rtg, timesteps)[:, -1]
                wall.append(time.perf_counter() - w0)
                cpu.append(time.thread_time() - c0)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "method": method,
        "history_steps": history,
        "tokens": 3 * history,
        "latency_ms": 1e3 * median(wall),
        "latency_p90_ms": 1e3 * quantile(wall, 0.9),
        "cpu_ms": 1e3 * median(cpu) if threads == 1 else float("nan"),
        "repeats": len(wall),
        "peak_rss_mb": peak_kb / 1024,
        "model_rss_mb": rss_model_kb / 1024,
        "state_numel": state_numel,
        "threads": threads,
    }


# ----------------------------------------------------------------------------------------------------
# The sweep: one subprocess per point, then CSV, plot, markdown table and the targets
# ----------------------------------------------------------------------------------------------------
def sweep(args) -> list[dict]:
    """Every point ``rounds`` times, each in a fresh process, rounds interleaved over all points so that
    a busy spell of a shared machine hits one round of everything rather than all rounds of one point.
    Latency: the lowest of the rounds' medians (the least disturbed round); memory: the highest peak."""
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    best: dict[tuple, dict] = {}
    for round_ in range(args.rounds):
        for method in args.methods:
            for history in args.lengths:
                command = [sys.executable, __file__, "--point", method, str(history), "--threads",
                           str(args.threads), "--timed-actions", str(args.timed_actions), "--budget", str(args.budget)]
                done = subprocess.run(command, env=env, capture_output=True, text=True)
                if done.returncode:
                    raise RuntimeError(f"{method} @ {history} failed:\n{done.stderr}")
                row = json.loads(done.stdout.strip().splitlines()[-1])
                print(f"round {round_ + 1}/{args.rounds} {method:16s} {history:6d} steps {row['latency_ms']:10.3f} "
                      f"ms/action (cpu {row['cpu_ms']:.3f}, n={row['repeats']})  peak RSS {row['peak_rss_mb']:7.1f} MB",
                      flush=True)
                key = (method, history)
                if key not in best:
                    best[key] = dict(row, rounds=1)
                    continue
                kept = best[key]
                peak = max(kept["peak_rss_mb"], row["peak_rss_mb"])
                if row["latency_ms"] < kept["latency_ms"]:
                    kept.update(row)
                kept["peak_rss_mb"], kept["rounds"] = peak, kept["rounds"] + 1
    return list(best.values())


def write_csv(rows, path):
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def read_csv(path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key, value in row.items():
            if key != "method":
                row[key] = float(value) if "." in value or "nan" in value else int(value)
    return rows


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(12, 4.6))
    for method in dict.fromkeys(r["method"] for r in rows):
        pts = [r for r in rows if r["method"] == method]
        x = [r["history_steps"] for r in pts]
        style = "--" if method in ("dt-full", "drwkv6-parallel") else "-"
        ax_t.plot(x, [r["latency_ms"] for r in pts], style, marker="o", label=method)
        ax_m.plot(x, [r["peak_rss_mb"] for r in pts], style, marker="o", label=method)
    for ax in (ax_t, ax_m):
        ax.set_xscale("log")
        ax.set_xlabel("history kept (steps; 3 tokens each)")
        ax.grid(True, which="both", alpha=0.3)
    ax_t.set_yscale("log")
    ax_t.set_ylabel("latency per action, batch 1 (ms)")
    ax_m.set_ylabel("peak RSS of a fresh process (MB)")
    ax_t.legend(fontsize=8)
    fig.suptitle(f"Inference per action, embedding 128, 3 layers, {rows[0]['threads']} thread(s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def targets(rows) -> list[tuple[str, bool, str]]:
    """The issue's targets, as ratios of numbers measured in this run."""
    at = {(r["method"], r["history_steps"]): r for r in rows}
    out = []
    lengths = sorted({r["history_steps"] for r in rows})
    lo, hi = lengths[0], lengths[-1]
    for kind in RWKV_KINDS:
        m = f"{kind}-step"
        if (m, lo) in at and (m, hi) in at:
            ratio = at[(m, hi)]["latency_ms"] / at[(m, lo)]["latency_ms"]
            mem = at[(m, hi)]["peak_rss_mb"] - at[(m, lo)]["peak_rss_mb"]
            out.append((f"{m}: latency at {hi} steps / at {lo} steps <= 1.2", ratio <= 1.2, f"{ratio:.2f}x"))
            out.append((f"{m}: peak RSS flat ({lo} -> {hi} steps, within 5 MB)", abs(mem) <= 5, f"{mem:+.1f} MB"))
    if ("dt-full", 1000) in at:
        for kind in RWKV_KINDS:
            if (f"{kind}-step", 1000) in at:
                ratio = at[("dt-full", 1000)]["latency_ms"] / at[(f"{kind}-step", 1000)]["latency_ms"]
                out.append((f"dt-full / {kind}-step at 1000 steps >= 20", ratio >= 20, f"{ratio:.0f}x"))
    common = [h for h in lengths if ("drwkv6-step", h) in at and ("dt-window", h) in at]
    if common:
        ratios = [at[("drwkv6-step", h)]["latency_ms"] / at[("dt-window", h)]["latency_ms"] for h in common]
        worst = max(ratios)
        out.append(("drwkv6-step no slower than dt-window (every history length)", worst <= 1.0,
                    f"drwkv6/dt-window = {min(ratios):.2f} .. {worst:.2f}"))
    return out


def markdown(rows) -> str:
    lengths = sorted({r["history_steps"] for r in rows})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    at = {(r["method"], r["history_steps"]): r for r in rows}
    head = "| method | " + " | ".join(f"{h:,}" for h in lengths) + " |"
    rule = "|---|" + "---:|" * len(lengths)
    lines = ["Latency per action (ms, median; history in steps):", "", head, rule]
    for m in methods:
        lines.append(f"| {m} | " + " | ".join(f"{at[(m, h)]['latency_ms']:.3g}" if (m, h) in at else "" for h in lengths) + " |")
    lines += ["", "CPU time of the process per action (ms, same runs; excludes waiting for a busy core):", "",
              head, rule]
    for m in methods:
        lines.append(f"| {m} | " + " | ".join(f"{at[(m, h)]['cpu_ms']:.3g}" if (m, h) in at else "" for h in lengths) + " |")
    lines += ["", "Peak RSS of the process (MB):", "", head, rule]
    for m in methods:
        lines.append(f"| {m} | " + " | ".join(f"{at[(m, h)]['peak_rss_mb']:.0f}" if (m, h) in at else "" for h in lengths) + " |")
    lines += ["", "Targets:", ""]
    lines += [f"- {'met' if ok else 'MISSED'}: {name}: {value}" for name, ok, value in targets(rows)]
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    parser.add_argument("--lengths", nargs="+", type=int, default=LENGTHS)
    parser.add_argument("--threads", type=int, default=1, help="torch/OpenMP threads (batch-1 inference: 1)")
    parser.add_argument("--timed-actions", type=int, default=200, help="actions timed per point (at most)")
    parser.add_argument("--budget", type=float, default=10.0, help="seconds per recompute point (>= 1 action)")
    parser.add_argument("--rounds", type=int, default=3, help="fresh processes per point (best latency kept)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--no-interleaved", action="store_true", help="skip the interleaved A/B comparison")
    parser.add_argument("--interleaved-only", action="store_true", help="only the interleaved A/B comparison")
    parser.add_argument("--from-csv", type=Path, help="rebuild plot and tables from a sweep's CSV")
    parser.add_argument("--point", nargs=2, metavar=("METHOD", "HISTORY"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.point:
        method, history = args.point
        print(json.dumps(run_point(method, int(history), args.threads, args.timed_actions, args.budget)))
        return
    short, long = min(args.lengths), max(args.lengths)
    mid = min(1000, long)
    if args.interleaved_only:
        rows = []
    elif args.from_csv:  # redo the plot and tables of an earlier sweep
        rows = read_csv(args.from_csv)
        plot(rows, args.out / "inference.png")
    else:
        rows = sweep(args)
        args.out.mkdir(parents=True, exist_ok=True)
        write_csv(rows, args.out / "inference.csv")
        plot(rows, args.out / "inference.png")
    text = markdown(rows) if rows else ""
    if not args.no_interleaved:
        result = run_interleaved(short, long, mid, args.timed_actions, args.threads)
        text += (f"\nInterleaved A/B in one process ({cpu_name()}, {args.threads} thread(s); median ms per "
                 f"action; turns of 20 timed actions each, about {args.timed_actions} per contender):\n\n")
        text += "".join(f"- {name}: {ms:.4f}\n" for name, ms in result["medians"].items())
        text += "\n" + interleaved_tables(result, short, long)
        text += "\nTargets (interleaved):\n\n"
        text += "".join(f"- {'met' if ok else 'MISSED'}: {name}: {value}\n"
                        for name, ok, value in interleaved_targets(result, short, long, mid))
    if rows:
        (args.out / "inference.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
