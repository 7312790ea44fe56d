"""``python -m drwkv.train``: single-task offline training and evaluation of DT and DRWKV4/5/6.

With no arguments it runs the embedded default (preset ``quick``): builds a small D'Claw valve dataset
into the cache if it is missing, trains DRWKV6 on it, evaluates it by recurrent rollouts and prints the
score and the run directory. Every setting of ``TrainConfig`` is a flag (``--kind dt --updates 5000``);
``--preset corl`` / ``--preset paper`` select published recipes; ``--config FILE.json`` reads settings
from a file. A run directory (``--out``) holds config.json, checkpoint.pt, metrics.csv, eval.csv,
TensorBoard events, curves.png, model.pt and summary.json; running the same command again resumes
from the last checkpoint to the same result.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from drwkv.datasets import TrajectoryDataset
from drwkv.flags import parse_config
from drwkv.run_lock import run_lock
from drwkv.training.assembly import assemble_run
from drwkv.training.config import CORL_TARGET_RETURNS, PRESETS, TrainConfig
from drwkv.training.evaluation import EvalResult, eval_env_kwargs, evaluate_model, resolve_eval_mode
from drwkv.training.interrupts import Interrupted
from drwkv.training.memory import peak_rss_mb, rss_mb
from drwkv.training.resume import check_resumable, config_defaults
from drwkv.training.run_files import CsvLog, finite_or_none, plot_training_curves, write_json
from drwkv.training.segments import StateNormalizer
from drwkv.training.startup import UpdateClock, check_batch_memory, far_target_warnings, long_episode_note
from drwkv.training.trainer import CHECKPOINT_NAME, Trainer


@dataclass
class Run:
    """Everything a training run needs, assembled from its config."""

    config: TrainConfig
    dataset: TrajectoryDataset
    normalizer: StateNormalizer
    target_returns: tuple[float, ...]
    trainer: Trainer


def default_targets(config: TrainConfig, dataset: TrajectoryDataset) -> tuple[float, ...]:
    """Explicit targets, else CORL's for the D4RL locomotion tasks, else the dataset's best return."""
    if config.target_returns:
        return config.target_returns
    for family, targets in CORL_TARGET_RETURNS.items():
        if family in dataset.metadata.name.lower() or family in dataset.metadata.env_id.lower():
            return targets
    return (float(dataset.episode_returns.max()),)


def prepare(config: TrainConfig) -> Run:
    parts = assemble_run(config, [config.dataset], "global" if config.normalize_states else "none", config.env_id)
    dataset = parts.datasets[0]
    return Run(config, dataset, parts.normalizers[0], default_targets(config, dataset), parts.trainer)


def _eval_row(step: int, result: EvalResult, dataset: TrajectoryDataset) -> dict:
    normalized = normalized_std = None
    if dataset.metadata.ref_min_score is not None and dataset.metadata.ref_max_score is not None:
        scores = np.asarray(dataset.normalized_score(result.returns))
        normalized, normalized_std = float(scores.mean()), float(scores.std())
    return {"step": step, "target_return": result.target_return, "return_mean": result.return_mean,
            "return_std": result.return_std, "normalized_score": normalized, "normalized_std": normalized_std,
            "success_rate": result.success_rate, "episodes": len(result.returns)}


def eval_line(row: dict) -> str:
    """One evaluation as the console shows it while the run goes on."""
    score, success = row["normalized_score"], row["success_rate"]
    return (f"evaluation after update {row['step']}: return {row['return_mean']:.1f} ± {row['return_std']:.1f}"
            + (f", normalised score {score:.1f}" if score is not None else "")
            + (f", success {100 * success:.0f}%" if success is not None else "")
            + f" (target {row['target_return']:g}, {row['episodes']} episodes)")


def finished_summary(out: Path, config: TrainConfig) -> dict | None:
    """The summary of the finished run in ``out`` if ``config`` asks for no more updates than it ran.

    A finished run is left as it is; a larger ``--updates`` (and otherwise the same settings) continues
    it from its checkpoint, which is how a run is extended.
    """
    saved_path, summary_path = out / "config.json", out / "summary.json"
    if not ((out / CHECKPOINT_NAME).exists() and saved_path.exists()):
        return None
    saved = json.loads(saved_path.read_text())
    check_resumable(out, {**saved, "updates": config.updates}, config.to_dict(), defaults=config_defaults(TrainConfig))
    if not summary_path.exists():
        return None  # started, not finished: resume it
    summary = json.loads(summary_path.read_text())
    done = int(summary["updates"])
    if config.updates < done:
        raise ValueError(f"run directory {out} holds a finished run of {done} updates; pass --updates {done} "
                         "to see it, more to continue it, or choose another --out")
    return summary if config.updates == done else None


def run(config: TrainConfig) -> dict:
    """Trains (or resumes) the run described by ``config`` and returns its summary."""
    out = config.output_dir()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is an existing file, not a run directory; choose another --out")
    with run_lock(out, f"run directory {out}", "wait for it, stop it (SIGTERM checkpoints and exits) or "
                  "choose another --out"):
        if (summary := finished_summary(out, config)) is not None:
            print(f"{out} is a finished run of {summary['updates']} updates; nothing to do (pass a larger "
                  "--updates to continue it)", file=sys.stderr)
            return summary
        return train_in(out, config)


def startup_notes(out: Path, run_: Run) -> str:
    """What the console says before training: warnings about the targets and episode lengths, the run directory."""
    config, dataset = run_.config, run_.dataset
    notes = far_target_warnings(run_.target_returns, dataset.episode_returns, dataset.metadata.name)
    notes.append(long_episode_note(dataset.episode_lengths, config.max_ep_len, dataset.metadata.name))
    notes.append(f"run directory: {out}" + (f" (TensorBoard: tensorboard --logdir {out / 'tensorboard'})"
                                            if config.tensorboard else ""))
    return "\n".join(note for note in notes if note)


EVAL_FIELDS = ["step", "target_return", "return_mean", "return_std", "normalized_score", "normalized_std",
               "success_rate", "episodes"]


class RunLogs:
    """A run's logs: metrics.csv, eval.csv, eval_other_modes.csv (when other modes are evaluated) and the
    TensorBoard events; on resume, rows past the checkpoint's update are dropped (they will be redone)."""

    def __init__(self, out: Path, config: TrainConfig, resume_step: int | None, other_modes: list[str]):
        self.train = CsvLog(out / "metrics.csv", ["step", "loss", "lr", "elapsed_s"], resume_step)
        self.eval = CsvLog(out / "eval.csv", EVAL_FIELDS, resume_step)
        self.other = (CsvLog(out / "eval_other_modes.csv", ["eval_mode", *EVAL_FIELDS], resume_step)
                      if other_modes else None)
        self.writer = None
        if config.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(out / "tensorboard"), purge_step=resume_step)

    def log_update(self, step: int, loss: float, lr: float, elapsed_s: float) -> None:
        self.train.append({"step": step, "loss": loss, "lr": lr, "elapsed_s": round(elapsed_s, 3)})
        if self.writer:
            self.writer.add_scalar("train/loss", loss, step)
            self.writer.add_scalar("train/lr", lr, step)

    def log_evaluation(self, row: dict) -> None:
        self.eval.append(row)
        tqdm.write(eval_line(row), file=sys.stderr)
        if self.writer:
            for key in ("return_mean", "normalized_score", "success_rate"):
                if row[key] is not None:
                    self.writer.add_scalar(f"eval/{key}/target_{row['target_return']:g}", row[key], row["step"])

    def close(self) -> None:
        if self.writer:
            self.writer.close()  # flushed either way: an interrupted run keeps its curves


def write_run_files(out: Path, config: TrainConfig, run_: Run) -> None:
    """config.json (the run's settings) and policy.json (what Policy.load needs beside model.pt)."""
    dataset = run_.dataset
    write_json(out / "config.json", config.to_dict())
    write_json(out / "policy.json", {"normalizer": run_.normalizer.to_dict(), "reward_scale": config.reward_scale,
                                     "target_returns": list(run_.target_returns), "env_id": dataset.metadata.env_id,
                                     "eval_mode": config.eval_mode, "dataset": dataset.summary()})


def run_summary(out: Path, config: TrainConfig, run_: Run, final: list[dict], per_mode: dict[str, list[dict]],
                policy_time: list[float], wall_s: float, memory: dict) -> dict:
    """summary.json: the headline evaluation (the first target, in eval_mode), the others, and the costs.

    The memory figures are the last session's, and only if it trained (a rerun of a finished run's last
    evaluation does not): its peak resident set through training, and the increase over the resident set
    before its first update (the training step's own memory; see drwkv.training.memory)."""
    dataset, primary = run_.dataset, final[0]
    updates, trained = run_.trainer.state.step, run_.trainer.state.step > memory["first_step"]
    return {
        "kind": config.kind,
        "dataset": dataset.metadata.name,
        "env_id": dataset.metadata.env_id,
        "seed": config.seed,
        "updates": run_.trainer.state.step,
        "target_return": primary["target_return"],
        "eval_episodes": config.eval_episodes,
        "eval_return_mean": primary["return_mean"],
        "eval_return_std": primary["return_std"],
        "normalized_score": finite_or_none(primary["normalized_score"]),
        "normalized_score_std": finite_or_none(primary["normalized_std"]),
        "success_rate": primary["success_rate"],
        "eval_mode": resolve_eval_mode(config.kind, config.eval_mode),
        # per batched evaluation step (every running episode acts once), this session's evaluations
        "policy_ms_per_step": round(1000 * policy_time[0] / max(policy_time[1], 1), 4),
        "per_target": final,
        "per_mode": per_mode,  # other_eval_modes: the same evaluation in each further mode
        "train_time_s": round(run_.trainer.state.elapsed_s, 2),
        "ms_per_update": round(1000 * run_.trainer.state.elapsed_s / updates, 2) if updates else None,
        "train_peak_rss_mb": round(memory["peak_mb"], 1) if trained else None,
        # The kernel's RSS counters lag by a few hundred kB, so a run that allocates nothing new can read
        # a peak just below the set before it: that is an increase of 0.
        "train_rss_increase_mb": round(max(memory["peak_mb"] - memory["before_mb"], 0.0), 1) if trained else None,
        "wall_time_s": round(wall_s, 2),  # all sessions of the run
        "run_dir": str(out),
    }


def train_in(out: Path, config: TrainConfig) -> dict:
    """Trains (or resumes) the run in ``out``, whose lock the caller holds."""
    check_batch_memory(config)
    run_ = prepare(config)
    trainer, dataset = run_.trainer, run_.dataset
    print(f"{dataset.metadata.name}: {dataset.num_episodes} episodes; evaluated in "
          f"{dataset.metadata.env_description()}", file=sys.stderr)
    print(startup_notes(out, run_), file=sys.stderr, flush=True)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / CHECKPOINT_NAME
    resume_step, earlier_wall_s = None, 0.0
    if checkpoint.exists():
        earlier_wall_s = float(trainer.load_checkpoint(checkpoint).get("wall_s", 0.0))
        resume_step = trainer.state.step
        print(f"resuming {out} from update {resume_step}", file=sys.stderr)
    write_run_files(out, config, run_)
    other_modes = [m for m in config.other_eval_modes if m != resolve_eval_mode(config.kind, config.eval_mode)]
    logs = RunLogs(out, config, resume_step, other_modes)
    per_mode: dict[str, list[dict]] = {}
    policy_time = [0.0, 0]  # seconds in the policy and batched steps, over this session's evaluations

    def evaluate_in(mode: str | None, target: float) -> EvalResult:
        return evaluate_model(trainer.model, dataset.metadata.env_id, run_.normalizer, config.reward_scale,
                              target, config.eval_episodes, config.eval_seed,
                              eval_env_kwargs(dataset.metadata.env_id, config.dclaw_eval_noise,
                                              dataset.metadata.env_make_kwargs()), mode)

    def evaluate_all(step: int) -> list[dict]:
        for mode in other_modes:
            per_mode[mode] = [{"eval_mode": mode, **_eval_row(step, evaluate_in(mode, target), dataset)}
                              for target in run_.target_returns]
            for row in per_mode[mode]:
                logs.other.append(row)
        rows = []
        for target in run_.target_returns:
            result = evaluate_in(config.eval_mode, target)
            policy_time[0] += result.policy_seconds
            policy_time[1] += result.policy_calls
            rows.append(_eval_row(step, result, dataset))
            logs.log_evaluation(rows[-1])
        plot_training_curves(logs.train, logs.eval, out / "curves.png", f"{config.kind} on {dataset.metadata.name}")
        return rows

    start = time.perf_counter()
    clock = UpdateClock(trainer.state.step, config.updates)
    memory = {"before_mb": rss_mb(), "first_step": trainer.state.step}  # this session's training memory

    def maybe_evaluate(step: int) -> None:
        if (cost := clock.tick(step)) is not None:
            tqdm.write(cost, file=sys.stderr)
        if config.evaluates_at(step):
            evaluate_all(step)

    try:
        trainer.train(config.updates, log_every=config.log_every, every=1, on_every=maybe_evaluate,
                      on_log=lambda step, loss, lr: logs.log_update(step, loss, lr, trainer.state.elapsed_s),
                      checkpoint_every=config.checkpoint_every, progress=config.progress,
                      on_checkpoint=lambda step: trainer.save_checkpoint(
                          checkpoint, extra={"wall_s": earlier_wall_s + time.perf_counter() - start}),
                      description=f"{config.kind} on {dataset.metadata.name}")
        memory["peak_mb"] = peak_rss_mb()  # before the final evaluation, which builds environments
        final = evaluate_all(trainer.state.step)
    finally:
        logs.close()
    trainer.model.save(out / "model.pt")
    summary = run_summary(out, config, run_, final, per_mode, policy_time,
                          earlier_wall_s + time.perf_counter() - start, memory)
    write_json(out / "summary.json", summary)
    return summary


def main(argv: list[str] | None = None) -> int:
    try:
        config = parse_config(TrainConfig, PRESETS, argv, __doc__.split("\n\n")[0], "python -m drwkv.train")
        summary = run(config)
    except Interrupted as stop:
        print(stop.report("drwkv.train", argv), file=sys.stderr)
        return stop.exit_code
    except (ValueError, FileNotFoundError) as error:
        print(f"drwkv.train: error: {error}", file=sys.stderr)
        return 2
    score = summary["normalized_score"]
    success = summary["success_rate"]
    print(
        f"{summary['kind']} on {summary['dataset']} after {summary['updates']} updates: "
        f"return {summary['eval_return_mean']:.1f} ± {summary['eval_return_std']:.1f}"
        + (f", normalised score {score:.1f}" if score is not None else "")
        + (f", success {100 * success:.0f}%" if success is not None else "")
        + f" over {summary['eval_episodes']} episodes (target {summary['target_return']:g})"
    )
    print(f"run directory: {summary['run_dir']} (summary.json, curves.png, model.pt)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
