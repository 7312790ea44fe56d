"""A sweep's results: ``results.csv`` (one row per trial), ``summary.md`` (mean ± std and n per cell, the seed
axis averaged) and ``summary.png`` (the headline figure per cell, with its spread over seeds)."""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from drwkv.sweep import compare
from drwkv.sweep.commands import Command
from drwkv.sweep.spec import Trial

AVERAGED = "seed"  # the axis summary.md averages over


def result_rows(command: Command, trials: list[Trial], outcomes: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for trial in trials:
        outcome = outcomes[trial.name]
        metrics = command.metrics(trial.output_dir) if outcome.status == "done" else {}
        rows.append({**{k: _cell_value(v) for k, v in trial.swept.items()}, "status": outcome.status,
                     **{m: metrics.get(m) for m in command.columns}, "error": outcome.error,
                     "run_dir": str(trial.output_dir)})
    return rows


def _cell_value(value: Any) -> Any:
    return ",".join(str(v) for v in value) if isinstance(value, tuple) else value


def write_results_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)


def _number(value: Any) -> float | None:
    return None if value is None or (isinstance(value, float) and not math.isfinite(value)) else float(value)


def cells(rows: list[dict[str, Any]], axes: list[str], columns: tuple[str, ...]) -> list[dict[str, Any]]:
    """One entry per combination of the non-seed axes: its key, n done of n trials, and each metric's values."""
    keys = [a for a in axes if a != AVERAGED]
    grouped: dict[tuple, list[dict]] = {}
    for row in rows:
        grouped.setdefault(tuple(row[k] for k in keys), []).append(row)
    out = []
    for key, members in grouped.items():
        done = [r for r in members if r["status"] == "done"]
        values = {c: [v for v in (_number(r[c]) for r in done) if v is not None] for c in columns}
        out.append({"key": dict(zip(keys, key)), "n": len(done), "trials": len(members), "values": values})
    return out


def _mean_std(values: list[float], digits: int) -> str:
    if not values:
        return ""
    text = f"{np.mean(values):.{digits}f}"
    return text + (f" ± {np.std(values):.{digits}f}" if len(values) > 1 else "")


DIGITS = {"normalized_score": 1, "eval_return_mean": 1, "wall_time_s": 0}


def headline(columns: tuple[str, ...], table: list[dict[str, Any]]) -> str | None:
    """The figure a reader looks at first: the normalised score where there is one, else the success rate."""
    for column in ("normalized_score", "success_rate", "eval_return_mean"):
        if column in columns and any(c["values"][column] for c in table):
            return column
    return None


RECENT_TRIALS = 4  # the ETA's sample: the load on a shared machine changes, so the latest trials say most


def _finished_at(row: dict[str, Any]) -> float:
    try:
        return Path(row["run_dir"]).stat().st_mtime
    except (KeyError, TypeError, OSError):
        return 0.0


def progress_line(rows: list[dict[str, Any]], capacity: int | None) -> str:
    """Each state's count, and the ETA of the unfinished trials from the mean wall time of the trials that
    finished last (their run folders' modification times)."""
    counts = {s: sum(r["status"] == s for r in rows) for s in ("done", "running", "pending", "interrupted", "failed")}
    line = "State: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + "."
    done = sorted((r for r in rows if r["status"] == "done" and _number(r.get("wall_time_s"))), key=_finished_at)
    recent = [float(r["wall_time_s"]) for r in done[-RECENT_TRIALS:]]
    left = counts["running"] * 0.5 + counts["pending"] + counts["interrupted"]
    if recent and left and capacity:
        mean = float(np.mean(recent))
        eta_h = left * mean / capacity / 3600
        line += (f" ETA of the rest: about {eta_h:.1f} h at {capacity} trial(s) at a time (the last {len(recent)} "
                 f"finished trials took {mean / 60:.0f} min on average; running ones counted as half done).")
    return line


def write_summary(out: Path, command: Command, axes: list[str], rows: list[dict[str, Any]],
                  description: str = "", capacity: int | None = None) -> None:
    table = cells(rows, axes, command.columns)
    shown = [c for c in command.columns if any(cell["values"][c] for cell in table)]
    keys = [a for a in axes if a != AVERAGED]
    lines = [description.strip(), ""] if description.strip() else []
    averaged = AVERAGED in axes
    lines.append(f"{len(rows)} trials, {sum(r['status'] == 'done' for r in rows)} done"
                 + (f"; mean ± std (population) over the {AVERAGED}s of each cell, n = {AVERAGED}s done." if averaged
                    else "; n = trials done.") + " Per-trial figures and states: results.csv.")
    lines.append("")
    lines.append(progress_line(rows, capacity))
    failed = [r for r in rows if r["status"] == "failed"]
    if failed:  # the rest of the grid went on; these need a look (their trial.log has the traceback)
        lines += ["", "Failed trials:"] + [f"- `{r['run_dir']}`: {r['error']}" for r in failed]
    lines.append("")
    lines.append("| " + " | ".join(keys + ["n"] + shown) + " |")
    lines.append("|" + "---|" * (len(keys) + 1 + len(shown)))
    for cell in table:
        figures = [_mean_std(cell["values"][c], DIGITS.get(c, 2)) for c in shown]
        n = f"{cell['n']}" + (f" of {cell['trials']}" if cell["n"] != cell["trials"] else "")
        lines.append("| " + " | ".join([str(cell["key"][k]) for k in keys] + [n] + figures) + " |")
    figure = headline(command.columns, table)
    if figure and plot_summary(out / "summary.png", table, keys, figure):
        lines += ["", f"![{figure} per cell](summary.png)"]
    if command.name == "lifelong" and compare.plot_lifelong_curves(out, rows, axes):
        lines += ["", "![J_LRL after each task, per method](j_lrl_by_method.png)"]
    if compare.write_comparison(out, rows, axes, figure):
        lines += ["", f"Each kind against {compare.BASELINE_KIND} ({figure}, bootstrap interval over seeds): "
                  "[comparison.md](comparison.md)"]
    (out / "summary.md").write_text("\n".join(lines) + "\n")


def plot_summary(path: Path, table: list[dict[str, Any]], keys: list[str], figure: str) -> bool:
    """Horizontal bars of the headline figure per cell, mean ± std over seeds; False when there is nothing to draw."""
    drawn = [c for c in table if c["values"][figure]]
    if not drawn:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [", ".join(str(c["key"][k]) for k in keys) or "all" for c in drawn]
    means = [float(np.mean(c["values"][figure])) for c in drawn]
    stds = [float(np.std(c["values"][figure])) for c in drawn]
    # One colour per value of the last axis (e.g. the model kind), so like bars read together.
    groups = list(dict.fromkeys(str(c["key"][keys[-1]]) for c in drawn)) if keys else ["all"]
    palette = plt.get_cmap("tab10")
    colors = [palette(groups.index(str(c["key"][keys[-1]])) % 10) if keys else palette(0) for c in drawn]
    fig, ax = plt.subplots(figsize=(7, 0.9 + 0.32 * len(drawn)))
    ax.barh(range(len(drawn)), means, xerr=stds, capsize=3, color=colors, alpha=0.85)
    if 1 < len(groups) < len(drawn):
        handles = [plt.Rectangle((0, 0), 1, 1, color=palette(i % 10)) for i in range(len(groups))]
        ax.legend(handles, groups, title=keys[-1], fontsize=8, loc="best")
    ax.set_yticks(range(len(drawn)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(figure.replace("_", " ") + (f" (mean ± std over {AVERAGED}s)" if AVERAGED else ""))
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
