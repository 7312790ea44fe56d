"""Training throughput: updates per second of every model kind at the same width and depth, in float32
and bf16, against each update's matmul floor.

One update = the trainer's real step (parallel forward on a batch of K-step segments, masked MSE,
backward, gradient clipping, AdamW), on the default model size (embedding 128, 3 layers, head size 64,
dropout 0.1, batch 64), for context lengths K = 20 (60 tokens) and K = 200 (600 tokens); ``bf16`` runs
the forward under CPU autocast (drwkv.mixed_precision). All kinds, both precisions and the two
``torch.mm`` rate probes are measured in the same run, interleaved round by round, so a busy machine
slows them alike and the ratios hold.

The matmul floor of an update is its FLOPs (torch's FlopCounterMode: every matrix product of forward and
backward; the WKV and token-mix kernels count nothing) at this machine's ``torch.mm`` rate of the same
precision, measured on 1024 x 1024 x 1024 products. ``floor share`` = floor / measured time: 100% would
be an update that does nothing but matrix products at the large-GEMM rate.

    python bench/bench_train.py                       # -> bench/results/train_throughput.{json,md}
    python bench/bench_train.py --profile             # + where the time goes, by kind of op
    python bench/bench_train.py --memory --contexts 20 100 400 1000 --kinds dt drwkv6 --precisions fp32 \
        --batch 16 --embed-dim 64 --layers 2 --threads 1  # ms/update and peak RSS against K -> train_context.*
    python -m pytest bench/bench_train.py --benchmark-only   # the same updates through pytest-benchmark

Targets: DRWKV6 / DT >= 1x at K = 20 and >= 2x at K = 200 (each precision); bf16 >= 1.5x float32's
speed for every kind; DT and DRWKV6 at >= 50% of their float32 matmul floor at K = 20.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from drwkv.mixed_precision import PRECISIONS, bf16_hardware
from drwkv.models import make_model
from drwkv.models.config import KINDS as MODEL_KINDS
from drwkv.training.memory import peak_rss_mb, rss_mb
from drwkv.training.segments import Batch
from drwkv.training.trainer import Trainer

KINDS = MODEL_KINDS  # every kind the models offer (drwkv7 once it lands)
STATE_DIM, ACT_DIM = 17, 6
MM_SIZE = 1024
RESULTS = Path(__file__).resolve().parent / "results"


def max_ep_len(context: int) -> int:
    """Rows of the timestep embedding: 1000 (the default), or room for two episodes of K steps beyond that."""
    return max(1000, 2 * context)


def synthetic_batch(batch: int, context: int, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(states=torch.randn(batch, context, STATE_DIM, generator=g),
                 actions=torch.rand(batch, context, ACT_DIM, generator=g) * 2 - 1,
                 returns_to_go=torch.randn(batch, context, generator=g),
                 timesteps=torch.randint(0, max_ep_len(context) - context, (batch, 1), generator=g)
                 + torch.arange(context),
                 padding_mask=torch.ones(batch, context, dtype=torch.bool))


class Updater:
    """The Trainer's update on a fixed batch (data sampling is not what is being measured)."""

    def __init__(self, kind: str, context: int, batch: int, precision: str = "fp32", **model_kwargs):
        torch.manual_seed(0)
        model = make_model(kind, STATE_DIM, ACT_DIM, context_len=context, max_ep_len=max_ep_len(context),
                           **model_kwargs)
        self.trainer = Trainer(model, None, batch_size=batch, learning_rate=1e-4, weight_decay=1e-4,
                               betas=(0.9, 0.999), warmup_steps=0, grad_clip=0.25, seed=0, precision=precision)
        self.batch = synthetic_batch(batch, context)

    def __call__(self) -> float:
        return self.trainer.update(self.batch)

    def flops(self) -> int:
        with FlopCounterMode(display=False) as counter:
            self()
        return counter.get_total_flops()


class MatmulProbe:
    """``torch.mm`` of two n x n matrices in one precision; its rate is the floor's reference."""

    def __init__(self, precision: str, n: int = MM_SIZE):
        dtype = torch.bfloat16 if precision == "bf16" else torch.float32
        g = torch.Generator().manual_seed(0)
        self.a, self.b = (torch.randn(n, n, generator=g).to(dtype) for _ in range(2))
        self.flops = 2 * n**3

    def __call__(self) -> None:
        torch.mm(self.a, self.b)


def measure(contexts=(20, 200), batch=64, rounds=5, updates_per_round=4, threads=2,
            precisions=PRECISIONS, kinds=KINDS) -> dict:
    torch.set_num_threads(threads)
    # The mm rate of each context's own rounds: a load that changes between contexts moves both alike.
    rows, mm_rates = [], {(c, p): [] for c in contexts for p in precisions}
    probes = {p: MatmulProbe(p) for p in precisions}
    for context in contexts:
        updaters = {(kind, p): Updater(kind, context, batch, p) for kind in kinds for p in precisions}
        per_round = max(1, updates_per_round * 20 // context) if context > 20 else updates_per_round
        for job in list(updaters.values()) + list(probes.values()):  # warm-up: allocator, first-call costs
            job()
        flops = {key: updater.flops() for key, updater in updaters.items()}
        times: dict = defaultdict(list)
        for _ in range(rounds):
            for p, probe in probes.items():
                start = time.perf_counter()
                for _ in range(4):
                    probe()
                mm_rates[(context, p)].append(4 * probe.flops / (time.perf_counter() - start))
            for key, updater in updaters.items():
                start = time.perf_counter()
                for _ in range(per_round):
                    updater()
                times[key].append((time.perf_counter() - start) / per_round)
        for (kind, p), updater in updaters.items():
            rows.append({"kind": kind, "context": context, "precision": p, "batch": batch, "threads": threads,
                         "seconds_per_update": statistics.median(times[(kind, p)]), "flops": flops[(kind, p)]})
    rates = {key: statistics.median(r) for key, r in mm_rates.items()}
    for r in rows:
        r["updates_per_s"] = 1.0 / r["seconds_per_update"]
        r["mm_gflops"] = rates[(r["context"], r["precision"])] / 1e9
        r["floor_seconds"] = r["flops"] / rates[(r["context"], r["precision"])]
        r["floor_share"] = r["floor_seconds"] / r["seconds_per_update"]
    return {"cpu": cpu_name(), "bf16_hardware": bf16_hardware(), "threads": threads, "rounds": rounds,
            "mm_size": MM_SIZE,
            "mm_gflops": {f"K={c}": {p: rates[(c, p)] / 1e9 for p in precisions} for c in contexts}, "rows": rows}


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


# --- where the rest of the time goes ------------------------------------------------------------------
OP_GROUPS = (  # first match wins; matched against the profiler's op names
    ("matmul", ("aten::mm", "aten::bmm", "aten::addmm", "aten::baddbmm", "aten::matmul", "aten::linear",
                "aten::_scaled_dot_product", "mkldnn")),
    ("WKV kernel", ("drwkv::wkv",)),
    ("token mix", ("drwkv::token_mix",)),
    ("dropout", ("aten::bernoulli", "aten::native_dropout", "aten::dropout", "drwkv::dropout_mask")),
    ("norm", ("layer_norm", "group_norm")),  # also drwkv::group_norm_gate (GroupNorm and SiLU gate)
    ("optimizer", ("Optimizer.", "aten::_foreach", "aten::_fused_adam", "aten::addcdiv", "aten::addcmul",
                   "aten::lerp", "aten::sqrt")),
    ("copy / layout", ("aten::copy_", "aten::_to_copy", "aten::clone", "aten::cat", "aten::stack",
                       "aten::contiguous", "aten::fill_", "aten::zero_", "aten::zeros", "aten::empty",
                       "aten::resize_", "aten::as_strided", "aten::transpose", "aten::view", "aten::reshape",
                       "aten::permute", "aten::unsqueeze", "aten::select", "aten::slice", "aten::t",
                       "aten::expand", "aten::new_", "aten::unbind", "aten::split")),
    ("activation", ("gelu", "tanh", "sigmoid", "silu", "relu", "threshold", "aten::softmax", "_softmax")),
    ("reduction", ("aten::sum", "aten::mean", "aten::norm", "aten::linalg_vector_norm", "aten::max")),
    ("elementwise", ("aten::mul", "aten::add", "aten::sub", "aten::div", "aten::where", "aten::pow",
                     "aten::square", "aten::neg", "aten::exp", "aten::clamp", "aten::rsub")),
)


def op_group(name: str) -> str:
    # A custom op's forward runs inside its autograd node ("GeneratedBackwardFor_drwkv_<op>_forward..."),
    # which the profiler lists instead of the op: count it with its op.
    name = name.replace("GeneratedBackwardFor_drwkv_", "drwkv::")
    for group, patterns in OP_GROUPS:
        if any(p in name for p in patterns):
            return group
    return "other (Python, autograd engine, small ops)"


def profile(kind: str, context: int, batch: int, precision: str, threads: int, updates: int = 3) -> dict:
    """Self CPU time of one update's ops, summed by group (ms per update)."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    torch.set_num_threads(threads)
    updater = Updater(kind, context, batch, precision)
    updater()
    updater()
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(updates):
            updater()
    groups: dict[str, float] = defaultdict(float)
    for event in prof.key_averages():
        groups[op_group(event.key)] += event.self_cpu_time_total / 1000.0 / updates
    return dict(sorted(groups.items(), key=lambda kv: -kv[1]))


# --- reporting ----------------------------------------------------------------------------------------
def table(result: dict) -> str:
    rows = result["rows"]
    rates = result["mm_gflops"]
    lines = [f"CPU: {result['cpu']} ({result['bf16_hardware'] or 'no AMX/AVX512-BF16'}), "
             f"{result['threads']} threads, {result['rounds']} rounds; torch.mm {MM_SIZE}^3 in each K's rounds: "
             + "; ".join(f"{k} " + ", ".join(f"{p} {rate:.0f} GFLOP/s" for p, rate in by_p.items())
                         for k, by_p in rates.items()), "",
             "| K | kind | precision | updates/s | ms/update | vs DT | bf16 speed-up | GFLOP/update | "
             "floor ms | floor share |", "|---|---|---|---|---|---|---|---|---|---|"]
    by = {(r["kind"], r["context"], r["precision"]): r for r in rows}
    for r in rows:
        dt = by.get(("dt", r["context"], r["precision"]))
        vs_dt = f"{r['updates_per_s'] / dt['updates_per_s']:.2f}x" if dt else ""
        fp32 = by.get((r["kind"], r["context"], "fp32"))
        speedup = f"{r['updates_per_s'] / fp32['updates_per_s']:.2f}x" if r["precision"] != "fp32" and fp32 else ""
        lines.append(f"| {r['context']} | {r['kind']} | {r['precision']} | {r['updates_per_s']:.2f} | "
                     f"{1000 * r['seconds_per_update']:.0f} | {vs_dt} | "
                     f"{speedup} | {r['flops'] / 1e9:.1f} | {1000 * r['floor_seconds']:.0f} | "
                     f"{100 * r['floor_share']:.0f}% |")
    return "\n".join(lines)


def verdicts(result: dict) -> list[str]:
    by = {(r["kind"], r["context"], r["precision"]): r for r in result["rows"]}
    contexts = sorted({r["context"] for r in result["rows"]})
    precisions = sorted({r["precision"] for r in result["rows"]}, key=PRECISIONS.index)
    out = []

    def verdict(ok):
        return "met" if ok else "MISSED"

    kinds = {r["kind"] for r in result["rows"]}
    for p in precisions:
        for context in contexts:
            if not {"dt", "drwkv6"} <= kinds:
                break
            need = 1.0 if context <= 20 else 2.0
            ratio = by[("drwkv6", context, p)]["updates_per_s"] / by[("dt", context, p)]["updates_per_s"]
            out.append(f"{p} K={context}: drwkv6 / dt = {ratio:.2f}x (target >= {need:.0f}x): {verdict(ratio >= need)}")
    if "bf16" in precisions and "fp32" in precisions:
        for context in contexts:
            for kind in [k for k in KINDS if k in kinds]:
                s = by[(kind, context, "bf16")]["updates_per_s"] / by[(kind, context, "fp32")]["updates_per_s"]
                out.append(f"K={context} {kind}: bf16 speed-up {s:.2f}x (target >= 1.5x): {verdict(s >= 1.5)}")
    if "fp32" in precisions and 20 in contexts:
        for kind in [k for k in ("dt", "drwkv6") if k in kinds]:
            share = by[(kind, 20, "fp32")]["floor_share"]
            out.append(f"fp32 K=20 {kind}: {100 * share:.0f}% of its matmul floor (target >= 50%): "
                       f"{verdict(share >= 0.5)}")
    return out


def profile_table(profiles: dict) -> str:
    groups = sorted({g for p in profiles.values() for g in p}, key=lambda g: -max(p.get(g, 0) for p in profiles.values()))
    names = list(profiles)
    lines = ["| op group (self CPU ms per update) | " + " | ".join(names) + " |",
             "|---|" + "---|" * len(names)]
    for g in groups:
        cells = []
        for n in names:
            total = sum(profiles[n].values())
            ms = profiles[n].get(g, 0.0)
            cells.append(f"{ms:.0f} ({100 * ms / total:.0f}%)")
        lines.append(f"| {g} | " + " | ".join(cells) + " |")
    lines.append("| total | " + " | ".join(f"{sum(profiles[n].values()):.0f}" for n in names) + " |")
    return "\n".join(lines)


# --- training cost against context length: every (kind, K) in a fresh process --------------------------
# Peak RSS only rises within a process, so each (kind, K) is measured in its own child process; the rounds
# interleave the children (round 1: every K and kind, round 2: again, ...) so a load that comes and goes
# slows all of them alike and the ratios within one run hold.
def child_measure(spec: dict) -> dict:
    """Run in the child: one warm-up update, then ``updates`` timed ones; times and the RSS peak."""
    torch.set_num_threads(spec["threads"])
    updater = Updater(spec["kind"], spec["context"], spec["batch"], spec["precision"], **spec["model"])
    before = rss_mb()
    updater()
    times = []
    for _ in range(spec["updates"]):
        start = time.perf_counter()
        updater()
        times.append(time.perf_counter() - start)
    peak = peak_rss_mb()
    return {"seconds_per_update": statistics.median(times), "peak_rss_mb": peak, "rss_before_mb": before,
            "params": sum(p.numel() for p in updater.trainer.model.parameters())}


def run_child(spec: dict) -> dict:
    import subprocess
    import sys

    done = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"bench child {spec['kind']} K={spec['context']} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def measure_contexts(contexts, kinds, batch, precision, threads, rounds, updates, model) -> dict:
    samples: dict = defaultdict(list)
    for _ in range(rounds):
        for context in contexts:
            for kind in kinds:
                spec = {"kind": kind, "context": context, "batch": batch, "precision": precision,
                        "threads": threads, "model": model,
                        "updates": max(1, updates * 20 // context) if context > 20 else updates}
                samples[(kind, context)].append(run_child(spec))
                print(f"{kind} K={context}: {1000 * samples[(kind, context)][-1]['seconds_per_update']:.0f} ms, "
                      f"peak {samples[(kind, context)][-1]['peak_rss_mb']:.0f} MB", flush=True)
    rows = []
    for (kind, context), runs in samples.items():
        rows.append({"kind": kind, "context": context, "batch": batch, "precision": precision, "threads": threads,
                     "seconds_per_update": statistics.median(r["seconds_per_update"] for r in runs),
                     "peak_rss_mb": statistics.median(r["peak_rss_mb"] for r in runs),
                     "rss_increase_mb": statistics.median(r["peak_rss_mb"] - r["rss_before_mb"] for r in runs),
                     "params": runs[0]["params"]})
    return {"cpu": lscpu_model(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rounds": rounds,
            "batch": batch, "threads": threads, "precision": precision, "model": model, "rows": rows}


def lscpu_model() -> str:
    import subprocess

    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, StopIteration):
        return cpu_name()


def context_table(result: dict, command: str) -> str:
    by = {(r["kind"], r["context"]): r for r in result["rows"]}
    model = result["model"]
    lines = [f"Date: {result['date']}. Machine: {result['cpu']} (lscpu model name), {result['threads']} thread(s), "
             f"{result['precision']}, shared with a nice-10 experiment grid on the same 2 cores (ratios within "
             "this run hold; absolute times are of a loaded machine).", "",
             f"Command: `{command}`", "",
             f"Model: embedding {model.get('embed_dim', 128)}, {model.get('n_layers', 3)} layers (DT 1 attention "
             f"head, RWKV head size {model.get('head_size', 64)}); batch {result['batch']} segments of K steps "
             f"(3K tokens); one update = forward, masked MSE, backward, clipping, AdamW; median of "
             f"{result['rounds']} rounds, each (kind, K) in a fresh process. Peak RSS is the process's maximum "
             "resident set; 'increase' is that minus the RSS just before the first update (model and batch "
             "built: the training step's own memory).", "",
             "| K | tokens | kind | ms/update | vs DT | peak RSS MB | increase MB | increase vs DT |",
             "|---|---|---|---|---|---|---|---|"]
    for r in sorted(result["rows"], key=lambda r: (r["context"], r["kind"])):
        dt = by.get(("dt", r["context"]))
        time_ratio = f"{r['seconds_per_update'] / dt['seconds_per_update']:.2f}x" if dt and r["kind"] != "dt" else ""
        mem_ratio = f"{r['rss_increase_mb'] / dt['rss_increase_mb']:.2f}x" if dt and r["kind"] != "dt" else ""
        lines.append(f"| {r['context']} | {3 * r['context']} | {r['kind']} | {1000 * r['seconds_per_update']:.0f} | "
                     f"{time_ratio} | {r['peak_rss_mb']:.0f} | {r['rss_increase_mb']:.0f} | {mem_ratio} |")
    largest = max(r["context"] for r in result["rows"])
    dt, rwkv = by.get(("dt", largest)), by.get(("drwkv6", largest))
    if dt and rwkv:
        t = rwkv["seconds_per_update"] / dt["seconds_per_update"]
        m = rwkv["rss_increase_mb"] / dt["rss_increase_mb"]
        lines += ["", f"- K={largest}: DRWKV6 / DT time {t:.2f}x (target <= 0.5x): {'met' if t <= 0.5 else 'MISSED'}",
                  f"- K={largest}: DRWKV6 / DT training memory (increase) {m:.2f}x (target <= 0.25x): "
                  f"{'met' if m <= 0.25 else 'MISSED'}; peak RSS {rwkv['peak_rss_mb'] / dt['peak_rss_mb']:.2f}x"]
    return "\n".join(lines)


def context_plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_time, ax_mem) = plt.subplots(1, 2, figsize=(10, 4))
    for index, kind in enumerate(sorted({r["kind"] for r in result["rows"]})):
        rows = sorted((r for r in result["rows"] if r["kind"] == kind), key=lambda r: r["context"])
        ks, color = [r["context"] for r in rows], f"C{index}"
        ax_time.plot(ks, [1000 * r["seconds_per_update"] for r in rows], "o-", color=color, label=kind)
        ax_mem.plot(ks, [r["rss_increase_mb"] for r in rows], "o-", color=color, label=f"{kind} (increase)")
        ax_mem.plot(ks, [r["peak_rss_mb"] for r in rows], "o:", color=color, alpha=0.5, label=f"{kind} (peak RSS)")
    for ax, label in ((ax_time, "ms per update"), (ax_mem, "training memory, MB")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("context K (steps; 3K tokens)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    model = result["model"]
    fig.suptitle(f"training cost against K: batch {result['batch']}, width {model.get('embed_dim', 128)}, "
                 f"{model.get('n_layers', 3)} layers, {result['threads']} thread(s), {result['precision']}, "
                 f"{result['cpu']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--contexts", type=int, nargs="+", default=[20, 200])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=list(PRECISIONS))
    parser.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    parser.add_argument("--updates", type=int, default=4,
                        help="updates per kind per round at K = 20 (fewer at larger K: 4 x 20 / K, at least 1)")
    parser.add_argument("--profile", action="store_true", help="also profile DT and DRWKV6 at every K")
    parser.add_argument("--out", help="results file stem in bench/results/ (default train_throughput, "
                        "train_context with --memory)")
    parser.add_argument("--memory", action="store_true",
                        help="ms/update and peak RSS against K, each (kind, K) in a fresh process (first precision)")
    parser.add_argument("--embed-dim", type=int, help="model width (default: the model default, 128)")
    parser.add_argument("--layers", type=int, help="model depth (default: the model default, 3)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child_measure(json.loads(args.child))))
        return
    if args.memory:
        memory_main(args)
        return
    args.out = args.out or "train_throughput"
    result = measure(tuple(args.contexts), args.batch, args.rounds, args.updates, threads=args.threads,
                     precisions=tuple(args.precisions), kinds=tuple(args.kinds))
    text = table(result) + "\n\n" + "\n".join(f"- {v}" for v in verdicts(result))
    if args.profile:
        profiles = {f"{kind} {p} K={k}": profile(kind, k, args.batch, p, args.threads, updates=3 if k <= 20 else 1)
                    for k in args.contexts for kind in ("dt", "drwkv6") if kind in args.kinds
                    for p in args.precisions}
        result["profiles"] = profiles
        text += "\n\n" + profile_table(profiles)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.out}.json").write_text(json.dumps(result, indent=2))
    (RESULTS / f"{args.out}.md").write_text(text + "\n")
    print(text)



def memory_main(args) -> None:
    import shlex
    import sys

    model = {key: value for key, value in (("embed_dim", args.embed_dim), ("n_layers", args.layers))
             if value is not None}
    result = measure_contexts(tuple(args.contexts), tuple(args.kinds), args.batch, args.precisions[0], args.threads,
                              args.rounds, args.updates, model)
    stem = args.out or "train_context"
    command = "python bench/bench_train.py " + shlex.join(sys.argv[1:])
    text = context_table(result, command)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2))
    (RESULTS / f"{stem}.md").write_text(text + "\n")
    context_plot(result, RESULTS / f"{stem}.png")
    print(text)

# --- pytest-benchmark entry points -------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("context", [20, 200])
@pytest.mark.parametrize("kind", KINDS)
def test_update_throughput(benchmark, kind, context, precision):
    updater = Updater(kind, context, 64, precision)
    updater()
    loss = benchmark.pedantic(updater, rounds=5, iterations=2)
    assert np.isfinite(loss)
    benchmark.extra_info["updates_per_s"] = 1.0 / benchmark.stats["median"]
    benchmark.extra_info["gflop_per_update"] = updater.flops() / 1e9


if __name__ == "__main__":
    main()
