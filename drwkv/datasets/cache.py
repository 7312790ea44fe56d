"""Where built datasets and training checkpoints are kept: ``--cache-dir`` > ``$DRWKV_CACHE`` > ``~/.cache/drwkv``,
and how a built dataset enters the cache."""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

from drwkv.datasets.d4rl import read_d4rl, write_d4rl
from drwkv.datasets.trajectories import TrajectoryDataset


def cache_dir(override: str | os.PathLike | None = None) -> Path:
    return Path(override or os.environ.get("DRWKV_CACHE") or Path.home() / ".cache" / "drwkv").expanduser()


def cached_build(path: Path, build: Callable[[], TrajectoryDataset], force: bool, progress: bool) -> TrajectoryDataset:
    """The dataset cached at ``path``, or ``build()``'s, written there with its build time in its metadata."""
    if path.is_file() and not force:
        return read_d4rl(path)
    started = time.perf_counter()
    dataset = build()
    seconds = time.perf_counter() - started
    dataset = dataset.with_metadata(extra={**dataset.metadata.extra, "build_seconds": round(seconds, 2)})
    write_d4rl(dataset, path)
    if progress:
        print(f"built {dataset.metadata.name}: {dataset.num_transitions} transitions, "
              f"{dataset.num_episodes} episodes in {seconds:.1f} s -> {path}", flush=True)
    return dataset
