"""One behaviour-policy run: open it (resume, a committed weights-only copy, a warm start or fresh), train
until its target or a confirmed early stop, then export the actor with its measured numbers.

``train_expert`` keeps the run's state in a work folder (default ``$DRWKV_CACHE/experts/<name>-seed<seed>``):
the SB3 model and replay buffer are checkpointed every ``checkpoint_every`` steps, and a rerun of the same
command resumes from there. At the end it exports the actor alone to ``<out_dir>/<name>.npz`` (numpy
weights, a few hundred kB), evaluates that file over ``eval_episodes`` seeded episodes, and writes
``<name>.json`` with the measured success / return and the exact command.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from drwkv.datasets.cache import cache_dir
from drwkv.datasets.policy_store import PACK_FOLDER, family, save_actors
from drwkv.datasets.registry import gym_id, make_env
from drwkv.datasets.sac_actor import SquashedGaussianActor
from drwkv.experts.callbacks import run_callbacks
from drwkv.experts.checkpoints import committed_run_dir, run_lock
from drwkv.experts.config import ExpertTrainConfig
from drwkv.experts.evaluation import evaluate_actor
from drwkv.experts.sb3 import actor_from_sb3, algorithm_class, algorithm_label, load_sb3_checkpoint
from drwkv.training.interrupts import Interrupted, stop_on_signals


def expert_workdir(config: ExpertTrainConfig) -> Path:
    """The run's work folder: ``workdir``, else ``<cache>/experts/<name>-seed<seed>``."""
    return Path(config.workdir or cache_dir(config.cache_dir) / "experts" / f"{config.name}-seed{config.seed}")


def train_expert(config: ExpertTrainConfig) -> dict:
    """Trains (or resumes) one run under its lock and returns the exported policy's report."""
    workdir = expert_workdir(config)
    workdir.mkdir(parents=True, exist_ok=True)
    with run_lock(workdir, config.name):
        return _train(config, workdir)


def _train(config: ExpertTrainConfig, workdir: Path) -> dict:
    import torch
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(config.threads)
    env = Monitor(make_env(config.env))
    try:
        model, progress = open_run(config, workdir, env)
        actor, evaluation = _train_until_confirmed(config, workdir, model, progress)
    finally:
        env.close()
    report = _export(config, workdir, model, progress, actor, evaluation)
    committed = committed_run_dir(config.name, config.seed, config.runs_dir)
    if config.commit_checkpoints and committed.is_dir():
        # A finished run needs no committed checkpoint: its work folder keeps the run, git history the copy.
        shutil.rmtree(committed)
        print(f"{config.name}: finished; removed its committed checkpoint {committed} (commit the removal)",
              flush=True)
    return report


def open_run(config: ExpertTrainConfig, workdir: Path, env):
    """The model and progress record to continue: the work folder's checkpoint, else the committed
    weights-only copy, else another run's networks (``init_from``), else a fresh model."""
    committed = committed_run_dir(config.name, config.seed, config.runs_dir)
    if not (workdir / "model.zip").is_file() and (committed / "model.zip").is_file():
        # A fresh machine: continue from the committed weights-only checkpoint, with a fresh buffer.
        shutil.copytree(committed, workdir, dirs_exist_ok=True)
        print(f"{config.name}: no local checkpoint; starting from the committed one in {committed}", flush=True)
    if (workdir / "model.zip").is_file():
        return _resume(config, workdir, env)
    if config.init_from:
        return _warm_start(config, env)
    progress = {"steps": 0, "train_seconds": 0.0, "commands": [config.command], "algo": config.algo,
                "target_steps": config.steps}
    model = algorithm_class(config.algo)(
        "MlpPolicy", env, seed=config.seed, device="cpu", verbose=0,
        learning_rate=config.learning_rate, buffer_size=config.buffer_size,
        learning_starts=config.learning_starts, batch_size=config.batch_size, gamma=config.gamma,
        train_freq=config.train_freq, gradient_steps=config.gradient_steps,
        policy_kwargs={"net_arch": list(config.net)},
    )
    return model, progress


def _resume(config: ExpertTrainConfig, workdir: Path, env):
    progress = json.loads((workdir / "progress.json").read_text())
    progress.setdefault("algo", "sac")
    if progress["algo"] != config.algo:
        raise SystemExit(f"experts: run {config.name} in {workdir} is {progress['algo'].upper()}, not "
                         f"{config.algo.upper()} (pass --algo {progress['algo']}, or another --name)")
    model = load_sb3_checkpoint(workdir / "model.zip", env, config.algo)
    if (workdir / "replay_buffer.pkl").is_file():
        model.load_replay_buffer(workdir / "replay_buffer.pkl")
    else:
        # Weights and optimiser only: refill the buffer before updating again. SB3 takes uniformly random
        # actions until learning_starts, so these collection steps are random ones.
        model.learning_starts = model.num_timesteps + config.learning_starts
        progress.setdefault("buffer_resets", []).append(
            {"steps": int(model.num_timesteps), "time": time.strftime("%Y-%m-%d %H:%M:%S"),
             "reason": "no replay buffer (weights-only checkpoint): fresh buffer, "
                       f"{config.learning_starts} random-action collection steps before updates resume"})
        print(f"{config.name}: no replay buffer in {workdir}; continuing with a fresh one", flush=True)
    print(f"resuming {config.name} from {workdir} at step {model.num_timesteps}", flush=True)
    record_orphan_snapshots(config, workdir, progress)
    progress.setdefault("commands", []).append(config.command)
    progress["target_steps"] = config.steps
    return model, progress


def _warm_start(config: ExpertTrainConfig, env):
    """Another run's networks and entropy coefficient, a fresh replay buffer and step count."""
    source = cache_dir(config.cache_dir) / "experts" / f"{config.init_from}-seed{config.seed}" / "model.zip"
    if not source.is_file():
        raise SystemExit(f"--init-from {config.init_from}: no checkpoint at {source}")
    model = load_sb3_checkpoint(source, env, config.algo, buffer_size=config.buffer_size,
                                learning_starts=config.learning_starts, batch_size=config.batch_size,
                                train_freq=config.train_freq, gradient_steps=config.gradient_steps)
    model.num_timesteps = 0
    model._episode_num = 0
    source_steps = int(json.loads((source.parent / "progress.json").read_text())["steps"])
    progress = {"steps": 0, "train_seconds": 0.0, "commands": [config.command], "algo": config.algo,
                "target_steps": config.steps,
                "initialized_from": {"run": config.init_from, "checkpoint": str(source), "source_steps": source_steps}}
    print(f"{config.name}: starting from {config.init_from}'s networks ({source})", flush=True)
    return model, progress


def record_orphan_snapshots(config: ExpertTrainConfig, workdir: Path, progress: dict) -> None:
    """Snapshot files with no record in progress.json (a run stopped between the snapshot and the next
    checkpoint) are evaluated again and recorded, so that `levels` sees every snapshot on disk."""
    recorded = {s["file"] for s in progress.get("snapshots", [])}
    orphans = sorted(p for p in (workdir / "snapshots").glob("step*.npz") if p.name not in recorded)
    for path in orphans:
        steps = int(path.stem.removeprefix("step"))
        if steps > progress["steps"]:
            continue  # taken after the checkpoint this run resumes from: training makes it again
        quick = evaluate_actor(config.env, SquashedGaussianActor.load(path), episodes=config.quick_eval_episodes,
                               quick=True)
        progress.setdefault("snapshots", []).append(
            {"steps": steps, "file": path.name, "return_mean": quick["deterministic"]["return_mean"],
             "sampled_return_mean": quick["sampled"]["return_mean"]})
        print(f"{config.name}: recorded snapshot {path.name} found without a record "
              f"(return {quick['deterministic']['return_mean']:.1f})", flush=True)
    progress.get("snapshots", []).sort(key=lambda s: s["steps"])


def _train_until_confirmed(config: ExpertTrainConfig, workdir: Path, model, progress: dict):
    """Trains to the target or an early stop; a quick evaluation can stop training by luck, so the full
    seeded evaluation must confirm a stop on success (``target_success``), or training goes on."""
    while True:
        remaining = config.steps - model.num_timesteps
        if remaining > 0 and not progress.get("stopped"):
            callbacks, record, checkpoints = run_callbacks(config, workdir, progress)
            started_steps, started = model.num_timesteps, time.perf_counter()
            with stop_on_signals():
                model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=False)
            progress["last_session_steps_per_second"] = (
                (model.num_timesteps - started_steps) / (time.perf_counter() - started))
            if record.interrupted_by is not None:
                raise Interrupted(record.interrupted_by, f"at step {model.num_timesteps:,} of {config.steps:,} "
                                                         f"(checkpoint in {workdir})")
            if not progress.get("stopped"):
                checkpoints.save()
        actor = actor_from_sb3(model)
        print(f"evaluating {config.name} over {config.eval_episodes} seeded episodes ...", flush=True)
        evaluation = evaluate_actor(config.env, actor, episodes=config.eval_episodes)
        success = evaluation.get("success_rate")
        if (config.target_success is None or success is None or success >= config.target_success
                or model.num_timesteps >= config.steps):
            return actor, evaluation
        print(f"{config.name}: success {success:.2%} over {config.eval_episodes} episodes is below "
              f"--target-success {config.target_success}; training on", flush=True)
        progress.setdefault("rejected_stops", []).append({**progress.pop("stopped", {}), "final_success": success})


def _export(config: ExpertTrainConfig, workdir: Path, model, progress: dict, actor: SquashedGaussianActor,
            evaluation: dict) -> dict:
    """The actor (in its pack) and its JSON report (with the snapshots' actors when ``export_snapshots``)."""
    out_dir = Path(config.out_dir)
    actors = {config.name: actor}
    report = {
        "name": config.name,
        "env": config.env,
        "env_id": gym_id(config.env),
        "algorithm": algorithm_label(config.algo),
        "hyperparameters": config.hyperparameters,
        "train_steps": int(model.num_timesteps),
        "initialized_from": progress.get("initialized_from"),
        "train_seconds": round(progress["train_seconds"], 1),
        "stopped_early": progress.get("stopped"),
        "stops_rejected_by_final_evaluation": progress.get("rejected_stops", []),
        "evaluations_during_training": progress.get("evaluations", []),
        "evaluation": evaluation,
        "actor_file": f"{PACK_FOLDER}/{family(config.name)}.npz",
        "actor_sha256": actor.fingerprint(),
        "command": config.command,
        "commands_run": progress["commands"],
    }
    snapshots = progress.get("snapshots", [])
    if snapshots and config.export_snapshots:
        report["snapshots"] = []
        for snap in snapshots:
            snap_name = f"{config.name}-snapshot-{snap['steps']:08d}"
            actors[snap_name] = SquashedGaussianActor.load(workdir / "snapshots" / snap["file"])
            report["snapshots"].append({**snap, "policy": snap_name})
    save_actors(actors, out_dir)
    json_path = out_dir / f"{config.name}.json"
    json_path.write_text(json.dumps(report, indent=1) + "\n")
    det, success = evaluation["deterministic"], evaluation.get("success_rate")
    print(f"{config.name}: {config.eval_episodes} episodes, return {det['return_mean']:.1f} +- "
          f"{det['return_std']:.1f}" + ("" if success is None else f", success {success:.2%}")
          + f" -> {json_path}", flush=True)
    return report
