"""The datasets' command line, ``python -m drwkv.data``: reproducible builds into a cache folder
(``--cache-dir`` > ``$DRWKV_CACHE`` > ``~/.cache/drwkv``), and a validator for D4RL / Minari files.

    python -m drwkv.data dclaw                       # 10 valves x 100 episodes (fails if an expert is missing)
    python -m drwkv.data dclaw --valves available    # every valve that has a committed expert
    python -m drwkv.data dclaw --valves 0 3 --paper  # the paper's 10,000 episodes per valve
    python -m drwkv.data locomotion hopper medium    # D4RL's size (1M); --size 100000 for a quick one
    python -m drwkv.data tmaze --length 100          # tmaze-L100: 1,000 scripted-oracle T-maze episodes
    python -m drwkv.data info FILE_OR_FOLDER         # summary of a D4RL .hdf5 or a Minari folder
    python -m drwkv.data list                        # committed policies and cached datasets

Builds are deterministic: same policy file + same seed + same size = the same arrays. Cached files are
keyed by all three (the policy by a hash of its weights), so changing an expert rebuilds its data.
Python: ``drwkv.datasets.catalog.dclaw_dataset(valve)`` / ``locomotion_dataset(env, level)`` load from the
cache or build; this module is only their command line.
"""
from __future__ import annotations

import argparse
import functools
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from drwkv.datasets.builders import (LOCOMOTION_LEVELS, MissingPolicyError, available_dclaw_valves,
                                     available_policies)
from drwkv.datasets.cache import cache_dir
from drwkv.datasets.catalog import (DEFAULT_DCLAW_EPISODES, PAPER_DCLAW_EPISODES,
                                   dclaw_dataset, locomotion_dataset, locomotion_steps)
from drwkv.datasets.d4rl import read_d4rl
from drwkv.datasets.minari import read_minari
from drwkv.datasets.registry import DCLAW_VALVES, LOCOMOTION_IDS
from drwkv.datasets.tmaze import DEFAULT_EPISODES as TMAZE_EPISODES, tmaze_dataset
from drwkv.datasets.trajectories import TrajectoryDataset

TABLE_HEADER = ("| dataset | transitions | episodes | mean return | max return | mean normalised | build time |\n"
                "|---|---|---|---|---|---|---|")


FILE_TABLE_HEADER = TABLE_HEADER.replace("build time |\n", "build time | file |\n") + "---|"


def policy_summary(names: list[str]) -> list[str]:
    """Policy names with each run's snapshots folded into one entry: 'hopper-medium-snapshot-* (18)'."""
    series: dict[str, int] = {}
    for name in names:
        stem, _, step = name.rpartition("-")
        if stem.endswith("-snapshot") and step.isdigit():
            series[stem] = series.get(stem, 0) + 1
    folded = [name for name in names if name.rpartition("-")[0] not in series]
    return sorted(folded + [f"{stem}-* ({count})" for stem, count in series.items()])


def policy_families(names: list[str]) -> list[str]:
    """One line per family (the name's first word): 'hopper: expert, medium, medium-snapshot-* (18)'."""
    families: dict[str, list[str]] = {}
    for entry in policy_summary(names):
        family, _, rest = entry.partition("-")
        families.setdefault(family, []).append(rest or family)
    return [f"  {family}: {', '.join(members)}" for family, members in sorted(families.items())]


def _row(dataset: TrajectoryDataset) -> str:
    s = dataset.summary()
    seconds = dataset.metadata.extra.get("build_seconds")
    normalised = s.get("normalized_return_mean")  # D4RL's reference returns (D'Claw: its own)
    return (f"| {s['name']} | {s['transitions']:,} | {s['episodes']:,} | {s['return_mean']:.1f} | "
            f"{s['return_max']:.1f} | {'' if normalised is None else f'{normalised:.1f}'} | "
            f"{'' if seconds is None else f'{seconds:.1f} s'} |")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m drwkv.data", description=__doc__.split("\n\n")[0])
    parser.add_argument("--cache-dir", help="cache root (default $DRWKV_CACHE or ~/.cache/drwkv)")
    parser.add_argument("--policy-dir", type=Path, help="behaviour policies (default: the committed ones)")
    sub = parser.add_subparsers(dest="command", required=True)

    d = sub.add_parser("dclaw", help="D'Claw expert datasets from the committed experts")
    d.add_argument("--valves", nargs="+", default=["all"],
                   help="valve numbers 0-9, 'all' (default; fails if an expert is missing) or 'available'")
    size = d.add_mutually_exclusive_group()
    size.add_argument("--episodes", type=int, default=DEFAULT_DCLAW_EPISODES, help="episodes per valve")
    size.add_argument("--paper", action="store_true", help=f"{PAPER_DCLAW_EPISODES:,} episodes per valve")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--force", action="store_true", help="rebuild even if cached")
    d.add_argument("--batch", type=int, default=16, help="environments stepped side by side")
    d.add_argument("--workers", type=int, default=1, help="valves built in parallel processes")

    m = sub.add_parser("locomotion", help="D4RL-style Hopper / HalfCheetah / Walker2d datasets (gymnasium v5)")
    m.add_argument("env", choices=sorted(LOCOMOTION_IDS))
    m.add_argument("level", choices=LOCOMOTION_LEVELS)
    m.add_argument("--size", type=int, help="transitions, for a smaller quick build (default: D4RL's size, "
                   "1M for medium, 2M for medium-expert, 402k/202k/302k for hopper/halfcheetah/walker2d "
                   "medium-replay)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--force", action="store_true")
    m.add_argument("--batch", type=int, default=16)

    t = sub.add_parser("tmaze", help="T-maze datasets (tmaze-L<L>) from the scripted oracle")
    t.add_argument("--length", type=int, nargs="+", required=True, help="corridor length(s) L, each >= 2")
    t.add_argument("--episodes", type=int, default=TMAZE_EPISODES)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--force", action="store_true")

    i = sub.add_parser("info", help="validate and summarise a D4RL .hdf5 file or a Minari folder")
    i.add_argument("path")
    sub.add_parser("list", help="committed policies and cached datasets")
    return parser


def _valves(requested: list[str], policy_dir: Path | None) -> list[int]:
    if requested == ["all"]:
        return list(DCLAW_VALVES)
    if requested == ["available"]:
        valves = available_dclaw_valves(policy_dir)
        if not valves:
            raise SystemExit("no D'Claw expert is committed yet (drwkv/expert_policies/actors/dclaw.npz); "
                             "train one with `python -m drwkv.experts train dclaw-T0`")
        return valves
    try:
        return [int(v) for v in requested]
    except ValueError:
        raise SystemExit(f"--valves takes numbers 0-9, 'all' or 'available', got {requested}") from None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _run(args)
    except (MissingPolicyError, ValueError, OSError) as error:  # DatasetError is a ValueError
        raise SystemExit(f"drwkv.data {args.command}: error: {error}") from None


def _run(args) -> int:
    if args.command == "dclaw":
        valves = _valves(args.valves, args.policy_dir)
        committed = available_dclaw_valves(args.policy_dir)
        missing = [v for v in valves if v not in committed]
        if missing:
            raise SystemExit(
                f"no committed SAC expert for valve(s) {missing} (drwkv/expert_policies/actors/dclaw.npz); "
                f"committed: {committed or 'none'}. Build those with `--valves available`, "
                "or train the rest with `python -m drwkv.experts train dclaw-T<k>`")
        episodes = PAPER_DCLAW_EPISODES if args.paper else args.episodes
        started = time.perf_counter()
        build = functools.partial(dclaw_dataset, episodes=episodes, seed=args.seed, cache=args.cache_dir,
                                  policy_dir=args.policy_dir, force=args.force, batch=args.batch)
        if args.workers > 1:
            with ProcessPoolExecutor(max_workers=args.workers) as pool:
                datasets = list(pool.map(build, valves))
        else:
            datasets = [build(valve, progress=True) for valve in valves]
        rows = [_row(dataset) for dataset in datasets]
        print(f"{len(valves)} valve(s) ready in {time.perf_counter() - started:.1f} s")
        print(TABLE_HEADER)
        print("\n".join(rows))
    elif args.command == "locomotion":
        if args.size is not None and args.size < 1:
            raise SystemExit(f"--size must be >= 1, got {args.size}")
        steps = args.size or locomotion_steps(args.env, args.level)
        dataset = locomotion_dataset(args.env, args.level, steps, args.seed, args.cache_dir, args.policy_dir,
                                     force=args.force, progress=True, batch=args.batch)
        print(_row(dataset))
        print(json.dumps(dataset.summary(), indent=1))
    elif args.command == "tmaze":
        try:
            datasets = [tmaze_dataset(length, args.episodes, args.seed, args.cache_dir, force=args.force,
                                      progress=True) for length in args.length]
        except ValueError as error:
            raise SystemExit(f"error: {error}") from None
        print(TABLE_HEADER)
        print("\n".join(_row(dataset) for dataset in datasets))
    elif args.command == "info":
        path = Path(args.path)
        dataset = read_minari(path) if path.is_dir() else read_d4rl(path)
        print(json.dumps({**dataset.summary(), "source": dataset.metadata.source,
                          "ref_min_score": dataset.metadata.ref_min_score,
                          "ref_max_score": dataset.metadata.ref_max_score}, indent=1))
    elif args.command == "list":
        families = policy_families(available_policies(args.policy_dir))
        print("committed policies:" + ("" if families else " none"), *families, sep="\n")
        folder = cache_dir(args.cache_dir) / "datasets"
        files = sorted(folder.glob("*.hdf5")) if folder.is_dir() else []
        print(f"cached datasets in {folder}:" + ("" if files else " none"))
        if files:
            print(FILE_TABLE_HEADER)
        for path in files:
            print(f"{_row(read_d4rl(path))} {path.name} |")
    return 0

