"""The SB3 callbacks of a behaviour-policy run: progress bar, snapshots, checkpoints, quick evaluations
with early stopping, and the stop on SIGINT / SIGTERM.

Checkpoints and snapshots fall on multiples of their interval in the run's step count, so a resumed run
keeps the grid of the committed runs' timelines; SB3's ``CheckpointCallback`` counts the calls of one
``learn()`` instead, and writes step-numbered files non-atomically. The quick evaluation runs the numpy
actor (modes and samples, seeded) rather than SB3's ``EvalCallback``'s torch policy on its own env, and,
like ``EvalCallback``, hands its best result to stop callbacks: SB3's ``StopTrainingOnRewardThreshold``
for ``--stop-return``, ``StopTrainingOnSuccessRate`` for ``--stop-success``.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import (BaseCallback, CallbackList, EventCallback,
                                                StopTrainingOnRewardThreshold)
from tqdm import tqdm

from drwkv.datasets.reference_scores import reference_scores
from drwkv.experts.checkpoints import committed_run_dir, export_weights_only, save_checkpoint
from drwkv.experts.config import DENSE_SNAPSHOT_WINDOW, ExpertTrainConfig
from drwkv.experts.evaluation import evaluate_actor, quick_return
from drwkv.experts.sb3 import actor_from_sb3
from drwkv.training.interrupts import pending


@dataclass
class RunRecord:
    """What the callbacks of one ``learn()`` share: the run's settings, folder and progress record."""

    config: ExpertTrainConfig
    workdir: Path
    progress: dict
    last_quick: tuple[int, dict] = (-1, {})  # (step, result) of the latest snapshot's quick evaluation
    checkpointed_at: int = -1
    interrupted_by: int | None = None  # a SIGINT / SIGTERM: checkpoint, then stop


def quick_evaluation(record: RunRecord, model) -> dict:
    """The policy's quick evaluation at this step: the snapshot's, if one evaluated it just now."""
    if record.last_quick[0] == model.num_timesteps:
        return record.last_quick[1]
    quick = evaluate_actor(record.config.env, actor_from_sb3(model), episodes=record.config.quick_eval_episodes,
                           quick=True)
    record.last_quick = (model.num_timesteps, quick)
    return quick


class ProgressBar(BaseCallback):
    """A tqdm bar over the run's steps, with the mean return (and success) of the last 20 episodes."""

    def __init__(self, record: RunRecord):
        super().__init__()
        self.record = record

    def _on_training_start(self) -> None:
        config = self.record.config
        self.bar = tqdm(total=config.steps, initial=self.model.num_timesteps, unit="step", desc=config.name,
                        dynamic_ncols=True, mininterval=5.0)
        self.returns: deque = deque(maxlen=20)
        self.successes: deque = deque(maxlen=20)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done and "episode" in info:
                self.returns.append(info["episode"]["r"])
                if "success" in info:
                    self.successes.append(float(info["success"]))
        if self.returns and self.model.num_timesteps % 1000 == 0:
            postfix = {"ret20": f"{np.mean(self.returns):.1f}"}
            if self.successes:
                postfix["succ20"] = f"{np.mean(self.successes):.2f}"
            self.bar.set_postfix(postfix)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class Snapshots(BaseCallback):
    """Actors along the run (for medium and medium-replay), each with its quick evaluation.

    Runs before ``Checkpoints`` in the list: a checkpoint's progress.json then records the snapshot taken at
    the same step, so a resume from it loses no snapshot record."""

    def __init__(self, record: RunRecord):
        super().__init__()
        self.record = record
        self.expert_reference = reference_scores(record.config.env)[1] or 0.0

    def _on_step(self) -> bool:
        steps, every = self.model.num_timesteps, self.record.config.snapshot_every
        if every and steps % every == 0 or self.dense_snapshot_due(steps):
            self.snapshot()
        return True

    def dense_snapshot_due(self, steps: int) -> bool:
        """With --dense-snapshot-every: also snapshot that often while the latest snapshot's sampled return
        lies in DENSE_SNAPSHOT_WINDOW of the env's D4RL expert return, where `levels` looks for medium (a
        run can cross it within one regular interval: hopper-tqc went from 477 to 1,920 between two
        snapshots 10k steps apart)."""
        every, snapshots = self.record.config.dense_snapshot_every, self.record.progress.get("snapshots")
        if not every or steps % every or not snapshots:
            return False
        low, high = DENSE_SNAPSHOT_WINDOW
        return low * self.expert_reference <= quick_return(snapshots[-1]) <= high * self.expert_reference

    def snapshot(self) -> None:
        actor = actor_from_sb3(self.model)
        quick = evaluate_actor(self.record.config.env, actor, episodes=self.record.config.quick_eval_episodes,
                               quick=True)
        self.record.last_quick = (self.model.num_timesteps, quick)  # the stop check at this step reuses it
        path = self.record.workdir / "snapshots" / f"step{self.model.num_timesteps:08d}.npz"
        actor.save(path)
        self.record.progress.setdefault("snapshots", []).append(
            {"steps": int(self.model.num_timesteps), "file": path.name,
             "return_mean": quick["deterministic"]["return_mean"],
             "sampled_return_mean": quick["sampled"]["return_mean"]})
        tqdm.write(f"snapshot {path.name}: return {quick['deterministic']['return_mean']:.1f}")


class Checkpoints(BaseCallback):
    """Model + replay buffer + progress every ``--checkpoint-every`` steps (and a weights-only copy to
    commit with ``--commit-checkpoints``); ``save()`` also serves the stops."""

    def __init__(self, record: RunRecord):
        super().__init__()
        self.record = record

    def _on_training_start(self) -> None:
        self.last_time = time.perf_counter()

    def _on_step(self) -> bool:
        if self.model.num_timesteps % self.record.config.checkpoint_every == 0:
            self.save()
        return True

    def save(self) -> None:
        record, progress = self.record, self.record.progress
        now = time.perf_counter()
        progress["train_seconds"] += now - self.last_time
        self.last_time = now
        progress["steps"] = int(self.model.num_timesteps)
        # (steps, training seconds) at each checkpoint: `status` takes the recent rate for its ETA. A second
        # save at one step (a stop right after a periodic checkpoint) replaces that step's point.
        timeline = progress.setdefault("timeline", [])
        if timeline and timeline[-1][0] == progress["steps"]:
            timeline.pop()
        timeline.append([progress["steps"], round(progress["train_seconds"], 1)])
        save_checkpoint(self.model, record.workdir, progress)
        record.checkpointed_at = progress["steps"]
        config = record.config
        if config.commit_checkpoints:
            export_weights_only(record.workdir, committed_run_dir(config.name, config.seed, config.runs_dir),
                                progress, config.env)


class StopTrainingOnSuccessRate(BaseCallback):
    """``StopTrainingOnRewardThreshold``'s counterpart for the success rate: its parent's best rate."""

    def __init__(self, success_threshold: float):
        super().__init__()
        self.success_threshold = success_threshold

    def _on_step(self) -> bool:
        best = self.parent.best_success_rate
        return best is None or best < self.success_threshold


class QuickEvaluation(EventCallback):
    """Every ``--eval-every`` steps (from ``--min-steps``): a quick evaluation, recorded, then the stop
    callbacks, which see ``best_mean_reward`` (sampled return) and ``best_success_rate``."""

    def __init__(self, record: RunRecord, checkpoints: Checkpoints, stop: BaseCallback | None):
        super().__init__(stop)
        self.record, self.checkpoints = record, checkpoints
        self.best_mean_reward, self.best_success_rate = -np.inf, None

    def _on_step(self) -> bool:
        config, steps = self.record.config, self.model.num_timesteps
        if not config.stop_check_every or steps % config.stop_check_every or steps < config.min_steps:
            return True
        quick = quick_evaluation(self.record, self.model)
        det, sampled, success = quick["deterministic"], quick["sampled"]["return_mean"], quick.get("success_rate")
        self.record.progress.setdefault("evaluations", []).append(
            {"steps": int(steps), "return_mean": det["return_mean"], "sampled_return_mean": sampled,
             "success_rate": success})
        tqdm.write(f"eval @ {steps}: return {det['return_mean']:.1f} (sampled {sampled:.1f})"
                   + ("" if success is None else f", success {success:.2f}"))
        # Sampled actions, as the experts' targets are stated (D4RL's data is sampled from its policies).
        self.best_mean_reward = max(self.best_mean_reward, sampled)
        if success is not None:
            self.best_success_rate = max(self.best_success_rate or 0.0, success)
        if self._on_event():
            return True
        reasons = []
        if config.stop_success is not None and success is not None and success >= config.stop_success:
            reasons.append(f"success {success:.2f} >= {config.stop_success}")
        if config.stop_return is not None and sampled >= config.stop_return:
            reasons.append(f"sampled return {sampled:.1f} >= {config.stop_return}")
        self.record.progress["stopped"] = {"steps": int(steps), "reason": reasons[-1]}
        tqdm.write(f"stopping: {reasons[-1]}")
        self.checkpoints.save()  # the record now says why the run stopped
        return False


class StopOnSignal(BaseCallback):
    """A SIGINT / SIGTERM received inside ``stop_on_signals``: checkpoint (unless this step has one), stop."""

    def __init__(self, record: RunRecord, checkpoints: Checkpoints):
        super().__init__()
        self.record, self.checkpoints = record, checkpoints

    def _on_step(self) -> bool:
        if (signum := pending()) is None:
            return True
        if self.record.checkpointed_at != self.model.num_timesteps:
            self.checkpoints.save()
        self.record.interrupted_by = signum
        return False


def run_callbacks(config: ExpertTrainConfig, workdir: Path, progress: dict) -> tuple[CallbackList, RunRecord,
                                                                                      Checkpoints]:
    """One ``learn()`` call's callbacks, in the order they act at a step, with their shared record."""
    record = RunRecord(config, workdir, progress)
    checkpoints = Checkpoints(record)
    stops = []
    if config.stop_return is not None:
        stops.append(StopTrainingOnRewardThreshold(reward_threshold=config.stop_return))
    if config.stop_success is not None:
        stops.append(StopTrainingOnSuccessRate(config.stop_success))
    evaluation = QuickEvaluation(record, checkpoints, CallbackList(stops) if stops else None)
    callbacks = CallbackList([ProgressBar(record), Snapshots(record), checkpoints, evaluation,
                              StopOnSignal(record, checkpoints)])
    return callbacks, record, checkpoints
