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
from drwkv.experts.config import ExpertTrainConfig, LevelsConfig
from drwkv.experts.evaluation import evaluate_actor
from drwkv.experts.levels import select_levels
from drwkv.experts.run import train_expert
from drwkv.experts.status import expert_runs_status, plot_learning_curves, policies_table, status_table
from drwkv.flags import add_field_flags
from drwkv.training.interrupts import Interrupted

DESCRIPTION = ("Behaviour policies for the datasets: SAC (stable-baselines3) or TQC (sb3-contrib) experts for "
               "the D'Claw valves and the locomotion tasks, their levels, status and evaluation.")
CACHE_HELP = "cache root (default $DRWKV_CACHE or ~/.cache/drwkv)"
RUNS_HELP = "committed weights-only checkpoints of unfinished runs (default: the checkout's expert_runs/)"


def _add_train(sub) -> None:
    t = sub.add_parser("train", help="train (or resume) one SAC or TQC policy, evaluate it, export the actor")
    add_field_flags(t, ExpertTrainConfig, positional=("env",), skip=frozenset({"command"}), groups=False)


def _add_levels(sub) -> None:
    lv = sub.add_parser("levels", help="expert, medium and medium-replay policies out of one run's snapshots")
    add_field_flags(lv, LevelsConfig, positional=("env",), skip=frozenset({"command"}), groups=False)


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
