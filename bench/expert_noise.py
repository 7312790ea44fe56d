"""How the committed D'Claw SAC experts hold up under evaluation reset noise on the fingers.

    python bench/expert_noise.py                     # valves 0 3 7, noise 0.05 0.1 0.2 rad, 20 episodes
    python bench/expert_noise.py --valves 0 1 2 3 4 5 6 7 8 9 --noise 0.1 --episodes 50

The experts' mode (deterministic) actions, seeded episodes (seeds from ``--seed``) on the fixed task's
ids with ``reset_noise_scale`` set; prints success rate and mean return per valve and noise level.
Behind docs/datasets.md#evaluation-noise and the default ``--dclaw-eval-noise 0.1``. Each expert's
JSON must name the id it is evaluated on (an expert trained on another env version is refused).
"""
from __future__ import annotations

import argparse
import json

import gymnasium as gym

import drwkv  # noqa: F401  (registers the D'Claw ids)
from drwkv.datasets.policy_store import load_actor
from drwkv.datasets.registry import POLICY_DIR
from drwkv.datasets.rollouts import rollout
from drwkv_envs import env_id


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--valves", type=int, nargs="+", default=[0, 3, 7])
    parser.add_argument("--noise", type=float, nargs="+", default=[0.05, 0.1, 0.2])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args()
    print("| valve | reset noise (rad) | success | mean return |\n|---|---|---|---|")
    for valve in args.valves:
        trained_on = json.loads((POLICY_DIR / f"dclaw-T{valve}.json").read_text()).get("env_id")
        if trained_on != env_id(valve):
            raise SystemExit(f"dclaw-T{valve} was trained on {trained_on}, not {env_id(valve)}: retrain it first")
        actor = load_actor(f"dclaw-T{valve}")
        for noise in args.noise:
            result = rollout(lambda: gym.make(env_id(valve), reset_noise_scale=noise), actor, seed=args.seed,
                             episodes=args.episodes, sample=False, batch=10)
            print(f"| T{valve} | {noise:g} | {result.successes.mean():.0%} | {result.episode_returns.mean():.1f} |",
                  flush=True)


if __name__ == "__main__":
    main()
