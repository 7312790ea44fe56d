"""Before/after of the RWKV backbone's training step in one process: an older ``drwkv/models/rwkv.py``
(e.g. from a checkout of commit 629aabd, before the fused training forward) against today's, with the same
weights, forward + backward over a (64, T, 128) batch in training mode (dropout 0.1), interleaved rounds.

    git worktree add /tmp/drwkv-629aabd 629aabd
    python bench/bench_rwkv_ab.py /tmp/drwkv-629aabd/drwkv/models/rwkv.py drwkv6 60

The old file is imported under another name and uses today's ops (token_mix and the WKV kernels, which
it shares with today's blocks).
"""
from __future__ import annotations

import importlib.util
import statistics
import sys
import time

import torch

import drwkv.models.rwkv as new
from drwkv.models.config import ModelConfig


def main() -> None:
    old_path, kind, T = sys.argv[1], sys.argv[2], int(sys.argv[3])
    rounds = int(sys.argv[4]) if len(sys.argv) > 4 else 5
    spec = importlib.util.spec_from_file_location("old_rwkv", old_path)
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    torch.set_num_threads(1)
    config = ModelConfig(kind=kind, state_dim=17, act_dim=6)
    torch.manual_seed(0)
    before, after = old.RWKVBackbone(config).train(), new.RWKVBackbone(config).train()
    after.load_state_dict(before.state_dict())
    x = torch.randn(64, T, 128, requires_grad=True)

    def run(model):
        model(x, outputs=slice(1, None, 3)).square().mean().backward()

    times = {"before": [], "after": []}
    run(before), run(after)
    for _ in range(rounds):
        for name, model in (("before", before), ("after", after)):
            start = time.perf_counter()
            run(model)
            times[name].append(time.perf_counter() - start)
    b, a = statistics.median(times["before"]), statistics.median(times["after"])
    print(f"{kind} T={T}: before {1000 * b:.0f} ms, after {1000 * a:.0f} ms, speed-up {b / a:.2f}x")


if __name__ == "__main__":
    main()
