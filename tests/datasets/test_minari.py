"""Reading datasets written by the real ``minari`` package (a test dependency; drwkv reads without it).

The datasets are small (a few short Hopper episodes with random actions, a few blank image frames) and
are made once per module.
"""
import json
import warnings

import gymnasium as gym
import h5py
import numpy as np
import pytest

from drwkv.datasets import DatasetError, read_minari

minari = pytest.importorskip("minari", reason="minari[create,hdf5] is in requirements-test.txt")
from minari.data_collector import EpisodeBuffer  # noqa: E402

AUTHORSHIP = dict(author="drwkv tests", author_email="tests@example.org", code_permalink="tests/datasets/test_minari.py",
                  algorithm_name="uniform random", description="a test dataset")


def _collect(dataset_id, env, episodes, seed=0):
    collector = minari.DataCollector(env)
    collector.action_space.seed(seed)
    for episode in range(episodes):
        collector.reset(seed=seed + episode)
        while True:
            *_, terminated, truncated, _ = collector.step(collector.action_space.sample())
            if terminated or truncated:
                break
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        collector.create_dataset(dataset_id, eval_env=None, **AUTHORSHIP)
    collector.close()


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    """MINARI_DATASETS_PATH with three datasets: plain Hopper, Hopper with recorded kwargs, images."""
    root = tmp_path_factory.mktemp("minari")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root))
        # Random actions topple Hopper within the 40-step limit in some episodes, not in others.
        _collect("test/hopper/plain-v0", gym.make("Hopper-v5", max_episode_steps=40), episodes=6)
        _collect("test/hopper/kwargs-v0", gym.make("Hopper-v5", max_episode_steps=40,
                                                   exclude_current_positions_from_observation=False), episodes=4)
        frames = gym.spaces.Box(0, 255, (32, 32, 3), np.uint8)
        buffers = [EpisodeBuffer(observations=np.zeros((6, 32, 32, 3), np.uint8),
                                 actions=np.zeros((5, 2), np.float32), rewards=[0.0] * 5,
                                 terminations=[False] * 4 + [True], truncations=[False] * 5) for _ in range(2)]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            minari.create_dataset_from_buffers("test/images-v0", buffers, observation_space=frames,
                                               action_space=gym.spaces.Box(-1, 1, (2,), np.float32), **AUTHORSHIP)
        yield root


def _load(root, dataset_id):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root))
        return minari.load_dataset(dataset_id)


@pytest.mark.parametrize("dataset_id", ["test/hopper/plain-v0", "test/hopper/kwargs-v0"])
def test_read_minari_matches_minari_episode_by_episode(minari_root, dataset_id):
    ours = read_minari(minari_root / dataset_id)
    theirs = list(_load(minari_root, dataset_id).iterate_episodes())
    assert ours.num_episodes == len(theirs)
    flags = set()
    for index, episode in enumerate(theirs):
        mine = ours.episode(index)
        np.testing.assert_allclose(mine.observations, episode.observations[:-1], rtol=1e-6)
        start, length = int(ours.episode_starts[index]), mine.length
        np.testing.assert_allclose(ours.next_observations[start:start + length], episode.observations[1:], rtol=1e-6)
        np.testing.assert_array_equal(mine.actions, episode.actions)
        np.testing.assert_allclose(mine.rewards, episode.rewards, rtol=1e-6)
        np.testing.assert_array_equal(mine.terminals, episode.terminations)
        np.testing.assert_array_equal(mine.timeouts, episode.truncations)
        flags.add("terminated" if episode.terminations[-1] else "truncated")
    assert flags == {"terminated", "truncated"}, "the fixture should hold both kinds of episode end"


def test_read_minari_keeps_the_recorded_environment(minari_root, tmp_path):
    plain = read_minari(minari_root / "test/hopper/plain-v0")
    assert plain.metadata.env_id == "Hopper-v5" and plain.obs_dim == 11
    assert plain.metadata.env_make_kwargs() == {"max_episode_steps": 40}
    dataset = read_minari(minari_root / "test/hopper/kwargs-v0")
    meta = dataset.metadata
    assert dataset.obs_dim == 12  # the x position is kept: not Hopper-v5's default 11
    assert meta.env_kwargs == {"exclude_current_positions_from_observation": False}
    assert meta.max_episode_steps == 40
    assert meta.env_description() == \
        "Hopper-v5(exclude_current_positions_from_observation=False, max_episode_steps=40)"
    env = gym.make(meta.env_id, **meta.env_make_kwargs())  # what evaluation builds
    try:
        assert env.observation_space.shape == (12,) and env.spec.max_episode_steps == 40
    finally:
        env.close()
    # Converting to D4RL's layout keeps the recorded environment.
    from drwkv.datasets import read_d4rl, write_d4rl

    converted = read_d4rl(write_d4rl(dataset, tmp_path / "kwargs.hdf5")).metadata
    assert (converted.env_kwargs, converted.max_episode_steps) == (meta.env_kwargs, 40)
    # minari itself rebuilds the same environment.
    theirs = _load(minari_root, "test/hopper/kwargs-v0").recover_environment()
    assert theirs.spec.kwargs == {**theirs.spec.kwargs, **meta.env_kwargs}
    assert theirs.spec.max_episode_steps == 40
    theirs.close()


def test_read_minari_expands_home(minari_root, monkeypatch):
    monkeypatch.setenv("HOME", str(minari_root))
    assert read_minari("~/test/hopper/plain-v0").num_episodes == 6


def test_image_observations_are_refused_not_read_as_bytes(minari_root):
    path = minari_root / "test/images-v0"
    with h5py.File(path / "data" / "main_data.hdf5") as file:
        stored = file["episode_0"]["observations"]
        assert stored.dtype == np.uint8 and stored.ndim == 2 and tuple(stored[0, :3]) == (255, 216, 255)  # JPEG
    with pytest.raises(DatasetError, match=r"observations are Box 32x32x3 uint8 images \(JPEG-encoded\); "
                                           "image observations are not supported yet"):
        read_minari(path)
    # Without the observation space in the metadata, the JPEG bytes themselves give it away.
    meta_path = path / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta.pop("observation_space")
    meta["env_spec"] = json.dumps({"id": "Hopper-v5"})
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="JPEG-encoded images"):
        read_minari(path)


def test_dataset_without_env_spec_names_no_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    rng = np.random.default_rng(0)
    buffers = [EpisodeBuffer(observations=rng.standard_normal((5, 11)), actions=rng.uniform(-1, 1, (4, 3)),
                             rewards=list(rng.standard_normal(4)), terminations=[False] * 3 + [True],
                             truncations=[False] * 4)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            "test/nospec-v0", buffers, observation_space=gym.spaces.Box(-np.inf, np.inf, (11,), np.float64),
            action_space=gym.spaces.Box(-1, 1, (3,), np.float32), **AUTHORSHIP)
    with pytest.raises(DatasetError, match="names no environment.*--env-id"):
        read_minari(tmp_path / "test/nospec-v0")
    dataset = read_minari(tmp_path / "test/nospec-v0", env_id="Hopper-v5")
    assert dataset.metadata.env_id == "Hopper-v5" and dataset.metadata.name == "test/nospec-v0"
    from drwkv.training.datasets import open_dataset  # the path --env-id takes in drwkv.train

    assert open_dataset(str(tmp_path / "test/nospec-v0"), env_id="Hopper-v5").metadata.env_id == "Hopper-v5"
    with pytest.raises(ValueError, match="--env-id applies to dataset files and folders"):
        open_dataset("hopper-medium", env_id="Hopper-v5")


def test_missing_episode_group_is_refused_like_minari(minari_root, tmp_path):
    import shutil

    path = tmp_path / "gap"
    shutil.copytree(minari_root / "test/hopper/plain-v0", path)
    with h5py.File(path / "data" / "main_data.hdf5", "a") as file:
        removed = int(file["episode_2"].attrs["total_steps"])
        del file["episode_2"]
    meta = json.loads((path / "data" / "metadata.json").read_text())
    meta["total_episodes"] -= 1
    meta["total_steps"] -= removed  # consistent totals: only the ids show the gap
    (path / "data" / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="episode ids are not contiguous: missing episode_2 of episode_0 .. "
                                           "episode_5"):
        read_minari(path)


def test_arrow_format_is_refused_clearly(minari_root, tmp_path):
    import shutil

    path = tmp_path / "arrow"
    shutil.copytree(minari_root / "test/hopper/plain-v0", path)
    (path / "data" / "main_data.hdf5").unlink()
    meta = json.loads((path / "data" / "metadata.json").read_text())
    (path / "data" / "metadata.json").write_text(json.dumps({**meta, "data_format": "arrow"}))
    with pytest.raises(DatasetError, match="stored in Minari's 'arrow' format; only the 'hdf5' format"):
        read_minari(path)


def test_training_evaluates_in_the_recorded_environment(minari_root, tmp_path, capsys):
    from drwkv.train import main as train_main
    from drwkv.training import evaluation

    out = tmp_path / "run"
    argv = ["--dataset", str(minari_root / "test/hopper/kwargs-v0"), "--out", str(out), "--kind", "dt",
            "--embed-dim", "16", "--n-layers", "1", "--batch-size", "4", "--updates", "2", "--warmup-steps", "1",
            "--eval-every", "0", "--eval-episodes", "2", "--checkpoint-every", "2", "--log-every", "1",
            "--no-progress", "--no-tensorboard"]
    # Hopper-v5's default observation has 11 numbers; the dataset's 12 used to be refused as another env's.
    assert train_main(argv) == 0
    assert ("evaluated in Hopper-v5(exclude_current_positions_from_observation=False, max_episode_steps=40)"
            in capsys.readouterr().err)
    used = [env for (env_id, kwargs), pool in evaluation._ENV_POOL.items() if env_id == "Hopper-v5"
            and "exclude_current_positions_from_observation" in kwargs for env in pool]
    assert used and all(env.spec.max_episode_steps == 40 and env.observation_space.shape == (12,) for env in used)
