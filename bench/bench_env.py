"""Environment steps per second per core for the D'Claw turn-valve envs (single process, torch-free).

Each valve runs full 40-step episodes (reset included) with uniformly random actions drawn beforehand.
Reports wall-clock and process-CPU rates per valve and overall; the target is >= 1,500 steps/s per core
(per second of CPU time of this single-threaded process).

    python bench/bench_env.py                   # all ten valves, 2,000 steps each
    python bench/bench_env.py --steps 400 --valves 0 3 9 --random
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

TARGET_STEPS_PER_SECOND = 1500.0


def bench_valve(valve: int, steps: int, randomize: bool, seed: int) -> dict:
    from drwkv_envs.dclaw import DClawTurnEnv
    from drwkv_envs.registration import EPISODE_STEPS

    env = DClawTurnEnv(valve=valve, randomize=randomize)
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, 9)).astype(np.float32)
    env.reset(seed=seed)
    for a in actions[:EPISODE_STEPS]:  # warm-up episode (caches, lazy allocations)
        env.step(a)
    wall, cpu = time.perf_counter(), time.process_time()
    for i, a in enumerate(actions):
        if i % EPISODE_STEPS == 0:
            env.reset()
        env.step(a)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env.close()
    return {"valve": valve, "steps": steps, "wall_s": wall, "cpu_s": cpu,
            "steps_per_s_wall": steps / wall, "steps_per_s_cpu": steps / cpu}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="environment steps per valve")
    parser.add_argument("--valves", type=int, nargs="*", default=list(range(10)))
    parser.add_argument("--random", action="store_true", help="the randomised task variant")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args(argv)
    if args.steps < 40:
        parser.error("--steps must be at least 40 (one episode)")

    rows = [bench_valve(v, args.steps, args.random, args.seed + v) for v in args.valves]
    total_steps = sum(r["steps"] for r in rows)
    overall_wall = total_steps / sum(r["wall_s"] for r in rows)
    overall_cpu = total_steps / sum(r["cpu_s"] for r in rows)

    import mujoco

    print(f"D'Claw turn-valve env throughput (mujoco {mujoco.__version__}, 1 process, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}, {'random' if args.random else 'fixed'} task)")
    print(f"{'valve':>5} {'steps':>7} {'steps/s (wall)':>15} {'steps/s (cpu)':>14}")
    for r in rows:
        print(f"{r['valve']:>5} {r['steps']:>7} {r['steps_per_s_wall']:>15.0f} {r['steps_per_s_cpu']:>14.0f}")
    print(f"{'all':>5} {total_steps:>7} {overall_wall:>15.0f} {overall_cpu:>14.0f}")
    # Per core = per second of this process's CPU time; on a busy machine the wall clock also counts the
    # time other processes hold the core, so both are printed.
    verdict = "met" if overall_cpu >= TARGET_STEPS_PER_SECOND else "MISSED"
    print(f"target >= {TARGET_STEPS_PER_SECOND:.0f} steps/s per core (CPU time): {verdict}"
          f"{'' if overall_wall >= TARGET_STEPS_PER_SECOND else ' (wall clock below target: machine busy?)'}")
    assert "torch" not in sys.modules, "the environment benchmark must not import torch"
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "steps_per_s_wall": overall_wall, "steps_per_s_cpu": overall_cpu,
                       "load_average": os.getloadavg()[0]}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
