"""Lifelong learning: replay buffers, transfer metrics, the runner's outputs and resumption."""
from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
import torch
from datagen import synthetic_dataset

from drwkv.datasets import write_d4rl
from drwkv.lifelong import LifelongConfig, LifelongRun
from drwkv.lifelong import main as lifelong_main
from drwkv.training.lifelong_metrics import j_lrl, transfer_metrics
from drwkv.training.replay import ReplayBuffer

TASKS = (0, 1, 2)


@pytest.fixture(scope="module")
def task_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tasks")
    paths = []
    for t in TASKS:
        path = folder / f"T{t}.hdf5"
        write_d4rl(synthetic_dataset(episodes=4, seed=t, env_id=f"drwkv/DClawTurnFixed-T{t}-v1"), path)
        paths.append(str(path))
    return paths


def tiny(task_files, out, **extra) -> LifelongConfig:
    settings = dict(tasks=TASKS, datasets=tuple(task_files), kind="dt", embed_dim=16, n_layers=1, head_size=8,
                    updates_per_task=6, batch_size=6, warmup_steps=2, eval_episodes=2, replay_capacity=50,
                    out=str(out), progress=False)
    settings.update(extra)
    return LifelongConfig(**settings)


# --- replay buffers ----------------------------------------------------------------------------------
def test_fifo_merges_each_task_at_its_end_dropping_the_oldest():
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer("fifo", capacity=10)
    buffer.offer(0, np.array([0]), np.array([0]), rng)  # fresh segments are not stored by this policy
    assert len(buffer) == 0
    buffer.end_task(0, np.array([3, 3]), rng)  # 6 segment starts
    assert len(buffer) == 6 and buffer.tasks() == [0]
    buffer.end_task(1, np.array([4, 4]), rng)  # 8 more: 4 of task 0 are dropped
    counts = Counter(e[0] for e in buffer.entries)
    assert counts == {0: 2, 1: 8}
    assert all(0 <= o < 4 for _, _, o in buffer.entries)


def test_per_task_fifo_replays_evenly_over_tasks():
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer("per-task-fifo", capacity=5)
    buffer.offer(0, np.arange(3), np.zeros(3, int), rng)
    buffer.offer(1, np.arange(100), np.zeros(100, int), rng)
    assert len(buffer.per_task[1]) == 5 and [e[1] for e in buffer.per_task[1]] == [95, 96, 97, 98, 99]
    # n // k from each of the k tasks (the published code), without replacement within a task
    drawn = buffer.sample(5, rng)
    assert Counter(e[0] for e in drawn) == {0: 2, 1: 2} and len(set(drawn)) == 4
    assert Counter(e[0] for e in buffer.sample(4000, rng)) == {0: 3, 1: 5}  # a task has only so many


def test_reservoir_keeps_a_uniform_sample():
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer("reservoir", capacity=200)
    for task in range(4):
        buffer.offer(task, np.arange(1000), np.zeros(1000, int), rng)
    assert len(buffer) == 200
    counts = Counter(e[0] for e in buffer.entries)
    assert all(30 <= counts[t] <= 70 for t in range(4))  # about 50 each


def test_bad_replay_settings():
    with pytest.raises(ValueError, match="unknown replay policy"):
        ReplayBuffer("lifo", 10)
    with pytest.raises(ValueError, match="one dataset per task"):
        LifelongConfig(tasks=(0, 1), datasets=("a",))
    with pytest.raises(ValueError, match="unknown strategy"):
        LifelongConfig(strategy="magic")


# --- metrics -----------------------------------------------------------------------------------------
def test_transfer_metrics_by_hand():
    c = np.array([[1.0, 0.0, 0.0],
                  [0.5, 0.8, 0.0],
                  [0.25, 0.4, 0.6]])
    assert j_lrl(c) == pytest.approx([1.0, 0.65, (0.25 + 0.4 + 0.6) / 3])
    m = transfer_metrics(c)
    assert m["fwt"] == pytest.approx((1.0 + 0.8 + 0.6) / 3)
    nbt0 = ((1.0 - 0.5) + (1.0 - 0.25)) / 2
    nbt1 = 0.8 - 0.4
    assert m["nbt"] == pytest.approx((nbt0 + nbt1) / 2)
    auc = [(1.0 + 0.5 + 0.25) / 3, (0.8 + 0.4) / 2, 0.6]
    assert m["auc"] == pytest.approx(np.mean(auc))


# --- the runner --------------------------------------------------------------------------------------
def test_replay_run_writes_results(task_files, tmp_path):
    out = tmp_path / "run"
    results = LifelongRun(tiny(task_files, out)).run()
    saved = json.loads((out / "results.json").read_text())
    assert saved["task_order"] == list(TASKS) and saved["stages_done"] == 3
    success = np.array(saved["success_matrix"])
    assert success.shape == (3, 3) and np.all((0 <= success) & (success <= 1))
    assert len(saved["j_lrl"]) == 3 and set(saved["transfer"]) == {"fwt", "nbt", "auc"}
    assert np.array(saved["score_matrix"]).shape == (3, 3)
    assert (out / "success_matrix.png").is_file() and (out / "j_lrl.png").is_file()
    assert results["j_lrl"] == saved["j_lrl"]
    # Targets come from each task's own data.
    assert saved["target_returns"] == pytest.approx(
        [float(synthetic_dataset(episodes=4, seed=t).episode_returns.max()) for t in TASKS])


def test_replay_batches_mix_in_earlier_tasks(task_files, tmp_path):
    run = LifelongRun(tiny(task_files, tmp_path / "x", replay_policy="per-task-fifo", replay_fraction=0.5))
    run.next_batch(0)
    assert len(run.buffer) == 3
    batch = run.next_batch(1)  # 3 fresh from task 1, 3 // 2 replayed from each task seen (0 and 1)
    assert batch.states.shape[0] == 5 and run.buffer.tasks() == [0, 1]


def test_the_first_per_task_fifo_update_replays_the_segments_it_just_drew(task_files, tmp_path):
    # The published code: 64 fresh segments enter the task's FIFO, then 32 are drawn from it, so the very
    # first batch is 96 rows, a third of them repeats of the fresh two thirds.
    run = LifelongRun(tiny(task_files, tmp_path / "x", replay_policy="per-task-fifo", batch_size=9))
    drawn = []
    original = run.samplers[0].segments
    run.samplers[0].segments = lambda episodes, offsets: (drawn.append(list(zip(episodes, offsets))),
                                                           original(episodes, offsets))[1]
    batch = run.next_batch(0)
    fresh, replayed = drawn
    assert batch.states.shape[0] == 9 and len(fresh) == 6 and len(replayed) == 3
    assert set(replayed) <= set(fresh)


def test_the_papers_fifo_trains_the_first_task_on_fresh_segments_only(task_files, tmp_path):
    run = LifelongRun(tiny(task_files, tmp_path / "x", replay_policy="fifo", batch_size=9))
    assert run.next_batch(0).states.shape[0] == 9 and len(run.buffer) == 0


@pytest.mark.parametrize("strategy", ["finetune", "multitask", "ewc"])
def test_baselines_run(task_files, tmp_path, strategy):
    results = LifelongRun(tiny(task_files, tmp_path / strategy, strategy=strategy, updates_per_task=3)).run()
    assert results["stages_done"] == 3 and len(results["mean_success_all_tasks"]) == 3


def test_resume_between_tasks_gives_the_same_result(task_files, tmp_path):
    straight = LifelongRun(tiny(task_files, tmp_path / "a", strategy="ewc")).run()
    partial = tiny(task_files, tmp_path / "b", strategy="ewc")
    run = LifelongRun(partial)
    original_save = run.save

    def save_then_stop_after_two_tasks(out):
        original_save(out)
        if run.stages_done == 2:
            raise KeyboardInterrupt  # the session ends right after the second task's checkpoint

    run.save = save_then_stop_after_two_tasks
    with pytest.raises(KeyboardInterrupt):
        run.run()
    resumed = LifelongRun(partial).run()
    assert resumed["score_matrix"] == straight["score_matrix"]
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_cli_reports_errors(tmp_path, capsys):
    assert lifelong_main(["--tasks", "0,0", "--out", str(tmp_path)]) == 2
    assert "without repeats" in capsys.readouterr().err


def test_bad_evaluation_noise_is_refused_before_training():
    with pytest.raises(ValueError, match="dclaw_eval_noise"):
        LifelongConfig(dclaw_eval_noise=0.9)


def test_a_finished_run_deploys_as_a_policy_on_any_of_its_tasks(task_files, tmp_path):
    from drwkv.policy import Policy

    out = tmp_path / "run"
    run = LifelongRun(tiny(task_files, out, save_every_task=True))
    run.run()
    assert [p.name for p in sorted(out.glob("model-after-*.pt"))] == ["model-after-T0.pt", "model-after-T1.pt",
                                                                      "model-after-T2.pt"]
    last = Policy.load(out)  # the last task's normaliser and target
    first = Policy.load(out, task=0)
    assert np.allclose(first.state_mean, run.normalizers[0].mean) and first.target_return == run.targets[0]
    assert np.allclose(last.state_mean, run.normalizers[-1].mean) and last.target_return == run.targets[-1]
    obs = np.zeros(first.state_dim, np.float32)
    assert first.act(obs).shape == (first.act_dim,)
    early = Policy.load(out / "model-after-T0.pt", task=0)
    assert early.act(obs).shape == (first.act_dim,)
    with pytest.raises(ValueError, match="has no task 7"):
        Policy.load(out, task=7)
