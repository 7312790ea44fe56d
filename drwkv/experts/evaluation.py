"""Seeded evaluation of a numpy actor: its mode, samples from it (what the datasets hold) and a random floor."""
from __future__ import annotations

from drwkv.datasets.registry import make_env
from drwkv.datasets.rollouts import random_policy_returns, rollout
from drwkv.datasets.sac_actor import SquashedGaussianActor

# Evaluation episodes use their own seed block, far from the dataset builds' (seed 0, 1, ...).
EVAL_SEED = 999


def quick_return(entry: dict) -> float | None:
    """A quick evaluation's return with sampled actions (what the datasets hold), else the mode's (a record
    that has no sampled return)."""
    return entry.get("sampled_return_mean", entry.get("return_mean"))


def evaluate_actor(key: str, actor: SquashedGaussianActor, episodes: int, seed: int = EVAL_SEED,
                   quick: bool = False) -> dict:
    """Seeded evaluation of an actor: its mode (deterministic), samples from its distribution (what the
    datasets hold) and, as the normalisation floor, a uniform random policy (skipped when ``quick``).

    ``success_rate`` at the top is the lower of the two modes' rates. The D'Claw Fixed task has no
    randomness of its own, so the mode's episodes are all the same episode; the sampled episodes differ
    by their action noise, and a policy counts as successful only if both succeed.
    """
    if episodes < 1:
        raise ValueError(f"evaluation episodes must be >= 1, got {episodes}")
    report = {"episodes": episodes, "seed": seed}
    for mode, sample in (("deterministic", False), ("sampled", True)):
        result = rollout(lambda: make_env(key), actor, seed=seed, episodes=episodes, sample=sample,
                         batch=min(episodes, 16))
        entry = {
            "return_mean": float(result.episode_returns.mean()),
            "return_std": float(result.episode_returns.std()),
            "return_min": float(result.episode_returns.min()),
            "return_max": float(result.episode_returns.max()),
            "length_mean": float(result.episode_lengths.mean()),
        }
        if result.successes is not None:
            entry["success_rate"] = float(result.successes.mean())
        report[mode] = entry
    if "success_rate" in report["deterministic"]:
        report["success_rate"] = min(report["deterministic"]["success_rate"], report["sampled"]["success_rate"])
    if quick:
        return report
    randoms = random_policy_returns(lambda: make_env(key), episodes, seed)
    report["random"] = {"return_mean": float(randoms.mean()), "return_std": float(randoms.std())}
    return report
