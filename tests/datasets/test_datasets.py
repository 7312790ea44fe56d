"""Offline datasets: the trajectory format, D4RL / Minari readers, the D4RL writer, rollouts and builds.

All data is made here (a few short episodes); nothing is downloaded or trained.
"""
import json
import warnings

import h5py
import numpy as np
import pytest

from drwkv.datasets import cli as data_cli
from drwkv.datasets import catalog
from drwkv.datasets import (
    DatasetError,
    DatasetMetadata,
    TrajectoryDataset,
    concatenate,
    read_d4rl,
    read_minari,
    write_d4rl,
)
from drwkv.datasets.builders import MissingPolicyError, build_locomotion, load_policy
from drwkv.datasets.reference_scores import reference_scores
from drwkv.datasets.rollouts import rollout
from drwkv.datasets.sac_actor import SquashedGaussianActor

OBS, ACT = 5, 2


def metadata(name="toy", env_id="Toy-v1", **kwargs):
    return DatasetMetadata(name=name, env_id=env_id, source="test", **kwargs)


def toy_arrays(lengths=(4, 3, 5), tail=0, seed=0):
    """Episodes of the given lengths: the first ends terminal, the others by timeout; then `tail` steps."""
    rng = np.random.default_rng(seed)
    n = sum(lengths) + tail
    terminals = np.zeros(n, dtype=bool)
    timeouts = np.zeros(n, dtype=bool)
    ends = np.cumsum(lengths) - 1
    terminals[ends[0]] = True
    timeouts[ends[1:]] = True
    return {
        "observations": rng.standard_normal((n, OBS)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        "rewards": rng.standard_normal(n).astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def toy_dataset(**kwargs):
    return TrajectoryDataset(**toy_arrays(**kwargs), metadata=metadata(ref_min_score=-1.0, ref_max_score=3.0))


def random_actor(obs_dim, act_dim, low=-1.0, high=1.0, hidden=8, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *shape: (rng.standard_normal(shape) * 0.5).astype(np.float32)  # noqa: E731
    return SquashedGaussianActor(
        hidden=((f(hidden, obs_dim), f(hidden)), (f(hidden, hidden), f(hidden))),
        mean=(f(act_dim, hidden), f(act_dim)),
        log_std=(f(act_dim, hidden), f(act_dim) - 1.0),
        action_low=np.full(act_dim, low, dtype=np.float32),
        action_high=np.full(act_dim, high, dtype=np.float32),
    )


# --- the trajectory format ---------------------------------------------------------------------------
def test_episode_boundaries_returns_and_lengths():
    arrays = toy_arrays(lengths=(4, 3, 5))
    dataset = TrajectoryDataset(**arrays, metadata=metadata())
    assert dataset.num_transitions == 12 and dataset.num_episodes == 3
    assert dataset.obs_dim == OBS and dataset.act_dim == ACT
    np.testing.assert_array_equal(dataset.episode_starts, [0, 4, 7])
    np.testing.assert_array_equal(dataset.episode_lengths, [4, 3, 5])
    expected = [arrays["rewards"][0:4].sum(), arrays["rewards"][4:7].sum(), arrays["rewards"][7:12].sum()]
    np.testing.assert_allclose(dataset.episode_returns, expected, rtol=1e-6)
    episode = dataset.episode(1)
    np.testing.assert_array_equal(episode.observations, arrays["observations"][4:7])
    assert episode.length == 3 and episode.timeouts[-1] and not episode.terminals.any()
    rtg = episode.returns_to_go()
    np.testing.assert_allclose(rtg, [arrays["rewards"][4:7].sum(), arrays["rewards"][5:7].sum(),
                                     arrays["rewards"][6]], rtol=1e-6)
    assert [e.length for e in dataset.episodes()] == [4, 3, 5]
    assert dataset.partial_tail_steps == 0


def test_partial_tail_is_kept_and_counted_not_dropped():
    dataset = toy_dataset(lengths=(4, 3), tail=2)
    assert dataset.num_transitions == 9  # every stored step is still there
    assert dataset.num_episodes == 2 and dataset.partial_tail_steps == 2
    assert dataset.summary()["partial_tail_steps"] == 2


def test_normalized_score_uses_reference_values():
    dataset = toy_dataset()
    assert dataset.normalized_score(3.0) == pytest.approx(100.0)
    assert dataset.normalized_score(-1.0) == pytest.approx(0.0)
    assert dataset.normalized_score(1.0) == pytest.approx(50.0)
    no_reference = TrajectoryDataset(**toy_arrays(), metadata=metadata())
    with pytest.raises(ValueError, match="no reference scores"):
        no_reference.normalized_score(1.0)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(rewards=a["rewards"][:-1]), "mismatched lengths"),
        (lambda a: a["observations"].__setitem__((3, 1), np.nan), "'observations' has 1 step.*NaN or inf.*step 3"),
        (lambda a: a["rewards"].__setitem__(5, np.inf), "'rewards' has 1 step.*NaN or inf"),
        (lambda a: a.update(actions=a["actions"][:, 0]), r"'actions' must be \(N, dim\)"),
        (lambda a: a.update({k: v[:0] for k, v in a.items()}), "is empty"),
        (lambda a: a.update(terminals=a["terminals"].astype(np.float32)), "'terminals' must be bool"),
        (lambda a: a.update(terminals=np.zeros_like(a["terminals"]), timeouts=np.zeros_like(a["timeouts"])),
         "no episode ends"),
    ],
)
def test_validation_errors_are_clear(change, message):
    arrays = toy_arrays()
    change(arrays)
    with pytest.raises(DatasetError, match=message):
        TrajectoryDataset(**arrays, metadata=metadata())


def test_concatenate_joins_episodes_and_refuses_partial_tails():
    a, b = toy_dataset(lengths=(4, 3)), toy_dataset(lengths=(2, 6), seed=1)
    joined = concatenate([a, b], metadata(name="ab"))
    np.testing.assert_array_equal(joined.episode_lengths, [4, 3, 2, 6])
    np.testing.assert_allclose(joined.episode_returns, np.concatenate([a.episode_returns, b.episode_returns]))
    with pytest.raises(DatasetError, match="partial episode of 2 steps"):
        concatenate([toy_dataset(lengths=(4,), tail=2), b], metadata())


# --- D4RL HDF5 ----------------------------------------------------------------------------------------
def test_d4rl_round_trip(tmp_path):
    arrays = toy_arrays()
    arrays["next_observations"] = np.roll(arrays["observations"], -1, axis=0)
    meta = metadata(name="hopper-toy", env_id="Hopper-v5", ref_min_score=-20.0, ref_max_score=3000.0,
                    extra={"seed": 3, "policy": "x"})
    original = TrajectoryDataset(**arrays, metadata=meta)
    path = write_d4rl(original, tmp_path / "sub" / "toy.hdf5")
    assert not (tmp_path / "sub" / "toy.hdf5.partial").exists()
    loaded = read_d4rl(path)
    for key in ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(original, key))
    assert loaded.metadata == meta
    np.testing.assert_array_equal(loaded.episode_lengths, original.episode_lengths)
    # The layout is D4RL's: flat root datasets that a D4RL-style loader reads directly.
    with h5py.File(path, "r") as file:
        assert {"observations", "actions", "rewards", "terminals", "timeouts"} <= set(file.keys())
        assert file["rewards"].shape == (12,) and file["observations"].shape == (12, OBS)


def test_d4rl_writes_identical_bytes_for_identical_data(tmp_path):
    dataset = toy_dataset()
    first = write_d4rl(dataset, tmp_path / "a.hdf5").read_bytes()
    second = write_d4rl(dataset, tmp_path / "b.hdf5").read_bytes()
    assert first == second


def test_reads_a_d4rl_style_file_without_our_metadata(tmp_path):
    """D4RL's own files: float 0/1 flags, extra infos/ and metadata/ entries, env named by the file."""
    arrays = toy_arrays(lengths=(4, 3), tail=3)
    path = tmp_path / "hopper-medium-v2.hdf5"
    with h5py.File(path, "w") as file:
        for key, values in arrays.items():
            file[key] = values.astype(np.float32) if key in ("terminals", "timeouts") else values
        file["infos/qpos"] = np.zeros((10, 6))
        file["metadata/algorithm"] = "SAC"
    with pytest.warns(UserWarning, match="last 3 steps form a partial episode"):
        dataset = read_d4rl(path)
    assert dataset.num_transitions == 10 and dataset.num_episodes == 2 and dataset.partial_tail_steps == 3
    assert (dataset.metadata.ref_min_score, dataset.metadata.ref_max_score) == (-20.272305, 3234.3)
    assert dataset.terminals.dtype == bool


def test_d4rl_missing_key(tmp_path):
    path = tmp_path / "bad.hdf5"
    with h5py.File(path, "w") as file:
        for key, values in toy_arrays().items():
            if key != "timeouts":
                file[key] = values
    with pytest.raises(DatasetError, match=r"missing key\(s\) \['timeouts'\]"):
        read_d4rl(path)


def test_d4rl_truncated_file(tmp_path):
    path = write_d4rl(toy_dataset(lengths=(400, 300)), tmp_path / "full.hdf5", compression=None)
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        read_d4rl(cut)
    with pytest.raises(DatasetError, match="no such file"):
        read_d4rl(tmp_path / "absent.hdf5")


def test_d4rl_bad_values(tmp_path):
    arrays = toy_arrays()
    arrays["terminals"] = arrays["terminals"].astype(np.int64) * 2
    path = tmp_path / "flags.hdf5"
    with h5py.File(path, "w") as file:
        for key, values in arrays.items():
            file[key] = values
    with pytest.raises(DatasetError, match="'terminals' must hold only 0/1"):
        read_d4rl(path)
    arrays = toy_arrays()
    arrays["actions"][2, 0] = np.nan
    with h5py.File(path, "w") as file:
        for key, values in arrays.items():
            file[key] = values
    with pytest.raises(DatasetError, match="flags.hdf5.*'actions'.*NaN"):
        read_d4rl(path)


# --- Minari folders -----------------------------------------------------------------------------------
def write_minari_folder(root, episodes, metadata_overrides=None):
    """A Minari dataset folder written by hand (data/metadata.json + data/main_data.hdf5)."""
    (root / "data").mkdir(parents=True)
    with h5py.File(root / "data" / "main_data.hdf5", "w") as file:
        for index, episode in enumerate(episodes):
            group = file.create_group(f"episode_{index}")
            for key, values in episode.items():
                group[key] = values
            group.attrs["id"] = index
    meta = {"dataset_id": "mujoco/hopper/toy-v1", "total_episodes": len(episodes),
            "total_steps": sum(len(e["actions"]) for e in episodes),
            "env_spec": json.dumps({"id": "Hopper-v5"}), "ref_min_score": -5.0, "ref_max_score": 50.0}
    meta.update(metadata_overrides or {})
    (root / "data" / "metadata.json").write_text(json.dumps(meta))
    return root


def minari_episode(steps, terminated=True, seed=0):
    rng = np.random.default_rng(seed)
    terminations = np.zeros(steps, dtype=bool)
    truncations = np.zeros(steps, dtype=bool)
    (terminations if terminated else truncations)[-1] = True
    return {"observations": rng.standard_normal((steps + 1, OBS)), "actions": rng.uniform(-1, 1, (steps, ACT)),
            "rewards": rng.standard_normal(steps), "terminations": terminations, "truncations": truncations}


def test_minari_folder(tmp_path):
    episodes = [minari_episode(4, True, 0), minari_episode(6, False, 1), minari_episode(3, True, 2)]
    dataset = read_minari(write_minari_folder(tmp_path / "toy", episodes))
    assert dataset.num_episodes == 3 and dataset.num_transitions == 13 and dataset.partial_tail_steps == 0
    np.testing.assert_array_equal(dataset.episode_lengths, [4, 6, 3])
    np.testing.assert_allclose(dataset.episode_returns, [e["rewards"].sum() for e in episodes], rtol=1e-5)
    first = dataset.episode(1)
    np.testing.assert_allclose(first.observations, episodes[1]["observations"][:-1], rtol=1e-6)
    np.testing.assert_allclose(dataset.next_observations[4:10], episodes[1]["observations"][1:], rtol=1e-6)
    assert first.timeouts[-1] and not first.terminals.any()
    assert dataset.metadata.env_id == "Hopper-v5"
    assert (dataset.metadata.ref_min_score, dataset.metadata.ref_max_score) == (-5.0, 50.0)
    assert read_minari(tmp_path / "toy" / "data").num_transitions == 13  # the data folder works too


def test_minari_episode_without_end_flag_is_reported(tmp_path):
    episode = minari_episode(5)
    episode["terminations"][:] = False
    with pytest.warns(UserWarning, match="1 episode.*neither termination nor truncation"):
        dataset = read_minari(write_minari_folder(tmp_path / "m", [minari_episode(3), episode]))
    assert dataset.num_episodes == 2 and dataset.metadata.extra["unflagged_episode_ends"] == 1


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda e: e[0].update(observations=e[0]["observations"][:-1]), "one row more than 'actions'"),
        (lambda e: e[1].pop("rewards"), r"episode_1: missing key\(s\) \['rewards'\]"),
        (lambda e: e[0]["rewards"].__setitem__(1, np.nan), "episode_0.*'rewards'.*NaN"),
        (lambda e: e[1].update(rewards=e[1]["rewards"][:-1]), "episode_1: mismatched lengths"),
    ],
)
def test_minari_bad_episodes(tmp_path, make, message):
    episodes = [minari_episode(4, seed=0), minari_episode(5, seed=1)]
    make(episodes)
    with pytest.raises(DatasetError, match=message):
        read_minari(write_minari_folder(tmp_path / "bad", episodes, {"total_steps": None}))


def test_minari_folder_problems(tmp_path):
    root = write_minari_folder(tmp_path / "count", [minari_episode(4)], {"total_episodes": 2})
    with pytest.raises(DatasetError, match="total_episodes=2 but main_data.hdf5 holds 1"):
        read_minari(root)
    root = write_minari_folder(tmp_path / "nometa", [minari_episode(4)])
    (root / "data" / "metadata.json").unlink()
    with pytest.raises(DatasetError, match="missing .*metadata.json"):
        read_minari(root)
    root = write_minari_folder(tmp_path / "cut", [minari_episode(400, seed=i) for i in range(3)])
    hdf5 = root / "data" / "main_data.hdf5"
    hdf5.write_bytes(hdf5.read_bytes()[: hdf5.stat().st_size // 2])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        read_minari(root)
    empty = tmp_path / "empty" / "data"
    empty.mkdir(parents=True)
    h5py.File(empty / "main_data.hdf5", "w").close()
    (empty / "metadata.json").write_text("{}")
    with pytest.raises(DatasetError, match="no episode_"):
        read_minari(tmp_path / "empty")


# --- numpy actor, rollouts, builds ---------------------------------------------------------------------
def test_actor_file_round_trip_and_action_range(tmp_path):
    actor = random_actor(3, 1, low=-2.0, high=2.0)
    loaded = SquashedGaussianActor.load(actor.save(tmp_path / "a.npz"))
    assert loaded.fingerprint() == actor.fingerprint()
    obs = np.random.default_rng(0).standard_normal((64, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.act(obs), actor.act(obs))
    sampled = actor.act(obs, rng=np.random.default_rng(1))
    assert sampled.shape == (64, 1) and np.all(np.abs(sampled) <= 2.0)
    assert not np.allclose(sampled, actor.act(obs))  # sampling differs from the mode
    with pytest.raises(ValueError, match=r"observations must be \(B, 3\)"):
        actor.act(np.zeros((2, 4)))


def test_rollouts_are_deterministic_and_independent_of_batching():
    """Hopper-v5 under a random actor: variable-length episodes that end by termination."""
    import gymnasium as gym

    actor = random_actor(11, 3)
    run = lambda batch, seed=0: rollout(lambda: gym.make("Hopper-v5"), actor, seed=seed,  # noqa: E731
                                        min_steps=150, batch=batch)
    one, four = run(1), run(4)
    for key, values in one.arrays().items():
        np.testing.assert_array_equal(values, four.arrays()[key], err_msg=key)
    assert one.episode_lengths.sum() >= 150
    assert one.episode_lengths[:-1].sum() < 150  # stops at the first prefix that is large enough
    assert one.terminals.sum() == len(one.episode_lengths)  # every Hopper episode here fell over
    assert not np.array_equal(run(1, seed=1).actions[:10], one.actions[:10])
    dataset = TrajectoryDataset(**one.arrays(), metadata=metadata())
    np.testing.assert_allclose(dataset.episode_returns, one.episode_returns, rtol=1e-5)


def test_builders_fail_clearly_without_policies(tmp_path):
    with pytest.raises(MissingPolicyError, match="no committed policy 'hopper-medium'.*python -m drwkv.experts"):
        build_locomotion("hopper", "medium", steps=100, policy_dir=tmp_path)
    with pytest.raises(SystemExit, match=r"no committed SAC expert for valve\(s\) \[0, 1, 2"):
        data_cli.main(["--policy-dir", str(tmp_path), "dclaw"])
    with pytest.raises(SystemExit, match="no D'Claw expert is committed"):
        data_cli.main(["--policy-dir", str(tmp_path), "dclaw", "--valves", "available"])


def write_policy(policy_dir, name, actor, report):
    actor.save(policy_dir / f"{name}.npz")
    (policy_dir / f"{name}.json").write_text(json.dumps(report))


def test_locomotion_builds_are_cached_and_deterministic(tmp_path):
    policies, cache = tmp_path / "policies", tmp_path / "cache"
    policies.mkdir()
    write_policy(policies, "hopper-medium", random_actor(11, 3, seed=0),
                 {"train_steps": 300, "snapshots": [{"steps": 100, "policy": "hopper-medium-snapshot-1"},
                                                    {"steps": 300, "policy": "hopper-medium-snapshot-3"}]})
    write_policy(policies, "hopper-medium-snapshot-1", random_actor(11, 3, seed=1), {})
    write_policy(policies, "hopper-medium-snapshot-3", random_actor(11, 3, seed=3), {})
    medium = catalog.locomotion_dataset("hopper", "medium", steps=120, cache=cache, policy_dir=policies)
    files = list((cache / "datasets").glob("hopper-medium-120steps-seed0-*.hdf5"))
    assert len(files) == 1
    again = catalog.locomotion_dataset("hopper", "medium", steps=120, cache=cache, policy_dir=policies)
    np.testing.assert_array_equal(again.observations, medium.observations)
    rebuilt = build_locomotion("hopper", "medium", steps=120, policy_dir=policies)
    np.testing.assert_array_equal(rebuilt.actions, medium.actions)
    assert medium.metadata.ref_max_score == 3234.3 and medium.num_transitions >= 120
    assert "build_seconds" in medium.metadata.extra and medium.metadata.extra["policy"] == "hopper-medium"
    replay = build_locomotion("hopper", "medium-replay", steps=300, policy_dir=policies)
    parts = replay.metadata.extra["parts"]
    assert [p["policy"] for p in parts] == ["hopper-medium-snapshot-1", "hopper-medium-snapshot-3"]
    # Each actor stands for the training steps since the snapshot before it (100 and 200 of 300), as
    # the replay buffer holds one transition per training step: the actors up to each one roll out at
    # least their cumulative share, and the whole-episode rounding does not add up across actors.
    assert [p["train_steps_represented"] for p in parts] == [100, 200]
    first, second = parts[0]["transitions"], parts[1]["transitions"]
    assert 100 <= first < 100 + 1000 and 300 <= first + second < 300 + 1000  # whole episodes of <= 1,000
    assert replay.num_transitions == first + second
    assert replay.partial_tail_steps == 0
    with pytest.raises(MissingPolicyError, match="'hopper-expert'"):
        build_locomotion("hopper", "medium-expert", steps=100, policy_dir=policies)


def test_medium_replay_rounding_to_whole_episodes_does_not_add_up(tmp_path):
    # Eight actors standing for 5 training steps each, with episodes longer than 5 steps: quotas taken one
    # by one would give every actor a whole episode; cumulative quotas stop within one episode of the 40
    # asked, and an actor whose share is already covered adds nothing.
    names = [f"hopper-medium-snapshot-{k}" for k in range(1, 9)]
    write_policy(tmp_path, "hopper-medium", random_actor(11, 3, seed=0),
                 {"train_steps": 40, "snapshots": [{"steps": 5 * k, "policy": n} for k, n in enumerate(names, 1)]})
    for k, name in enumerate(names, 1):
        write_policy(tmp_path, name, random_actor(11, 3, seed=k), {})
    replay = build_locomotion("hopper", "medium-replay", steps=40, policy_dir=tmp_path)
    lengths = replay.episode_lengths
    assert lengths.min() > 5  # so the test tells the two rules apart
    assert 40 <= replay.num_transitions < 40 + lengths.max()
    parts = replay.metadata.extra["parts"]
    assert [p["policy"] for p in parts] == names and sum(p["transitions"] for p in parts) == replay.num_transitions
    assert parts[0]["transitions"] > 0 and any(p["transitions"] == 0 for p in parts)


def test_locomotion_sizes_default_to_d4rl_and_size_builds_a_smaller_one(tmp_path, capsys, monkeypatch):
    assert {(env, level): catalog.locomotion_steps(env, level) for env in ("hopper", "halfcheetah", "walker2d")
            for level in ("medium", "medium-replay", "medium-expert")} == {
        ("hopper", "medium"): 1_000_000, ("hopper", "medium-replay"): 402_000, ("hopper", "medium-expert"): 2_000_000,
        ("halfcheetah", "medium"): 1_000_000, ("halfcheetah", "medium-replay"): 202_000,
        ("halfcheetah", "medium-expert"): 2_000_000, ("walker2d", "medium"): 1_000_000,
        ("walker2d", "medium-replay"): 302_000, ("walker2d", "medium-expert"): 2_000_000}
    policies, cache = tmp_path / "policies", tmp_path / "cache"
    policies.mkdir()
    write_policy(policies, "hopper-medium", random_actor(11, 3, seed=0), {"train_steps": 300})
    data_cli.main(["--cache-dir", str(cache), "--policy-dir", str(policies), "locomotion", "hopper", "medium",
                   "--size", "150"])
    assert len(list((cache / "datasets").glob("hopper-medium-150steps-seed0-*.hdf5"))) == 1
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| hopper-medium |"))
    built = read_d4rl(next((cache / "datasets").glob("hopper-medium-150steps-seed0-*.hdf5")))
    low, high = reference_scores("hopper")
    normalised = 100 * (built.episode_returns.mean() - low) / (high - low)
    assert row.split(" | ")[5] == f"{normalised:.1f}"  # the mean normalised column, D4RL's reference returns
    with pytest.raises(SystemExit, match="--size must be >= 1, got 0"):
        data_cli.main(["--policy-dir", str(policies), "locomotion", "hopper", "medium", "--size", "0"])
    # Without --size the build asks for D4RL's size (not built here: a million steps).
    asked = []
    monkeypatch.setattr(data_cli, "locomotion_dataset", lambda env, level, steps, *a, **k: asked.append(steps) or
                        catalog.locomotion_dataset(env, level, 150, *a, **k))
    data_cli.main(["--cache-dir", str(cache), "--policy-dir", str(policies), "locomotion", "hopper", "medium"])
    assert asked == [1_000_000]


def test_data_info_cli(tmp_path, capsys):
    path = write_d4rl(toy_dataset(), tmp_path / "toy.hdf5")
    data_cli.main(["info", str(path)])
    summary = json.loads(capsys.readouterr().out)
    assert summary["transitions"] == 12 and summary["episodes"] == 3


def test_cache_dir_follows_flag_then_environment(monkeypatch, tmp_path):
    from drwkv.datasets.cache import cache_dir

    monkeypatch.setenv("DRWKV_CACHE", str(tmp_path / "env"))
    assert cache_dir() == tmp_path / "env"
    assert cache_dir(tmp_path / "flag") == tmp_path / "flag"
    monkeypatch.delenv("DRWKV_CACHE")
    assert cache_dir().parts[-2:] == (".cache", "drwkv")


def test_load_policy_reads_report(tmp_path):
    write_policy(tmp_path, "dclaw-T0", random_actor(21, 9), {"evaluation": {"deterministic": {"return_mean": 1}}})
    policy = load_policy("dclaw-T0", tmp_path)
    assert policy.actor.obs_dim == 21 and policy.report["evaluation"]["deterministic"]["return_mean"] == 1
    warnings.simplefilter("error")  # no stray warnings from loading


def test_dclaw_build_from_a_policy_is_deterministic(tmp_path):
    """A D'Claw build from any committed-style policy file (here an untrained 21 -> 9 actor)."""
    write_policy(tmp_path, "dclaw-T0", random_actor(21, 9, seed=4),
                 {"evaluation": {"random": {"return_mean": -700.0}, "deterministic": {"return_mean": 900.0},
                                 "sampled": {"return_mean": 800.0}}})
    first = catalog.dclaw_dataset(0, episodes=3, cache=tmp_path / "cache", policy_dir=tmp_path, batch=2)
    assert first.num_episodes == 3 and first.num_transitions == 120 and first.partial_tail_steps == 0
    np.testing.assert_array_equal(first.episode_lengths, [40, 40, 40])
    assert first.timeouts.sum() == 3 and not first.terminals.any()  # 40-step episodes end by time limit
    assert first.obs_dim == 21 and first.act_dim == 9
    assert first.metadata.env_id == "drwkv/DClawTurnFixed-T0-v1"
    assert (first.metadata.ref_min_score, first.metadata.ref_max_score) == (-700.0, 800.0)
    assert 0.0 <= first.metadata.extra["success_rate"] <= 1.0
    rebuilt = catalog.dclaw_dataset(0, episodes=3, cache=tmp_path / "other", policy_dir=tmp_path, batch=3)
    for key in ("observations", "actions", "rewards", "timeouts"):
        np.testing.assert_array_equal(getattr(rebuilt, key), getattr(first, key), err_msg=key)
    # Episodes differ from each other (per-episode seeds), so the data is not one episode repeated.
    assert not np.array_equal(first.episode(0).actions, first.episode(1).actions)


def test_dclaw_cli_builds_in_worker_processes(tmp_path):
    write_policy(tmp_path, "dclaw-T0", random_actor(21, 9, seed=4), {})
    data_cli.main(["--policy-dir", str(tmp_path), "--cache-dir", str(tmp_path / "a"), "dclaw", "--valves", "0",
                   "--episodes", "2", "--workers", "2"])
    (built,) = (tmp_path / "a" / "datasets").glob("dclaw-T0-expert-2ep-seed0-*.hdf5")
    in_process = catalog.dclaw_dataset(0, episodes=2, cache=tmp_path / "b", policy_dir=tmp_path)
    np.testing.assert_array_equal(read_d4rl(built).actions, in_process.actions)


# --- the committed policies' packs ----------------------------------------------------------------------
def _actor(seed: int, obs_dim: int = 5) -> SquashedGaussianActor:
    rng = np.random.default_rng(seed)

    def layer(n_out, n_in):
        return rng.normal(size=(n_out, n_in)).astype(np.float32), rng.normal(size=n_out).astype(np.float32)

    return SquashedGaussianActor(hidden=(layer(8, obs_dim),), mean=layer(2, 8), log_std=layer(2, 8),
                                 action_low=-np.ones(2, np.float32), action_high=np.ones(2, np.float32))


def test_policy_packs_store_every_actor_exactly_once_and_compactly(tmp_path):
    from drwkv.datasets import policy_store

    first = _actor(0)
    nudged = SquashedGaussianActor(hidden=((first.hidden[0][0] * 1.001, first.hidden[0][1]),), mean=first.mean,
                                   log_std=first.log_std, action_low=first.action_low, action_high=first.action_high)
    actors = {"env-medium-snapshot-00000100": first, "env-medium-snapshot-00000200": nudged,
              "env-medium": nudged, "env-expert": _actor(1), "other-expert": _actor(2, obs_dim=3)}
    policy_store.save_actors(actors, tmp_path)
    assert sorted(p.name for p in (tmp_path / "actors").iterdir()) == ["env.npz", "other.npz"]
    for name, actor in actors.items():  # bit for bit, so dataset builds and their cache keys do not change
        loaded = policy_store.load_actor(name, tmp_path)
        assert loaded.fingerprint() == actor.fingerprint()
        assert all(np.array_equal(a.view(np.uint32), b.view(np.uint32))
                   for a, b in zip(loaded.arrays().values(), actor.arrays().values()))
    with np.load(tmp_path / "actors" / "env.npz") as data:  # an ordinary npz
        index = json.loads(str(data["index"]))
    assert index["env-medium"] == {"same_as": "env-medium-snapshot-00000200"}
    assert index["env-medium-snapshot-00000200"]["base"] == "env-medium-snapshot-00000100"
    assert index["env-expert"]["base"] is None
    # Same actors, same bytes (git sees no change); a rewrite with one actor fewer drops it.
    before = (tmp_path / "actors" / "env.npz").read_bytes()
    policy_store.save_actors({"env-expert": actors["env-expert"]}, tmp_path)
    assert (tmp_path / "actors" / "env.npz").read_bytes() == before
    policy_store.save_actors({}, tmp_path, remove=("env-medium-snapshot-00000100",))
    assert policy_store.actor_names(tmp_path) == ["env-expert", "env-medium", "env-medium-snapshot-00000200",
                                                  "other-expert"]
    assert policy_store.load_actor("env-medium-snapshot-00000200", tmp_path).fingerprint() == nudged.fingerprint()
    # A loose file is read first, and saving the name into its pack removes the loose file.
    _actor(3).save(tmp_path / "env-expert.npz")
    assert policy_store.load_actor("env-expert", tmp_path).fingerprint() == _actor(3).fingerprint()
    policy_store.save_actor("env-expert", _actor(4), tmp_path)
    assert not (tmp_path / "env-expert.npz").exists()
    assert policy_store.load_actor("env-expert", tmp_path).fingerprint() == _actor(4).fingerprint()
    with pytest.raises(FileNotFoundError, match="no actor 'env-random'"):
        policy_store.load_actor("env-random", tmp_path)


def test_every_committed_report_has_its_actor_and_no_checkpoint_is_packaged():
    from drwkv.datasets import policy_store
    from drwkv.datasets.registry import POLICY_DIR

    reports = {p.stem: json.loads(p.read_text()) for p in POLICY_DIR.glob("*.json")}
    names = policy_store.actor_names()
    for name, report in reports.items():
        assert policy_store.load_actor(name).fingerprint() == report["actor_sha256"], name
        for snapshot in report.get("snapshots", []):
            assert snapshot["policy"] in names
    assert len(names) == len(reports) + sum(len(r.get("snapshots", [])) for r in reports.values())
    assert sorted(p.name for p in POLICY_DIR.iterdir() if not p.name.endswith(".json")) == ["actors"]


def test_data_list_folds_snapshots_and_its_table_rows_match_the_header(tmp_path, capsys):
    import drwkv.data

    assert drwkv.data.main is data_cli.main  # `python -m drwkv.data` is the datasets' command line
    catalog.dclaw_dataset(0, episodes=1, cache=tmp_path, batch=1)
    assert data_cli.main(["--cache-dir", str(tmp_path), "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    families = lines[1:lines.index(next(line for line in lines if line.startswith("cached datasets")))]
    assert lines[0] == "committed policies:" and len(families) == 4  # one line per family
    assert "  hopper: expert, medium, medium-snapshot-* (18)" in families
    assert families[0] == "  dclaw: " + ", ".join(f"T{k}" for k in range(10))
    table = [line for line in lines if line.startswith("|")]
    assert len(table) == 3 and len({line.count("|") for line in table}) == 1
