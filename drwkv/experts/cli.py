"""The command line of ``python -m drwkv.experts``: its parser, and ``main`` turning flags into configs.

    python -m drwkv.experts train dclaw-T0 --steps 150000 --stop-success 0.95 --eval-every 5000
    python -m drwkv.experts train hopper --algo tqc --name hopper-tqc --steps 1000000 --snapshot-every 10000
    python -m drwkv.experts levels hopper --run hopper-tqc   # -> hopper-expert, hopper-medium (+ snapshots)
    python -m drwkv.experts status                           # runs: steps, latest return, ETA
    python -m drwkv.experts evaluate dclaw-T0
    python -m drwkv.experts list
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from drwkv.datasets.policy_store import load_actor
from drwkv.datasets.registry import POLICY_DIR, env_keys, gym_id
from drwkv.experts.checkpoints import COMMITTED_RUNS_DIR
from drwkv.experts.config import DENSE_SNAPSHOT_WINDOW, LEVEL_CANDIDATES, ExpertTrainConfig, LevelsConfig
from drwkv.experts.evaluation import evaluate_actor
from drwkv.experts.levels import select_levels
from drwkv.experts.run import train_expert
from drwkv.experts.sb3 import ALGORITHMS
from drwkv.experts.status import expert_runs_status, plot_learning_curves, policies_table, status_table
from drwkv.training.interrupts import Interrupted

DESCRIPTION = ("Behaviour policies for the datasets: SAC (stable-baselines3) or TQC (sb3-contrib) experts for "
               "the D'Claw valves and the locomotion tasks, their levels, status and evaluation.")
CACHE_HELP = "cache root (default $DRWKV_CACHE or ~/.cache/drwkv)"
RUNS_HELP = "committed weights-only checkpoints of unfinished runs (default: the checkout's expert_runs/)"


def _add_train(sub) -> None:
    t = sub.add_parser("train", help="train (or resume) one SAC or TQC policy, evaluate it, export the actor")
    t.add_argument("env", help=f"one of {', '.join(env_keys())} (or a gymnasium id)")
    t.add_argument("--name", help="policy name (default: the env key, e.g. dclaw-T0)")
    t.add_argument("--steps", type=int, default=100_000, help="total environment steps (resume target)")
    t.add_argument("--seed", type=int, default=0, help="SB3's seed; part of the run folder's name")
    t.add_argument("--workdir", help="checkpoint folder (default $DRWKV_CACHE/experts/<name>-seed<seed>)")
    t.add_argument("--cache-dir", help=CACHE_HELP)
    t.add_argument("--out-dir", default=str(POLICY_DIR),
                   help="policy folder: the actor goes into its actors/<family>.npz, the report into <name>.json")
    t.add_argument("--checkpoint-every", type=int, default=10_000, help="steps between checkpoints")
    t.add_argument("--eval-episodes", type=int, default=50, help="final seeded evaluation episodes")
    t.add_argument("--eval-every", type=int, default=10_000,
                   help="quick evaluation for early stopping (0: off; only with --stop-success / --stop-return)")
    t.add_argument("--quick-eval-episodes", type=int, default=10, help="episodes of each quick evaluation")
    t.add_argument("--min-steps", type=int, default=0, help="no early stop before this many steps")
    t.add_argument("--stop-success", type=float, help="stop when quick-eval success reaches this")
    t.add_argument("--stop-return", type=float,
                   help="stop when the quick evaluation's mean return with sampled actions reaches this")
    t.add_argument("--target-success", type=float,
                   help="with --stop-success: the final evaluation must reach this, else training goes on "
                        "(default 0.9)")
    t.add_argument("--snapshot-every", type=int, default=0, help="save actors along the run (medium-replay)")
    t.add_argument("--dense-snapshot-every", type=int, default=0,
                   help="also snapshot this often while the latest snapshot's sampled return is "
                        f"{DENSE_SNAPSHOT_WINDOW[0]}-{DENSE_SNAPSHOT_WINDOW[1]} of the env's D4RL expert return, "
                        "around where `levels` picks medium (D4RL envs only)")
    t.add_argument("--export-snapshots", action="store_true", help="commit-ready copies of the snapshots")
    t.add_argument("--commit-checkpoints", action="store_true",
                   help="at every checkpoint, also write a weights-only copy (no replay buffer) to "
                        "<runs-dir>/<name>-seed<seed>, to commit while the run is unfinished: a fresh machine "
                        "resumes from it; the run deletes it when it finishes")
    t.add_argument("--runs-dir", default=str(COMMITTED_RUNS_DIR), help=RUNS_HELP)
    t.add_argument("--init-from", help="start from another run's networks (e.g. dclaw-T0: the valves "
                   "differ only in shape); fresh replay buffer and step count")
    t.add_argument("--algo", choices=ALGORITHMS, default="sac",
                   help="sac (stable-baselines3) or tqc (sb3-contrib); a resumed run keeps its own")
    t.add_argument("--learning-rate", type=float, default=3e-4, help="Adam's learning rate")
    t.add_argument("--buffer-size", type=int, help="replay capacity (default: --steps, i.e. keep everything; "
                   "SB3 preallocates it and the checkpoint pickles all of it)")
    t.add_argument("--learning-starts", type=int, default=1_000, help="random-action steps before updates")
    t.add_argument("--batch-size", type=int, default=256, help="transitions per update")
    t.add_argument("--gamma", type=float, default=0.99, help="discount")
    t.add_argument("--train-freq", type=int, default=1, help="environment steps between updates")
    t.add_argument("--gradient-steps", type=int, default=1, help="updates each time")
    t.add_argument("--net", type=int, nargs="+", default=[256, 256], help="hidden layer sizes")
    t.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared)")


def _add_levels(sub) -> None:
    lv = sub.add_parser("levels", help="expert, medium and medium-replay policies out of one run's snapshots")
    lv.add_argument("env", help="hopper, halfcheetah or walker2d (or any env key)")
    lv.add_argument("--run", required=True, help="the run's --name (its snapshots are in its work folder)")
    lv.add_argument("--seed", type=int, default=0, help="the run's --seed")
    lv.add_argument("--workdir", help="the run's folder (default $DRWKV_CACHE/experts/<run>-seed<seed>)")
    lv.add_argument("--cache-dir", help=CACHE_HELP)
    lv.add_argument("--runs-dir", default=str(COMMITTED_RUNS_DIR), help=RUNS_HELP)
    lv.add_argument("--out-dir", default=str(POLICY_DIR), help="policy folder: actors/<env>.npz and the JSON reports")
    lv.add_argument("--eval-episodes", type=int, default=50, help="seeded episodes per full evaluation")
    lv.add_argument("--medium-run", help="take the medium (and medium-replay) from this second run of the env, "
                    "as D4RL did, e.g. when --run's return jumps past the medium band between snapshots")
    lv.add_argument("--medium-seed", type=int, help="the medium run's --seed (default: --seed)")
    lv.add_argument("--medium-workdir", help="the medium run's folder (default from --medium-run and --medium-seed)")
    lv.add_argument("--candidates", type=int, default=LEVEL_CANDIDATES,
                    help="snapshots evaluated in full per level (picked by their quick returns)")


def parser() -> argparse.ArgumentParser:
    root = argparse.ArgumentParser(prog="python -m drwkv.experts", description=DESCRIPTION)
    sub = root.add_subparsers(dest="subcommand", required=True)
    _add_train(sub)
    _add_levels(sub)
    st = sub.add_parser("status", help="every run's steps, latest evaluated return and ETA")
    st.add_argument("--cache-dir", help=CACHE_HELP)
    st.add_argument("--runs-dir", default=str(COMMITTED_RUNS_DIR), help=RUNS_HELP)
    st.add_argument("--json", action="store_true", help="print the rows as JSON")
    st.add_argument("--plot", metavar="PNG", help="also draw the runs' learning curves into this file")
    e = sub.add_parser("evaluate", help="evaluate a committed actor over seeded episodes")
    e.add_argument("env", help=f"one of {', '.join(env_keys())} (or a gymnasium id)")
    e.add_argument("--name", help="policy name (default: the env key)")
    e.add_argument("--episodes", type=int, default=50, help="seeded episodes")
    e.add_argument("--policy-dir", default=str(POLICY_DIR), help="where the policies are")
    sub.add_parser("list", help="committed policies and their measured numbers")
    return root


def _config(cls, args: argparse.Namespace, argv: list[str] | None):
    """A config from the parsed flags, recording the command exactly as typed; bad values are one line."""
    values = {k: v for k, v in vars(args).items() if k != "subcommand"}
    command = "python -m drwkv.experts " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        return cls(**values, command=command)
    except ValueError as error:
        raise SystemExit(f"experts {args.subcommand}: {error}") from None


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.subcommand == "train":
        try:
            train_expert(_config(ExpertTrainConfig, args, argv))
        except Interrupted as stop:
            print(stop.report("drwkv.experts", argv), file=sys.stderr)
            return stop.exit_code
    elif args.subcommand == "levels":
        select_levels(_config(LevelsConfig, args, argv))
    elif args.subcommand == "status":
        rows = expert_runs_status(args.cache_dir, runs_dir=args.runs_dir)
        print(json.dumps(rows, indent=1) if args.json else status_table(rows))
        if args.plot:
            print(f"learning curves: {plot_learning_curves(rows, Path(args.plot))}", file=sys.stderr)
    elif args.subcommand == "evaluate":
        try:
            gym_id(args.env)
            actor = load_actor(args.name or args.env, Path(args.policy_dir))
            print(json.dumps(evaluate_actor(args.env, actor, episodes=args.episodes), indent=1))
        except (ValueError, FileNotFoundError) as error:
            raise SystemExit(f"experts evaluate: {error}") from None
    elif args.subcommand == "list":
        print(policies_table())
    return 0
