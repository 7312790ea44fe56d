"""Training segments: K-step windows of trajectories, as a decision model consumes them.

By default trajectories are drawn in proportion to their length (so every step is equally likely to start
a segment) and a segment starts at a uniformly chosen step of its trajectory (CORL's scheme). With
``starts="episode"`` every trajectory is equally likely and every segment starts at its step 0: a task
whose decision depends on the first step (the T-maze's cue) then has it in every segment. A segment
that runs past the end of its trajectory is padded on the right and masked: causal models never let
later (padded) tokens change earlier ones, and the loss ignores them.

Everything per step (normalised state, scaled return-to-go, timestep) is computed once up front, so a
batch is a handful of vectorised numpy gathers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from drwkv.datasets import TrajectoryDataset


@dataclass(frozen=True)
class StateNormalizer:
    """States are fed to models as (s - mean) / std, with std + 1e-6 so constant features stay finite."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, observations: np.ndarray, enabled: bool = True) -> "StateNormalizer":
        dim = observations.shape[1]
        if not enabled:
            return cls(np.zeros(dim, np.float32), np.ones(dim, np.float32))
        obs = observations.astype(np.float64)
        return cls(obs.mean(0).astype(np.float32), (obs.std(0) + 1e-6).astype(np.float32))

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return ((states - self.mean) / self.std).astype(np.float32)

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "StateNormalizer":
        return cls(np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32))


@dataclass
class Batch:
    states: torch.Tensor  # (B, K, state_dim), normalised
    actions: torch.Tensor  # (B, K, act_dim)
    returns_to_go: torch.Tensor  # (B, K), scaled by reward_scale
    timesteps: torch.Tensor  # (B, K) int64, step index within the episode
    padding_mask: torch.Tensor  # (B, K) bool, True where the step is real

    @staticmethod
    def cat(batches: "list[Batch]") -> "Batch":
        if len(batches) == 1:
            return batches[0]
        return Batch(*(torch.cat([getattr(b, f) for b in batches]) for f in
                       ("states", "actions", "returns_to_go", "timesteps", "padding_mask")))


SEGMENT_STARTS = ("uniform", "episode")


class SegmentSampler:
    """Draws batches of K-step segments from the complete episodes of one or more datasets."""

    def __init__(self, datasets: list[TrajectoryDataset] | TrajectoryDataset, context_len: int,
                 reward_scale: float, normalizer: StateNormalizer, max_timestep: int | None = None,
                 starts: str = "uniform"):
        if isinstance(datasets, TrajectoryDataset):
            datasets = [datasets]
        if not datasets:
            raise ValueError("SegmentSampler needs at least one dataset")
        if starts not in SEGMENT_STARTS:
            raise ValueError(f"segment starts must be one of {', '.join(SEGMENT_STARTS)}, got {starts!r}")
        self.context_len, self.starts = context_len, starts
        states, actions, rtg, steps, starts, lengths = [], [], [], [], [], []
        offset = 0
        for data in datasets:
            for e in range(data.num_episodes):
                episode = data.episode(e)
                states.append(normalizer(episode.observations))
                actions.append(episode.actions.astype(np.float32))
                rtg.append((episode.returns_to_go() * reward_scale).astype(np.float32))
                steps.append(np.arange(episode.length, dtype=np.int64))
                starts.append(offset)
                lengths.append(episode.length)
                offset += episode.length
        if offset == 0:
            raise ValueError("SegmentSampler: the datasets hold no complete episode")
        self.states = np.concatenate(states)
        self.actions = np.concatenate(actions)
        self.returns_to_go = np.concatenate(rtg)
        self.timesteps = np.concatenate(steps)
        if max_timestep is not None:
            np.minimum(self.timesteps, max_timestep, out=self.timesteps)
        self.episode_starts = np.asarray(starts, np.int64)
        self.episode_lengths = np.asarray(lengths, np.int64)
        self.episode_probs = self.episode_lengths / self.episode_lengths.sum()

    @property
    def num_steps(self) -> int:
        return int(self.episode_lengths.sum())

    def draw(self, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Episode indices and start offsets within them: in proportion to length and uniform offsets, or
        (``starts="episode"``) uniform episodes from step 0."""
        if self.starts == "episode":
            return rng.integers(0, len(self.episode_lengths), size=batch_size), np.zeros(batch_size, np.int64)
        episodes = rng.choice(len(self.episode_lengths), size=batch_size, p=self.episode_probs)
        return episodes, rng.integers(0, self.episode_lengths[episodes])

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        return self.segments(*self.draw(batch_size, rng))

    def segments(self, episodes: np.ndarray, offsets: np.ndarray) -> Batch:
        """The segments starting at step ``offsets[i]`` of episode ``episodes[i]``."""
        lengths = self.episode_lengths[episodes][:, None]
        local = offsets[:, None] + np.arange(self.context_len)[None, :]
        real = local < lengths
        index = self.episode_starts[episodes][:, None] + np.minimum(local, lengths - 1)
        mask = real[..., None]
        return Batch(
            states=torch.from_numpy(np.where(mask, self.states[index], 0.0).astype(np.float32)),
            actions=torch.from_numpy(np.where(mask, self.actions[index], 0.0).astype(np.float32)),
            returns_to_go=torch.from_numpy(np.where(real, self.returns_to_go[index], 0.0).astype(np.float32)),
            timesteps=torch.from_numpy(np.where(real, self.timesteps[index], 0)),
            padding_mask=torch.from_numpy(real),
        )


class EpisodeLanes:
    """State-carry sampling for truncated backpropagation through time over whole episodes.

    Each of ``batch_size`` lanes (batch rows) walks one episode in consecutive K-step segments; the
    trainer carries each row's detached final state into that row's next segment. A lane that finishes
    its episode starts a new one at step 0 from the zero state. New episodes are drawn uniformly: a lane
    spends ceil(L/K) updates on an episode of L steps, so over a run every step is trained on about
    equally often - the same proportion to episode length as the random-segment sampler. The lanes start
    in that long-run (stationary) regime: the first episode of each lane is drawn in proportion to its
    length and entered at a uniformly chosen segment boundary (from the zero state), so the lanes are out
    of phase and a batch mixes early and late steps from the first update on.

    The lanes draw from the generator the caller passes (the trainer's, saved with its checkpoints) and
    their positions are part of the checkpoint (``state_dict``), so a resumed run continues bit-exactly.
    """

    def __init__(self, sampler: SegmentSampler, batch_size: int, rng: np.random.Generator):
        self.sampler = sampler
        K = sampler.context_len
        self.episodes = rng.choice(len(sampler.episode_lengths), size=batch_size, p=sampler.episode_probs)
        segments = -(-sampler.episode_lengths[self.episodes] // K)  # ceil(L / K)
        self.offsets = rng.integers(0, segments) * K

    def next(self, rng: np.random.Generator) -> tuple[Batch, np.ndarray]:
        """The lanes' current segments, and which of them end their episode (bool (B,)): those rows
        start their next segment from the zero state. Advances the lanes."""
        batch = self.sampler.segments(self.episodes, self.offsets)
        self.offsets = self.offsets + self.sampler.context_len
        ended = self.offsets >= self.sampler.episode_lengths[self.episodes]
        if ended.any():
            self.episodes[ended] = rng.integers(0, len(self.sampler.episode_lengths), size=int(ended.sum()))
            self.offsets[ended] = 0
        return batch, ended

    def state_dict(self) -> dict:
        return {"episodes": self.episodes.tolist(), "offsets": self.offsets.tolist()}

    def load_state_dict(self, state: dict) -> None:
        episodes, offsets = np.asarray(state["episodes"], np.int64), np.asarray(state["offsets"], np.int64)
        if episodes.shape != self.episodes.shape or (episodes >= len(self.sampler.episode_lengths)).any():
            raise ValueError(f"episode lanes: the saved lanes ({episodes.shape[0]} rows) do not fit this sampler "
                             f"({self.episodes.shape[0]} rows, {len(self.sampler.episode_lengths)} episodes)")
        self.episodes, self.offsets = episodes, offsets
