"""What a run says and checks at start-up: the measured time per update with the run's ETA, a batch too large
for the machine's memory, a target return far above anything the dataset holds, episodes longer than the
timestep embedding."""
from __future__ import annotations

import os
import time

import numpy as np

FIRST_MEASURED_UPDATE = 2  # the first update pays one-off costs (allocations, first kernel calls)
MEASURED_UPDATES = 5  # updates timed for the per-update cost
LONG_RUN_S = 2 * 3600  # an ETA above this gets a warning
# Floats an update keeps per token, per layer and embedding channel (activations saved for the backward, their
# gradients, the optimiser's temporaries): a low estimate, so only a batch that cannot fit is refused.
FLOATS_PER_TOKEN_CHANNEL_LAYER = 8
TOKENS_PER_STEP = 3  # return-to-go, state and action
FAR_TARGET_FACTOR = 3.0  # a target return above this multiple of the dataset's best episode gets a warning


def duration(seconds: float) -> str:
    """'45 s', '12 min', '3.4 h' or '11.2 days'."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


class UpdateClock:
    """Times a few updates of this session and, once, says what they cost and when the run will end."""

    def __init__(self, first_step: int, last_step: int):
        self.first_step, self.last_step = first_step, last_step
        self.started: float | None = None
        self.reported = False

    def tick(self, step: int) -> str | None:
        """Called after each update; returns the report line once, after the measured updates."""
        done = step - self.first_step
        if self.reported:
            return None
        if done == FIRST_MEASURED_UPDATE - 1 or self.started is None:
            self.started = time.perf_counter()
            return None
        measured = done - FIRST_MEASURED_UPDATE + 1
        if measured < MEASURED_UPDATES and step < self.last_step:
            return None
        self.reported = True
        per_update = (time.perf_counter() - self.started) / max(measured, 1)
        eta = per_update * (self.last_step - step)
        line = (f"{1000 * per_update:.0f} ms per update (measured over {measured}): {self.last_step - step:,} "
                f"updates left, ETA {duration(eta)} of training, evaluations not included")
        if eta > LONG_RUN_S:
            line += (f"\nwarning: this run will train for about {duration(eta)}; fewer --updates or a smaller "
                     "--batch-size make it shorter (Ctrl-C checkpoints it, the same command resumes it)")
        return line


def far_target_warnings(targets: tuple[float, ...] | list[float], episode_returns: np.ndarray, name: str) -> list[str]:
    """One warning per target above FAR_TARGET_FACTOR x the dataset's best episode return (when that is > 0)."""
    best = float(np.max(episode_returns))
    if best <= 0:
        return []
    return [f"warning: target return {target:,.0f} is {target / best:.1f}x the best episode return in {name} "
            f"({best:,.1f}); the model is conditioned on returns it never saw (--target-returns sets them)"
            for target in targets if target > FAR_TARGET_FACTOR * best]


def available_memory_bytes() -> int | None:
    """The memory the OS can give a process now (MemAvailable), else the physical memory; None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def batch_memory_bytes(config) -> int:
    """A low estimate of one update's memory: the batch's activations, and DT's attention maps."""
    tokens = config.batch_size * config.context_len * TOKENS_PER_STEP
    floats = tokens * config.embed_dim * config.n_layers * FLOATS_PER_TOKEN_CHANNEL_LAYER
    if config.kind == "dt":
        floats += 2 * config.batch_size * config.n_heads * (config.context_len * TOKENS_PER_STEP) ** 2 * config.n_layers
    return 4 * floats


def check_batch_memory(config, available: int | None = None) -> None:
    """Refuses, before any dataset is built, a batch whose update cannot fit in the memory available now."""
    available = available_memory_bytes() if available is None else available
    needed = batch_memory_bytes(config)
    if available is not None and needed > available:
        raise ValueError(f"batch_size {config.batch_size:,} needs at least {needed / 2**30:,.1f} GiB per update "
                         f"(context_len {config.context_len}, embed_dim {config.embed_dim}, n_layers "
                         f"{config.n_layers}); this machine has {available / 2**30:.1f} GiB available: use a "
                         "smaller --batch-size")


def long_episode_note(episode_lengths: np.ndarray, max_ep_len: int, name: str) -> str | None:
    """What a dataset with episodes longer than ``max_ep_len`` means for the model, or None."""
    longest = int(np.max(episode_lengths))
    if longest <= max_ep_len:
        return None
    return (f"note: episodes in {name} run to {longest:,} steps, more than max_ep_len {max_ep_len:,}: their "
            f"steps from {max_ep_len - 1:,} on share the timestep embedding's last row (--max-ep-len {longest} "
            "gives each step its own)")
