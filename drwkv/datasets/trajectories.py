"""The in-memory offline dataset: flat per-step arrays plus the episode boundaries found in them.

Every reader (D4RL HDF5, Minari folders) and every builder (D'Claw, locomotion) produces a
``TrajectoryDataset``; the trainer consumes only this type. Arrays are flat, in file order, exactly as
stored (nothing removed); complete episodes are described by ``episode_starts`` / ``episode_lengths`` /
``episode_returns``. Steps after the last episode end (a trailing partial episode, which has no known
return-to-go) stay in the flat arrays but belong to no episode; ``partial_tail_steps`` counts them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np

from drwkv.datasets.validation import DatasetError, check_arrays


@dataclass(frozen=True)
class DatasetMetadata:
    """Where a dataset came from and how to normalise its returns.

    ``ref_min_score`` / ``ref_max_score`` are the random-policy and expert returns used for D4RL's
    normalised score ``100 (R - min) / (max - min)``; ``None`` where no reference is known.
    """

    name: str
    env_id: str
    source: str
    ref_min_score: float | None = None
    ref_max_score: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    # The environment as the dataset recorded it (Minari's env_spec): keyword arguments of its constructor
    # and its time limit. Evaluation rebuilds exactly this environment, not the id's defaults.
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    max_episode_steps: int | None = None

    def env_make_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``gym.make(env_id, ...)`` that rebuild the recorded environment."""
        kwargs = dict(self.env_kwargs)
        if self.max_episode_steps is not None:
            kwargs["max_episode_steps"] = self.max_episode_steps
        return kwargs

    def env_description(self) -> str:
        """``Hopper-v5(exclude_current_positions_from_observation=False, max_episode_steps=40)``."""
        settings = ", ".join(f"{key}={value!r}" for key, value in self.env_make_kwargs().items())
        return f"{self.env_id}({settings})" if settings else self.env_id


@dataclass(frozen=True)
class Episode:
    """Views into one complete episode of a ``TrajectoryDataset`` (no copies)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray

    @property
    def length(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def episode_return(self) -> float:
        return float(self.rewards.sum(dtype=np.float64))

    def returns_to_go(self) -> np.ndarray:
        """Undiscounted return-to-go at every step (what a Decision Transformer conditions on)."""
        return np.cumsum(self.rewards[::-1], dtype=np.float64)[::-1].copy()


@dataclass(frozen=True)
class TrajectoryDataset:
    observations: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, act_dim) float32
    rewards: np.ndarray  # (N,) float32
    terminals: np.ndarray  # (N,) bool: the environment ended the episode (no bootstrap)
    timeouts: np.ndarray  # (N,) bool: the episode was cut off by a time limit
    metadata: DatasetMetadata
    next_observations: np.ndarray | None = None  # (N, obs_dim) float32, when the source has them
    # Derived in __post_init__ from terminals | timeouts:
    episode_starts: np.ndarray = field(init=False)  # (E,) int64
    episode_lengths: np.ndarray = field(init=False)  # (E,) int64
    episode_returns: np.ndarray = field(init=False)  # (E,) float64
    partial_tail_steps: int = field(init=False)

    def __post_init__(self) -> None:
        context = f"dataset {self.metadata.name!r}"
        check_arrays(self.arrays(), context)
        ends = np.flatnonzero(self.terminals | self.timeouts)
        if ends.size == 0:
            raise DatasetError(
                f"{context}: no episode ends ({self.num_transitions} steps, no terminal or timeout set); "
                "there is not one complete episode"
            )
        starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64)
        lengths = (ends + 1 - starts).astype(np.int64)
        # Per-episode sums in float64: float32 cumulative sums drift over 1M-step datasets.
        returns = np.add.reduceat(self.rewards.astype(np.float64), starts)
        object.__setattr__(self, "episode_starts", starts)
        object.__setattr__(self, "episode_lengths", lengths)
        object.__setattr__(self, "episode_returns", returns)
        object.__setattr__(self, "partial_tail_steps", int(self.num_transitions - (ends[-1] + 1)))

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by their D4RL key (``next_observations`` only where present)."""
        arrays = {"observations": self.observations, "actions": self.actions, "rewards": self.rewards,
                  "terminals": self.terminals, "timeouts": self.timeouts}
        if self.next_observations is not None:
            arrays["next_observations"] = self.next_observations
        return arrays

    # --- sizes ---------------------------------------------------------------------------------------
    @property
    def num_transitions(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def num_episodes(self) -> int:
        """Complete episodes only (the trailing partial episode, if any, is not counted here)."""
        return int(self.episode_starts.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    # --- episodes ------------------------------------------------------------------------------------
    def episode(self, index: int) -> Episode:
        if not -self.num_episodes <= index < self.num_episodes:
            raise IndexError(f"episode {index} out of range for {self.num_episodes} complete episodes")
        start = int(self.episode_starts[index])
        stop = start + int(self.episode_lengths[index])
        return Episode(
            observations=self.observations[start:stop],
            actions=self.actions[start:stop],
            rewards=self.rewards[start:stop],
            terminals=self.terminals[start:stop],
            timeouts=self.timeouts[start:stop],
        )

    def episodes(self) -> Iterator[Episode]:
        for index in range(self.num_episodes):
            yield self.episode(index)

    # --- scores --------------------------------------------------------------------------------------
    def normalized_score(self, returns: float | np.ndarray) -> float | np.ndarray:
        """D4RL's normalised score, 100 (R - min) / (max - min), for this dataset's environment."""
        low, high = self.metadata.ref_min_score, self.metadata.ref_max_score
        if low is None or high is None:
            raise ValueError(
                f"dataset {self.metadata.name!r} ({self.metadata.env_id}) has no reference scores; "
                "normalised scores are undefined"
            )
        return 100.0 * (np.asarray(returns, dtype=np.float64) - low) / (high - low)

    def summary(self) -> dict[str, Any]:
        """Numbers for logs and the README's datasets table (returns over complete episodes)."""
        summary = {
            "name": self.metadata.name,
            "env_id": self.metadata.env_id,
            "transitions": self.num_transitions,
            "episodes": self.num_episodes,
            "partial_tail_steps": self.partial_tail_steps,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "return_mean": float(self.episode_returns.mean()),
            "return_std": float(self.episode_returns.std()),
            "return_min": float(self.episode_returns.min()),
            "return_max": float(self.episode_returns.max()),
            "length_mean": float(self.episode_lengths.mean()),
        }
        if self.metadata.ref_min_score is not None and self.metadata.ref_max_score is not None:
            summary["normalized_return_mean"] = float(self.normalized_score(self.episode_returns.mean()))
        return summary

    def with_metadata(self, **changes: Any) -> "TrajectoryDataset":
        return TrajectoryDataset(
            observations=self.observations,
            actions=self.actions,
            rewards=self.rewards,
            terminals=self.terminals,
            timeouts=self.timeouts,
            next_observations=self.next_observations,
            metadata=dataclasses.replace(self.metadata, **changes),
        )


def concatenate(datasets: Sequence[TrajectoryDataset], metadata: DatasetMetadata) -> TrajectoryDataset:
    """Joins datasets end to end (e.g. medium + expert = medium-expert).

    Every part must end on an episode boundary: a partial tail would silently merge with the next
    part's first episode.
    """
    if not datasets:
        raise DatasetError("concatenate: no datasets given")
    for part in datasets:
        if part.partial_tail_steps:
            raise DatasetError(
                f"concatenate: dataset {part.metadata.name!r} ends with a partial episode of "
                f"{part.partial_tail_steps} steps; it would merge into the next dataset's first episode"
            )
        if (part.obs_dim, part.act_dim) != (datasets[0].obs_dim, datasets[0].act_dim):
            raise DatasetError(
                f"concatenate: dataset {part.metadata.name!r} has obs/act dims "
                f"{(part.obs_dim, part.act_dim)}, expected {(datasets[0].obs_dim, datasets[0].act_dim)}"
            )
    has_next = all(part.next_observations is not None for part in datasets)
    return TrajectoryDataset(
        observations=np.concatenate([p.observations for p in datasets]),
        actions=np.concatenate([p.actions for p in datasets]),
        rewards=np.concatenate([p.rewards for p in datasets]),
        terminals=np.concatenate([p.terminals for p in datasets]),
        timeouts=np.concatenate([p.timeouts for p in datasets]),
        next_observations=np.concatenate([p.next_observations for p in datasets]) if has_next else None,
        metadata=metadata,
    )
