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


# --- every command's bad input: one line, no traceback -------------------------------------------------
@pytest.fixture(scope="module")
def bad_files(tmp_path_factory, dataset_file) -> Path:
    import h5py
    import numpy as np

    folder = tmp_path_factory.mktemp("bad")
    (folder / "not-hdf5.hdf5").write_text("not an HDF5 file\n")
    with h5py.File(folder / "wrong-key.hdf5", "w") as f:
        f["foo"] = np.zeros(3)
    data = dataset_file.read_bytes()
    (folder / "truncated.hdf5").write_bytes(data[: len(data) // 2])
    (folder / "a-directory").mkdir()
    return folder


@pytest.mark.parametrize("args, says", [
    (["drwkv.data", "info", "{bad}/missing.hdf5"], "no such file"),
    (["drwkv.data", "info", "{bad}/not-hdf5.hdf5"], "cannot be read as HDF5"),
    (["drwkv.data", "info", "{bad}/wrong-key.hdf5"], "missing key(s)"),
    (["drwkv.data", "info", "{bad}/truncated.hdf5"], "truncated"),
    (["drwkv.data", "info", "{bad}/a-directory"], "Minari"),
    (["drwkv.train", "--dataset", "{bad}/truncated.hdf5"], "drwkv.train: error:"),
    (["drwkv.train", "--config", "{bad}/a-directory"], "is a directory"),
    (["drwkv.lifelong", "--config", "{bad}/a-directory"], "is a directory"),
    (["drwkv.lifelong", "--tasks", "0", "--datasets", "{bad}/wrong-key.hdf5"], "missing key(s)"),
    (["drwkv.sweep", "train", "--out", "{bad}/sweep", "--config", "{bad}/a-directory"], "is a directory"),
    (["drwkv.sweep", "train", "--out", "{bad}/sweep", "--config", "{bad}/not-hdf5.hdf5"], "not valid JSON"),
    (["drwkv.experts", "evaluate", "dclaw-T12"], "unknown environment 'dclaw-T12'"),
    (["drwkv.experts", "evaluate", "dclaw-T0", "--episodes", "0"], ">= 1"),
    (["drwkv.experts", "evaluate", "dclaw-T0", "--policy-dir", "{bad}/a-directory"], "no actor"),
    (["drwkv.experts", "train", "ant"], "unknown environment 'ant'"),
    (["drwkv.experts", "levels", "hopper", "--run", "nosuch", "--workdir", "{bad}/a-directory"], "nosuch"),
])
def test_bad_input_is_one_line_without_a_traceback(bad_files, tmp_path, args, says):
    line = one_line_error([a.format(bad=bad_files) for a in args], env={"DRWKV_CACHE": str(tmp_path / "cache")})
    assert says in line


# --- a sweep's unreachable cluster -------------------------------------------------------------------
def test_a_sweep_at_an_address_nobody_answers_ends_after_its_deadline_in_one_line(tmp_path):
    line = one_line_error(["drwkv.sweep", "train", "--out", str(tmp_path / "sweep"), "--updates", "5",
                           "--address", "127.0.0.1:1", "--connect-timeout", "1"])
    assert line.startswith("drwkv.sweep: error: no Ray cluster answers at --address 127.0.0.1:1 within 1 s")
    assert not (tmp_path / "sweep").exists()  # nothing written for a sweep that never started


def test_cluster_endpoints():
    from drwkv.sweep.cluster import cluster_endpoint

    assert cluster_endpoint("127.0.0.1:1") == ("127.0.0.1", 1)
    assert cluster_endpoint("ray://head") == ("head", 10001)
    assert cluster_endpoint("head") == ("head", 6379)
    assert cluster_endpoint("auto") is None
    with pytest.raises(ValueError, match="port must be a number"):
        cluster_endpoint("head:abc")
