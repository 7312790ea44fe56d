"""The T-maze grid's figure: success, time per update and training memory against the corridor length L.

    python bench/tmaze_figure.py docs/results/tmaze docs/results/tmaze-long   # writes docs/results/tmaze/tmaze.png

One line per trial type (model, K = 20 or K = L, sampler, and the number of updates where a further grid
runs the same type longer), mean over the seeds done with their range as error bars; read from the grids'
own files (drwkv.sweep.publish.grid_trials), so it can be redrawn at any point. At L = 1000 the K = L
trials train on batch 8, not 16, so their time and memory there are for half the batch.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from drwkv.datasets.tmaze import parse_name
from drwkv.sweep.publish import Trial, grid_trials

PANELS = (("success_rate", "success (50 episodes)", False), ("ms_per_update", "ms per update", True),
          ("train_rss_increase_mb", "training memory, MB", True))


def trial_type(t: Trial, length: int) -> str:
    """DT with K = 20 stays "K=20" at L = 20 too (the same uniform sampler); a DRWKV trial with K >= L is
    "K=L" (at L = 20 its K = 20 trial is both, and is drawn as K=L)."""
    s = t.swept
    if s.get("segment_starts") == "episode":
        return f"{s['kind']} K=L (whole episodes)"
    if s["kind"] == "dt":
        return f"dt K={s['context_len']}"
    if s["context_len"] >= length:
        return f"{s['kind']} K=L"
    return f"{s['kind']} K={s['context_len']} + state carry"


def series(trials: list[Trial], metric: str) -> dict[str, list[tuple[int, float, float, float]]]:
    """type -> [(L, mean, min, max)] over the finished seeds."""
    updates: dict[tuple[str, int], set] = {}
    for t in trials:
        length = parse_name(t.swept["dataset"])
        updates.setdefault((trial_type(t, length), length), set()).add(t.swept["updates"])
    grouped: dict[tuple[str, int], list[float]] = {}
    for t in trials:
        value = t.metrics.get(metric) if t.done else None
        if value is None:
            continue
        length = parse_name(t.swept["dataset"])
        kind = trial_type(t, length)
        if len(updates[(kind, length)]) > 1 and t.swept["updates"] != min(updates[(kind, length)]):
            kind += f", {t.swept['updates']:,} updates"  # the same type run longer by another grid
        grouped.setdefault((kind, length), []).append(float(value))
    out: dict[str, list] = {}
    for (kind, length), values in sorted(grouped.items(), key=lambda kv: kv[0][1]):
        out.setdefault(kind, []).append((length, statistics.fmean(values), min(values), max(values)))
    return out


def draw(trials: list[Trial], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(15, 4.5))
    for ax, (metric, label, log_y) in zip(axes, PANELS):
        for kind, points in series(trials, metric).items():
            xs, mean, low, high = zip(*points)
            ax.errorbar(xs, mean, yerr=[[m - lo for m, lo in zip(mean, low)], [hi - m for m, hi in zip(mean, high)]],
                        marker="o", capsize=3, label=kind)
        ax.set_xscale("log")
        lengths = sorted({parse_name(t.swept["dataset"]) for t in trials})
        ax.set_xticks(lengths, [str(x) for x in lengths])
        ax.minorticks_off()
        if log_y:
            ax.set_yscale("log")
        else:
            ax.set_ylim(-0.02, 1.02)
            ax.axhline(0.5, color="grey", linestyle=":", linewidth=1)
        ax.set(xlabel="corridor length L", ylabel=label)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("grids", type=Path, nargs="+", help="the T-maze sweeps' directories")
    parser.add_argument("--out", type=Path, help="the PNG (default: the first grid's tmaze.png)")
    args = parser.parse_args(argv)
    try:
        trials = [t for grid in args.grids for t in grid_trials(grid)[1]]
    except ValueError as error:
        print(f"tmaze_figure: error: {error}", file=sys.stderr)
        return 2
    done = sum(t.done for t in trials)
    path = args.out or args.grids[0] / "tmaze.png"
    draw(trials, path, f"T-maze: {done} of {len(trials)} trials done (mean over seeds, range as bars)")
    print(f"{path} ({done} of {len(trials)} trials)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
