"""How a run is put together from its config, the same for single-task and lifelong training.

``assemble_run`` sets the threads, opens the datasets (checking each belongs to its environment), fits
the state normalisers, makes the segment samplers, seeds torch, builds the model and its trainer. The
single-task run is the one-dataset case; lifelong learning passes one dataset per task.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import gymnasium as gym
import numpy as np
import torch

from drwkv.datasets import TrajectoryDataset
from drwkv.models import make_model
from drwkv.training.config import SharedConfig
from drwkv.training.datasets import open_dataset
from drwkv.training.segments import SegmentSampler, StateNormalizer
from drwkv.training.trainer import Trainer

# How states are normalised: "global", one normaliser fitted on all datasets together; "per-task", one per
# dataset; "none", the identity.
NORMALIZATIONS = ("global", "per-task", "none")


@dataclass
class AssembledRun:
    """The parts of a run, one dataset / normaliser / sampler per task (a single-task run has one)."""

    datasets: list[TrajectoryDataset]
    normalizers: list[StateNormalizer]
    samplers: list[SegmentSampler]
    trainer: Trainer


def check_env_matches(dataset: TrajectoryDataset) -> None:
    """The dataset's environment is registered and has the dataset's observation and action sizes."""
    import drwkv  # noqa: F401  (registers the D'Claw environments)

    env_id = dataset.metadata.env_id
    if env_id not in gym.registry:
        raise ValueError(
            f"dataset {dataset.metadata.name!r} names environment {env_id!r}, which is not registered: "
            "name the gymnasium environment it was recorded in with --env-id (drwkv.train), e.g. --env-id Hopper-v5"
        )
    env = gym.make(env_id, **dataset.metadata.env_make_kwargs())  # as recorded: kwargs and time limit
    try:
        obs_shape, act_shape = env.observation_space.shape, env.action_space.shape
        env_length = getattr(env.unwrapped, "length", None)
    finally:
        env.close()
    # A T-maze's length L changes no shape, so it is checked by value (an --env-id drops the recorded L).
    data_length = dataset.metadata.extra.get("corridor_length")
    if data_length is not None and env_length != data_length:
        raise ValueError(
            f"dataset {dataset.metadata.name!r} was recorded in a T-maze of length L = {data_length}, but "
            f"{dataset.metadata.env_description()} has L = {env_length}: build the dataset for L = {env_length} "
            f"(python -m drwkv.data tmaze --length {env_length}) or run in the dataset's maze"
        )
    if obs_shape != (dataset.obs_dim,) or act_shape != (dataset.act_dim,):
        raise ValueError(
            f"dataset {dataset.metadata.name!r} has observations of {dataset.obs_dim} and actions of "
            f"{dataset.act_dim} numbers, but {dataset.metadata.env_description()} has observation shape "
            f"{obs_shape} and action shape "
            f"{act_shape}: the dataset does not belong to this environment"
        )


def fit_normalizers(datasets: Sequence[TrajectoryDataset], normalization: str) -> list[StateNormalizer]:
    if normalization not in NORMALIZATIONS:
        raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {normalization!r}")
    if normalization == "per-task":
        return [StateNormalizer.fit(d.observations) for d in datasets]
    observations = [d.observations for d in datasets]
    shared = StateNormalizer.fit(observations[0] if len(observations) == 1 else np.concatenate(observations),
                                 enabled=normalization == "global")
    return [shared] * len(datasets)


def assemble_run(config: SharedConfig, dataset_names: Sequence[str], normalization: str = "global",
                 env_id: str | None = None) -> AssembledRun:
    """Threads, datasets, normalisers, samplers, seed, model and trainer, in that order (``env_id``: the
    environment of dataset files that name none, see ``open_dataset``).

    The trainer's own sampler is the first dataset's; lifelong learning hands it other batches.
    """
    if config.num_threads:
        torch.set_num_threads(config.num_threads)
    datasets = [open_dataset(name, config.cache_dir, config.dataset_episodes, env_id,
                             progress=config.progress, steps=config.dataset_steps) for name in dataset_names]
    for dataset in datasets:
        check_env_matches(dataset)
    dims = {(d.obs_dim, d.act_dim) for d in datasets}
    if len(dims) != 1:
        raise ValueError(f"the tasks' datasets disagree on (observation, action) sizes: {sorted(dims)}")
    normalizers = fit_normalizers(datasets, normalization)
    samplers = [SegmentSampler(d, config.context_len, config.reward_scale, n, max_timestep=config.max_ep_len - 1,
                               starts=config.segment_starts) for d, n in zip(datasets, normalizers)]
    obs_dim, act_dim = dims.pop()
    torch.manual_seed(config.seed)
    model = make_model(config.kind, obs_dim, act_dim, **config.model_settings())
    trainer = Trainer(model, samplers[0], batch_size=config.batch_size, learning_rate=config.learning_rate,
                      weight_decay=config.weight_decay, betas=config.betas, warmup_steps=config.warmup_steps,
                      grad_clip=config.grad_clip, seed=config.seed, precision=config.precision,
                      loss_normalization=config.loss_normalization, weight_decay_scope=config.weight_decay_scope,
                      state_carry=config.state_carry)
    return AssembledRun(datasets, normalizers, samplers, trainer)
