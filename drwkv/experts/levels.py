"""D4RL's behaviour levels out of one locomotion run, so that a single run serves all three datasets.

Quick returns (recorded with each snapshot) pick a few candidates per level; the full seeded evaluation
decides: the expert is the candidate with the best sampled return, the medium the earlier snapshot nearest
a third of it, accepted only within ``MEDIUM_ACCEPTED`` of it, and the snapshots up to medium are exported
for medium-replay (D4RL used that run's replay buffer; ours is rollouts of the actors it trained).

With ``medium_run`` the medium and its medium-replay snapshots come from a second run of the same env, as
in D4RL, whose medium policies came from separate runs stopped early: one run's return can jump past the
medium band between two snapshots. Any of that run's snapshots may then be the medium.
"""
from __future__ import annotations

import json
from pathlib import Path

from drwkv.datasets.cache import cache_dir
from drwkv.datasets.policy_store import PACK_FOLDER, actor_names, family, save_actors
from drwkv.datasets.registry import gym_id
from drwkv.datasets.sac_actor import SquashedGaussianActor
from drwkv.experts.checkpoints import committed_run_dir
from drwkv.experts.config import LevelsConfig
from drwkv.experts.evaluation import evaluate_actor
from drwkv.experts.sb3 import algorithm_label

MEDIUM_FRACTION = 1 / 3  # D4RL: medium policies reach about a third of the expert's return
MEDIUM_ACCEPTED = (0.25, 0.45)  # a medium outside this share of the expert's return is refused
LEVEL_KEY = "sampled_return_mean"  # the datasets hold sampled actions, so levels are judged on them


def expert_run_folder(name: str, seed: int, cache: str | None = None, workdir: str | None = None,
                      runs_dir: str | None = None) -> Path:
    """A run's folder: ``workdir``, else the cache's, else the committed weights-only copy."""
    if workdir:
        return Path(workdir)
    cached = cache_dir(cache) / "experts" / f"{name}-seed{seed}"
    committed = committed_run_dir(name, seed, runs_dir)
    return cached if (cached / "progress.json").is_file() or not (committed / "progress.json").is_file() \
        else committed


def _seconds_at(progress: dict, steps: int) -> float:
    """The run's training time at ``steps``: interpolated in its checkpoint timeline, else its share of the total."""
    points = [(0, 0.0)] + [(int(a), float(b)) for a, b in progress.get("timeline", [])]
    for (s0, t0), (s1, t1) in zip(points, points[1:]):
        if s0 <= steps <= s1 and s1 > s0:
            return round(t0 + (t1 - t0) * (steps - s0) / (s1 - s0), 1)
    return round(progress["train_seconds"] * steps / max(int(progress["steps"]), 1), 1)


def _snapshot_report(config: LevelsConfig, run: str, progress: dict, snap: dict, name: str, role: str,
                     actor: SquashedGaussianActor, evaluation: dict) -> dict:
    return {
        "name": name,
        "env": config.env,
        "env_id": gym_id(config.env),
        "algorithm": algorithm_label(progress.get("algo", "sac")),
        "role": role,
        "train_steps": int(snap["steps"]),
        "train_seconds": _seconds_at(progress, int(snap["steps"])),
        "selected_from": {"run": run, "run_folder": snap["folder"].name, "run_steps": int(progress["steps"]),
                          "snapshot": snap["file"],
                          "quick_eval": {k: snap[k] for k in ("return_mean", "sampled_return_mean") if k in snap},
                          "run_commands": progress.get("commands", [])},
        "evaluation": evaluation,
        "actor_file": f"{PACK_FOLDER}/{family(name)}.npz",
        "actor_sha256": actor.fingerprint(),
        "command": config.command,
    }


def run_snapshots(config: LevelsConfig, run: str, seed: int, workdir: str | None) -> tuple[dict, list[dict]]:
    """A run's progress record and its snapshots on disk (by step), each with its run folder (``folder``)
    and a quick sampled return."""
    folder = expert_run_folder(run, seed, config.cache_dir, workdir, config.runs_dir)
    progress_path = folder / "progress.json"
    if not progress_path.is_file():
        raise SystemExit(f"levels: no run at {folder} (train it with `python -m drwkv.experts train "
                         f"{config.env} --name {run} --snapshot-every 10000`)")
    progress = json.loads(progress_path.read_text())
    snaps = sorted((s for s in progress.get("snapshots", []) if (folder / "snapshots" / s["file"]).is_file()),
                   key=lambda s: s["steps"])
    if len(snaps) < 3:
        raise SystemExit(f"levels: {folder} has {len(snaps)} snapshots; at least 3 are needed "
                         "(train with --snapshot-every)")
    for snap in snaps:  # a snapshot record without a sampled return is evaluated for one
        snap["folder"] = folder
        if LEVEL_KEY not in snap:
            actor = SquashedGaussianActor.load(folder / "snapshots" / snap["file"])
            snap[LEVEL_KEY] = evaluate_actor(config.env, actor, episodes=10, quick=True)["sampled"]["return_mean"]
    return progress, snaps


class _Evaluations:
    """Each snapshot's ``eval_episodes`` seeded evaluation, run once and remembered."""

    def __init__(self, config: LevelsConfig):
        self.config, self.done = config, {}

    def __call__(self, snap: dict) -> dict:
        where = (snap["folder"], snap["file"])
        if where not in self.done:
            actor = SquashedGaussianActor.load(snap["folder"] / "snapshots" / snap["file"])
            print(f"  evaluating the snapshot at {snap['steps']:,} steps of {snap['folder'].name} (quick sampled "
                  f"return {snap[LEVEL_KEY]:.1f}) over {self.config.eval_episodes} seeded episodes ...", flush=True)
            self.done[where] = evaluate_actor(self.config.env, actor, episodes=self.config.eval_episodes)
        return self.done[where]

    def sampled(self, snap: dict) -> float:
        return self(snap)["sampled"]["return_mean"]


def _pick_medium(config: LevelsConfig, earlier: list[dict], expert_return: float, full) -> tuple[dict, list[dict]]:
    """The medium among the ``candidates`` earlier snapshots nearest a third of the expert's return."""
    target = MEDIUM_FRACTION * expert_return
    low, high = MEDIUM_ACCEPTED
    medium = None
    # Only these are judged for the medium; the expert's candidates may be earlier snapshots too.
    candidates = sorted(earlier, key=lambda s: abs(s[LEVEL_KEY] - target))[:config.candidates]
    for snap in candidates:
        if expert_return > 0 and low <= full(snap) / expert_return <= high:
            medium = snap if medium is None or abs(full(snap) - target) < abs(full(medium) - target) else medium
    if medium is None:
        tried = ", ".join(f"{s['steps']:,} steps: {full(s):.1f}" for s in candidates)
        raise SystemExit(f"levels: no snapshot of {config.medium_run or config.run} reaches {low:.2f}-{high:.2f} "
                         f"of the expert's {expert_return:.1f} (a third is {target:.1f}; evaluated {tried}); "
                         "snapshot more often (--snapshot-every), train longer, or take the medium from a "
                         "second run (--medium-run)")
    return medium, candidates


def select_levels(config: LevelsConfig) -> dict:
    """Expert and medium policies (and the medium-replay snapshots) out of one or two runs' snapshots."""
    progress, snaps = run_snapshots(config, config.run, config.seed, config.workdir)
    if config.medium_run:  # loaded now, so that a missing second run fails before the long evaluations
        medium_progress, earlier = run_snapshots(config, config.medium_run, config.medium_seed,
                                                 config.medium_workdir)
    evaluation = _Evaluations(config)
    candidates = sorted(snaps, key=lambda s: s[LEVEL_KEY], reverse=True)[:config.candidates]
    expert = max(candidates, key=evaluation.sampled)
    expert_return = evaluation.sampled(expert)
    if not config.medium_run:
        earlier, medium_progress = [s for s in snaps if s["steps"] < expert["steps"]], progress
        if not earlier:
            raise SystemExit(f"levels: the best snapshot of {config.run} is its first; train longer")
    medium, medium_candidates = _pick_medium(config, earlier, expert_return, evaluation.sampled)
    actors = {f"{config.env}-{role}": _snapshot_actor(snap) for role, snap in (("expert", expert), ("medium", medium))}
    reports = {role: _snapshot_report(config, run, run_progress, snap, f"{config.env}-{role}", role,
                                      actors[f"{config.env}-{role}"], evaluation(snap))
               for role, snap, run, run_progress in (
                   ("expert", expert, config.run, progress),
                   ("medium", medium, config.medium_run or config.run, medium_progress))}

    def candidate_rows(chosen: list[dict]) -> list[dict]:
        return [{"steps": s["steps"], "quick_sampled_return": s[LEVEL_KEY], "sampled_return": evaluation.sampled(s)}
                for s in chosen]

    reports["expert"]["candidates"] = candidate_rows(candidates)
    reports["medium"]["candidates"] = candidate_rows(medium_candidates)
    reports["medium"]["snapshots"] = _medium_replay(config, earlier, medium, actors)
    # The levels replace the env's old ones entirely: no stale medium-replay snapshot may stay behind.
    stale = tuple(name for name in actor_names(config.out_path)
                  if name.startswith(f"{config.env}-medium-snapshot-") and name not in actors)
    save_actors(actors, config.out_path, remove=stale)
    reports["medium"]["fraction_of_expert_return"] = evaluation.sampled(medium) / expert_return
    for report in reports.values():
        (config.out_path / f"{report['name']}.json").write_text(json.dumps(report, indent=1) + "\n")
        sampled = report["evaluation"]["sampled"]
        print(f"{report['name']}: sampled return {sampled['return_mean']:.1f} +- {sampled['return_std']:.1f} "
              f"-> {config.out_path / (report['name'] + '.json')}", flush=True)
    print(f"medium reaches {reports['medium']['fraction_of_expert_return']:.2f} of the expert's return; "
          f"{len(reports['medium']['snapshots'])} snapshots exported for medium-replay", flush=True)
    return reports


def _snapshot_actor(snap: dict) -> SquashedGaussianActor:
    return SquashedGaussianActor.load(snap["folder"] / "snapshots" / snap["file"])


def _medium_replay(config: LevelsConfig, earlier: list[dict], medium: dict, actors: dict) -> list[dict]:
    """The snapshots up to the medium, added to ``actors`` as ``<env>-medium-snapshot-<steps>``."""
    exported = []
    for snap in earlier:
        if snap["steps"] <= medium["steps"]:
            name = f"{config.env}-medium-snapshot-{snap['steps']:08d}"
            actors[name] = _snapshot_actor(snap)
            exported.append({k: v for k, v in {**snap, "policy": name}.items() if k != "folder"})
    return exported

