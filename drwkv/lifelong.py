"""``python -m drwkv.lifelong``: one model learns the ten D'Claw valves in sequence (the paper's Sec. 5.2).

Strategies, all in this one runner and all on the single-task trainer's machinery:
- ``replay``: experience replay, mixing ``replay_fraction`` of every batch from a buffer
  (``--replay-policy fifo`` as the paper describes it, ``per-task-fifo`` as its code did, ``reservoir``);
- ``finetune``: sequential training with no replay (the forgetting lower bound);
- ``multitask``: one joint run on all tasks' data (the ceiling, as LIBERO's multitask reference): one
  optimiser and warmup for the whole run, the same total number of updates as the sequential strategies,
  evaluated at the same update counts (the stage boundaries);
- ``ewc``: elastic weight consolidation.

After each task the model is evaluated on every task (``eval_episodes`` seeded episodes each), giving
the score and success matrices (row: after the i-th task of the order; column: task), the paper's J_LRL
per stage and LIBERO's transfer metrics. ``--out DIR`` gets results.json, success_matrix.png and
j_lrl.png; a run resumes from the last finished task. ``--preset paper`` is the published lifelong
protocol (see PRESETS); ``--eval-mode window|recurrent`` chooses how DRWKV acts at evaluation.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from drwkv.datasets.registry import DCLAW_VALVES
from drwkv.flags import parse_config
from drwkv.training.assembly import NORMALIZATIONS, assemble_run
from drwkv.training.config import SharedConfig, check_at_least, with_defaults
from drwkv.training.evaluation import eval_env_kwargs, evaluate_model
from drwkv.training.ewc import EWC
from drwkv.training.interrupts import Interrupted, pending, stop_on_signals
from drwkv.training.lifelong_metrics import j_lrl, transfer_metrics
from drwkv.training.replay import POLICIES, ReplayBuffer
from drwkv.training.resume import check_resumable, config_defaults
from drwkv.training.run_files import write_json
from drwkv.training.segments import Batch
from drwkv.training.startup import UpdateClock, check_batch_memory, far_target_warnings
from drwkv.policy import MODEL_FILE, POLICY_FILE
from drwkv.run_lock import run_lock
from drwkv.training.trainer import CHECKPOINT_NAME

STRATEGIES = ("replay", "finetune", "multitask", "ewc")
# Fewer updates per task than this learn no valve with the smoke preset's model (measured on 2 cores: 50 updates
# per task on T0-T2 give success 0 everywhere, 300 on T0 give 1 success in 5 episodes).
SHORT_TASK_UPDATES = 300


# A run builds a dataset per task and evaluates every task after each one: smaller datasets, fewer episodes.
@with_defaults(dataset_episodes=100, eval_episodes=10)
class LifelongConfig(SharedConfig):
    """drwkv.lifelong: one model learns the tasks one after another, evaluated on every task after each."""

    tasks: tuple[int, ...] = tuple(range(10))  # the D'Claw valves in the order they are learned
    datasets: tuple[str, ...] = ()  # one dataset per task; empty: dclaw-T<k>-expert, built if missing
    normalization: str = "global"  # global (one normaliser over all tasks), per-task (leaks the task) or none
    strategy: str = "replay"  # replay, finetune (no replay), multitask (one joint run: the ceiling) or ewc
    replay_policy: str = "fifo"  # replay: fifo (the paper's text), per-task-fifo (its code's) or reservoir
    replay_capacity: int = 10_000  # entries (20-step segments) in all, or per task for per-task-fifo
    replay_fraction: float = 1 / 3  # of every batch (the published code: 32 replayed beside 64 fresh)
    ewc_strength: float = 100.0  # ewc: the penalty's weight
    ewc_batches: int = 16  # ewc: batches that estimate the Fisher information after each task
    updates_per_task: int = 1_000  # optimiser updates per task (multitask: their total over all tasks)
    reset_optimizer: bool = True  # a fresh AdamW and warmup per task, as the published code did (not multitask)
    target_return: float | None = None  # the return every task is conditioned on; None: each dataset's best
    # The published code's score beside ours after every task: one deterministic episode per task (no
    # reset noise), acting by the window re-run, conditioned on the same targets (results.json's
    # published_return_matrix and published_mean_return_all_tasks).
    published_score: bool = True
    save_every_task: bool = False  # also keep the model after each task (model-after-T<k>.pt); model.pt is the last

    def __post_init__(self):
        self.check_shared()
        if self.strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {self.strategy!r}; choose one of {', '.join(STRATEGIES)}")
        if self.replay_policy not in POLICIES:
            raise ValueError(f"unknown replay policy {self.replay_policy!r}; choose one of {', '.join(POLICIES)}")
        if self.normalization not in NORMALIZATIONS:
            raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {self.normalization!r}")
        if not self.tasks or len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"tasks must be a non-empty order without repeats, got {self.tasks}")
        if self.datasets and len(self.datasets) != len(self.tasks):
            raise ValueError(f"give one dataset per task: {len(self.tasks)} tasks, {len(self.datasets)} datasets")
        if self.state_carry:
            raise ValueError("state_carry is for single-task training (drwkv.train): lifelong batches mix "
                             "tasks and replayed segments, which have no episode lanes to walk")
        unknown = [t for t in self.tasks if t not in DCLAW_VALVES]
        if unknown and not self.datasets:  # every task is checked before any dataset is built
            raise ValueError(f"no D'Claw valve {', '.join(f'T{t}' for t in unknown)}: the tasks are the valves "
                             f"T{DCLAW_VALVES[0]}..T{DCLAW_VALVES[-1]} (or pass --datasets, one per task)")
        check_at_least(self, 0, "ewc_strength")
        check_at_least(self, 1, "ewc_batches", "updates_per_task", "replay_capacity")
        if not 0.0 <= self.replay_fraction < 1.0:
            raise ValueError(f"replay_fraction must be in [0, 1), got {self.replay_fraction}")

    @property
    def method(self) -> str:
        """The strategy with its replay policy, e.g. ``replay-per-task-fifo`` or ``finetune``."""
        return f"replay-{self.replay_policy}" if self.strategy == "replay" else self.strategy

    def default_output_dir(self) -> Path:
        return Path("runs") / "lifelong" / f"{self.kind}-{self.method}" / f"seed{self.seed}"

    def dataset_names(self) -> tuple[str, ...]:
        return self.datasets or tuple(f"dclaw-T{t}-expert" for t in self.tasks)


PRESETS = {
    "default": {},
    "smoke": dict(tasks=(0, 1, 2), updates_per_task=50, eval_episodes=2, embed_dim=32, n_layers=1, head_size=16,
                  dataset_episodes=20),
    # The published lifelong code, for a user with the compute (10 tasks x 10,000 updates of 12 layers):
    # 12 layers, lr 1e-4, warmup 1,000 and a fresh AdamW per task; batches of 64 fresh segments plus
    # 32 // k from each of the k tasks seen (current included, without replacement) out of a per-task FIFO
    # of 10,000 20-step segments filled with every update's fresh segments; per-task state normalisation
    # (also on that task's evaluation env); reward scale 1 and target return 12 for every valve; one
    # deterministic episode per valve after each task, acting by the 20-step window re-run; datasets of
    # 10,000 trajectories per task. Its RWKV blocks: no residual dropout, a 4C channel mix, CORL's loss
    # and optimiser. The reported score is results.json's mean_return_all_tasks.
    "paper": dict(n_layers=12, embed_dim=128, head_size=64, learning_rate=1e-4, warmup_steps=1_000,
                  updates_per_task=10_000, reset_optimizer=True, strategy="replay", replay_policy="per-task-fifo",
                  replay_capacity=10_000, batch_size=96, replay_fraction=1 / 3, normalization="per-task",
                  reward_scale=1.0, target_return=12.0, eval_episodes=1, dclaw_eval_noise=0.0, eval_mode="window",
                  rwkv_dropout=0.0, ffn_ratio=4.0, loss_normalization="all-slots", weight_decay_scope="all",
                  dataset_episodes=10_000, init="published"),
}


class LifelongRun:
    def __init__(self, config: LifelongConfig):
        self.config = c = config
        check_batch_memory(c)
        parts = assemble_run(c, c.dataset_names(), c.normalization)
        self.datasets, self.normalizers, self.samplers = parts.datasets, parts.normalizers, parts.samplers
        self.trainer = parts.trainer
        # The return each task is conditioned on at evaluation: its dataset's best episode, or one for all.
        self.targets = [float(d.episode_returns.max()) if c.target_return is None else float(c.target_return)
                        for d in self.datasets]
        self.env_ids = [d.metadata.env_id for d in self.datasets]
        model = self.trainer.model
        self.buffer = ReplayBuffer(c.replay_policy, c.replay_capacity)
        self.ewc = EWC(model, c.ewc_strength) if c.strategy == "ewc" else None
        n = len(c.tasks)
        self.returns = np.full((n, n), np.nan)
        self.success = np.full((n, n), np.nan)
        self.published_returns = np.full((n, n), np.nan)
        self.stages_done = 0
        self.writer = None  # TensorBoard's, while a session runs with --tensorboard
        self.eval_seconds = 0.0  # summed over every session of the run, like the trainer's elapsed_s

    # --- batches -------------------------------------------------------------------------------------
    def _segments(self, refs: list[tuple[int, int, int]]) -> list[Batch]:
        parts = []
        for task in sorted({r[0] for r in refs}):
            chosen = [r for r in refs if r[0] == task]
            parts.append(self.samplers[task].segments(np.array([r[1] for r in chosen]),
                                                      np.array([r[2] for r in chosen])))
        return parts

    def next_batch(self, stage: int) -> Batch:
        c, rng = self.config, self.trainer.rng
        if c.strategy == "multitask":
            # Every task's data at once, each step equally likely (proportional to the tasks' sizes).
            sizes = np.array([s.num_steps for s in self.samplers], float)
            counts = rng.multinomial(c.batch_size, sizes / sizes.sum())
            return Batch.cat([self.samplers[t].sample(int(k), rng) for t, k in enumerate(counts) if k])
        # The fresh segments are offered to the buffer before the replayed ones are drawn. A buffer filled by
        # every update (per-task-fifo, reservoir) therefore replays from the very first update, as the
        # published code does: its first batch is 64 fresh segments plus 32 drawn from a FIFO that holds
        # just those 64. The paper's fifo is filled only when a task ends, so task 1 trains on fresh data.
        replays = c.strategy == "replay" and (len(self.buffer) > 0 or self.buffer.fills_every_update)
        n_replay = int(round(c.batch_size * c.replay_fraction)) if replays else 0
        episodes, offsets = self.samplers[stage].draw(c.batch_size - n_replay, rng)
        fresh = self.samplers[stage].segments(episodes, offsets)
        if c.strategy == "replay":
            self.buffer.offer(stage, episodes, offsets, rng)
        return Batch.cat([fresh] + self._segments(self.buffer.sample(n_replay, rng)))

    # --- evaluation ----------------------------------------------------------------------------------
    def evaluate_all(self, stage: int) -> None:
        c = self.config
        started = time.perf_counter()
        for j in range(len(c.tasks)):
            result = evaluate_model(self.trainer.model, self.env_ids[j], self.normalizers[j], c.reward_scale,
                                    self.targets[j], c.eval_episodes, c.eval_seed,
                                    eval_env_kwargs(self.env_ids[j], c.dclaw_eval_noise,
                                                    self.datasets[j].metadata.env_make_kwargs()), c.eval_mode)
            self.returns[stage, j] = result.return_mean
            if result.successes is None:
                raise ValueError(f"environment {self.env_ids[j]} reports no success; lifelong scores need it")
            self.success[stage, j] = result.success_rate
            if c.published_score:
                published = evaluate_model(self.trainer.model, self.env_ids[j], self.normalizers[j], c.reward_scale,
                                           self.targets[j], 1, c.eval_seed,
                                           eval_env_kwargs(self.env_ids[j], 0.0,
                                                           self.datasets[j].metadata.env_make_kwargs()), "window")
                self.published_returns[stage, j] = published.return_mean
        self.eval_seconds += time.perf_counter() - started

    # --- checkpoints and results ---------------------------------------------------------------------
    def save(self, out: Path) -> None:
        # Tensors and plain data only: the checkpoint is loaded with weights_only=True.
        extra = {"stages_done": self.stages_done, "returns": torch.from_numpy(self.returns),
                 "success": torch.from_numpy(self.success), "buffer": self.buffer.state_dict(),
                 "published_returns": torch.from_numpy(self.published_returns),
                 "ewc": self.ewc.state_dict() if self.ewc else None, "eval_seconds": self.eval_seconds,
                 "config": json.dumps(asdict(self.config))}
        self.trainer.save_checkpoint(out / CHECKPOINT_NAME, extra=extra)

    def load(self, out: Path) -> None:
        extra = self.trainer.load_checkpoint(out / CHECKPOINT_NAME)
        check_resumable(out, json.loads(extra["config"]), asdict(self.config), "lifelong run",
                        config_defaults(LifelongConfig))
        self.stages_done = int(extra["stages_done"])
        self.returns, self.success = extra["returns"].numpy().copy(), extra["success"].numpy().copy()
        if "published_returns" in extra:
            self.published_returns = extra["published_returns"].numpy().copy()
        self.eval_seconds = float(extra.get("eval_seconds", 0.0))
        self.buffer.load_state_dict(extra["buffer"])
        if self.ewc and extra["ewc"]:
            self.ewc.load_state_dict(extra["ewc"])
            self.trainer.regularizer = self.ewc.penalty

    def results(self) -> dict:
        done = self.stages_done
        success, returns = self.success[:done], self.returns[:done]
        return {
            "config": asdict(self.config),
            "task_order": list(self.config.tasks),
            "env_ids": self.env_ids,
            "target_returns": self.targets,
            "stages_done": done,
            "score_matrix": returns.tolist(),
            "success_matrix": success.tolist(),
            "j_lrl": j_lrl(success) if done else [],
            "mean_success_all_tasks": [float(row.mean()) for row in success],
            # the published lifelong score: the mean raw return over every task, learned or not
            "mean_return_all_tasks": [float(row.mean()) for row in returns],
            # the published code's own evaluation of it: one deterministic window-mode episode per task
            "published_return_matrix": self.published_returns[:done].tolist() if self.config.published_score else None,
            "published_mean_return_all_tasks": ([float(row.mean()) for row in self.published_returns[:done]]
                                                if self.config.published_score else None),
            "transfer": transfer_metrics(success[:, :done]) if done else None,
            "train_time_s": round(self.trainer.state.elapsed_s, 2),
            "eval_time_s": round(self.eval_seconds, 2),
        }

    def plot(self, out: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        c, done = self.config, self.stages_done
        labels = [f"T{t}" for t in c.tasks]
        fig, ax = plt.subplots(figsize=(7, 5.5))
        image = ax.imshow(self.success[:done], vmin=0, vmax=1, cmap="viridis", aspect="auto")
        for i in range(done):
            for j in range(len(labels)):
                ax.text(j, i, f"{self.success[i, j]:.1f}", ha="center", va="center", fontsize=7,
                        color="white" if self.success[i, j] < 0.5 else "black")
        ax.set(xticks=range(len(labels)), xticklabels=labels, yticks=range(done),
               yticklabels=[f"after {labels[i]}" for i in range(done)], xlabel="evaluated on",
               title=f"success: {c.kind}, {c.strategy}" + (f" ({c.replay_policy})" if c.strategy == "replay" else ""))
        fig.colorbar(image, ax=ax, label="success rate")
        fig.tight_layout()
        fig.savefig(out / "success_matrix.png", dpi=110)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6, 4))
        stages = np.arange(1, done + 1)
        # Two lines that often coincide (after the last task they are equal): solid with filled circles,
        # and dashed with open squares drawn over it, so both stay visible.
        ax.plot(stages, j_lrl(self.success[:done]), color="tab:blue", marker="o", markersize=8, linewidth=2.5,
                label="J_LRL (tasks seen)")
        ax.plot(stages, self.success[:done].mean(1), color="tab:orange", linestyle="--", marker="s",
                markersize=6, markerfacecolor="none", markeredgewidth=1.5, label="mean over all tasks")
        ax.set(xlabel="tasks learned", ylabel="success rate", ylim=(-0.02, 1.02), title="lifelong learning",
               xticks=stages, xlim=(0.5, done + 0.5))
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "j_lrl.png", dpi=110)
        plt.close(fig)

    # --- the loop ------------------------------------------------------------------------------------
    def run(self) -> dict:
        with stop_on_signals():  # a signal between updates (evaluating, saving) also ends the run cleanly
            return self._run()

    def _run(self) -> dict:
        c, trainer = self.config, self.trainer
        out = c.output_dir()
        out.mkdir(parents=True, exist_ok=True)
        if (out / CHECKPOINT_NAME).exists():
            self.load(out)
            print(f"resuming {out} after {self.stages_done} of {len(c.tasks)} tasks (update {trainer.state.step})",
                  file=sys.stderr)
        notes = [note for d, target in zip(self.datasets, self.targets)
                 for note in far_target_warnings([target], d.episode_returns, d.metadata.name)]
        print("\n".join([*notes, f"run directory: {out}" + (f" (TensorBoard: tensorboard --logdir {out / 'tensorboard'})"
                                                            if c.tensorboard else "")]), file=sys.stderr, flush=True)
        self.writer = None
        if c.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(out / "tensorboard"), purge_step=self.stages_done + 1)
        try:
            self._learn_tasks(out)
        finally:
            if self.writer:
                self.writer.close()
        self.save_policy(out)
        return self.results()

    def _learn_tasks(self, out: Path) -> None:
        c, trainer = self.config, self.trainer
        clock = UpdateClock(trainer.state.step, len(c.tasks) * c.updates_per_task)

        def tick(step: int) -> None:
            if (cost := clock.tick(step)) is not None:
                tqdm.write(cost, file=sys.stderr)

        for stage in range(self.stages_done, len(c.tasks)):
            # A task starts with a fresh optimiser (the multitask ceiling is one joint run: one optimiser
            # and warmup); a task resumed part-way keeps the checkpoint's.
            if (c.reset_optimizer and (c.strategy != "multitask" or stage == 0)
                    and trainer.state.step == stage * c.updates_per_task):
                trainer.reset_optimizer(c.learning_rate, c.weight_decay, c.betas, c.warmup_steps)
            trainer.train((stage + 1) * c.updates_per_task, next_batch=lambda: self.next_batch(stage),
                          on_checkpoint=lambda step: self.save(out),  # on a signal only (checkpoint_every=0)
                          progress=c.progress, description=f"task {stage + 1}/{len(c.tasks)} (T{c.tasks[stage]})",
                          bar_start=stage * c.updates_per_task, every=1, on_every=tick)
            if c.strategy == "replay":
                self.buffer.end_task(stage, self.samplers[stage].episode_lengths, trainer.rng)
            if self.ewc:
                self.ewc.consolidate(lambda: trainer.loss(self.samplers[stage].sample(c.batch_size, trainer.rng)),
                                     c.ewc_batches)
                trainer.regularizer = self.ewc.penalty
            self.evaluate_all(stage)
            self.stages_done = stage + 1
            self.save(out)
            write_json(out / "results.json", self.results())
            self.plot(out)
            # One line per task even without a progress bar: a sweep's trial.log shows how far a trial is.
            print(f"after T{c.tasks[stage]} ({stage + 1}/{len(c.tasks)}, update {trainer.state.step}): J_LRL "
                  f"{j_lrl(self.success[: stage + 1])[-1]:.2f}, success on all tasks "
                  f"{np.nanmean(self.success[stage]):.2f}", file=sys.stderr, flush=True)
            self.write_scalars(stage)
            if c.save_every_task:
                trainer.model.save(out / f"model-after-T{c.tasks[stage]}.pt")
            if (signum := pending()) is not None and stage + 1 < len(c.tasks):
                raise Interrupted(signum, f"after task {stage + 1} of {len(c.tasks)}")

    def write_scalars(self, stage: int) -> None:
        """TensorBoard's per-task scalars after ``stage``: J_LRL, the mean success, each task's success and return."""
        if not self.writer:
            return
        tasks_learned = stage + 1
        self.writer.add_scalar("lifelong/j_lrl", j_lrl(self.success[:tasks_learned])[-1], tasks_learned)
        self.writer.add_scalar("lifelong/mean_success_all_tasks", float(np.nanmean(self.success[stage])),
                               tasks_learned)
        for j, task in enumerate(self.config.tasks):
            self.writer.add_scalar(f"success/T{task}", float(self.success[stage, j]), tasks_learned)
            self.writer.add_scalar(f"return/T{task}", float(self.returns[stage, j]), tasks_learned)
        self.writer.flush()

    def save_policy(self, out: Path) -> None:
        """model.pt and policy.json, so that ``Policy.load(out, task=k)`` deploys the model on valve k (each
        task has its own normaliser and target); without ``task`` it acts as on the last task learned."""
        c = self.config
        self.trainer.model.save(out / MODEL_FILE)
        tasks = [{"task": t, "env_id": env_id, "normalizer": normalizer.to_dict(), "target_returns": [target]}
                 for t, env_id, normalizer, target in zip(c.tasks, self.env_ids, self.normalizers, self.targets)]
        write_json(out / POLICY_FILE, {**{k: v for k, v in tasks[-1].items() if k != "task"},
                                       "reward_scale": c.reward_scale, "eval_mode": c.eval_mode, "tasks": tasks})


def finished_results(config: LifelongConfig) -> dict | None:
    """The results of the finished run in ``config.output_dir()`` (every task learned), read without building
    anything; ``None`` if there is none there yet. A run with other settings is refused."""
    out = config.output_dir()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is an existing file, not a run directory; choose another --out")
    results_path = out / "results.json"
    if not ((out / CHECKPOINT_NAME).exists() and results_path.exists()):
        return None
    results = json.loads(results_path.read_text())
    check_resumable(out, results["config"], asdict(config), "lifelong run", config_defaults(LifelongConfig))
    return results if results["stages_done"] == len(config.tasks) else None


def main(argv: list[str] | None = None) -> int:
    try:
        config = parse_config(LifelongConfig, PRESETS, argv, __doc__.split("\n\n")[0], "python -m drwkv.lifelong")
        out = config.output_dir()
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} is an existing file, not a run directory; choose another --out")
        with run_lock(out, f"run directory {out}", "wait for it, stop it (SIGTERM checkpoints and exits) or "
                      "choose another --out"):
            results = finished_results(config)
            if results is not None:
                print(f"{out} is a finished run of {len(config.tasks)} tasks; nothing to do", file=sys.stderr)
            else:
                results = LifelongRun(config).run()
    except Interrupted as stop:
        print(stop.report("drwkv.lifelong", argv), file=sys.stderr)
        return stop.exit_code
    except (ValueError, FileNotFoundError) as error:
        print(f"drwkv.lifelong: error: {error}", file=sys.stderr)
        return 2
    t = results["transfer"]
    print(f"J_LRL after the last task: {results['j_lrl'][-1]:.3f}; mean success over all tasks: "
          f"{results['mean_success_all_tasks'][-1]:.3f}; FWT {t['fwt']:.3f}, NBT "
          f"{'n/a' if t['nbt'] is None else format(t['nbt'], '.3f')}, AUC {t['auc']:.3f}")
    print(f"results: {config.output_dir() / 'results.json'}")
    if max(results["mean_success_all_tasks"]) == 0 and config.updates_per_task < SHORT_TASK_UPDATES:
        print(f"note: no success anywhere is what {config.updates_per_task} updates per task give (--preset smoke "
              "checks that the run works end to end; it is too short to learn a valve, the default preset's "
              f"{LifelongConfig.updates_per_task:,} updates per task are not)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
