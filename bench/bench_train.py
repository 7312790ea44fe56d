"""Training throughput: updates per second of every model kind at the same width and depth.

One update = the trainer's real step (parallel forward on a batch of K-step segments, masked MSE,
backward, gradient clipping, AdamW), on the default model size (embedding 128, 3 layers, head size 64,
batch 64), for context lengths K = 20 (60 tokens) and K = 200 (600 tokens). All kinds are measured in
the same run, interleaved round by round, so a busy machine slows them alike and the ratios hold.

    python bench/bench_train.py                       # -> bench/results/train_throughput.{json,md}
    python -m pytest bench/bench_train.py --benchmark-only   # the same through pytest-benchmark

Targets: DRWKV6 no slower than DT at K = 20, and at least 2x faster at K = 200.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from drwkv.models import make_model
from drwkv.training.segments import Batch
from drwkv.training.allocator import keep_freed_memory
from drwkv.training.trainer import masked_action_loss, make_optimizer

KINDS = ("dt", "drwkv4", "drwkv5", "drwkv6")
STATE_DIM, ACT_DIM = 17, 6
RESULTS = Path(__file__).resolve().parent / "results"


def synthetic_batch(batch: int, context: int, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(states=torch.randn(batch, context, STATE_DIM, generator=g),
                 actions=torch.rand(batch, context, ACT_DIM, generator=g) * 2 - 1,
                 returns_to_go=torch.randn(batch, context, generator=g),
                 timesteps=torch.randint(0, 1000 - context, (batch, 1), generator=g) + torch.arange(context),
                 padding_mask=torch.ones(batch, context, dtype=torch.bool))


class Updater:
    """The trainer's update on a fixed batch (data sampling is not what is being measured)."""

    def __init__(self, kind: str, context: int, batch: int):
        keep_freed_memory()  # as the Trainer does
        torch.manual_seed(0)
        self.model = make_model(kind, STATE_DIM, ACT_DIM, context_len=context, max_ep_len=1000).train()
        self.optimizer = make_optimizer(self.model, 1e-4, 1e-4, (0.9, 0.999))
        self.batch = synthetic_batch(batch, context)

    def __call__(self) -> float:
        b = self.batch
        loss = masked_action_loss(self.model(b.states, b.actions, b.returns_to_go, b.timesteps,
                                             padding_mask=b.padding_mask), b.actions, b.padding_mask)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 0.25)
        self.optimizer.step()
        return float(loss.detach())


def measure(contexts=(20, 200), batch=64, rounds=5, updates_per_round=4, threads=2) -> list[dict]:
    torch.set_num_threads(threads)
    rows = []
    for context in contexts:
        updaters = {kind: Updater(kind, context, batch) for kind in KINDS}
        for updater in updaters.values():  # warm-up: allocator, first-call costs
            updater()
        times: dict[str, list[float]] = {kind: [] for kind in KINDS}
        for _ in range(rounds):
            for kind, updater in updaters.items():
                start = time.perf_counter()
                for _ in range(updates_per_round):
                    updater()
                times[kind].append((time.perf_counter() - start) / updates_per_round)
        for kind in KINDS:
            seconds = statistics.median(times[kind])
            rows.append({"kind": kind, "context": context, "batch": batch, "threads": threads,
                         "seconds_per_update": seconds, "updates_per_s": 1.0 / seconds})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| K (steps) | kind | updates/s | ms/update | vs DT |", "|---|---|---|---|---|"]
    for context in sorted({r["context"] for r in rows}):
        dt = next(r for r in rows if r["context"] == context and r["kind"] == "dt")
        for r in (r for r in rows if r["context"] == context):
            lines.append(f"| {context} | {r['kind']} | {r['updates_per_s']:.2f} | {1000 * r['seconds_per_update']:.0f} | "
                         f"{r['updates_per_s'] / dt['updates_per_s']:.2f}x |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--contexts", type=int, nargs="+", default=[20, 200])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    rows = measure(tuple(args.contexts), args.batch, args.rounds, threads=args.threads)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "train_throughput.json").write_text(json.dumps(rows, indent=2))
    text = table(rows)
    (RESULTS / "train_throughput.md").write_text(text + "\n")
    print(text)
    for context in sorted({r["context"] for r in rows}):
        by = {r["kind"]: r["updates_per_s"] for r in rows if r["context"] == context}
        need = 1.0 if context <= 20 else 2.0
        verdict = "met" if by["drwkv6"] >= need * by["dt"] else "MISSED"
        print(f"K={context}: drwkv6 / dt = {by['drwkv6'] / by['dt']:.2f}x (target >= {need:.0f}x): {verdict}")


# --- pytest-benchmark entry points -------------------------------------------------------------------
@pytest.mark.parametrize("context", [20, 200])
@pytest.mark.parametrize("kind", KINDS)
def test_update_throughput(benchmark, kind, context):
    updater = Updater(kind, context, 64)
    updater()
    loss = benchmark.pedantic(updater, rounds=5, iterations=2)
    assert np.isfinite(loss)
    benchmark.extra_info["updates_per_s"] = 1.0 / benchmark.stats["median"]


if __name__ == "__main__":
    main()
