"""What a new user meets first: one-line errors for bad input, locked run folders, start-up checks."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from datagen import synthetic_dataset

from drwkv.datasets import write_d4rl
from drwkv.run_lock import RunFolderInUse, run_folder_locked, run_lock

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "synthetic.hdf5"
    write_d4rl(synthetic_dataset(), path)
    return path


def tiny(dataset: Path, out: Path, *extra: str) -> list[str]:
    return ["--dataset", str(dataset), "--out", str(out), "--kind", "dt", "--embed-dim", "16", "--n-layers", "1",
            "--head-size", "8", "--batch-size", "8", "--updates", "6", "--warmup-steps", "2", "--eval-every", "0",
            "--eval-episodes", "1", "--no-progress", "--no-tensorboard", *extra]


def one_line_error(args: list[str], env: dict | None = None, timeout: float = 300) -> str:
    """Runs ``python -m <args>`` in a fresh process; asserts it fails with one stderr line and no traceback."""
    result = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout,
                            cwd=REPO, env={**os.environ, **(env or {})})
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode != 0, result.stdout
    assert "Traceback" not in result.stderr, result.stderr
    assert len(lines) == 1, result.stderr
    return lines[0]


# --- the run folder's lock ---------------------------------------------------------------------------
def test_a_second_run_in_a_locked_folder_is_refused_naming_the_first_pid(dataset_file, tmp_path, capsys):
    from drwkv.lifelong import main as lifelong_main
    from drwkv.train import main as train_main

    out = tmp_path / "run"
    with run_lock(out, "run directory", "wait"):
        assert run_folder_locked(out)
        with pytest.raises(RunFolderInUse, match=rf"pid {os.getpid()} since"):
            with run_lock(out, "run directory", "wait"):
                pass
        assert train_main(tiny(dataset_file, out)) == 2
        error = capsys.readouterr().err.strip()
        assert error.startswith(f"drwkv.train: error: run directory {out} is already being trained (pid "
                                f"{os.getpid()} since") and "\n" not in error
        assert lifelong_main(["--out", str(out), "--preset", "smoke", "--no-progress"]) == 2
        assert f"(pid {os.getpid()} since" in capsys.readouterr().err
    assert not run_folder_locked(out)
    assert not out.exists()  # a folder that only ever held the lock is removed with it
    assert train_main(tiny(dataset_file, out)) == 0  # the lock is gone with its holder
    assert (out / "summary.json").is_file() and not run_folder_locked(out)
