"""Where built datasets and training checkpoints are kept: ``--cache-dir`` > ``$DRWKV_CACHE`` > ``~/.cache/drwkv``."""
from __future__ import annotations

import os
from pathlib import Path


def cache_dir(override: str | os.PathLike | None = None) -> Path:
    return Path(override or os.environ.get("DRWKV_CACHE") or Path.home() / ".cache" / "drwkv").expanduser()
