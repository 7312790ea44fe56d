"""Datasets made the way D4RL made its own: rollouts of committed behaviour policies (SAC experts for
D'Claw, TQC for locomotion), actions sampled from them.

D'Claw: ``dclaw-T{k}-expert``, episodes of the valve's expert. Locomotion (gymnasium v5):
``<env>-medium`` (rollouts of a policy at about a third of expert return), ``<env>-medium-replay``
(rollouts of the actors saved along that policy's training run up to medium level, an equal share of
steps each; the run's replay buffer itself is too large to commit) and ``<env>-medium-expert``
(medium + expert rollouts, needs an ``<env>-expert`` policy).
Every builder fails with a clear error when a policy it needs is not committed: no random stand-ins.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from drwkv.datasets.reference_scores import reference_scores
from drwkv.datasets.policy_store import actor_names, has_actor, load_actor
from drwkv.datasets.registry import DCLAW_VALVES, LOCOMOTION_IDS, POLICY_DIR, gym_id, make_env
from drwkv.datasets.rollouts import RolloutResult, rollout
from drwkv.datasets.sac_actor import SquashedGaussianActor
from drwkv.datasets.trajectories import DatasetMetadata, TrajectoryDataset, concatenate

LOCOMOTION_LEVELS = ("medium", "medium-replay", "medium-expert")


class MissingPolicyError(FileNotFoundError):
    """A dataset needs a behaviour policy that is not committed (train it with ``python -m drwkv.experts``)."""


@dataclass(frozen=True)
class Policy:
    name: str
    actor: SquashedGaussianActor
    report: dict  # the policy's JSON: measured returns, training command, ...

    @property
    def fingerprint(self) -> str:
        return self.actor.fingerprint()


def load_policy(name: str, policy_dir: Path | None = None, needed_for: str = "") -> Policy:
    json_path = Path(policy_dir or POLICY_DIR) / f"{name}.json"
    if not has_actor(name, policy_dir):
        if name.startswith("dclaw"):
            train_hint = f"python -m drwkv.experts train {name} --stop-success 0.95"
        else:
            env = name.split("-")[0]
            train_hint = f"python -m drwkv.experts train {env} --name {name}"
        raise MissingPolicyError(
            f"no committed policy {name!r} (looked in {Path(policy_dir or POLICY_DIR)})"
            f"{' for ' + needed_for if needed_for else ''}; "
            f"train one with `{train_hint} ...` (see docs/datasets.md), or build from the "
            "policies that exist (`python -m drwkv.data list`)"
        )
    report = json.loads(json_path.read_text()) if json_path.is_file() else {}
    return Policy(name=name, actor=load_actor(name, policy_dir), report=report)


def available_policies(policy_dir: Path | None = None) -> list[str]:
    return actor_names(policy_dir)


def available_dclaw_valves(policy_dir: Path | None = None) -> list[int]:
    names = set(available_policies(policy_dir))
    return [valve for valve in DCLAW_VALVES if f"dclaw-T{valve}" in names]


def _reference_from_report(report: dict) -> tuple[float | None, float | None]:
    """Random-policy and expert returns measured when the policy was trained (D'Claw has no D4RL table).

    The expert's reference is its mean return over the 50 sampled-action evaluation episodes: the Fixed
    task's mode episodes are all one episode, and sampled actions are what the datasets hold.
    """
    evaluation = report.get("evaluation", {})
    low = evaluation.get("random", {}).get("return_mean")
    high = evaluation.get("sampled", {}).get("return_mean")
    return (low, high) if low is not None and high is not None else (None, None)


def _dataset(result: RolloutResult, metadata: DatasetMetadata) -> TrajectoryDataset:
    return TrajectoryDataset(**result.arrays(), metadata=metadata)


def _rollout_extra(result: RolloutResult, policy: Policy, seed: int) -> dict:
    extra = {"policy": policy.name, "policy_sha256": policy.fingerprint, "seed": seed,
             "actions": "sampled from the policy's tanh-Gaussian", "rollout_seconds": round(result.seconds, 3)}
    if result.successes is not None:
        extra["success_rate"] = float(result.successes.mean())
    return extra


def build_dclaw(valve: int, episodes: int, seed: int = 0, policy_dir: Path | None = None,
                batch: int = 16, progress: bool = False) -> TrajectoryDataset:
    """``episodes`` rollouts of valve ``valve``'s committed SAC expert, actions sampled (as D4RL did)."""
    if valve not in DCLAW_VALVES:
        raise ValueError(f"build_dclaw: valve must be one of {list(DCLAW_VALVES)}, got {valve}")
    name = f"dclaw-T{valve}"
    policy = load_policy(name, policy_dir, needed_for=f"the {name}-expert dataset")
    trained_on = policy.report.get("env_id")
    if trained_on is not None and trained_on != gym_id(name):
        raise MissingPolicyError(
            f"policy {name!r} was trained on {trained_on}, not {gym_id(name)}; retrain it with "
            f"`python -m drwkv.experts train {name} ...` (its JSON lists the command used)")
    result = rollout(lambda: make_env(name), policy.actor, seed=seed, episodes=episodes, sample=True,
                     batch=batch, progress=progress, description=f"{name}-expert")
    low, high = _reference_from_report(policy.report)
    return _dataset(result, DatasetMetadata(
        name=f"{name}-expert", env_id=gym_id(name),
        source=f"drwkv.data: {episodes} episodes of SAC expert {name}",
        ref_min_score=low, ref_max_score=high, extra={**_rollout_extra(result, policy, seed), "valve": valve},
    ))


def _locomotion_part(env: str, policy: Policy, steps: int, seed: int, batch: int, progress: bool) -> TrajectoryDataset:
    result = rollout(lambda: make_env(env), policy.actor, seed=seed, min_steps=steps, sample=True,
                     batch=batch, progress=progress, description=policy.name)
    low, high = reference_scores(env)
    return _dataset(result, DatasetMetadata(
        name=policy.name, env_id=gym_id(env), source=f"drwkv.data: rollouts of {policy.name}",
        ref_min_score=low, ref_max_score=high, extra=_rollout_extra(result, policy, seed)))


def medium_replay_schedule(env: str, policy_dir: Path | None = None) -> list[tuple[str, int]]:
    """Actors saved along the medium policy's run, up to (and including) the one reaching medium level,
    each with the training steps it stands for: those since the snapshot before it.

    D4RL's medium-replay is the run's replay buffer, where every training step put in one transition;
    weighting each actor by its steps keeps that when snapshots are taken more often in some stretch
    of the run (``--dense-snapshot-every``)."""
    medium = load_policy(f"{env}-medium", policy_dir, needed_for=f"{env}-medium-replay")
    entries = sorted((entry for entry in medium.report.get("snapshots", [])
                      if entry["steps"] <= medium.report["train_steps"]), key=lambda entry: entry["steps"])
    if not entries:
        raise MissingPolicyError(
            f"{env}-medium-replay needs the actors saved along the {env}-medium run (its JSON lists none); "
            "retrain with --snapshot-every N --export-snapshots")
    starts = [0] + [int(entry["steps"]) for entry in entries[:-1]]
    return [(entry["policy"], int(entry["steps"]) - start) for entry, start in zip(entries, starts)]


def medium_replay_snapshots(env: str, policy_dir: Path | None = None) -> list[str]:
    """The medium-replay actors' names (see ``medium_replay_schedule``)."""
    return [name for name, _ in medium_replay_schedule(env, policy_dir)]


def build_locomotion(env: str, level: str, steps: int, seed: int = 0, policy_dir: Path | None = None,
                     batch: int = 16, progress: bool = False) -> TrajectoryDataset:
    """A D4RL-style locomotion dataset of at least ``steps`` transitions (whole episodes)."""
    if env not in LOCOMOTION_IDS:
        raise ValueError(f"build_locomotion: env must be one of {list(LOCOMOTION_IDS)}, got {env!r}")
    if level not in LOCOMOTION_LEVELS:
        raise ValueError(f"build_locomotion: level must be one of {LOCOMOTION_LEVELS}, got {level!r}")
    name = f"{env}-{level}"
    low, high = reference_scores(env)
    if level == "medium":
        part = _locomotion_part(env, load_policy(f"{env}-medium", policy_dir, name), steps, seed, batch, progress)
        return part.with_metadata(name=name)
    if level == "medium-replay":
        schedule = medium_replay_schedule(env, policy_dir)
        total = sum(weight for _, weight in schedule)
        parts, records, represented, rolled_out = [], [], 0, 0
        for policy_name, weight in schedule:
            # Each actor rolls out its cumulative share of `steps` minus what the actors before it already
            # gave. Quotas taken one by one would each round up to whole episodes, and those overshoots add
            # up (16 HalfCheetah actors of 1,000-step episodes made 212k of a 202k target); this way the
            # total overshoots by less than one episode. An actor whose share the episodes before it already
            # cover (a share shorter than an episode) adds none.
            represented += weight
            quota = steps * represented // total - rolled_out
            record = {"policy": policy_name, "train_steps_represented": weight, "transitions": 0}
            if quota > 0:
                part = _locomotion_part(env, load_policy(policy_name, policy_dir, name), quota, seed, batch,
                                        progress)
                parts.append(part)
                rolled_out += part.num_transitions
                record.update(transitions=part.num_transitions, return_mean=float(part.episode_returns.mean()))
            records.append(record)
        extra = {"parts": records, "seed": seed}
    else:
        medium = load_policy(f"{env}-medium", policy_dir, name)
        expert = load_policy(f"{env}-expert", policy_dir, name)
        parts = [_locomotion_part(env, medium, steps // 2, seed, batch, progress),
                 _locomotion_part(env, expert, steps // 2, seed, batch, progress)]
        extra = {"parts": [p.metadata.extra for p in parts], "seed": seed}
    return concatenate(parts, DatasetMetadata(
        name=name, env_id=gym_id(env), source=f"drwkv.data: {level} recipe from D4RL",
        ref_min_score=low, ref_max_score=high, extra=extra))

