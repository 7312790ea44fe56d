"""Every behaviour-policy run (in the cache, or committed weights-only): steps, latest and best evaluated
return (D4RL-normalised where the env has references), state, ETA, and the levels taken from it."""
from __future__ import annotations

import json
import shlex
from pathlib import Path

from drwkv.datasets.cache import cache_dir
from drwkv.datasets.reference_scores import reference_scores
from drwkv.datasets.registry import POLICY_DIR
from drwkv.experts.checkpoints import committed_run_dir, run_is_training
from drwkv.experts.evaluation import quick_return


def _target_steps(progress: dict) -> int | None:
    """The run's step target: recorded in progress.json, else the last command's ``--steps``."""
    if progress.get("target_steps"):
        return int(progress["target_steps"])
    for command in reversed(progress.get("commands", [])):
        words = shlex.split(command)
        if "--steps" in words and words.index("--steps") + 1 < len(words):
            return int(words[words.index("--steps") + 1])
    return None


def evaluated(progress: dict) -> list[dict]:
    """A run's quick evaluations (snapshots and early-stop checks) in step order."""
    return sorted(progress.get("snapshots", []) + progress.get("evaluations", []), key=lambda e: e["steps"])


def run_reference_scores(run: str) -> tuple[float | None, float | None]:
    """D4RL's (random, expert) returns for a run folder such as 'hopper-tqc-seed0', or (None, None)."""
    return reference_scores(run.rsplit("-seed", 1)[0].split("-")[0])


def _state(path: Path, progress: dict, remaining: int | None) -> str:
    if run_is_training(path):
        return "running"
    if progress.get("stopped"):
        return "stopped"  # by --stop-return / --stop-success
    if remaining == 0:
        return "done"
    return "paused"  # interrupted, or on another machine: rerun its command to resume


def run_status(name: str, path: Path, progress: dict) -> dict:
    """One run's steps, latest evaluated return (D4RL-normalised where the env has references) and ETA."""
    steps, seconds = int(progress.get("steps", 0)), float(progress.get("train_seconds", 0.0))
    target = _target_steps(progress)
    evaluations = evaluated(progress)
    latest = evaluations[-1] if evaluations else None
    latest_return = None if latest is None else quick_return(latest)
    best = max((quick_return(e) for e in evaluations), default=None)
    low, high = run_reference_scores(name)

    def normalised(value):
        return None if value is None or low is None else 100 * (value - low) / (high - low)

    rate = steps / seconds if seconds > 0 else None
    timeline = progress.get("timeline", [])[-6:]  # the recent rate: learning is slower than the first steps
    if len(timeline) >= 2 and timeline[-1][1] > timeline[0][1]:
        rate = (timeline[-1][0] - timeline[0][0]) / (timeline[-1][1] - timeline[0][1])
    remaining = None if target is None or progress.get("stopped") else max(target - steps, 0)
    return {"run": name, "state": _state(path, progress, remaining), "algo": progress.get("algo", "sac"),
            "steps": steps, "target_steps": target,
            "latest_eval_steps": None if latest is None else latest["steps"], "latest_sampled_return": latest_return,
            "latest_normalised": normalised(latest_return), "best_sampled_return": best,
            "best_normalised": normalised(best), "steps_per_second": rate,
            "eta_hours": None if remaining is None or not rate else remaining / rate / 3600,
            "buffer_resets": len(progress.get("buffer_resets", [])), "folder": str(path)}


def levels_by_run(policy_dir: Path | None = None) -> dict[str, list[str]]:
    """Run folder (``<name>-seed<seed>``) -> the committed level policies `levels` took from it."""
    taken: dict[str, list[str]] = {}
    for path in sorted(Path(policy_dir or POLICY_DIR).glob("*.json")):
        folder = json.loads(path.read_text()).get("selected_from", {}).get("run_folder")
        if folder:
            taken.setdefault(folder, []).append(path.stem)
    return taken


def expert_runs_status(cache: str | None = None, policy_dir: Path | None = None,
                       runs_dir: str | None = None) -> list[dict]:
    """Every run in the cache, and every committed weights-only run not in the cache, with the committed
    levels taken from it."""
    found: dict[str, Path] = {}
    for root in (committed_run_dir("x", 0, runs_dir).parent, cache_dir(cache) / "experts"):
        for progress_path in sorted(root.glob("*/progress.json")):
            found[progress_path.parent.name] = progress_path.parent  # the cache's copy wins
    taken = levels_by_run(policy_dir)
    return [{**run_status(name, path, json.loads((path / "progress.json").read_text())),
             "levels": taken.get(name, [])} for name, path in sorted(found.items())]


def plot_learning_curves(rows: list[dict], path: Path) -> Path:
    """The runs' learning curves: quick-evaluation return with sampled actions against steps, D4RL-normalised
    where the env has references, with the 90 target and the fresh-buffer resumes marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    any_normalised = False
    for row in rows:
        progress = json.loads((Path(row["folder"]) / "progress.json").read_text())
        evaluations = evaluated(progress)
        if not evaluations:
            continue
        low, high = run_reference_scores(row["run"])
        scale = (lambda v: v) if low is None else (lambda v, lo=low, hi=high: 100 * (v - lo) / (hi - lo))
        any_normalised |= low is not None
        steps = [e["steps"] for e in evaluations]
        values = [scale(quick_return(e)) for e in evaluations]
        (line,) = ax.plot(steps, values, marker=".", label=f"{row['run']} ({row['algo']})")
        for reset in progress.get("buffer_resets", []):
            ax.axvline(reset["steps"], color=line.get_color(), linestyle=":", linewidth=1)
    if any_normalised:
        ax.axhline(90, color="grey", linestyle="--", linewidth=1, label="target (90)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("D4RL-normalised return (sampled actions)" if any_normalised else "return (sampled actions)")
    ax.set_title("behaviour-policy runs: quick evaluations (dotted: fresh-buffer resumes)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def status_table(rows: list[dict]) -> str:
    """The rows as a markdown table, as `experts status` prints them."""
    if not rows:
        return "no behaviour-policy runs (start one with `python -m drwkv.experts train ENV ...`)"

    def fmt(value, spec=",.0f"):
        return "" if value is None else format(value, spec)

    lines = ["| run | state | algo | steps | target | latest eval (at step) | normalised | best | best normalised | "
             "steps/s | ETA | fresh buffers | levels taken |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        eta = "" if r["eta_hours"] is None else ("done" if r["eta_hours"] == 0 else f"{r['eta_hours']:.1f} h")
        lines.append(f"| {r['run']} | {r['state']} | {r['algo']} | {r['steps']:,} | {fmt(r['target_steps'])} | "
                     f"{fmt(r['latest_sampled_return'], '.1f')} ({fmt(r['latest_eval_steps'])}) | "
                     f"{fmt(r['latest_normalised'], '.1f')} | {fmt(r['best_sampled_return'], '.1f')} | "
                     f"{fmt(r['best_normalised'], '.1f')} | {fmt(r['steps_per_second'], '.1f')} | {eta} | "
                     f"{r['buffer_resets']} | {', '.join(r['levels'])} |")
    lines.append("(returns: sampled actions, quick evaluations; normalised with D4RL's reference returns)")
    return "\n".join(lines)


def policies_table(policy_dir: Path | None = None) -> str:
    """The committed policies and their measured numbers, as `experts list` prints them."""
    lines = ["| policy | environment | algorithm | train steps | train time | success (50 seeded) | return: mode / "
             "sampled / random |", "|---|---|---|---|---|---|---|"]
    for path in sorted(Path(policy_dir or POLICY_DIR).glob("*.json")):
        report = json.loads(path.read_text())
        evaluation = report["evaluation"]
        rate = evaluation.get("success_rate")
        algorithm = report.get("algorithm", "SAC").split(" ")[0]  # "TQC (sb3-contrib 2.9.2)" -> "TQC"
        lines.append(f"| {report['name']} | {report['env_id']} | {algorithm} | {report['train_steps']:,} | "
                     f"{report['train_seconds'] / 60:.0f} min | {'' if rate is None else f'{rate:.0%}'} | "
                     f"{evaluation['deterministic']['return_mean']:.1f} / {evaluation['sampled']['return_mean']:.1f}"
                     f" / {evaluation['random']['return_mean']:.1f} |")
    return "\n".join(lines)
