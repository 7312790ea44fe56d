"""SAC experts: the numpy actor export and a tiny resumable training run (a few hundred steps)."""
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from drwkv import experts
from drwkv.datasets.sac_actor import SquashedGaussianActor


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
    common = ["--out-dir", str(out), "--workdir", str(work), "--learning-starts", "100", "--batch-size", "32",
              "--net", "16", "16", "--checkpoint-every", "100", "--eval-episodes", "2"]
    experts.main(["train", "Pendulum-v1", "--steps", "200", *common])
    report = json.loads((out / "Pendulum-v1.json").read_text())
    assert report["train_steps"] == 200 and report["env_id"] == "Pendulum-v1"
    assert report["command"].startswith("python -m drwkv.experts train Pendulum-v1 --steps 200")
    evaluation = report["evaluation"]
    assert evaluation["episodes"] == 2 and evaluation["deterministic"]["length_mean"] == 200
    assert {"deterministic", "sampled", "random"} <= evaluation.keys()
    actor = SquashedGaussianActor.load(out / "Pendulum-v1.npz")
    assert report["actor_sha256"] == actor.fingerprint() and actor.obs_dim == 3
    # The same command with a larger budget resumes from the checkpoint instead of starting over.
    experts.main(["train", "Pendulum-v1", "--steps", "300", *common])
    resumed = json.loads((out / "Pendulum-v1.json").read_text())
    assert resumed["train_steps"] == 300 and len(resumed["commands_run"]) == 2
    assert json.loads((work / "progress.json").read_text())["steps"] == 300
    # Evaluation is seeded: re-evaluating the exported actor gives the same numbers.
    again = experts.evaluate("Pendulum-v1", SquashedGaussianActor.load(out / "Pendulum-v1.npz"), episodes=2)
    assert again["deterministic"] == resumed["evaluation"]["deterministic"]


def test_unknown_environment_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown environment 'dclaw-T12'"):
        experts.gym_id("dclaw-T12")


def test_warm_start_from_another_run(tmp_path, monkeypatch):
    monkeypatch.setenv("DRWKV_CACHE", str(tmp_path / "cache"))
    common = ["--out-dir", str(tmp_path / "out"), "--learning-starts", "100", "--batch-size", "32",
              "--net", "16", "16", "--checkpoint-every", "100", "--eval-episodes", "1"]
    experts.main(["train", "Pendulum-v1", "--steps", "150", *common])
    experts.main(["train", "Pendulum-v1", "--name", "warm", "--init-from", "Pendulum-v1", "--steps", "150", *common])
    report = json.loads((tmp_path / "out" / "warm.json").read_text())
    assert report["initialized_from"]["run"] == "Pendulum-v1" and report["train_steps"] == 150
    with pytest.raises(SystemExit, match="--init-from nothing: no checkpoint"):
        experts.main(["train", "Pendulum-v1", "--name", "cold", "--init-from", "nothing", *common])


def test_levels_pick_expert_and_medium_from_one_runs_snapshots(tmp_path):
    out, work = tmp_path / "policies", tmp_path / "work"
    experts.main(["train", "Pendulum-v1", "--name", "run", "--steps", "500", "--out-dir", str(out), "--workdir",
                  str(work), "--learning-starts", "100", "--batch-size", "32", "--net", "16", "16",
                  "--checkpoint-every", "100", "--snapshot-every", "100", "--quick-eval-episodes", "1",
                  "--eval-episodes", "1"])
    # Pendulum's returns are negative; give the snapshots known positive ones so "a third" means something.
    progress = json.loads((work / "progress.json").read_text())
    assert [s["steps"] for s in progress["snapshots"]] == [100, 200, 300, 400, 500]
    for snap, value in zip(progress["snapshots"], (10.0, 40.0, 90.0, 300.0, 250.0)):
        snap["sampled_return_mean"] = value
    (work / "progress.json").write_text(json.dumps(progress))
    experts.main(["levels", "Pendulum-v1", "--run", "run", "--workdir", str(work), "--out-dir", str(out),
                  "--eval-episodes", "2"])
    expert = json.loads((out / "Pendulum-v1-expert.json").read_text())
    medium = json.loads((out / "Pendulum-v1-medium.json").read_text())
    assert expert["train_steps"] == 400 and medium["train_steps"] == 300  # 90 is nearest 300 / 3
    assert [s["policy"] for s in medium["snapshots"]] == [f"Pendulum-v1-medium-snapshot-{k:08d}"
                                                          for k in (100, 200, 300)]
    for name in ("Pendulum-v1-expert", "Pendulum-v1-medium", "Pendulum-v1-medium-snapshot-00000200"):
        assert (out / f"{name}.npz").is_file()
    snapshot = SquashedGaussianActor.load(work / "snapshots" / "step00000400.npz")
    assert expert["actor_sha256"] == snapshot.fingerprint() and expert["evaluation"]["episodes"] == 2
    assert medium["fraction_of_expert_return"] == pytest.approx(
        medium["evaluation"]["sampled"]["return_mean"] / expert["evaluation"]["sampled"]["return_mean"])
    with pytest.raises(SystemExit, match="no run at"):
        experts.main(["levels", "Pendulum-v1", "--run", "missing", "--workdir", str(tmp_path / "none")])
