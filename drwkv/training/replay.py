"""Experience replay buffers for lifelong learning.

An entry is a reference to one K-step training segment, ``(task, episode, offset)``, into the task's
``SegmentSampler``: the buffer holds no copies of data, and a replayed segment is rebuilt exactly as it
was first seen. Three policies:

- ``fifo`` (the paper's text): one buffer of ``capacity`` entries in all. When a task's training ends,
  the buffer is merged with that task's data (every segment start of it, in random order) and the
  oldest entries are dropped first.
- ``per-task-fifo`` (the published code): every update's fresh segments go into a FIFO of ``capacity``
  entries for the current task; a replay of n segments draws n // k from each of the k tasks seen so far
  (the current one included), without replacement within a task.
- ``reservoir``: one buffer of ``capacity`` entries filled by reservoir sampling from every fresh
  segment, so it holds a uniform sample of everything trained on.
"""
from __future__ import annotations

from collections import deque

import numpy as np

POLICIES = ("fifo", "per-task-fifo", "reservoir")


class ReplayBuffer:
    def __init__(self, policy: str, capacity: int):
        if policy not in POLICIES:
            raise ValueError(f"unknown replay policy {policy!r}; choose one of {', '.join(POLICIES)}")
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.policy, self.capacity = policy, capacity
        self.entries: deque | list = deque(maxlen=capacity) if policy == "fifo" else []
        self.per_task: dict[int, deque] = {}
        self.offered = 0  # fresh segments offered so far (reservoir sampling's counter)

    def __len__(self) -> int:
        if self.policy == "per-task-fifo":
            return sum(len(q) for q in self.per_task.values())
        return len(self.entries)

    @property
    def fills_every_update(self) -> bool:
        """Whether every update's fresh segments enter the buffer (``offer``), not only a finished task."""
        return self.policy != "fifo"

    def tasks(self) -> list[int]:
        if self.policy == "per-task-fifo":
            return sorted(t for t, q in self.per_task.items() if q)
        return sorted({int(e[0]) for e in self.entries})

    # --- filling -------------------------------------------------------------------------------------
    def offer(self, task: int, episodes: np.ndarray, offsets: np.ndarray, rng: np.random.Generator) -> None:
        """The fresh segments of one update."""
        if self.policy == "per-task-fifo":
            queue = self.per_task.setdefault(task, deque(maxlen=self.capacity))
            queue.extend((task, int(e), int(o)) for e, o in zip(episodes, offsets))
        elif self.policy == "reservoir":
            for e, o in zip(episodes, offsets):
                self.offered += 1
                if len(self.entries) < self.capacity:
                    self.entries.append((task, int(e), int(o)))
                else:
                    slot = int(rng.integers(0, self.offered))
                    if slot < self.capacity:
                        self.entries[slot] = (task, int(e), int(o))

    def end_task(self, task: int, episode_lengths: np.ndarray, rng: np.random.Generator) -> None:
        """A task's training is over: the paper's buffer is merged with that task's data."""
        if self.policy != "fifo":
            return
        episodes = np.repeat(np.arange(len(episode_lengths)), episode_lengths)
        offsets = np.concatenate([np.arange(n) for n in episode_lengths])
        order = rng.permutation(len(episodes))
        # Only the newest `capacity` survive a merge; skip building the rest.
        for i in order[-self.capacity:]:
            self.entries.append((task, int(episodes[i]), int(offsets[i])))

    # --- drawing -------------------------------------------------------------------------------------
    def sample(self, n: int, rng: np.random.Generator) -> list[tuple[int, int, int]]:
        if n <= 0 or len(self) == 0:
            return []
        if self.policy == "per-task-fifo":
            tasks = self.tasks()
            out = []
            for t in tasks:  # n // k from each task seen (the published code), so up to k - 1 fewer than n
                queue = self.per_task[t]
                for i in rng.choice(len(queue), size=min(n // len(tasks), len(queue)), replace=False):
                    out.append(queue[int(i)])
            return out
        picks = rng.integers(0, len(self.entries), size=n)
        return [self.entries[int(i)] for i in picks]

    # --- checkpoints ---------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"policy": self.policy, "capacity": self.capacity, "entries": list(self.entries),
                "per_task": {t: list(q) for t, q in self.per_task.items()}, "offered": self.offered}

    def load_state_dict(self, state: dict) -> None:
        self.__init__(state["policy"], state["capacity"])
        self.entries.extend(state["entries"])
        for t, q in state["per_task"].items():
            self.per_task[int(t)] = deque(q, maxlen=self.capacity)
        self.offered = state["offered"]
