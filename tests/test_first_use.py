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


# --- what a run says as it goes --------------------------------------------------------------------------
def test_a_run_names_its_folder_first_then_its_cost_and_each_evaluation(dataset_file, tmp_path, capsys):
    from drwkv.train import main as train_main

    out = tmp_path / "run"
    assert train_main(tiny(dataset_file, out, "--updates", "12", "--eval-every", "6", "--tensorboard",
                           "--target-returns", "1000", "--max-ep-len", "20")) == 0
    err = capsys.readouterr().err.splitlines()
    first_eval = next(i for i, line in enumerate(err) if line.startswith("evaluation after update 6: return "))
    assert err.index(f"run directory: {out} (TensorBoard: tensorboard --logdir {out / 'tensorboard'})") < first_eval
    assert any(line.startswith("evaluation after update 12: return ") and "success" in line for line in err)
    cost = next(line for line in err if " ms per update (measured over 5): " in line)
    assert "updates left, ETA " in cost and err.index(cost) < first_eval
    assert any(line.startswith("warning: target return 1,000 is ") for line in err)
    assert any(line.startswith("note: episodes in synthetic-dclaw run to 40 steps, more than max_ep_len 20")
               for line in err)


def test_the_update_clock_reports_once_and_warns_of_a_long_run(monkeypatch):
    from drwkv.training import startup

    now = [0.0]
    monkeypatch.setattr(startup.time, "perf_counter", lambda: now[0])
    clock = startup.UpdateClock(first_step=0, last_step=10_000)
    lines = []
    for step in range(1, 20):
        now[0] += 2.0  # two seconds per update
        lines.append(clock.tick(step))
    reports = [line for line in lines if line]
    assert len(reports) == 1 and lines.index(reports[0]) == 5  # after update 6: updates 2-6 timed
    assert reports[0].startswith("2000 ms per update (measured over 5): 9,994 updates left, ETA 5.6 h")
    assert "\nwarning: this run will train for about 5.6 h" in reports[0]
    short = startup.UpdateClock(first_step=0, last_step=100)
    assert not any("warning" in (short.tick(step) or "") for step in range(1, 10))


def test_start_up_refuses_a_batch_that_cannot_fit_an_empty_out_and_explains_long_episodes(tmp_path):
    import numpy as np

    from drwkv.training.config import TrainConfig
    from drwkv.training.startup import check_batch_memory, far_target_warnings, long_episode_note

    with pytest.raises(ValueError, match=r"batch_size 1,000,000,000 needs at least .* GiB per update"):
        check_batch_memory(TrainConfig(batch_size=1_000_000_000))
    check_batch_memory(TrainConfig())  # the default run fits anywhere
    check_batch_memory(TrainConfig(batch_size=4096, embed_dim=128, n_layers=3, kind="dt"), available=16 * 2**30)
    with pytest.raises(ValueError, match="out must name a directory, got an empty string"):
        TrainConfig(out="")
    assert long_episode_note(np.array([40, 30]), 40, "x") is None
    assert "run to 40 steps, more than max_ep_len 20" in long_episode_note(np.array([40, 30]), 20, "x")
    assert far_target_warnings([12_000.0, 3_000.0], np.array([1_500.0, 900.0]), "dclaw") == [
        "warning: target return 12,000 is 8.0x the best episode return in dclaw (1,500.0); the model is "
        "conditioned on returns it never saw (--target-returns sets them)"]
    assert far_target_warnings([12_000.0], np.array([-5.0]), "x") == []


def test_lifelong_counts_each_task_from_zero_and_writes_per_task_scalars(tmp_path, capsys):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from drwkv.lifelong import LifelongConfig, LifelongRun

    files = []
    for t in (0, 1):
        path = tmp_path / f"T{t}.hdf5"
        write_d4rl(synthetic_dataset(episodes=4, seed=t, env_id=f"drwkv/DClawTurnFixed-T{t}-v1"), path)
        files.append(str(path))
    out = tmp_path / "run"
    LifelongRun(LifelongConfig(tasks=(0, 1), datasets=tuple(files), kind="dt", embed_dim=16, n_layers=1,
                               head_size=8, updates_per_task=4, batch_size=6, warmup_steps=2, eval_episodes=1,
                               replay_capacity=50, out=str(out), tensorboard=True, published_score=False)).run()
    err = capsys.readouterr().err
    assert "task 2/2 (T1):   0%|          | 0/4" in err and "task 2/2 (T1): 100%|██████████| 4/4" in err
    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"lifelong/j_lrl", "lifelong/mean_success_all_tasks", "success/T0", "success/T1", "return/T1"} <= tags
    assert [e.step for e in events.Scalars("lifelong/j_lrl")] == [1, 2]


# --- D4RL's own files ----------------------------------------------------------------------------------
def _d4rl_layout_file(path: Path, obs_dim: int = 11, act_dim: int = 3) -> Path:
    """A file as D4RL ships them: the flat arrays, no record of the environment."""
    import h5py
    import numpy as np

    rng = np.random.default_rng(0)
    n = 60
    timeouts = np.zeros(n, bool)
    timeouts[29::30] = True
    with h5py.File(path, "w") as f:
        f["observations"] = rng.normal(size=(n, obs_dim)).astype(np.float32)
        f["actions"] = rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
        f["rewards"] = rng.normal(size=n).astype(np.float32)
        f["terminals"] = np.zeros(n, bool)
        f["timeouts"] = timeouts
    return path


def test_a_d4rl_file_is_evaluated_in_its_gymnasium_v5_environment_and_says_so(tmp_path, capsys):
    from drwkv.datasets.d4rl import d4rl_environment
    from drwkv.train import main as train_main

    assert d4rl_environment("hopper-medium-v2") == "Hopper-v5"
    assert d4rl_environment("halfcheetah-medium-replay-v0") == "HalfCheetah-v5"
    assert d4rl_environment("walker2d-expert") == "Walker2d-v5" and d4rl_environment("ant-random-v1") == "Ant-v5"
    assert d4rl_environment("hopper-v2") is None and d4rl_environment("my-data") is None
    path = _d4rl_layout_file(tmp_path / "hopper-medium-v2.hdf5")
    assert train_main(tiny(path, tmp_path / "run", "--updates", "2", "--max-ep-len", "30")) == 0
    err = capsys.readouterr().err
    assert ("hopper-medium-v2.hdf5: a D4RL file, which records no environment: evaluated in Hopper-v5 (gymnasium's "
            "v5 of D4RL's hopper; --env-id chooses another)") in err.splitlines()
    import json

    assert json.loads((tmp_path / "run" / "summary.json").read_text())["env_id"] == "Hopper-v5"


def test_a_file_that_names_no_known_environment_is_told_about_env_id(tmp_path, capsys):
    from drwkv.train import main as train_main

    path = _d4rl_layout_file(tmp_path / "my-robot-log.hdf5")
    assert train_main(tiny(path, tmp_path / "run")) == 2
    err = capsys.readouterr().err.strip()
    assert "which is not registered: name the gymnasium environment it was recorded in with --env-id" in err
    assert "\n" not in err


# --- smaller points -----------------------------------------------------------------------------------
def test_a_lifelong_run_too_short_to_learn_says_its_zeros_are_expected(tmp_path, capsys):
    from drwkv.lifelong import main as lifelong_main

    path = tmp_path / "T0.hdf5"
    write_d4rl(synthetic_dataset(episodes=4, seed=0), path)
    assert lifelong_main(["--tasks", "0", "--datasets", str(path), "--kind", "dt", "--embed-dim", "16",
                          "--n-layers", "1", "--head-size", "8", "--updates-per-task", "3", "--batch-size", "6",
                          "--warmup-steps", "1", "--eval-episodes", "1", "--no-published-score", "--no-progress",
                          "--no-tensorboard", "--out", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "note: no success anywhere is what 3 updates per task give (--preset smoke checks" in out


def test_help_texts_name_both_expert_algorithms_and_what_zero_threads_means(capsys):
    from drwkv.experts.cli import parser
    from drwkv.train import main as train_main

    assert "SAC" in parser().format_help() and "TQC" in parser().format_help()
    with pytest.raises(SystemExit):
        train_main(["--help"])
    assert "0 keeps torch's default (one per core)" in " ".join(capsys.readouterr().out.split())


def test_experts_status_on_a_fresh_cache_shows_no_finished_run_as_paused(tmp_path):
    from drwkv.experts import expert_runs_status

    for row in expert_runs_status(str(tmp_path / "fresh-cache")):  # only committed runs can show up
        if row["target_steps"] is not None and row["steps"] >= row["target_steps"]:
            assert row["state"] == "done" and not row["eta_hours"], row
        if row["state"] == "paused":  # an unfinished committed run: resumable, so it has steps left
            assert row["target_steps"] is None or row["steps"] < row["target_steps"], row
