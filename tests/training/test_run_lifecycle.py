"""A run's life outside the happy path: interrupted by a signal, run again when finished, pointed at a file,
plotted, and resumed only from checkpoints that hold no pickled code."""
from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import matplotlib.figure
import numpy as np
import pytest
import torch
from datagen import synthetic_dataset
from test_lifelong import TASKS, task_files, tiny  # noqa: F401 (task_files: a shared fixture)
from test_train import dataset_file, tiny_args  # noqa: F401 (dataset_file: a shared fixture)

from drwkv.datasets import write_d4rl
from drwkv.lifelong import LifelongRun
from drwkv.lifelong import main as lifelong_main
from drwkv.run_lock import LOCK_FILE
from drwkv.train import main as train_main
from drwkv.training.interrupts import Interrupted
from drwkv.training.run_files import CsvLog, plot_training_curves
from drwkv.training.trainer import CheckpointError, Trainer


def signal_at_update(monkeypatch, step: int, signum=signal.SIGINT):
    """Sends the process ``signum`` once, in the middle of update ``step`` (as Ctrl-C would)."""
    original = Trainer.update

    def update(self, batch=None):
        loss = original(self, batch)
        if self.state.step == step:
            signal.raise_signal(signum)
        return loss

    monkeypatch.setattr(Trainer, "update", update)


def weights(out: Path) -> dict:
    return torch.load(out / "checkpoint.pt", weights_only=True)["model"]


# --- signals -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_checkpoints_the_current_update_and_says_how_to_resume(dataset_file, tmp_path, monkeypatch, capsys,
                                                                       signum):
    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    assert train_main(tiny_args(dataset_file, straight)) == 0
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with monkeypatch.context() as patch:
        signal_at_update(patch, 6, signum)  # between the checkpoints at 4 and 8
        argv = tiny_args(dataset_file, stopped)
        assert train_main(argv) == 128 + signum
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers  # restored
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("drwkv.train")]
    name = signal.Signals(signum).name
    assert lines == [f"drwkv.train: stopped by {name} at update 6 of 12; checkpoint written; resume with: "
                     f"python -m drwkv.train {' '.join(argv)}"]
    assert torch.load(stopped / "checkpoint.pt", weights_only=True)["step"] == 6
    assert not (stopped / "summary.json").exists()
    assert train_main(argv) == 0  # the command it printed
    a, b = weights(straight), weights(stopped)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_lifelong_signal_mid_task_resumes_to_the_same_result(task_files, tmp_path, monkeypatch):
    straight = LifelongRun(tiny(task_files, tmp_path / "a")).run()
    config = tiny(task_files, tmp_path / "b")
    with monkeypatch.context() as patch:
        signal_at_update(patch, 8)  # task 2 of 3 (6 updates each)
        with pytest.raises(Interrupted, match="stopped by SIGINT at update 8 of 12"):
            LifelongRun(config).run()
    assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["step"] == 8
    resumed = LifelongRun(config).run()
    assert resumed["success_matrix"] == straight["success_matrix"]
    assert resumed["score_matrix"] == straight["score_matrix"]
    a, b = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_experts_train_signal_checkpoints_and_resumes(tmp_path, monkeypatch, capsys):
    import gymnasium as gym

    from drwkv import experts

    class SignalAtStep(gym.Wrapper):
        steps = 0

        def step(self, action):
            SignalAtStep.steps += 1
            if SignalAtStep.steps == 150:
                signal.raise_signal(signal.SIGINT)
            return self.env.step(action)

    make_env = experts.run.make_env
    monkeypatch.setattr(experts.run, "make_env", lambda key: SignalAtStep(make_env(key)))
    work = tmp_path / "work"
    argv = ["train", "Pendulum-v1", "--steps", "200", "--out-dir", str(tmp_path / "out"), "--workdir", str(work),
            "--learning-starts", "100", "--batch-size", "32", "--net", "16,16", "--checkpoint-every", "100",
            "--eval-episodes", "1"]
    assert experts.main(argv) == 130
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("drwkv.experts")]
    assert err == [f"drwkv.experts: stopped by SIGINT at step 150 of 200 (checkpoint in {work}); checkpoint "
                   f"written; resume with: python -m drwkv.experts {' '.join(argv)}"]
    assert json.loads((work / "progress.json").read_text())["steps"] == 150  # not the last periodic one (100)
    assert not (tmp_path / "out" / "Pendulum-v1.json").exists()
    assert experts.main(argv) == 0
    assert json.loads((tmp_path / "out" / "Pendulum-v1.json").read_text())["train_steps"] == 200


# --- reruns and bad run directories ------------------------------------------------------------------
def test_rerunning_a_finished_run_changes_nothing_unless_asked_for_more(dataset_file, tmp_path, capsys):
    out = tmp_path / "run"
    assert train_main(tiny_args(dataset_file, out)) == 0
    # The run's files; the lock file (drwkv.run_lock) holds whichever session last held the folder.
    files = lambda: {p.name: (p.stat().st_mtime_ns, p.read_bytes())  # noqa: E731
                     for p in out.iterdir() if p.is_file() and p.name != LOCK_FILE}
    before = files()
    first = capsys.readouterr().out
    assert train_main(tiny_args(dataset_file, out)) == 0
    captured = capsys.readouterr()
    assert "is a finished run of 12 updates; nothing to do" in captured.err
    assert captured.out == first  # the same summary lines
    assert files() == before
    # More updates continue it: one more evaluation row, a new summary.
    assert train_main(tiny_args(dataset_file, out, updates=16)) == 0
    assert json.loads((out / "summary.json").read_text())["updates"] == 16
    assert [r.split(",")[0] for r in (out / "eval.csv").read_text().splitlines()[1:]] == ["12", "16"]
    assert train_main(tiny_args(dataset_file, out, updates=8)) == 2
    assert "holds a finished run of 16 updates" in capsys.readouterr().err


def test_rerunning_a_finished_lifelong_run_builds_nothing(task_files, tmp_path, monkeypatch, capsys):
    config = tiny(task_files, tmp_path / "run", updates_per_task=3)
    LifelongRun(config).run()
    results = (tmp_path / "run" / "results.json").read_bytes()
    monkeypatch.setattr("drwkv.lifelong.LifelongRun.__init__", lambda *a: pytest.fail("built a run"))
    argv = ["--tasks", ",".join(map(str, TASKS)), "--datasets", ",".join(task_files), "--kind", "dt",
            "--embed-dim", "16",
            "--n-layers", "1", "--head-size", "8", "--updates-per-task", "3", "--batch-size", "6",
            "--warmup-steps", "2", "--eval-episodes", "2", "--replay-capacity", "50", "--out",
            str(tmp_path / "run"), "--no-progress"]
    assert lifelong_main(argv) == 0
    captured = capsys.readouterr()
    assert "is a finished run of 3 tasks; nothing to do" in captured.err and "J_LRL after the last task" in captured.out
    assert (tmp_path / "run" / "results.json").read_bytes() == results


def test_out_that_is_a_file_is_a_one_line_error(dataset_file, tmp_path, capsys):
    file = tmp_path / "taken"
    file.write_text("not a run")
    assert train_main(tiny_args(dataset_file, file)) == 2
    assert capsys.readouterr().err.strip() == \
        f"drwkv.train: error: --out {file} is an existing file, not a run directory; choose another --out"
    assert lifelong_main(["--out", str(file), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip().endswith("is an existing file, not a run directory; choose another --out")


def test_lifelong_checks_every_task_before_building_any(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DRWKV_CACHE", str(tmp_path / "cache"))
    assert lifelong_main(["--tasks", "0,99", "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    assert "no D'Claw valve T99: the tasks are the valves T0..T9" in capsys.readouterr().err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "run").exists()


# --- checkpoints hold no code ------------------------------------------------------------------------
class _RunsCode:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):  # what a malicious checkpoint does: call something on unpickling
        return (os.system, (f"touch {self.marker}",))


def test_checkpoint_with_a_pickled_callable_is_refused(dataset_file, tmp_path, capsys):
    out = tmp_path / "run"
    assert train_main(tiny_args(dataset_file, out, updates=4)) == 0
    payload = torch.load(out / "checkpoint.pt", weights_only=True)  # a real one loads safely
    assert isinstance(payload["numpy_rng"], str) and isinstance(payload["torch_rng"], torch.Tensor)
    marker = tmp_path / "pwned"
    payload["extra"]["wall_s"] = _RunsCode(marker)
    torch.save(payload, out / "checkpoint.pt")
    (out / "summary.json").unlink()
    assert train_main(tiny_args(dataset_file, out, updates=8)) == 2
    err = capsys.readouterr().err
    assert "holds pickled Python objects" in err and "could run code" in err and "system" in err
    assert len([line for line in err.splitlines() if line.startswith("drwkv.train: error")]) == 1
    assert not marker.exists()


def test_lifelong_checkpoint_is_weights_only(task_files, tmp_path):
    LifelongRun(tiny(task_files, tmp_path / "run", updates_per_task=3, strategy="ewc")).run()
    extra = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["extra"]
    assert json.loads(extra["config"])["strategy"] == "ewc" and extra["success"].shape == (3, 3)


# --- plots -------------------------------------------------------------------------------------------
def _capture_figures(monkeypatch) -> dict:
    figures = {}
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, path, **kw: figures.update({Path(path).name: fig}))
    return figures


def test_curves_show_the_success_rate_where_there_is_one(tmp_path, monkeypatch):
    figures = _capture_figures(monkeypatch)
    fields = ["step", "target_return", "return_mean", "return_std", "normalized_score", "normalized_std",
              "success_rate", "episodes"]
    train_log = CsvLog(tmp_path / "m.csv", ["step", "loss", "lr", "elapsed_s"], None)
    train_log.append({"step": 1, "loss": 0.5, "lr": 1e-3, "elapsed_s": 0.1})
    for success, name in ((0.25, "with.png"), (None, "without.png")):
        eval_log = CsvLog(tmp_path / f"{name}.csv", fields, None)
        for step in (5, 10):
            eval_log.append({"step": step, "target_return": 10.0, "return_mean": 1.0, "return_std": 0.1,
                             "normalized_score": None, "normalized_std": None, "success_rate": success,
                             "episodes": 4})
        plot_training_curves(train_log, eval_log, tmp_path / name, "t")
    assert len(figures["without.png"].axes) == 2
    axes = figures["with.png"].axes
    assert len(axes) == 3 and axes[2].get_ylabel() == "success rate"
    np.testing.assert_allclose(axes[2].lines[0].get_ydata(), [0.25, 0.25])


def test_j_lrl_plot_has_integer_stages_and_two_distinguishable_lines(task_files, tmp_path, monkeypatch):
    figures = _capture_figures(monkeypatch)
    LifelongRun(tiny(task_files, tmp_path / "run", updates_per_task=3)).run()
    ax = figures["j_lrl.png"].axes[0]
    assert list(ax.get_xticks()) == [1, 2, 3]
    j, mean = ax.lines
    assert (j.get_linestyle(), j.get_marker()) != (mean.get_linestyle(), mean.get_marker())
    assert j.get_color() != mean.get_color()


def test_no_progress_silences_the_dataset_build_too(dataset_file, tmp_path, monkeypatch):
    builds = []

    def build(valve, **kwargs):  # stands in for the D'Claw build (minutes) and records how it was asked
        builds.append(kwargs)
        return synthetic_dataset()

    monkeypatch.setattr("drwkv.training.datasets.dclaw_dataset", build)
    for flag, expected in (("--no-progress", False), ("--progress", True)):
        argv = [a for a in tiny_args("dclaw-T0-expert", tmp_path / flag, updates=2, checkpoint_every=2)
                if a != "--no-progress"] + [flag]
        assert train_main(argv) == 0
        assert builds[-1]["progress"] is expected


# --- runs and sweeps saved by older code resume on this code -----------------------------------------
# tests/fixtures/saved_runs/<commit>/ holds tiny runs as that commit wrote them (make_saved_runs.py): the
# commit a grid was started from (3979c6c) and the last before the configs were composed from parts.
SAVED = Path(__file__).resolve().parents[1] / "fixtures" / "saved_runs"
SAVED_COMMITS = ("3979c6c", "ae751c5")


def _fixture_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_saved_runs", SAVED.parent / "make_saved_runs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def saved_run(tmp_path, monkeypatch):
    """A working directory holding the fixture's datasets (named by relative paths in the saved configs)."""
    script = _fixture_script()
    script.write_datasets(tmp_path)
    monkeypatch.chdir(tmp_path)

    def copy(commit: str, part: str) -> Path:
        import shutil

        return Path(shutil.copytree(SAVED / commit / part, tmp_path / part))

    return script, copy


@pytest.mark.parametrize("commit", SAVED_COMMITS)
def test_a_saved_train_run_is_recognised_and_continues(saved_run, commit, capsys):
    script, copy = saved_run
    out = copy(commit, "train")
    assert train_main(script.TRAIN_ARGS) == 0
    assert "is a finished run of 8 updates; nothing to do" in capsys.readouterr().err
    changed = [*script.TRAIN_ARGS, "--learning-rate", "0.1"]
    assert train_main(changed) == 2
    assert "other settings (learning_rate: 0.0008 -> 0.1)" in capsys.readouterr().err
    assert train_main([*script.TRAIN_ARGS, "--updates", "10"]) == 0
    assert "resuming train from update 8" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["updates"] == 10


@pytest.mark.parametrize("commit", SAVED_COMMITS)
def test_a_saved_lifelong_run_resumes_after_its_second_task(saved_run, commit, capsys):
    from drwkv.lifelong import LifelongConfig, finished_results

    script, copy = saved_run
    copy(commit, "lifelong")
    config = LifelongConfig(**script.LIFELONG)
    assert finished_results(config) is None  # recognised as the same run, not finished
    with pytest.raises(ValueError, match=r"other settings \(learning_rate: 0.0008 -> 0.1\)"):
        finished_results(LifelongConfig(**{**script.LIFELONG, "learning_rate": 0.1}))
    results = LifelongRun(config).run()
    assert "resuming lifelong after 2 of 3 tasks" in capsys.readouterr().err
    assert results["stages_done"] == 3 and finished_results(config)["stages_done"] == 3


@pytest.mark.parametrize("commit", SAVED_COMMITS)
def test_a_saved_sweep_of_the_lifelong_recipe_is_the_same_sweep(saved_run, commit):
    from drwkv.sweep.commands import get_command
    from drwkv.sweep.spec import check_same_sweep, expand, identity, load_spec
    from drwkv.training.resume import config_defaults

    _, copy = saved_run
    out = copy(commit, "sweep")
    command = get_command("lifelong")
    spec = load_spec("lifelong", command)
    defaults = config_defaults(command.config_cls)
    check_same_sweep(out, identity(command, expand(spec, command, out.resolve(), 1)), defaults)
    spec.settings["learning_rate"] = 0.1
    with pytest.raises(ValueError, match="holds a sweep with other settings"):
        check_same_sweep(out, identity(command, expand(spec, command, out.resolve(), 1)), defaults)
