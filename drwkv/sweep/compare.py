"""Figures across a sweep's cells: each method's J_LRL after every task (lifelong sweeps), and each model kind
against a baseline kind as a difference of means with a bootstrap interval over seeds.

Both read only the trials' own result files, so they can be redrawn from a committed grid on any machine
(``python -m drwkv.sweep ... --report-only``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

BASELINE_KIND = "dt"
BOOTSTRAP_DRAWS = 10_000
INTERVAL = 0.90


def bootstrap_difference(values: list[float], baseline: list[float], seed: int = 0) -> tuple[float, float, float]:
    """mean(values) - mean(baseline) and its bootstrap ``INTERVAL`` percentile interval, resampling the seeds
    of each group independently with replacement."""
    a, b = np.asarray(values, float), np.asarray(baseline, float)
    rng = np.random.default_rng(seed)
    draws = (rng.choice(a, (BOOTSTRAP_DRAWS, len(a))).mean(1) - rng.choice(b, (BOOTSTRAP_DRAWS, len(b))).mean(1))
    tail = (1 - INTERVAL) / 2 * 100
    low, high = np.percentile(draws, [tail, 100 - tail])
    return float(a.mean() - b.mean()), float(low), float(high)


def comparison_rows(rows: list[dict[str, Any]], axes: list[str], metric: str) -> list[dict[str, Any]]:
    """For every cell whose kind is not the baseline: its difference to the baseline kind's cell with the
    same other settings, over the seeds done in both."""
    others = [a for a in axes if a not in ("seed", "kind")]
    if "kind" not in axes:
        return []

    def values(key: tuple, kind: str) -> list[float]:
        return [float(r[metric]) for r in rows if r["status"] == "done" and r.get(metric) not in (None, "")
                and r["kind"] == kind and tuple(str(r[a]) for a in others) == key]

    out = []
    keys = list(dict.fromkeys(tuple(str(r[a]) for a in others) for r in rows))
    kinds = list(dict.fromkeys(r["kind"] for r in rows if r["kind"] != BASELINE_KIND))
    for key in keys:
        base = values(key, BASELINE_KIND)
        for kind in kinds:
            mine = values(key, kind)
            if len(base) >= 1 and len(mine) >= 1:
                diff, low, high = bootstrap_difference(mine, base)
                out.append({**dict(zip(others, key)), "kind": kind, "n": len(mine), "n_baseline": len(base),
                            "difference": diff, "low": low, "high": high})
    return out


def write_comparison(out: Path, rows: list[dict[str, Any]], axes: list[str], metric: str | None) -> bool:
    """comparison.md: each kind against DT per cell; False when there is nothing to compare."""
    if metric is None:
        return False
    table = comparison_rows(rows, axes, metric)
    if not table:
        return False
    others = [a for a in axes if a not in ("seed", "kind")]
    lines = [f"# Each kind against {BASELINE_KIND}: {metric}", "",
             f"Difference of means (kind - {BASELINE_KIND}) over the seeds done, with a bootstrap "
             f"{INTERVAL:.0%} interval ({BOOTSTRAP_DRAWS:,} draws, each group's seeds resampled with "
             "replacement). An interval that excludes 0 is a difference the seeds support; with 3 seeds it is "
             "a coarse test.", "",
             "| " + " | ".join(others + ["kind", "n", "difference", f"{INTERVAL:.0%} interval"]) + " |",
             "|" + "---|" * (len(others) + 4)]
    for row in table:
        lines.append("| " + " | ".join([str(row[a]) for a in others] + [row["kind"], f"{row['n']} vs {row['n_baseline']}",
                                                                        f"{row['difference']:+.3f}",
                                                                        f"[{row['low']:+.3f}, {row['high']:+.3f}]"])
                     + " |")
    (out / "comparison.md").write_text("\n".join(lines) + "\n")
    return True


def plot_lifelong_curves(out: Path, rows: list[dict[str, Any]], axes: list[str]) -> bool:
    """j_lrl_by_method.png: every cell's J_LRL after each task, mean ± std over its finished seeds."""
    keys = [a for a in axes if a != "seed"]
    curves: dict[str, list[list[float]]] = {}
    for row in rows:
        if row["status"] != "done":
            continue
        try:
            results = json.loads((Path(row["run_dir"]) / "results.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            continue
        label = ", ".join(str(row[k]) for k in keys) or "all"
        curves.setdefault(label, []).append(results["j_lrl"])
    if not curves:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    palette = plt.get_cmap("tab20")
    for i, (label, runs) in enumerate(sorted(curves.items())):
        length = min(len(r) for r in runs)
        values = np.array([r[:length] for r in runs])
        stages = np.arange(1, length + 1)
        mean, std = values.mean(0), values.std(0)
        ax.plot(stages, mean, marker="o", markersize=3, color=palette(i % 20), label=f"{label} (n={len(runs)})")
        ax.fill_between(stages, mean - std, mean + std, color=palette(i % 20), alpha=0.12)
    ax.set(xlabel="tasks learned", ylabel="J_LRL (mean success over the tasks seen)", ylim=(-0.02, 1.02),
           title="lifelong learning: J_LRL after each task (mean ± std over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    fig.tight_layout()
    fig.savefig(out / "j_lrl_by_method.png", dpi=110)
    plt.close(fig)
    return True
