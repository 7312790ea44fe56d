"""The files a run writes into its directory: JSON written atomically, CSV logs that survive resumption,
the training-curve plot."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np


class CsvLog:
    """Appends rows to a CSV; on resume, rows past the checkpoint's step are dropped (they will be redone)."""

    def __init__(self, path: Path, fields: list[str], resume_step: int | None):
        self.path, self.fields = Path(path), fields
        rows = []
        if resume_step is not None and self.path.exists():
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        with self.path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(rows)

    def append(self, row: dict) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields).writerow(row)

    def rows(self) -> list[dict]:
        with self.path.open() as f:
            return list(csv.DictReader(f))


def plot_training_curves(train_log: CsvLog, eval_log: CsvLog, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train_rows, eval_rows = train_log.rows(), eval_log.rows()
    # A third panel for the success rate, where the environment reports one (D'Claw does, locomotion not).
    has_success = any(r.get("success_rate") not in (None, "", "None") for r in eval_rows)
    fig, axes = plt.subplots(1, 3 if has_success else 2, figsize=(16 if has_success else 11, 4))
    ax_loss, ax_eval = axes[0], axes[1]
    if train_rows:
        ax_loss.plot([int(r["step"]) for r in train_rows], [float(r["loss"]) for r in train_rows])
    ax_loss.set(xlabel="update", ylabel="action MSE", title="training loss", yscale="log")
    ax_loss.grid(alpha=0.3)
    for target in sorted({r["target_return"] for r in eval_rows}, key=float):
        rows = [r for r in eval_rows if r["target_return"] == target]
        steps = [int(r["step"]) for r in rows]
        key = "normalized_score" if rows and rows[0]["normalized_score"] not in ("", "None") else "return_mean"
        mean = np.array([float(r[key]) for r in rows])
        std_key = "normalized_std" if key == "normalized_score" else "return_std"
        std = np.array([float(r[std_key]) for r in rows])
        ax_eval.plot(steps, mean, marker="o", label=f"target {float(target):g}")
        ax_eval.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax_eval.set_ylabel("normalised score" if key == "normalized_score" else "return")
    ax_eval.set(xlabel="update", title="evaluation (mean ± std over episodes)")
    ax_eval.grid(alpha=0.3)
    if eval_rows:
        ax_eval.legend()
    if has_success:
        ax_success = axes[2]
        for target in sorted({r["target_return"] for r in eval_rows}, key=float):
            rows = [r for r in eval_rows if r["target_return"] == target and r["success_rate"] not in ("", "None")]
            ax_success.plot([int(r["step"]) for r in rows], [float(r["success_rate"]) for r in rows], marker="o",
                            label=f"target {float(target):g}")
        ax_success.set(xlabel="update", ylabel="success rate", ylim=(-0.02, 1.02),
                       title="success rate (fraction of episodes)")
        ax_success.grid(alpha=0.3)
        ax_success.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def write_json(path: Path, payload: dict) -> None:
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(path)
