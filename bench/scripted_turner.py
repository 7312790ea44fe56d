"""How often the scripted baseline ``drwkv_envs.scripted.ScriptedTurner`` solves the random D'Claw task.

    python bench/scripted_turner.py                          # valves 0-9, seeds 1000..1009 each
    python bench/scripted_turner.py --valves 3 6 --seeds 20 --first-seed 0

For every valve: ``gym.make(env_id(valve, randomize=True))`` (random start and target, 40 steps), reset
with each seed, ``ScriptedTurner`` with its default gains, and success as the environment defines it
(|angle error| < 0.1 rad at the end of the episode). Prints a markdown table (successes, median final
|error|, mean return per valve) and the total. Behind the ScriptedTurner figure of docs/environments.md.
"""
from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from drwkv_envs import env_id, register_envs
from drwkv_envs.scripted import ScriptedTurner


def run_valve(valve: int, seeds: list[int]) -> tuple[int, float, float]:
    """(successes, median final |error| in rad, mean return) over one episode per seed."""
    env = gym.make(env_id(valve, randomize=True))
    policy = ScriptedTurner()
    successes, errors, returns = 0, [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        policy.reset()
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        successes += bool(info["is_success"])
        errors.append(abs(info["angle_error"]))
        returns.append(total)
    env.close()
    return successes, float(np.median(errors)), float(np.mean(returns))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--valves", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--seeds", type=int, default=10, help="episodes (one per seed) per valve")
    parser.add_argument("--first-seed", type=int, default=1000)
    args = parser.parse_args()
    register_envs()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    started = time.perf_counter()
    print(f"ScriptedTurner on {env_id(0, randomize=True).replace('T0', 'T<k>')}, seeds "
          f"{seeds[0]}..{seeds[-1]}\n")
    print("| valve | success | median final abs(error) (rad) | mean return |\n|---|---|---|---|")
    total = 0
    for valve in args.valves:
        successes, median_error, mean_return = run_valve(valve, seeds)
        total += successes
        print(f"| T{valve} | {successes}/{len(seeds)} | {median_error:.2f} | {mean_return:.1f} |", flush=True)
    print(f"\ntotal: {total} of {len(seeds) * len(args.valves)} episodes within 0.1 rad "
          f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
