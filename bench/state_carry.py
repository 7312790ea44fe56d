"""Issue 16's evidence: DRWKV6 trained on {random segments, state-carry} x evaluated {window, recurrent}.

For every dataset, seed and training regime, one ``python -m drwkv.train`` run (resumable; skipped when its
summary exists). Its final model is then evaluated in both modes on the same seeded episodes, and the
per-action latency of each mode is timed at batch 1 (step + push_action after 100 steps of history, median
of 200 actions, one thread). Results: ``--results``/results.json, table.md and modes.png.

    nice -n 5 python bench/state_carry.py --datasets halfcheetah-medium --seeds 0
    nice -n 5 python bench/state_carry.py --datasets dclaw-T0-expert --seeds 0 1 2

Sizes are the quick preset's (embedding 64, 2 layers, head size 32, K = 20, batch 64) unless flags say
otherwise; ``--updates`` sets the run length.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REGIMES = {"random": False, "carry": True}
MODES = ("window", "recurrent")


def train(dataset: str, regime: str, seed: int, args) -> Path:
    out = Path(args.runs) / dataset / regime / f"seed{seed}"
    if (out / "summary.json").exists():
        return out
    out.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "drwkv.train", "--dataset", dataset, "--kind", "drwkv6", "--seed", str(seed),
               "--updates", str(args.updates), "--state-carry" if REGIMES[regime] else "--no-state-carry",
               "--eval-mode", "recurrent",
               "--eval-every", "0", "--eval-episodes", "1", "--num-threads", str(args.threads),
               "--no-progress", "--no-tensorboard", "--out", str(out)] + args.train_args
    started = time.perf_counter()
    with open(out.with_suffix(".log"), "w") as log:
        subprocess.run(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, check=True)
    print(f"trained {dataset} {regime} seed {seed} in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return out


def latency_ms(model, mode: str, actions: int = 200, history: int = 100) -> float:
    import torch

    from drwkv.training.evaluation import history_kwargs

    c = model.config
    g = torch.Generator().manual_seed(0)
    state = model.initial_state(1, **history_kwargs(model, mode))
    times = []
    for t in range(history + actions):
        obs, rtg = torch.randn(1, c.state_dim, generator=g), torch.randn(1, generator=g)
        start = time.perf_counter()
        action, state = model.step(state, rtg, obs, torch.tensor([t]))
        state = model.push_action(state, action)
        if t >= history:
            times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def measure(run_dir: Path, episodes: int) -> dict:
    import numpy as np
    import torch

    from drwkv.models import load_model
    from drwkv.training.config import TrainConfig
    from drwkv.training.datasets import open_dataset
    from drwkv.training.evaluation import eval_env_kwargs, evaluate_model
    from drwkv.training.segments import StateNormalizer

    cached = run_dir / "modes.json"
    if cached.exists():
        return json.loads(cached.read_text())
    config = TrainConfig(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in json.loads((run_dir / "config.json").read_text()).items()})
    policy = json.loads((run_dir / "policy.json").read_text())
    dataset = open_dataset(config.dataset, config.cache_dir, config.dataset_episodes)
    model = load_model(run_dir / "model.pt").eval()
    normalizer = StateNormalizer.from_dict(policy["normalizer"])
    result = {"summary": json.loads((run_dir / "summary.json").read_text())}
    for mode in MODES:
        ev = evaluate_model(model, policy["env_id"], normalizer, policy["reward_scale"], policy["target_returns"][0],
                            episodes, config.eval_seed, eval_env_kwargs(policy["env_id"], config.dclaw_eval_noise), mode)
        score = None
        if dataset.metadata.ref_min_score is not None and dataset.metadata.ref_max_score is not None:
            score = float(np.mean(dataset.normalized_score(ev.returns)))
        torch.set_num_threads(1)
        result[mode] = {"return_mean": ev.return_mean, "return_std": ev.return_std, "normalized_score": score,
                        "success_rate": ev.success_rate, "episodes": episodes,
                        "latency_ms": latency_ms(model, mode)}
    cached.write_text(json.dumps(result, indent=2))
    return result


def table(rows: list[dict]) -> str:
    lines = ["| dataset | training | eval mode | seeds | score (mean ± sd over seeds) | success | "
             "latency / action (ms, batch 1) |", "|---|---|---|---|---|---|---|"]
    for dataset in sorted({r["dataset"] for r in rows}):
        for regime in REGIMES:
            for mode in MODES:
                chosen = [r for r in rows if r["dataset"] == dataset and r["regime"] == regime]
                if not chosen:
                    continue
                values = [r[mode]["normalized_score"] if r[mode]["normalized_score"] is not None
                          else r[mode]["return_mean"] for r in chosen]
                success = [r[mode]["success_rate"] for r in chosen if r[mode]["success_rate"] is not None]
                latency = statistics.median(r[mode]["latency_ms"] for r in chosen)
                sd = statistics.stdev(values) if len(values) > 1 else 0.0
                lines.append(f"| {dataset} | {regime} | {mode} | {len(chosen)} | {statistics.mean(values):.1f} ± "
                             f"{sd:.1f} | {f'{100 * statistics.mean(success):.0f}%' if success else '-'} | "
                             f"{latency:.2f} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    datasets = sorted({r["dataset"] for r in rows})
    combos = [(regime, mode) for regime in REGIMES for mode in MODES]
    fig, axes = plt.subplots(1, len(datasets) + 1, figsize=(4.5 * (len(datasets) + 1), 4))
    axes = np.atleast_1d(axes)
    for ax, dataset in zip(axes, datasets):
        for i, (regime, mode) in enumerate(combos):
            chosen = [r for r in rows if r["dataset"] == dataset and r["regime"] == regime]
            values = [r[mode]["normalized_score"] if r[mode]["normalized_score"] is not None
                      else 100 * (r[mode]["success_rate"] or 0.0) for r in chosen]
            if values:
                ax.bar(i, np.mean(values), yerr=np.std(values) if len(values) > 1 else None, capsize=4,
                       color="C0" if regime == "random" else "C1", alpha=0.5 if mode == "window" else 1.0)
                ax.plot([i] * len(values), values, "k.", ms=4)
        scored = any(r[MODES[0]]["normalized_score"] is not None for r in rows if r["dataset"] == dataset)
        ax.set(xticks=range(len(combos)), xticklabels=[f"{r}\n{m}" for r, m in combos], title=dataset,
               ylabel="normalised score" if scored else "success (%)")
        ax.grid(axis="y", alpha=0.3)
    ax = axes[-1]
    for i, (regime, mode) in enumerate(combos):
        latencies = [r[mode]["latency_ms"] for r in rows if r["regime"] == regime]
        if latencies:
            ax.bar(i, statistics.median(latencies), color="C0" if regime == "random" else "C1",
                   alpha=0.5 if mode == "window" else 1.0)
    ax.set(xticks=range(len(combos)), xticklabels=[f"{r}\n{m}" for r, m in combos], ylabel="ms per action",
           title="per-action latency (batch 1, 1 thread)")
    ax.grid(axis="y", alpha=0.3)
    fig.suptitle("DRWKV6: training regime x evaluation mode")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--datasets", nargs="+", default=["halfcheetah-medium"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--runs", default="runs/state-carry")
    parser.add_argument("--results", type=Path, default=ROOT / "bench" / "results" / "state_carry")
    parser.add_argument("train_args", nargs=argparse.REMAINDER, help="after --: more drwkv.train flags")
    args = parser.parse_args()
    args.train_args = [a for a in args.train_args if a != "--"]
    import torch

    torch.set_num_threads(args.threads)
    args.results.mkdir(parents=True, exist_ok=True)
    results_file = args.results / "results.json"
    rows = json.loads(results_file.read_text()) if results_file.exists() else []
    for dataset in args.datasets:
        for seed in args.seeds:
            for regime in REGIMES:
                run_dir = train(dataset, regime, seed, args)
                row = {"dataset": dataset, "regime": regime, "seed": seed, **measure(run_dir, args.eval_episodes)}
                rows = [r for r in rows if (r["dataset"], r["regime"], r["seed"]) != (dataset, regime, seed)] + [row]
                results_file.write_text(json.dumps(rows, indent=2))
                print(f"{dataset} {regime} seed {seed}: " + ", ".join(
                    f"{m} {row[m]['normalized_score'] or row[m]['return_mean']:.1f} ({row[m]['latency_ms']:.2f} ms)"
                    for m in MODES), file=sys.stderr)
    (args.results / "table.md").write_text(table(rows) + "\n")
    plot(rows, args.results / "modes.png")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
