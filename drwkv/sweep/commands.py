"""The run commands a sweep can grid over, and what a finished trial of each leaves in its run directory.

A trial is one ordinary run of ``drwkv.train`` or ``drwkv.lifelong``: the sweep calls their public entry
points and reads their own result files back; it has no training code of its own.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

# The result columns every trial row has (None where a command has no such figure).
METRICS = ("normalized_score", "success_rate", "eval_return_mean", "wall_time_s")


@dataclass(frozen=True)
class Command:
    name: str
    config_cls: type
    presets: dict[str, dict[str, Any]]
    run: Callable[[Any], Any]  # trains (or resumes) the run its config describes
    finished: Callable[[Path], bool]  # whether a run directory holds a completed run
    metrics: Callable[[Path], dict[str, Any]]  # METRICS (+ extra_metrics) of a completed run
    dataset_names: Callable[[Any], list[str]]  # the datasets a run opens
    extra_metrics: tuple[str, ...] = ()

    @property
    def columns(self) -> tuple[str, ...]:
        return METRICS + self.extra_metrics


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


# --- drwkv.train ------------------------------------------------------------------------------------
def _run_train(config) -> None:
    from drwkv.train import run

    run(config)


def _train_finished(run_dir: Path) -> bool:
    return _read_json(run_dir / "summary.json") is not None


# A train run's scores in its other evaluation modes and at its further targets (other_eval_modes, a second
# target return), beside the headline (eval_mode, the first target); and its training cost.
TRAIN_EXTRA = ("normalized_score_recurrent", "normalized_score_window", "normalized_score_target2",
               "ms_per_update", "train_rss_increase_mb")


def _train_metrics(run_dir: Path) -> dict[str, Any]:
    summary = _read_json(run_dir / "summary.json") or {}
    metrics = {key: summary.get(key) for key in METRICS}
    headline_mode = summary.get("eval_mode")
    for mode in ("recurrent", "window"):
        rows = (summary.get("per_mode") or {}).get(mode) or []
        metrics[f"normalized_score_{mode}"] = (summary.get("normalized_score") if mode == headline_mode
                                              else rows[0].get("normalized_score") if rows else None)
    targets = summary.get("per_target") or []
    metrics["normalized_score_target2"] = targets[1].get("normalized_score") if len(targets) > 1 else None
    metrics.update({key: summary.get(key) for key in ("ms_per_update", "train_rss_increase_mb")})
    return metrics


# --- drwkv.lifelong ---------------------------------------------------------------------------------
def _run_lifelong(config) -> None:
    from drwkv.lifelong import LifelongRun
    from drwkv.run_lock import run_lock

    out = config.output_dir()  # locked as drwkv.train's run() locks a train trial's folder
    with run_lock(out, f"run directory {out}", "stop the other run or sweep, or choose another --out"):
        LifelongRun(config).run()


def _lifelong_results(run_dir: Path) -> dict | None:
    results = _read_json(run_dir / "results.json")  # rewritten after every task; complete after the last
    if results is None or results.get("stages_done") != len(results.get("task_order", ())):
        return None
    return results


def _lifelong_metrics(run_dir: Path) -> dict[str, Any]:
    results = _lifelong_results(run_dir)
    if results is None:
        return {}
    transfer = results.get("transfer") or {}
    last_returns = results["score_matrix"][-1]
    return {
        "normalized_score": None,  # the valves have no reference scores
        "success_rate": results["mean_success_all_tasks"][-1],  # over all tasks, after the last
        "eval_return_mean": sum(last_returns) / len(last_returns),
        "wall_time_s": round(results["train_time_s"] + results["eval_time_s"], 2),
        "j_lrl": results["j_lrl"][-1],
        "fwt": transfer.get("fwt"),
        "nbt": transfer.get("nbt"),
        "auc": transfer.get("auc"),
        # the published code's score: one deterministic window-mode episode per task, mean raw return
        "published_return": (results.get("published_mean_return_all_tasks") or [None])[-1],
    }


def build_datasets(command: Command, configs: list[Any]) -> None:
    """Builds every named dataset the runs need into the cache, once, before they start: trials that
    shared a missing dataset would otherwise all build it at the same time and write the same file."""
    from drwkv.training.datasets import open_dataset

    needed = {}
    for config in configs:
        for name in command.dataset_names(config):
            if not Path(name).expanduser().exists():
                needed[(name, config.cache_dir, config.dataset_episodes)] = None
    for name, cache_dir, episodes in needed:
        open_dataset(name, cache_dir, episodes)


def get_command(name: str) -> Command:
    if name == "train":
        from drwkv.training.config import PRESETS, TrainConfig

        return Command("train", TrainConfig, PRESETS, _run_train, _train_finished, _train_metrics,
                       lambda config: [config.dataset], extra_metrics=TRAIN_EXTRA)
    if name == "lifelong":
        from drwkv.lifelong import PRESETS as LIFELONG_PRESETS
        from drwkv.lifelong import LifelongConfig

        return Command("lifelong", LifelongConfig, LIFELONG_PRESETS, _run_lifelong,
                       lambda run_dir: _lifelong_results(run_dir) is not None, _lifelong_metrics,
                       lambda config: list(config.dataset_names()),
                       extra_metrics=("j_lrl", "fwt", "nbt", "auc", "published_return"))
    raise ValueError(f"unknown sweep command {name!r}; choose train or lifelong")


COMMAND_NAMES = ("train", "lifelong")
