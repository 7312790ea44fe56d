"""A run's checkpoints: the atomic save, the weights-only copy to commit, and the lock held while training.

A run folder holds ``model.zip`` (SB3: networks + optimisers), ``replay_buffer.pkl``, ``progress.json``
(steps, training time, evaluations, snapshots, commands) and ``snapshots/step<N>.npz`` (numpy actors).
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

from drwkv.datasets.reference_scores import reference_scores
from drwkv.experts.evaluation import quick_return
from drwkv.run_lock import RunFolderInUse, run_folder_locked, run_lock as shared_run_lock

# Weights-only checkpoints of unfinished runs, committed so that another machine can resume them: beside the
# package (in a checkout, the repository's expert_runs/), never inside it, so no wheel carries one.
COMMITTED_RUNS_DIR = Path(__file__).resolve().parents[2] / "expert_runs"

LOCK_FILE = "train.lock"  # held (flock) by the process training a run; `status` reads it as "running"

# Snapshots kept with a committed checkpoint: those at most this fraction of the best return so far, or of
# the env's D4RL expert return where it has one (the level an expert must reach), whichever is higher: the
# candidates for medium and medium-replay. A fraction of the best alone would drop, early in a run,
# snapshots that the final expert's medium needs; the later, better ones are re-made by training on.
COMMITTED_SNAPSHOT_FRACTION = 0.6


def committed_run_dir(name: str, seed: int, runs_dir: str | Path | None = None) -> Path:
    """Where an unfinished run's weights-only checkpoint is committed (model + optimiser, no replay buffer)."""
    return Path(runs_dir or COMMITTED_RUNS_DIR) / f"{name}-seed{seed}"


def save_checkpoint(model, workdir: Path, progress: dict) -> None:
    """Model, replay buffer and progress, each written to a temporary name and renamed, so that a kill
    mid-save leaves the previous checkpoint."""
    model.save(workdir / "model.tmp.zip")
    model.save_replay_buffer(workdir / "replay_buffer.tmp.pkl")
    os.replace(workdir / "model.tmp.zip", workdir / "model.zip")
    os.replace(workdir / "replay_buffer.tmp.pkl", workdir / "replay_buffer.pkl")
    (workdir / "progress.tmp.json").write_text(json.dumps(progress, indent=1))
    os.replace(workdir / "progress.tmp.json", workdir / "progress.json")


def export_weights_only(workdir: Path, target: Path, progress: dict, env: str | None = None) -> None:
    """Copies a run's model + optimiser (no replay buffer), progress and early snapshots to ``target``,
    small enough to commit, so that a fresh machine can resume the run with a fresh buffer."""
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy2(workdir / "model.zip", target / "model.tmp.zip")
    os.replace(target / "model.tmp.zip", target / "model.zip")
    snaps = progress.get("snapshots", [])
    expert_reference = (reference_scores(env)[1] if env else None) or 0.0
    best = max([quick_return(s) for s in snaps] + [expert_reference])
    # A run resumed from a committed copy has only the snapshots that copy kept: one that an earlier copy
    # dropped, and that a better best return now qualifies, is gone for good, so it is skipped.
    keep = {s["file"] for s in snaps if quick_return(s) <= COMMITTED_SNAPSHOT_FRACTION * best
            and ((workdir / "snapshots" / s["file"]).is_file() or (target / "snapshots" / s["file"]).is_file())}
    (target / "snapshots").mkdir(exist_ok=True)
    for old in (target / "snapshots").glob("*.npz"):
        if old.name not in keep:
            old.unlink()
    for name in keep:
        if not (target / "snapshots" / name).is_file():
            shutil.copy2(workdir / "snapshots" / name, target / "snapshots" / name)
    (target / "progress.json").write_text(json.dumps(progress, indent=1))


@contextlib.contextmanager
def run_lock(workdir: Path, name: str):
    """Hold the run's lock while training it (drwkv.run_lock, shared with drwkv.train and drwkv.lifelong)."""
    try:
        with shared_run_lock(workdir, f"run {name} in {workdir}",
                             "wait for it, or stop it (SIGTERM checkpoints and exits)", LOCK_FILE):
            yield
    except RunFolderInUse as error:
        raise SystemExit(f"experts: {error}") from None


def run_is_training(workdir: Path) -> bool:
    """Whether a process holds the run's lock now (see `run_lock`)."""
    return run_folder_locked(workdir, LOCK_FILE)
