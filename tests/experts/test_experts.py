"""Behaviour policies (SAC / TQC): the numpy actor export, tiny resumable training runs (a few hundred steps),
level selection, status, and the command line over them."""
import json
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch

from drwkv import experts
from drwkv.datasets.policy_store import actor_names, load_actor
from drwkv.datasets.sac_actor import SquashedGaussianActor
from drwkv.experts import ExpertTrainConfig, LevelsConfig, callbacks, config as experts_config, levels
from drwkv.experts.cli import main

TINY = {"learning_starts": 100, "batch_size": 32, "net": (16, 16), "checkpoint_every": 100}


def test_numpy_actor_matches_stable_baselines3():
    from stable_baselines3 import SAC

    env = gym.make("Pendulum-v1")  # actions in [-2, 2]: checks the rescaling too
    model = SAC("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 16]})
    actor = experts.actor_from_sb3(model)
    observations = np.random.default_rng(0).standard_normal((32, 3)).astype(np.float32)
    expected, _ = model.predict(observations, deterministic=True)
    np.testing.assert_allclose(actor.act(observations), expected, rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        mean, log_std, _ = model.actor.get_action_dist_params(torch.as_tensor(observations))
    numpy_mean, numpy_std = actor.distribution(observations)
    np.testing.assert_allclose(numpy_mean, mean.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(numpy_std, log_std.exp().numpy(), rtol=1e-5, atol=1e-6)


def test_tiny_training_run_exports_evaluates_and_resumes(tmp_path):
    out, work = tmp_path / "policies", tmp_path / "work"
    common = {"out_dir": str(out), "workdir": str(work), "eval_episodes": 2, **TINY}
    report = experts.train_expert(ExpertTrainConfig("Pendulum-v1", steps=200, **common))
    assert report == json.loads((out / "Pendulum-v1.json").read_text())
    assert report["train_steps"] == 200 and report["env_id"] == "Pendulum-v1"
    # Called from Python, the run records the command line that reproduces it.
    assert report["command"] == (f"python -m drwkv.experts train Pendulum-v1 --steps 200 --workdir {work} "
                                 f"--out-dir {out} --checkpoint-every 100 --eval-episodes 2 --learning-starts 100 "
                                 "--batch-size 32 --net 16,16")
    evaluation = report["evaluation"]
    assert evaluation["episodes"] == 2 and evaluation["deterministic"]["length_mean"] == 200
    assert {"deterministic", "sampled", "random"} <= evaluation.keys()
    actor = load_actor("Pendulum-v1", out)
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.npz")) == ["actors/Pendulum.npz"]
    assert report["actor_sha256"] == actor.fingerprint() and actor.obs_dim == 3
    # The same command with a larger budget resumes from the checkpoint instead of starting over.
    resumed = experts.train_expert(ExpertTrainConfig("Pendulum-v1", steps=300, **common))
    assert resumed["train_steps"] == 300 and len(resumed["commands_run"]) == 2
    assert json.loads((work / "progress.json").read_text())["steps"] == 300
    # Evaluation is seeded: re-evaluating the exported actor gives the same numbers.
    again = experts.evaluate_actor("Pendulum-v1", load_actor("Pendulum-v1", out), episodes=2)
    assert again["deterministic"] == resumed["evaluation"]["deterministic"]


def test_bad_settings_are_one_line_errors(capsys):
    with pytest.raises(ValueError, match="unknown environment 'dclaw-T12'"):
        ExpertTrainConfig("dclaw-T12")
    with pytest.raises(ValueError, match="--algo must be one of sac, tqc, got 'ppo'"):
        ExpertTrainConfig("Pendulum-v1", algo="ppo")
    with pytest.raises(ValueError, match="--eval-episodes must be >= 1, got 0"):
        LevelsConfig("hopper", run="hopper-tqc", eval_episodes=0)
    for argv, message in ((["train", "ant"], "experts train: unknown environment 'ant'"),
                          (["train", "Pendulum-v1", "--steps", "0"], "experts train: --steps must be >= 1, got 0"),
                          (["evaluate", "dclaw-T12"], "experts evaluate: unknown environment 'dclaw-T12'"),
                          (["evaluate", "dclaw-T0", "--episodes", "0"],
                           "experts evaluate: evaluation episodes must be >= 1, got 0")):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert str(stop.value).startswith(message) and "\n" not in str(stop.value)


def test_config_resolves_its_defaults():
    config = ExpertTrainConfig("dclaw-T0", steps=5000, stop_success=0.95, net=[64, 64])
    assert (config.name, config.buffer_size, config.target_success, config.net) == ("dclaw-T0", 5000, 0.9, (64, 64))
    assert config.stop_check_every == 10_000
    assert ExpertTrainConfig("dclaw-T0").stop_check_every == 0  # no stop criterion: no quick evaluations
    assert LevelsConfig("hopper", run="a", seed=2).medium_seed == 2


def test_warm_start_from_another_run(tmp_path, monkeypatch):
    monkeypatch.setenv("DRWKV_CACHE", str(tmp_path / "cache"))
    common = {"out_dir": str(tmp_path / "out"), "eval_episodes": 1, "steps": 150, **TINY}
    experts.train_expert(ExpertTrainConfig("Pendulum-v1", **common))
    report = experts.train_expert(ExpertTrainConfig("Pendulum-v1", name="warm", init_from="Pendulum-v1", **common))
    assert report["initialized_from"]["run"] == "Pendulum-v1" and report["train_steps"] == 150
    with pytest.raises(SystemExit, match="--init-from nothing: no checkpoint"):
        experts.train_expert(ExpertTrainConfig("Pendulum-v1", name="cold", init_from="nothing", **common))


def _pendulum_run(out, work, *extra):
    main(["train", "Pendulum-v1", "--name", "run", "--steps", "500", "--out-dir", str(out), "--workdir",
                  str(work), "--learning-starts", "100", "--batch-size", "32", "--net", "16,16",
                  "--checkpoint-every", "100", "--snapshot-every", "100", "--quick-eval-episodes", "1",
                  "--eval-episodes", "1", *extra])


def _fake_returns(monkeypatch, work, quick, full, *more_runs):
    """Pendulum's returns are negative; give the snapshots known positive ones so "a third" means something.

    ``quick`` are the returns recorded with the snapshots, ``full`` what the seeded evaluation measures;
    ``more_runs`` are further ``(work, quick, full)`` triples, for a second run."""
    by_fingerprint = {}
    for folder, quick_returns, full_returns in ((work, quick, full), *more_runs):
        progress = json.loads((folder / "progress.json").read_text())
        assert [s["steps"] for s in progress["snapshots"]] == [100, 200, 300, 400, 500]
        for snap, q, f in zip(progress["snapshots"], quick_returns, full_returns):
            snap["sampled_return_mean"] = q
            by_fingerprint[SquashedGaussianActor.load(folder / "snapshots" / snap["file"]).fingerprint()] = f
        (folder / "progress.json").write_text(json.dumps(progress))
    evaluated = []

    def evaluate_actor(env, actor, episodes, seed=experts.EVAL_SEED, quick=False):
        value = by_fingerprint[actor.fingerprint()]
        evaluated.append(value)
        entry = {"return_mean": value, "return_std": 0.0, "return_min": value, "return_max": value,
                 "length_mean": 200.0}
        return {"episodes": episodes, "seed": seed, "deterministic": entry, "sampled": entry,
                "random": {"return_mean": -1000.0, "return_std": 0.0}}

    monkeypatch.setattr(levels, "evaluate_actor", evaluate_actor)
    return evaluated


def test_levels_pick_expert_and_medium_by_full_evaluation(tmp_path, monkeypatch):
    out, work = tmp_path / "policies", tmp_path / "work"
    _pendulum_run(out, work)
    (out / "Pendulum-v1-medium-snapshot-00999999.npz").write_bytes(b"stale")  # from an older selection
    # Quick returns rank 500 above 400, but the full evaluation says 400 is the better expert (300).
    _fake_returns(monkeypatch, work, quick=(10.0, 40.0, 90.0, 290.0, 310.0), full=(12.0, 45.0, 100.0, 300.0, 250.0))
    reports = experts.select_levels(LevelsConfig("Pendulum-v1", run="run", workdir=str(work), out_dir=str(out),
                                                 eval_episodes=2))
    expert = json.loads((out / "Pendulum-v1-expert.json").read_text())
    medium = json.loads((out / "Pendulum-v1-medium.json").read_text())
    assert reports == {"expert": expert, "medium": medium}
    assert expert["command"] == f"python -m drwkv.experts levels Pendulum-v1 --run run --workdir {work} " \
                                f"--out-dir {out} --eval-episodes 2"
    assert expert["train_steps"] == 400 and medium["train_steps"] == 300  # 100 is nearest 300 / 3
    assert {c["steps"]: c["sampled_return"] for c in expert["candidates"]} == {500: 250.0, 400: 300.0, 300: 100.0}
    assert [s["policy"] for s in medium["snapshots"]] == [f"Pendulum-v1-medium-snapshot-{k:08d}"
                                                          for k in (100, 200, 300)]
    assert not (out / "Pendulum-v1-medium-snapshot-00999999.npz").exists()
    assert actor_names(out) == ["Pendulum-v1-expert", "Pendulum-v1-medium",
                                *(f"Pendulum-v1-medium-snapshot-{k:08d}" for k in (100, 200, 300)), "run"]
    assert load_actor("Pendulum-v1-medium", out).fingerprint() == medium["actor_sha256"]
    snapshot = SquashedGaussianActor.load(work / "snapshots" / "step00000400.npz")
    assert expert["actor_sha256"] == snapshot.fingerprint()
    assert medium["fraction_of_expert_return"] == pytest.approx(100.0 / 300.0)
    with pytest.raises(SystemExit, match="no run at"):
        experts.select_levels(LevelsConfig("Pendulum-v1", run="missing", workdir=str(tmp_path / "none")))


def test_levels_list_as_medium_candidates_only_the_snapshots_judged_for_the_medium(tmp_path, monkeypatch):
    out, work = tmp_path / "policies", tmp_path / "work"
    _pendulum_run(out, work)
    # The expert is 500; 400 was evaluated in full as an expert candidate, and it is earlier than the
    # expert, but it is far from a third of the expert, so it was never a medium candidate.
    _fake_returns(monkeypatch, work, quick=(10.0, 40.0, 90.0, 290.0, 310.0), full=(12.0, 45.0, 100.0, 250.0, 300.0))
    main(["levels", "Pendulum-v1", "--run", "run", "--workdir", str(work), "--out-dir", str(out),
                  "--eval-episodes", "2"])
    expert = json.loads((out / "Pendulum-v1-expert.json").read_text())
    medium = json.loads((out / "Pendulum-v1-medium.json").read_text())
    assert expert["train_steps"] == 500 and medium["train_steps"] == 300
    assert [c["steps"] for c in medium["candidates"]] == [300, 200, 100]  # nearest a third (100) first


def test_levels_refuse_a_medium_outside_a_quarter_to_045_of_the_expert(tmp_path, monkeypatch):
    out, work = tmp_path / "policies", tmp_path / "work"
    _pendulum_run(out, work)
    # Returns jump from 5% to 80% of the expert: nothing is near a third.
    _fake_returns(monkeypatch, work, quick=(5.0, 15.0, 240.0, 300.0, 280.0), full=(5.0, 15.0, 240.0, 300.0, 280.0))
    with pytest.raises(SystemExit, match=r"no snapshot of run reaches 0.25-0.45 of the expert's 300.0"):
        main(["levels", "Pendulum-v1", "--run", "run", "--workdir", str(work), "--out-dir", str(out)])
    assert not (out / "Pendulum-v1-expert.json").exists()


def test_levels_take_the_medium_from_a_second_run(tmp_path, monkeypatch):
    out, work, second = tmp_path / "policies", tmp_path / "work", tmp_path / "second"
    _pendulum_run(out, work)
    _pendulum_run(out, second, "--seed", "1")
    # The first run jumps past the medium band; the second crosses it (95 is 0.32 of the expert's 300).
    _fake_returns(monkeypatch, work, (5.0, 15.0, 240.0, 300.0, 280.0), (5.0, 15.0, 240.0, 300.0, 280.0),
                  (second, (20.0, 60.0, 90.0, 140.0, 200.0), (20.0, 60.0, 95.0, 130.0, 200.0)))
    with pytest.raises(SystemExit, match="--medium-run"):
        main(["levels", "Pendulum-v1", "--run", "run", "--workdir", str(work), "--out-dir", str(out)])
    main(["levels", "Pendulum-v1", "--run", "run", "--workdir", str(work), "--out-dir", str(out),
                  "--medium-run", "second", "--medium-workdir", str(second)])
    expert = json.loads((out / "Pendulum-v1-expert.json").read_text())
    medium = json.loads((out / "Pendulum-v1-medium.json").read_text())
    assert expert["train_steps"] == 400 and expert["selected_from"]["run_folder"] == "work"
    assert medium["train_steps"] == 300 and medium["selected_from"] == {**medium["selected_from"], "run": "second",
                                                                       "run_folder": "second"}
    assert medium["actor_sha256"] == SquashedGaussianActor.load(second / "snapshots" / "step00000300.npz").fingerprint()
    assert [s["policy"] for s in medium["snapshots"]] == [f"Pendulum-v1-medium-snapshot-{k:08d}" for k in (100, 200, 300)]
    replay_first = load_actor("Pendulum-v1-medium-snapshot-00000100", out)
    assert replay_first.fingerprint() == SquashedGaussianActor.load(second / "snapshots" / "step00000100.npz").fingerprint()
    assert medium["fraction_of_expert_return"] == pytest.approx(95.0 / 300.0)
    assert 0 < medium["train_seconds"] <= json.loads((second / "progress.json").read_text())["train_seconds"]
    assert experts.levels_by_run(out) == {"work": ["Pendulum-v1-expert"], "second": ["Pendulum-v1-medium"]}


def test_tqc_run_resumes_from_a_weights_only_checkpoint_and_shows_in_status(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DRWKV_CACHE", str(tmp_path / "cache"))
    out, runs = tmp_path / "policies", tmp_path / "expert_runs"
    common = ["--algo", "tqc", "--name", "loco", "--out-dir", str(out), "--learning-starts", "50",
              "--batch-size", "16", "--net", "16,16", "--checkpoint-every", "100", "--eval-episodes", "1",
              "--snapshot-every", "100", "--quick-eval-episodes", "1", "--commit-checkpoints", "--runs-dir", str(runs)]
    calls = iter(range(1, 10_000))  # a SIGINT at step 200: the run is unfinished, its committed copy stays
    monkeypatch.setattr(callbacks, "pending", lambda: signal.SIGINT if next(calls) == 200 else None)
    assert main(["train", "Pendulum-v1", "--steps", "300", *common]) == 130
    committed = runs / "loco-seed0"
    assert (committed / "model.zip").is_file() and not (committed / "replay_buffer.pkl").exists()
    assert json.loads((committed / "progress.json").read_text())["algo"] == "tqc"
    assert not (out / "loco.json").exists()
    # A fresh machine: no cache, only the committed weights-only copy. The run goes on with a fresh buffer,
    # and once finished it deletes its committed copy.
    monkeypatch.setenv("DRWKV_CACHE", str(tmp_path / "fresh-cache"))
    main(["train", "Pendulum-v1", "--steps", "300", *common])
    assert not committed.exists()
    report = json.loads((out / "loco.json").read_text())
    assert report["algorithm"].startswith("TQC (sb3-contrib") and report["actor_file"] == "actors/loco.npz"
    progress = json.loads((tmp_path / "fresh-cache" / "experts" / "loco-seed0" / "progress.json").read_text())
    assert progress["steps"] == 300 and len(progress["buffer_resets"]) == 1
    assert progress["buffer_resets"][0]["steps"] == 200
    capsys.readouterr()
    rows = {row["run"]: row for row in experts.expert_runs_status(runs_dir=runs)}
    assert rows["loco-seed0"]["steps"] == 300 and rows["loco-seed0"]["target_steps"] == 300
    assert rows["loco-seed0"]["latest_eval_steps"] == 300 and rows["loco-seed0"]["eta_hours"] == 0
    main(["status", "--plot", str(tmp_path / "curves.png")])
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| loco-seed0 |"))
    assert row.startswith("| loco-seed0 | done | tqc | 300 | 300 |") and row.endswith("| 1 |  |")  # no levels taken
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_run_being_trained_is_locked_against_a_second_process_and_shows_as_running(tmp_path, monkeypatch):
    monkeypatch.setenv("DRWKV_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "policies"
    common = ["--name", "busy", "--out-dir", str(out), "--learning-starts", "50", "--batch-size", "16",
              "--net", "16,16", "--checkpoint-every", "100", "--eval-episodes", "1"]
    main(["train", "Pendulum-v1", "--steps", "100", *common])
    work = tmp_path / "cache" / "experts" / "busy-seed0"

    def state() -> str:
        return next(row["state"] for row in experts.expert_runs_status(policy_dir=out) if row["run"] == "busy-seed0")

    assert state() == "done"
    model = (work / "model.zip").read_bytes()
    with experts.run_lock(work, "busy"):  # another process training this run (flock conflicts per open file)
        assert experts.run_is_training(work)
        assert state() == "running"
        with pytest.raises(SystemExit, match=r"run busy in .* is already being trained \(pid \d+ since "):
            main(["train", "Pendulum-v1", "--steps", "200", *common])
    assert (work / "model.zip").read_bytes() == model
    assert not experts.run_is_training(work)
    progress = json.loads((work / "progress.json").read_text())
    progress["target_steps"] = 200  # a run interrupted before its target
    (work / "progress.json").write_text(json.dumps(progress))
    assert state() == "paused"
    progress["stopped"] = {"steps": 100, "reason": "sampled return -100.0 >= -200"}
    (work / "progress.json").write_text(json.dumps(progress))
    assert state() == "stopped"


def test_corrupt_or_other_algorithm_checkpoints_are_refused_and_left_alone(tmp_path):
    out, work = tmp_path / "policies", tmp_path / "work"
    common = ["--out-dir", str(out), "--workdir", str(work), "--learning-starts", "50", "--batch-size", "16",
              "--net", "16,16", "--checkpoint-every", "100", "--eval-episodes", "1"]
    main(["train", "Pendulum-v1", "--steps", "100", *common])
    with pytest.raises(SystemExit, match=r"run Pendulum-v1 .* is SAC, not TQC \(pass --algo sac"):
        main(["train", "Pendulum-v1", "--steps", "200", "--algo", "tqc", *common])
    progress = json.loads((work / "progress.json").read_text())
    progress["algo"] = "tqc"  # a progress file that disagrees with its model
    (work / "progress.json").write_text(json.dumps(progress))
    with pytest.raises(SystemExit, match=r"holds a SAC model, not TQC"):
        main(["train", "Pendulum-v1", "--steps", "200", "--algo", "tqc", *common])
    (work / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(SystemExit, match=r"model.zip is corrupt or not an SB3 model"):
        main(["train", "Pendulum-v1", "--steps", "200", "--algo", "tqc", *common])
    assert (work / "model.zip").read_bytes() == b"not a zip"


def test_checkpoints_record_their_own_snapshot_and_resume_records_orphans(tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    _pendulum_run(out, work, "--steps", "200")
    progress = json.loads((work / "progress.json").read_text())
    # The snapshot taken at the checkpoint's step is in that checkpoint's record.
    assert [s["steps"] for s in progress["snapshots"]] == [100, 200]
    # A run stopped between a snapshot and the next checkpoint leaves a snapshot file with no record.
    del progress["snapshots"][1]
    (work / "progress.json").write_text(json.dumps(progress))
    _pendulum_run(out, work, "--steps", "300")
    progress = json.loads((work / "progress.json").read_text())
    assert [s["steps"] for s in progress["snapshots"]] == [100, 200, 300]
    assert all("sampled_return_mean" in s for s in progress["snapshots"])


def test_weights_only_export_keeps_medium_candidates_and_skips_lost_snapshots(tmp_path):
    work, target = tmp_path / "work", tmp_path / "committed"
    (work / "snapshots").mkdir(parents=True)
    (work / "model.zip").write_bytes(b"model")
    returns = {10_000: 300.0, 20_000: 900.0, 30_000: 1_500.0, 40_000: 2_500.0, 50_000: 1_000.0}
    for steps in returns:
        if steps != 50_000:  # the 50k file was dropped by an older copy on another machine
            (work / "snapshots" / f"step{steps:08d}.npz").write_bytes(b"actor")
    progress = {"snapshots": [{"steps": k, "file": f"step{k:08d}.npz", "return_mean": v, "sampled_return_mean": v}
                              for k, v in returns.items()]}
    experts.export_weights_only(work, target, progress, "hopper")
    # Ceiling: 0.6 x max(best 2,500, D4RL hopper expert 3,234.3) = 1,940.6; the lost 50k file is skipped.
    assert sorted(p.name for p in (target / "snapshots").iterdir()) == [
        "step00010000.npz", "step00020000.npz", "step00030000.npz"]
    # Without a reference (not a D4RL env) the ceiling is 0.6 x the best alone.
    experts.export_weights_only(work, tmp_path / "other", progress)
    assert sorted(p.name for p in (tmp_path / "other" / "snapshots").iterdir()) == [
        "step00010000.npz", "step00020000.npz", "step00030000.npz"]
    progress["snapshots"][3]["sampled_return_mean"] = 1_400.0
    experts.export_weights_only(work, tmp_path / "third", progress)
    assert sorted(p.name for p in (tmp_path / "third" / "snapshots").iterdir()) == [
        "step00010000.npz", "step00020000.npz"]


def test_dense_snapshots_inside_the_medium_window_only(tmp_path, monkeypatch):
    out, work = tmp_path / "out", tmp_path / "work"
    with pytest.raises(SystemExit, match="has no D4RL expert return"):
        _pendulum_run(out, work, "--steps", "200", "--dense-snapshot-every", "50")
    for module in (experts_config, callbacks):
        monkeypatch.setattr(module, "reference_scores", lambda name: (-1000.0, 100.0))
    with pytest.raises(SystemExit, match="must be positive and divide --snapshot-every"):
        _pendulum_run(out, work, "--steps", "200", "--dense-snapshot-every", "30")
    # A window wide enough for any Pendulum return: every 50 steps once a first snapshot exists.
    monkeypatch.setattr(callbacks, "DENSE_SNAPSHOT_WINDOW", (-100.0, 100.0))
    _pendulum_run(out, work, "--steps", "250", "--dense-snapshot-every", "50")
    progress = json.loads((work / "progress.json").read_text())
    assert [s["steps"] for s in progress["snapshots"]] == [100, 150, 200, 250]
    # A window no return reaches: the regular interval only.
    monkeypatch.setattr(callbacks, "DENSE_SNAPSHOT_WINDOW", (50.0, 60.0))
    _pendulum_run(out, tmp_path / "work2", "--steps", "250", "--dense-snapshot-every", "50")
    progress = json.loads((tmp_path / "work2" / "progress.json").read_text())
    assert [s["steps"] for s in progress["snapshots"]] == [100, 200]


def test_list_names_each_committed_policys_algorithm(capsys):
    main(["list"])
    rows = {line.split(" | ")[0].strip("| "): line for line in capsys.readouterr().out.splitlines()[2:]}
    assert " | SAC | " in rows["dclaw-T0"] and " | TQC | " in rows["hopper-expert"]


def test_stop_return_ends_the_run_at_the_first_quick_evaluation_reaching_it(tmp_path):
    work = tmp_path / "work"
    config = ExpertTrainConfig("Pendulum-v1", steps=400, out_dir=str(tmp_path / "out"), workdir=str(work),
                               eval_every=100, min_steps=200, stop_return=-1e9, quick_eval_episodes=1,
                               eval_episodes=1, **TINY)
    report = experts.train_expert(config)
    progress = json.loads((work / "progress.json").read_text())
    # No quick evaluation before --min-steps; the first one (at 200) reaches the threshold and stops the run.
    assert [e["steps"] for e in progress["evaluations"]] == [200]
    assert progress["stopped"]["steps"] == 200 and progress["stopped"]["reason"].endswith(">= -1000000000.0")
    assert report["train_steps"] == 200 and report["stopped_early"] == progress["stopped"]
    assert [step for step, _ in progress["timeline"]] == [100, 200]  # one checkpoint per step, the stop's last
