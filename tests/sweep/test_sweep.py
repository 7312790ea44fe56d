"""python -m drwkv.sweep: grid expansion, spec files and checks (no Ray), then real sweeps on a local Ray
instance, on a two-node ``ray.cluster_utils.Cluster``, and a sweep killed and run again."""
from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from datagen import synthetic_dataset

from drwkv.datasets import write_d4rl
from drwkv.sweep.__main__ import build_parser, main, spec_from_args
from drwkv.sweep.commands import get_command
from drwkv.sweep.spec import check_same_sweep, expand, identity, load_spec, recipe_names, write_identity

TRAIN = get_command("train")


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "synthetic.hdf5"
    write_d4rl(synthetic_dataset(), path)
    return path


def tiny(data: Path, **extra) -> list[str]:
    """Flags of a trial that trains in a second or two."""
    settings = dict(dataset=data, embed_dim=16, n_layers=1, head_size=8, batch_size=8, updates=12,
                    warmup_steps=3, eval_every=0, eval_episodes=2, checkpoint_every=4, log_every=2)
    settings.update(extra)
    argv = []
    for key, value in settings.items():
        argv += [f"--{key.replace('_', '-')}", *(value if isinstance(value, list) else [value])]
    return [str(a) for a in argv]


def trials_of(argv: list[str], out: Path, cpus: int = 1):
    args = build_parser().parse_args(argv)
    command = get_command(args.command)
    return expand(spec_from_args(args, command), command, out, cpus)


def read_rows(out: Path) -> list[dict]:
    with (out / "results.csv").open() as f:
        return list(csv.DictReader(f))


# --- grids, spec files and checks (no Ray) -----------------------------------------------------------
def test_grid_is_the_product_of_the_flags(dataset_file, tmp_path):
    trials = trials_of(["train", "--out", str(tmp_path), *tiny(dataset_file, kind=["dt", "drwkv6"],
                                                                seed=[0, 1, 2])], tmp_path, cpus=2)
    # seed-major: every cell's first seed before any cell's second, so a grid stopped part-way covers every cell
    assert [t.name for t in trials] == [f"kind={k}/seed={s}" for s in (0, 1, 2) for k in ("dt", "drwkv6")]
    first = trials[0].config
    assert (first.kind, first.seed, first.updates, first.embed_dim) == ("dt", 0, 12, 16)
    assert first.out == str(tmp_path / "kind=dt" / "seed=0")
    assert first.num_threads == 2  # torch threads follow --cpus-per-trial
    assert first.progress is False  # no bars in trial.log


def test_tuple_flags_take_one_comma_separated_list_per_value(tmp_path):
    trials = trials_of(["lifelong", "--out", str(tmp_path), "--tasks", "0,1", "2,3", "--no-reset-optimizer"],
                       tmp_path)
    assert [t.config.tasks for t in trials] == [(0, 1), (2, 3)]
    assert [t.name for t in trials] == ["tasks=0-1", "tasks=2-3"]
    assert all(t.config.reset_optimizer is False for t in trials)


@pytest.mark.parametrize("flag_values, message", [
    (["--kind", "dt", "gpt"], "--kind 'gpt': unknown model kind"),
    (["--updates", "10", "0"], "--updates 0: updates must be >= 1"),
    (["--target-returns", "100", "nan"], "--target-returns (nan,): target_returns entry must be a finite"),
    (["--dataset", "no-such-dataset"], "--dataset 'no-such-dataset': unknown dataset"),
])
def test_a_bad_swept_value_is_rejected_before_anything_runs(dataset_file, tmp_path, capsys, flag_values, message):
    argv = ["train", "--out", str(tmp_path / "sweep"), *tiny(dataset_file), *flag_values]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "sweep").exists()


def test_spec_files_and_recipes(dataset_file, tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"command": "train", "settings": {"dataset": str(dataset_file), "updates": 5},
                                "grid": {"kind": ["dt", "drwkv4"]}, "cases": [{"seed": 0}, {"seed": 3}],
                                "run_dir": "{kind}/s{seed}"}))
    trials = trials_of(["train", "--out", str(tmp_path), "--config", str(spec)], tmp_path)
    assert [t.name for t in trials] == ["dt/s0", "drwkv4/s0", "dt/s3", "drwkv4/s3"]
    # A flag replaces what the file says about its field.
    trials = trials_of(["train", "--out", str(tmp_path), "--config", str(spec), "--kind", "drwkv6"], tmp_path)
    assert [t.name for t in trials] == ["drwkv6/s0", "drwkv6/s3"]
    for bad, message in [({"grid": {"kind": ["dt"]}, "sedd": 1}, "unknown key(s) ['sedd']"),
                         ({"grid": {"knd": ["dt"]}}, "unknown setting(s) ['knd']"),
                         ({"grid": {"updates": ["many"]}}, "--updates 'many': updates must be an int"),
                         ({"command": "lifelong"}, "is a 'lifelong' sweep")]:
        spec.write_text(json.dumps(bad))
        assert main(["train", "--out", str(tmp_path / "x"), "--config", str(spec)]) == 2
        assert message in capsys.readouterr().err
    spec.write_text(json.dumps({"settings": {"dataset": str(dataset_file)}, "grid": {"seed": [0, 1]},
                                "run_dir": "{kind}"}))
    with pytest.raises(ValueError, match="gives 'drwkv6' to two trials"):
        trials_of(["train", "--out", str(tmp_path), "--config", str(spec)], tmp_path)
    # The published recipes expand to the grids they describe.
    sizes = {name: len(expand(load_spec(name, _command_of(name)), _command_of(name), tmp_path, 1))
             for name in recipe_names()}
    assert sizes == {"dclaw-throughput": 16, "lifelong": 42, "locomotion": 36, "locomotion-medium": 36,
                     "locomotion-medium-expert": 36, "locomotion-medium-replay": 36, "tmaze": 51, "tmaze-long": 6,
                     "lifelong-drwkv7": 9, "locomotion-medium-drwkv7": 3}


def _command_of(recipe: str):
    return get_command(json.loads((Path(__file__).resolve().parents[2] / "drwkv" / "configs" / f"{recipe}.json")
                                  .read_text())["command"])


def test_an_out_holding_another_sweep_is_refused(dataset_file, tmp_path, capsys):
    out = tmp_path / "sweep"
    trials = trials_of(["train", "--out", str(out), *tiny(dataset_file, seed=[0, 1])], out)
    write_identity(out, identity(TRAIN, trials), spec_from_args(build_parser().parse_args(["train", "--out", "x"]),
                                                                TRAIN))
    check_same_sweep(out, identity(TRAIN, trials))  # the same sweep: fine
    more = trials_of(["train", "--out", str(out), *tiny(dataset_file, seed=[0, 1], updates=13)], out)
    with pytest.raises(ValueError, match=r"other settings \(trial 'seed=0' changed updates: 12 -> 13\)"):
        check_same_sweep(out, identity(TRAIN, more))
    assert main(["train", "--out", str(out), *tiny(dataset_file, seed=[0, 1, 2])]) == 2
    assert "holds a sweep with other settings (new trials ['seed=2'])" in capsys.readouterr().err


def _fake_finished(trial, score: float) -> None:
    trial.output_dir.mkdir(parents=True, exist_ok=True)
    (trial.output_dir / "summary.json").write_text(json.dumps(
        {"normalized_score": score, "success_rate": 0.5, "eval_return_mean": 10 * score, "wall_time_s": 1.0}))


def test_finished_trials_are_not_run_again_and_summaries_average_the_seeds(dataset_file, tmp_path):
    out = tmp_path / "sweep"
    argv = ["train", "--out", str(out), *tiny(dataset_file, kind=["dt", "drwkv6"], seed=[0, 1]), "--quiet"]
    trials = trials_of(argv, out)
    scores = {"kind=dt/seed=0": 1.0, "kind=dt/seed=1": 3.0, "kind=drwkv6/seed=0": 5.0, "kind=drwkv6/seed=1": 5.0}
    for trial in trials:
        _fake_finished(trial, scores[trial.name])
    stamps = {t.name: (t.output_dir / "summary.json").stat().st_mtime_ns for t in trials}
    assert main(argv) == 0  # nothing to train: Ray is not even started
    assert {t.name: (t.output_dir / "summary.json").stat().st_mtime_ns for t in trials} == stamps
    assert not any((t.output_dir / "checkpoint.pt").exists() for t in trials)
    rows = read_rows(out)
    assert [(r["kind"], r["seed"], r["status"], r["normalized_score"]) for r in rows] == [
        ("dt", "0", "done", "1.0"), ("drwkv6", "0", "done", "5.0"), ("dt", "1", "done", "3.0"),
        ("drwkv6", "1", "done", "5.0")]
    summary = (out / "summary.md").read_text()
    assert "| dt | 2 | 2.0 ± 1.0 | 0.50 ± 0.00 | 20.0 ± 10.0 | 1 ± 0 |" in summary
    assert "| drwkv6 | 2 | 5.0 ± 0.0 |" in summary
    assert (out / "summary.png").stat().st_size > 0


def test_import_drwkv_does_not_import_ray():
    code = "import sys, drwkv, drwkv.sweep, drwkv.sweep.spec; sys.exit('ray' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# --- real sweeps -------------------------------------------------------------------------------------
@pytest.fixture(scope="class")
def local_ray():
    """One local Ray instance for the class's sweeps (a sweep uses a Ray session it finds running)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


@pytest.fixture(scope="class")
def cluster():
    """Two Ray nodes of one CPU each on this machine."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    yield cluster
    cluster.shutdown()


@pytest.mark.slow
@pytest.mark.usefixtures("local_ray")
class TestLocalRay:

    def test_a_2x2_grid(self, dataset_file, tmp_path):
        out = tmp_path / "sweep"
        argv = ["train", "--out", str(out), *tiny(dataset_file, kind=["dt", "drwkv6"], seed=[0, 1])]
        assert main(argv) == 0
        rows = read_rows(out)
        assert [r["status"] for r in rows] == ["done"] * 4
        for row in rows:
            run_dir = Path(row["run_dir"])
            summary = json.loads((run_dir / "summary.json").read_text())
            assert (summary["kind"], summary["seed"], summary["updates"]) == (row["kind"], int(row["seed"]), 12)
            assert float(row["eval_return_mean"]) == pytest.approx(summary["eval_return_mean"])
            assert "1 thread(s)" in (run_dir / "trial.log").read_text()
        assert "| drwkv6 | 2 |" in (out / "summary.md").read_text()
        stamps = {r["run_dir"]: (Path(r["run_dir"]) / "summary.json").stat().st_mtime_ns for r in rows}
        assert main(argv) == 0  # again: nothing retrains
        assert {d: (Path(d) / "summary.json").stat().st_mtime_ns for d in stamps} == stamps

    def test_a_failing_trial_is_retried_once_then_reported(self, dataset_file, tmp_path, capsys):
        broken = tmp_path / "broken.hdf5"
        broken.write_bytes(b"not an hdf5 file")
        out = tmp_path / "sweep"
        assert main(["train", "--out", str(out), *tiny(dataset_file, dataset=[dataset_file, broken])]) == 1
        good, bad = read_rows(out)
        assert (good["status"], good["error"]) == ("done", "")
        assert bad["status"] == "failed" and bad["error"]
        log = (Path(bad["run_dir"]) / "trial.log").read_text()
        assert log.count("--- ") == 2 and "Traceback" in log  # two attempts, each with its error
        assert "failed after 2 attempts" in capsys.readouterr().err
        assert f"- `{bad['run_dir']}`: {bad['error']}" in (out / "summary.md").read_text()  # the grid went on


@pytest.mark.slow
class TestCluster:
    def test_a_2x2_grid_on_two_nodes(self, cluster, dataset_file, tmp_path):
        out = tmp_path / "sweep"
        argv = ["train", "--out", str(out), "--address", cluster.address,
                *tiny(dataset_file, kind=["dt", "drwkv6"], seed=[0, 1])]
        assert main(argv) == 0
        rows = read_rows(out)
        assert [r["status"] for r in rows] == ["done"] * 4
        nodes = {(Path(r["run_dir"]) / "trial.log").read_text().split("Ray node ")[1].split()[0] for r in rows}
        assert len(nodes) == 2  # the trials ran on both nodes

    def test_a_killed_sweep_resumes_and_retrains_nothing_finished(self, cluster, dataset_file, tmp_path):
        # The long trials must outlast the stop: one may start while a short one still runs, and the stop
        # takes a scheduler poll and a cancel to reach it. At 150 updates one finished before the stop
        # arrived on a CI run; on a 2-core EPYC they stop at update 3-90 of 600, a wide margin.
        LONG = 600
        out = tmp_path / "sweep"
        argv = ["train", "--out", str(out), "--address", cluster.address, "--quiet",
                *tiny(dataset_file, updates=[4, LONG], seed=[0, 1], checkpoint_every=2)]
        driver = subprocess.Popen([sys.executable, "-m", "drwkv.sweep", *argv], stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        short = [out / "updates=4" / f"seed={s}" for s in (0, 1)]
        long = [out / f"updates={LONG}" / f"seed={s}" for s in (0, 1)]
        deadline = time.monotonic() + 300  # a guard against a hang, not a timing: shared cores may be 10x busy
        while not (all((d / "summary.json").exists() for d in short)
                   and any((d / "checkpoint.pt").exists() for d in long)):
            assert driver.poll() is None and time.monotonic() < deadline, driver.communicate()[0]
            time.sleep(0.1)
        driver.send_signal(signal.SIGTERM)
        output = driver.communicate(timeout=60)[0]
        assert driver.returncode == 128 + signal.SIGTERM, output
        assert "resume with: python -m drwkv.sweep train" in output
        statuses = {r["run_dir"]: r["status"] for r in read_rows(out)}
        assert [statuses[str(d)] for d in short] == ["done", "done"]
        assert not any(statuses[str(d)] == "done" for d in long)
        stamps = {d: (d / "summary.json").stat().st_mtime_ns for d in short}
        assert main(argv) == 0
        assert {d: (d / "summary.json").stat().st_mtime_ns for d in short} == stamps
        assert all(s == "done" for s in (r["status"] for r in read_rows(out)))
        resumed = [d for d in long if "resuming" in (d / "trial.log").read_text()]
        assert resumed, "no interrupted trial continued from its checkpoint"
        for d in resumed:
            assert json.loads((d / "summary.json").read_text())["updates"] == LONG


def test_a_fresh_machine_reruns_no_committed_lifelong_trial(tmp_path, capsys):
    # What a clone holds of a finished lifelong grid: each trial's results.json (committed), and no checkpoint,
    # buffer or dataset cache. The sweep must count them done without building a dataset or starting Ray.
    out = tmp_path / "grid"
    argv = ["lifelong", "--out", str(out), "--kind", "dt", "drwkv6", "--seed", "0", "1", "--tasks", "0,1",
            "--cache-dir", str(tmp_path / "empty-cache"), "--quiet"]
    command = get_command("lifelong")
    trials = trials_of(argv, out)
    for trial in trials:
        trial.output_dir.mkdir(parents=True)
        (trial.output_dir / "results.json").write_text(json.dumps({
            "task_order": [0, 1], "stages_done": 2, "score_matrix": [[1.0, 2.0], [3.0, 4.0]],
            "mean_success_all_tasks": [0.5, 0.75], "j_lrl": [1.0, 0.75], "train_time_s": 60.0, "eval_time_s": 6.0,
            "transfer": {"fwt": 0.9, "nbt": 0.1, "auc": 0.8}, "published_mean_return_all_tasks": [10.0, 12.0]}))
    assert all(command.finished(t.output_dir) for t in trials)
    assert main(argv) == 0
    assert not (tmp_path / "empty-cache").exists()  # nothing was built
    rows = read_rows(out)
    assert [r["status"] for r in rows] == ["done"] * 4
    assert {r["published_return"] for r in rows} == {"12.0"} and {r["j_lrl"] for r in rows} == {"0.75"}
    assert "State: 4 done." in (out / "summary.md").read_text()
    assert (out / "j_lrl_by_method.png").stat().st_size > 0


def test_the_summary_states_each_trials_state_and_the_grids_eta():
    from drwkv.sweep.report import progress_line

    rows = [{"status": "done", "wall_time_s": 600.0}, {"status": "done", "wall_time_s": 1200.0},
            {"status": "running", "wall_time_s": None}, {"status": "pending", "wall_time_s": None},
            {"status": "pending", "wall_time_s": None}]
    line = progress_line(rows, capacity=2)
    # 2.5 trials left at 15 min each, two at a time: 18.75 min
    assert line.startswith("State: 2 done, 1 running, 2 pending.") and "about 0.3 h at 2 trial(s)" in line


def test_the_eta_follows_the_trials_that_finished_last(tmp_path):
    import os

    from drwkv.sweep.report import progress_line

    rows = []
    for i, minutes in enumerate([120] * 4 + [10] * 4):  # a loaded session's trials, then an idle one's
        run = tmp_path / f"t{i}"
        run.mkdir()
        os.utime(run, (1000.0 + i, 1000.0 + i))
        rows.append({"status": "done", "wall_time_s": 60.0 * minutes, "run_dir": str(run)})
    rows += [{"status": "pending", "wall_time_s": None, "run_dir": str(tmp_path / "p")}] * 12
    line = progress_line(rows, capacity=2)
    assert "about 1.0 h at 2 trial(s) at a time (the last 4 finished trials took 10 min" in line


def test_a_sweep_written_before_a_setting_existed_still_resumes(dataset_file, tmp_path, capsys):
    out = tmp_path / "sweep"
    trials = trials_of(["train", "--out", str(out), *tiny(dataset_file, seed=[0, 1])], out)
    current = identity(TRAIN, trials)
    older = json.loads(json.dumps(current))
    for settings in older["trials"].values():
        del settings["eval_at"]  # as if written by a version without this field (its default: ())
    (out).mkdir(parents=True)
    (out / "sweep.json").write_text(json.dumps(older))
    from drwkv.training.resume import config_defaults

    check_same_sweep(out, current, config_defaults(TRAIN.config_cls))  # accepted
    changed = trials_of(["train", "--out", str(out), *tiny(dataset_file, seed=[0, 1], eval_at=[5])], out)
    with pytest.raises(ValueError, match="eval_at"):
        check_same_sweep(out, identity(TRAIN, changed), config_defaults(TRAIN.config_cls))


def test_a_sweep_run_from_another_commit_says_so_and_goes_on(dataset_file, tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["train", "--out", str(out), *tiny(dataset_file, seed=[0]), "--quiet"]
    for trial in trials_of(argv, out):
        _fake_finished(trial, 1.0)
    assert main(argv) == 0
    saved = json.loads((out / "sweep.json").read_text())
    saved["commit"] = "0123456789abcdef"
    (out / "sweep.json").write_text(json.dumps(saved))
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "was started from commit 0123456789" in err  # the tests run from a git checkout


def test_each_kind_is_compared_with_dt_by_a_bootstrap_interval_over_seeds():
    from drwkv.sweep.compare import bootstrap_difference, comparison_rows

    diff, low, high = bootstrap_difference([3.0, 3.0, 3.0], [1.0, 1.0, 1.0])
    assert (diff, low, high) == (2.0, 2.0, 2.0)  # no spread: the interval is the point
    diff, low, high = bootstrap_difference([1.0, 2.0, 3.0], [0.0, 1.0, 2.0])
    assert diff == pytest.approx(1.0) and low < 1.0 < high and low >= -1.0 and high <= 3.0
    rows = [{"dataset": d, "kind": k, "seed": s, "status": "done", "normalized_score": v}
            for d, base in (("hopper", 50.0), ("walker", 70.0)) for s in (0, 1, 2)
            for k, v in (("dt", base + s), ("drwkv6", base + 10 + s))]
    rows.append({"dataset": "hopper", "kind": "drwkv6", "seed": 3, "status": "pending", "normalized_score": None})
    table = comparison_rows(rows, ["dataset", "kind", "seed"], "normalized_score")
    assert [(r["dataset"], r["kind"], r["n"], r["difference"]) for r in table] == [
        ("hopper", "drwkv6", 3, pytest.approx(10.0)), ("walker", "drwkv6", 3, pytest.approx(10.0))]


def test_a_lifelong_trial_refuses_a_folder_another_process_is_training(tmp_path):
    from drwkv.lifelong import LifelongConfig
    from drwkv.run_lock import RunFolderInUse, run_lock

    out = tmp_path / "trial"
    config = LifelongConfig(tasks=(0,), out=str(out), progress=False)
    with run_lock(out, "the other run", "-"):
        with pytest.raises(RunFolderInUse, match="already being trained"):
            get_command("lifelong").run(config)


def test_an_axis_a_case_leaves_out_takes_its_default(dataset_file, tmp_path):
    """A field only some cases set (the T-maze's segment_starts) is an axis of every trial, at its default
    where a case does not set it, so the results table has one set of columns."""
    from drwkv.sweep.report import result_rows, write_results_csv
    from drwkv.sweep.schedule import Outcome
    from drwkv.sweep.spec import SweepSpec, expand

    spec = SweepSpec("train", None, {"dataset": str(dataset_file), "updates": 2}, {"seed": [0]},
                     [{"kind": "dt"}, {"kind": "dt", "segment_starts": "episode", "context_len": 5}],
                     "{kind}-K{context_len}-{segment_starts}/seed{seed}")
    trials = expand(spec, TRAIN, tmp_path, threads=1)
    assert [t.swept["segment_starts"] for t in trials] == ["uniform", "episode"]
    assert [t.swept["context_len"] for t in trials] == [20, 5]
    rows = result_rows(TRAIN, trials, {t.name: Outcome("pending") for t in trials})
    write_results_csv(tmp_path / "results.csv", rows)
    assert (tmp_path / "results.csv").read_text().splitlines()[0].startswith("kind,segment_starts,context_len,seed")
