"""The command line of ``python -m drwkv.sweep`` (see the package docstring)."""
from __future__ import annotations

import argparse
import shlex
import signal
import sys
import time
from pathlib import Path

from drwkv.flags import add_field_flags
from drwkv.training.resume import config_defaults
from drwkv.sweep.cluster import DEFAULT_CONNECT_TIMEOUT_S, wait_for_cluster
from drwkv.sweep.commands import COMMAND_NAMES, Command, build_datasets, get_command
from drwkv.sweep.spec import (SWEEP_OWNED, SweepSpec, check_same_sweep, expand, identity, load_spec, read_commit,
                              recipe_names, source_commit, write_identity)

# Measured on the 16-trial D'Claw throughput grid (drwkv/configs/dclaw-throughput.json): see the docs.
DEFAULT_CPUS_PER_TRIAL = 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m drwkv.sweep", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=f"recipes (--config NAME): {', '.join(recipe_names())}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="{train,lifelong}")
    for name in COMMAND_NAMES:
        command = get_command(name)
        sub = commands.add_parser(name, help=f"a grid of drwkv.{name} runs; every drwkv.{name} flag takes "
                                             "one or more values")
        group = sub.add_argument_group("sweep")
        group.add_argument("--out", type=Path, required=True, help="the sweep's directory (trials live under it)")
        group.add_argument("--config", help="a spec file, or a recipe name: " + ", ".join(recipe_names()))
        group.add_argument("--preset", choices=sorted(command.presets), help=f"a drwkv.{name} preset")
        group.add_argument("--address", help="join the Ray cluster at this address (default: start Ray locally)")
        group.add_argument("--connect-timeout", type=float, default=DEFAULT_CONNECT_TIMEOUT_S,
                           help="seconds to wait for the cluster at --address to answer (default: %(default)s)")
        group.add_argument("--num-cpus", type=int, help="CPUs of the local Ray instance (default: all cores)")
        group.add_argument("--cpus-per-trial", type=int, default=DEFAULT_CPUS_PER_TRIAL,
                           help="CPUs (and torch threads) per trial (default: %(default)s)")
        group.add_argument("--retries", type=int, default=1, help="times a failed trial is retried (default: 1)")
        group.add_argument("--report-only", action="store_true",
                           help="train nothing: write results.csv / summary.md from the trials already in --out")
        group.add_argument("--quiet", action="store_true", help="no live progress display")
        add_field_flags(sub, command.config_cls, several=True, skip=SWEEP_OWNED, dest_prefix="field:")
    return parser


def spec_from_args(args: argparse.Namespace, command: Command) -> SweepSpec:
    spec = load_spec(args.config, command) if args.config else SweepSpec(command.name)
    if args.preset:
        spec.preset = args.preset
    for key, values in vars(args).items():
        if key.startswith("field:"):
            spec.override(key.split(":", 1)[1], list(values))
    return spec


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    command = get_command(args.command)
    try:
        if args.cpus_per_trial < 1 or args.retries < 0 or (args.num_cpus is not None and args.num_cpus < 1):
            raise ValueError("--cpus-per-trial and --num-cpus must be >= 1 and --retries >= 0")
        if args.address and args.num_cpus is not None:
            raise ValueError("--num-cpus sizes a local Ray instance; a cluster at --address has its own")
        if args.connect_timeout <= 0:
            raise ValueError(f"--connect-timeout must be > 0 seconds, got {args.connect_timeout}")
        spec = spec_from_args(args, command)
        out = args.out.expanduser().resolve()
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} is a file, not a directory")
        trials = expand(spec, command, out, args.cpus_per_trial)
        current = identity(command, trials)
        check_same_sweep(out, current, config_defaults(command.config_cls))
        if args.address and not args.report_only:
            wait_for_cluster(args.address, args.connect_timeout)
    except ValueError as error:
        print(f"drwkv.sweep: error: {error}", file=sys.stderr)
        return 2
    from drwkv.sweep import report

    axes = spec.axes()
    if args.report_only:
        from drwkv.sweep.schedule import Outcome

        outcomes = {t.name: Outcome("done" if command.finished(t.output_dir) else "pending") for t in trials}
        stopped_by = None
    else:
        previous = read_commit(out)
        commit = source_commit()
        if previous and commit and previous != commit:
            print(f"sweep {command.name}: {out} was started from commit {previous[:10]}; this session runs "
                  f"{commit[:10]} (finished trials are kept, unfinished ones resume on this code)", file=sys.stderr)
        write_identity(out, current, spec, commit)
        sizes = ", ".join(f"{name} x {len({repr(t.swept.get(name)) for t in trials})}" for name in axes)
        print(f"sweep {command.name}: {len(trials)} trials ({sizes or 'one trial'}) in {out}, "
              f"{args.cpus_per_trial} CPU(s) per trial", file=sys.stderr)
        from drwkv.sweep.schedule import run_trials

        unfinished = [t for t in trials if not command.finished(t.output_dir)]
        def write_report(outcomes, capacity: int) -> None:
            rows = report.result_rows(command, trials, outcomes)
            report.write_results_csv(out / "results.csv", rows)
            report.write_summary(out, command, axes, rows, spec.description, capacity=capacity)

        try:
            build_datasets(command, [t.config for t in unfinished])
            started = time.perf_counter()
            outcomes, stopped_by = run_trials(command, trials, address=args.address, num_cpus=args.num_cpus,
                                              cpus_per_trial=args.cpus_per_trial, retries=args.retries,
                                              progress=not args.quiet, on_change=write_report)
        except (ValueError, FileNotFoundError) as error:
            print(f"drwkv.sweep: error: {error}", file=sys.stderr)
            return 2
        trained = sum(outcomes[t.name].status == "done" for t in unfinished)
        if trained:
            seconds = time.perf_counter() - started
            print(f"this session: {trained} trial(s) in {seconds:.0f} s, Ray start included "
                  f"({3600 * trained / seconds:.1f} trials/hour)", file=sys.stderr)
    rows = report.result_rows(command, trials, outcomes)
    out.mkdir(parents=True, exist_ok=True)
    report.write_results_csv(out / "results.csv", rows)
    report.write_summary(out, command, axes, rows, spec.description)
    statuses = {s: sum(r["status"] == s for r in rows) for s in ("done", "failed", "interrupted", "pending")}
    print(f"{statuses['done']} of {len(rows)} trials done"
          + "".join(f", {n} {s}" for s, n in statuses.items() if s != "done" and n)
          + f"; results: {out / 'results.csv'}, {out / 'summary.md'}")
    for row in rows:
        if row["status"] == "failed":
            print(f"failed: {row['run_dir']}: {row['error']} (log: {Path(row['run_dir']) / 'trial.log'})",
                  file=sys.stderr)
    if stopped_by is not None:
        again = shlex.join(["python", "-m", "drwkv.sweep", *(sys.argv[1:] if argv is None else argv)])
        print(f"stopped by {signal.Signals(stopped_by).name}; resume with: {again}", file=sys.stderr)
        return 128 + stopped_by
    return 1 if statuses["failed"] or (args.report_only and statuses["pending"]) else 0


if __name__ == "__main__":
    sys.exit(main())
