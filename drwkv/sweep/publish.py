"""The README's and docs/results.md's tables of a grid, generated from the grid's own files.

    python -m drwkv.sweep.publish docs/results/lifelong-v1 [docs/results/lifelong-v1-drwkv7] README.md docs/results.md

reads the grid's sweep.json (its trials) and every finished trial's result files, then rewrites, in each
file named, the blocks marked for that grid (``<!-- results:<grid> -->`` ... ``<!-- /results:<grid> -->``
for the headline table, ``<!-- cells:<grid> -->`` ... for every cell with its per-seed values), where
``<grid>`` is the (first) grid folder's name; further grids of the same command add their trials to the
same tables. Nothing else in the files changes, and no figure is typed by hand:
rerun it after trials finish.

Tables:
- a lifelong grid: the headline is kind x method, the mean success over all ten valves after the last
  task, mean ± std over seeds (n where fewer than all seeds are done), with the forgetting (NBT) beside
  it; the cells table has every metric with its per-seed values.
- a locomotion grid (only dataset and kind vary besides the seed): the headline is dataset x kind, the
  normalised score, beside the dataset's own normalised mean and the published figures (D4RL v2, another
  scale; see REFERENCES); the cells table has each score's per-seed values, in both evaluation modes.
- any other train grid (the T-maze's): one row per cell, its varying settings, the success (else the
  score) with its per-seed values, the time per update and the training memory.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import re
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drwkv.sweep.commands import Command, get_command
from drwkv.sweep.spec import expand, parse_spec

# Published D4RL v2 normalised scores (mean over 3 seeds): the paper's Table (DT, DRWKV4, DRWKV5, DRWKV6;
# 12-layer models, 10k updates, target 12,000) and CORL's DT (100k updates, per-environment targets).
REFERENCES = {
    "halfcheetah-medium": ((42.53, 42.32, 42.52, 42.59), 42.2),
    "hopper-medium": ((62.17, 82.05, 69.86, 68.23), 65.1),
    "walker2d-medium": ((70.26, 66.94, 68.96, 71.79), 67.6),
    "halfcheetah-medium-replay": ((37.80, 40.63, 39.66, 40.16), 38.9),
    "hopper-medium-replay": ((45.76, 66.24, 50.54, 60.55), 81.8),
    "walker2d-medium-replay": ((52.57, 48.34, 63.68, 45.87), 59.9),
    "halfcheetah-medium-expert": ((71.14, 84.58, 62.32, 62.93), 91.6),
    "hopper-medium-expert": ((43.90, 52.62, 70.24, 90.36), 110.4),
    "walker2d-medium-expert": ((99.07, 107.55, 107.32, 105.38), 107.1),
}
LIFELONG_METHODS = (("replay", "per-task-fifo", "replay (per-task FIFO)"), ("finetune", None, "fine-tuning"),
                    ("multitask", None, "multitask"), ("replay", "fifo", "replay (paper's FIFO)"),
                    ("ewc", None, "EWC"))


@dataclass
class Trial:
    """One trial of the grid: its settings (swept or not), whether it finished, its metrics and folder."""

    swept: dict[str, Any]
    done: bool
    axes: tuple[str, ...] = ()  # the names the sweep swept (the rest of ``swept`` is fixed settings)
    metrics: dict[str, Any] = field(default_factory=dict)
    run_dir: Path | None = None


def grid_trials(out: Path) -> tuple[Command, list[Trial]]:
    """Every trial of the sweep in ``out``, finished or not, read from its files only (sweep.json's spec)."""
    out = out.expanduser().resolve()
    try:
        saved = json.loads((out / "sweep.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        raise ValueError(f"{out} holds no readable sweep.json: not a sweep's directory") from None
    command = get_command(saved.get("command", "train"))
    trials = []
    for trial in expand(parse_spec(saved.get("spec"), command, out / "sweep.json"), command, out, threads=1):
        done = command.finished(trial.output_dir)
        settings = {**dataclasses.asdict(trial.config), **trial.swept}
        trials.append(Trial(settings, done, tuple(trial.swept), command.metrics(trial.output_dir) if done else {},
                            trial.output_dir))
    return command, trials


# --- numbers -----------------------------------------------------------------------------------------
def values_of(trials: list[Trial], metric: str) -> list[tuple[int, float]]:
    """(seed, value) of every finished trial that has the metric, by seed."""
    found = [(int(t.swept.get("seed", 0)), t.metrics.get(metric)) for t in trials if t.done]
    return sorted((s, float(v)) for s, v in found if v is not None)


def mean_std(values: list[float], digits: int) -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{statistics.fmean(values):.{digits}f} ± {statistics.pstdev(values):.{digits}f}"


def with_n(text: str, n: int, of: int) -> str:
    return text if n == of or n == 0 else f"{text} (n={n})"


def per_seed(pairs: list[tuple[int, float]], digits: int) -> str:
    return ", ".join(f"{v:.{digits}f}" for _, v in pairs) if pairs else "–"


def select(trials: list[Trial], **values: Any) -> list[Trial]:
    return [t for t in trials if all(v is None or t.swept.get(k) == v for k, v in values.items())]


# --- lifelong ----------------------------------------------------------------------------------------
def _methods(trials: list[Trial]) -> list[tuple[str, str | None, str]]:
    present = {(t.swept["strategy"], t.swept["replay_policy"]) for t in trials}
    return [m for m in LIFELONG_METHODS if any(s == m[0] and m[1] in (None, p) for s, p in present)]


def _kinds(trials: list[Trial]) -> list[str]:
    return list(dict.fromkeys(t.swept["kind"] for t in trials))


def _method_trials(trials: list[Trial], kind: str, method: tuple[str, str | None, str]) -> list[Trial]:
    strategy, policy, _ = method
    # replay_policy only tells replay trials apart; the other strategies ignore it
    return select(trials, kind=kind, strategy=strategy, replay_policy=policy)


def lifelong_headline(trials: list[Trial]) -> str:
    methods, seeds = _methods(trials), len({t.swept.get("seed") for t in trials})
    head = "| kind | " + " | ".join(label for *_, label in methods) + " |"
    lines = [head, "|---|" + "---|" * len(methods)]
    for kind in _kinds(trials):
        cells = []
        for method in methods:
            chosen = _method_trials(trials, kind, method)
            if not chosen:
                cells.append("")
                continue
            success = [v for _, v in values_of(chosen, "success_rate")]
            nbt = [v for _, v in values_of(chosen, "nbt")]
            text = mean_std(success, 2) + (f" (NBT {statistics.fmean(nbt):.2f})" if nbt else "")
            cells.append(with_n(text, len(success), seeds) if success else "not run yet")
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    done = sum(t.done for t in trials)
    lines.append("")
    lines.append(f"Mean success over all ten valves after the last task, mean ± std over seeds (NBT: forgetting, "
                 f"lower is better); {done} of {len(trials)} trials done.")
    return "\n".join(lines)


LIFELONG_CELL_METRICS = (("success_rate", "success after T9", 2), ("j_lrl", "J_LRL", 2), ("fwt", "FWT", 2),
                         ("nbt", "NBT", 2), ("auc", "AUC", 2), ("published_return", "published score", 0))


def lifelong_cells(trials: list[Trial]) -> str:
    seeds = len({t.swept.get("seed") for t in trials})
    lines = ["| kind | method | n | " + " | ".join(label for _, label, _ in LIFELONG_CELL_METRICS) + " |",
             "|---|---|---|" + "---|" * len(LIFELONG_CELL_METRICS)]
    for kind in _kinds(trials):
        for method in _methods(trials):
            chosen = _method_trials(trials, kind, method)
            if not chosen:
                continue
            n = sum(t.done for t in chosen)
            cells = []
            for metric, _, digits in LIFELONG_CELL_METRICS:
                pairs = values_of(chosen, metric)
                values = [v for _, v in pairs]
                cells.append(f"{mean_std(values, digits)} [{per_seed(pairs, digits)}]" if len(values) > 1
                             else mean_std(values, digits))
            lines.append(f"| {kind} | {method[2]} | {n} of {seeds} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Mean ± std (population) over the seeds done, the per-seed values in brackets (seed order).")
    return "\n".join(lines)


# --- locomotion --------------------------------------------------------------------------------------
def _dataset_score(trials: list[Trial]) -> float | None:
    """The dataset's own normalised mean, from a finished trial's policy.json (its dataset summary)."""
    for t in trials:
        try:
            summary = json.loads((t.run_dir / "policy.json").read_text())["dataset"]
        except (FileNotFoundError, KeyError, json.JSONDecodeError, TypeError):
            continue
        if summary.get("normalized_return_mean") is not None:
            return float(summary["normalized_return_mean"])
    return None


def locomotion_headline(trials: list[Trial]) -> str:
    kinds, seeds = _kinds(trials), len({t.swept.get("seed") for t in trials})
    lines = ["| dataset | its data | " + " | ".join(kinds) + " | paper DT / DRWKV4 / DRWKV5 / DRWKV6 (D4RL v2) "
             "| CORL DT (D4RL v2) |", "|---|---|" + "---|" * len(kinds) + "---|---|"]
    for dataset in dict.fromkeys(t.swept["dataset"] for t in trials):
        cells = []
        for kind in kinds:
            values = [v for _, v in values_of(select(trials, dataset=dataset, kind=kind), "normalized_score")]
            cells.append(with_n(mean_std(values, 1), len(values), seeds) if values else "not run yet")
        own = _dataset_score(select(trials, dataset=dataset))
        paper, corl = REFERENCES.get(dataset, ((), None))
        lines.append(f"| {dataset} | {'' if own is None else f'{own:.1f}'} | " + " | ".join(cells) + " | "
                     + " / ".join(f"{v:.2f}" for v in paper) + f" | {'' if corl is None else corl} |")
    done = sum(t.done for t in trials)
    lines.append("")
    lines.append(f"D4RL-normalised score at the headline target and evaluation mode, mean ± std over seeds; "
                 f"{done} of {len(trials)} trials done.")
    return "\n".join(lines)


LOCOMOTION_CELL_METRICS = (("normalized_score", "headline"), ("normalized_score_window", "window"),
                           ("normalized_score_recurrent", "recurrent"), ("normalized_score_target2", "2nd target"))


def locomotion_cells(trials: list[Trial]) -> str:
    seeds = len({t.swept.get("seed") for t in trials})
    lines = ["| dataset | kind | n | " + " | ".join(label for _, label in LOCOMOTION_CELL_METRICS) + " |",
             "|---|---|---|" + "---|" * len(LOCOMOTION_CELL_METRICS)]
    for dataset in dict.fromkeys(t.swept["dataset"] for t in trials):
        for kind in _kinds(trials):
            chosen = select(trials, dataset=dataset, kind=kind)
            if not chosen:
                continue
            cells = []
            for metric, _ in LOCOMOTION_CELL_METRICS:
                pairs = values_of(chosen, metric)
                values = [v for _, v in pairs]
                cells.append(f"{mean_std(values, 1)} [{per_seed(pairs, 1)}]" if len(values) > 1
                             else mean_std(values, 1))
            lines.append(f"| {dataset} | {kind} | {sum(t.done for t in chosen)} of {seeds} | "
                         + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Mean ± std (population) over the seeds done, the per-seed values in brackets (seed order).")
    return "\n".join(lines)


# --- the files ---------------------------------------------------------------------------------------
# --- any other train grid: one row per cell ---------------------------------------------------------
TRAIN_CELL_METRICS = (("success_rate", "success", 2), ("normalized_score", "score", 1),
                      ("ms_per_update", "ms / update", 0), ("train_rss_increase_mb", "training memory, MB", 0))
PER_SEED_METRICS = ("success_rate", "normalized_score")


def varying_axes(trials: list[Trial]) -> list[str]:
    """The swept axes (the seed aside) that take more than one value."""
    axes = dict.fromkeys(a for t in trials for a in t.axes if a != "seed")
    return [a for a in axes if len({repr(t.swept.get(a)) for t in trials}) > 1]


def train_cells(trials: list[Trial]) -> str:
    axes, seeds = varying_axes(trials), len({t.swept.get("seed") for t in trials})
    shown = [m for m in TRAIN_CELL_METRICS if any(values_of(trials, m[0]))]
    if any(m[0] == "success_rate" for m in shown):  # a task with success: the score says less
        shown = [m for m in shown if m[0] != "normalized_score"]
    lines = ["| " + " | ".join(axes) + " | n | " + " | ".join(label for _, label, _ in shown) + " |",
             "|" + "---|" * (len(axes) + 1 + len(shown))]
    keys = list(dict.fromkeys(tuple(t.swept.get(a) for a in axes) for t in trials))
    if axes and axes[0] == "dataset":  # a further grid's rows beside the first grid's rows of their dataset
        datasets = list(dict.fromkeys(k[0] for k in keys))
        keys.sort(key=lambda k: datasets.index(k[0]))
    for key in keys:
        chosen = select(trials, **dict(zip(axes, key)))
        cells = []
        for metric, _, digits in shown:
            pairs = values_of(chosen, metric)
            values = [v for _, v in pairs]
            if metric in PER_SEED_METRICS:  # the scores with their seeds; the costs as plain means
                cells.append(mean_std(values, digits) + (f" [{per_seed(pairs, digits)}]" if len(values) > 1 else ""))
            else:
                cells.append(f"{statistics.fmean(values):.{digits}f}" if values else "–")
        lines.append("| " + " | ".join(str(k) for k in key) + f" | {sum(t.done for t in chosen)} of {seeds} | "
                     + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Mean ± std (population) over the seeds done, the per-seed values in brackets (seed order); "
                 "time per update and training memory (peak RSS over the RSS before the first update) as means.")
    return "\n".join(lines)


def tables(command: Command, trials: list[Trial]) -> dict[str, str]:
    if command.name == "lifelong":
        return {"results": lifelong_headline(trials), "cells": lifelong_cells(trials)}
    if set(varying_axes(trials)) <= {"dataset", "kind"}:
        return {"results": locomotion_headline(trials), "cells": locomotion_cells(trials)}
    table = train_cells(trials)
    return {"results": table, "cells": table}


def replace_blocks(text: str, grid: str, bodies: dict[str, str]) -> tuple[str, int]:
    """``text`` with every ``<!-- <kind>:<grid> -->`` block's body replaced; and how many were."""
    count = 0
    for kind, body in bodies.items():
        pattern = re.compile(rf"(<!-- {kind}:{re.escape(grid)} -->\n).*?(<!-- /{kind}:{re.escape(grid)} -->)",
                             re.DOTALL)
        inner = body.rstrip("\n") + "\n"
        text, n = pattern.subn(lambda m, inner=inner: m.group(1) + inner + m.group(2), text)
        count += n
    return text, count


def publish(grids: list[Path], files: list[Path]) -> dict[Path, int]:
    """Rewrites the blocks of the first grid's name in ``files``; further grids of the same command (a kind's
    trials run in a folder of their own, such as drwkv7's) add their rows to the same tables."""
    command, trials = grid_trials(grids[0])
    for extra in grids[1:]:
        other, more = grid_trials(extra)
        if other.name != command.name:
            raise ValueError(f"{extra} is a {other.name} sweep and {grids[0]} a {command.name} sweep: "
                             "their trials do not share a table")
        trials += more
    bodies, grid = tables(command, trials), grids[0].resolve().name
    replaced = {}
    for path in files:
        text, n = replace_blocks(path.read_text(), grid, bodies)
        if n:
            path.write_text(text)
        replaced[path] = n
    return replaced


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m drwkv.sweep.publish", description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", type=Path, nargs="+",
                        help="one or more sweep directories (their --out; the first names the blocks), then the "
                             "Markdown files whose marked blocks to rewrite")
    args = parser.parse_args(argv)
    grids = [p for p in args.paths if p.is_dir()]
    files = [p for p in args.paths if not p.is_dir()]
    try:
        if not grids or not files:
            raise ValueError("give at least one sweep directory and one Markdown file")
        missing = [str(p) for p in files if not p.is_file()]
        if missing:
            raise ValueError(f"no such file or directory: {', '.join(missing)}")
        replaced = publish(grids, files)
    except ValueError as error:
        print(f"drwkv.sweep.publish: error: {error}", file=sys.stderr)
        return 2
    grid = grids[0].resolve().name
    for path, n in replaced.items():
        print(f"{path}: {n} block(s) of {grid}" if n else
              f"{path}: no block of {grid} (mark one with <!-- results:{grid} --> ... <!-- /results:{grid} -->)")
    return 0 if any(replaced.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
