"""Ray runs the trials: one task per trial with ``cpus_per_trial`` CPUs, a local Ray instance by default or a
cluster at ``address``. A failed trial is resubmitted (it resumes from its checkpoint) up to ``retries``
times, then reported; SIGINT/SIGTERM cancels the running trials and stops, and a later run of the same
sweep resumes them. This is the only module that imports Ray.
"""
from __future__ import annotations

import collections
import signal
import sys
from dataclasses import dataclass
from typing import Any, Callable

from tqdm import tqdm

from drwkv.sweep.commands import Command
from drwkv.sweep.spec import Trial
from drwkv.sweep.trials import error_line, run_trial

STOP_GRACE_S = 5.0  # how long cancelled trials get to end before their workers are killed
POLL_S = 0.25  # how often the scheduling loop wakes to look for a stop request and free capacity


@dataclass
class Outcome:
    status: str  # done | running | failed | interrupted | pending
    error: str = ""
    attempts: int = 0  # attempts made by this session


class _StopRequest:
    """SIGINT/SIGTERM set a flag the scheduling loop polls (a second signal stops at once)."""

    def __init__(self):
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def start_ray(address: str | None, num_cpus: int | None) -> None:
    import ray

    common = dict(log_to_driver=False, logging_level="ERROR", configure_logging=True)
    if address:
        ray.init(address=address, **common)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, **common)


def _capacity(cpus_per_trial: float) -> int:
    """How many trials fit on the cluster now (nodes may join while a sweep runs)."""
    import ray

    node_cpus = [n["Resources"].get("CPU", 0) for n in ray.nodes() if n.get("Alive")]
    if not node_cpus or max(node_cpus) < cpus_per_trial:
        raise ValueError(f"--cpus-per-trial {cpus_per_trial:g}: no Ray node has that many CPUs "
                         f"(nodes have {sorted(node_cpus)})")
    return sum(int(c // cpus_per_trial) for c in node_cpus)


def _record_end(ref, trial: Trial, outcome: Outcome, *, stopping: bool, retries: int, bar) -> bool:
    """Records how a trial's task ended; True if it is to be retried."""
    import ray

    try:
        ray.get(ref)
    except Exception as error:  # the trial's own error (RayTaskError) or a lost worker
        if stopping:
            outcome.status = "interrupted"
            return False
        outcome.error = error_line(error)
        if outcome.attempts <= retries:
            outcome.status = "pending"
            return True
        outcome.status = "failed"
        bar.write(f"trial {trial.name} failed after {outcome.attempts} attempts: {outcome.error}", file=sys.stderr)
        return False
    outcome.status, outcome.error = "done", ""
    bar.update(1)
    return False


def _cancel(running: dict[Any, Trial], outcomes: dict[str, Outcome], bar) -> None:
    """Stops the running trials: a cancel first (a run that checkpoints on KeyboardInterrupt does so), then,
    after STOP_GRACE_S, the workers are killed; either way the trial resumes from its checkpoint."""
    import ray

    bar.write(f"stopping: cancelling {len(running)} running trial(s); they resume from their "
              "checkpoints when the sweep is run again", file=sys.stderr)
    for ref in running:
        ray.cancel(ref)
    _, left = ray.wait(list(running), num_returns=len(running), timeout=STOP_GRACE_S)
    for ref in left:
        ray.cancel(ref, force=True)
    for trial in running.values():
        outcomes[trial.name].status = "interrupted"


def run_trials(command: Command, trials: list[Trial], *, address: str | None = None, num_cpus: int | None = None,
               cpus_per_trial: float = 1, retries: int = 1, progress: bool = True,
               on_change: Callable[[dict[str, Outcome], int], None] | None = None
               ) -> tuple[dict[str, Outcome], int | None]:
    """Runs every unfinished trial; returns each trial's outcome and the signal that stopped the sweep, if any.

    ``on_change(outcomes, capacity)`` is called whenever a trial starts or ends (the sweep rewrites its
    summary there, so the grid's state can be read, and committed, while it runs)."""
    outcomes = {t.name: Outcome("done" if command.finished(t.output_dir) else "pending") for t in trials}
    todo = collections.deque(t for t in trials if outcomes[t.name].status == "pending")
    if not todo:
        return outcomes, None
    import ray

    threads = max(1, int(cpus_per_trial))
    ours = not ray.is_initialized()  # a caller's own Ray session is used as it is, and left running
    if ours:
        start_ray(address, num_cpus)
    # max_calls=1: every trial runs in a fresh worker process, so nothing of one trial (torch's thread
    # settings, the allocator's kept memory, the peak resident set its summary reports) reaches the next.
    task = ray.remote(num_cpus=cpus_per_trial, max_retries=0, max_calls=1)(run_trial)
    running: dict[Any, Trial] = {}
    counts = collections.Counter(o.status for o in outcomes.values())
    bar = tqdm(total=len(trials), file=sys.stderr, initial=counts["done"], desc=f"sweep {command.name}", unit="trial",
               disable=not progress, dynamic_ncols=True)

    def show() -> None:
        statuses = collections.Counter(o.status for o in outcomes.values())
        bar.set_postfix(done=statuses["done"], running=len(running), failed=statuses["failed"],
                        pending=statuses["pending"], refresh=True)

    def changed(capacity: int) -> None:
        if on_change is not None:
            on_change(outcomes, capacity)

    with _StopRequest() as stop:
        try:
            while (todo or running) and stop.signal is None:
                capacity = _capacity(cpus_per_trial)
                started = False
                while todo and len(running) < capacity:
                    trial = todo.popleft()
                    outcomes[trial.name].attempts += 1
                    outcomes[trial.name].status = "running"
                    running[task.options(name=trial.name).remote(command.name, trial.config, threads)] = trial
                    started = True
                show()
                if started:
                    changed(capacity)
                finished, _ = ray.wait(list(running), num_returns=1, timeout=POLL_S)
                for ref in finished:
                    trial = running.pop(ref)
                    if _record_end(ref, trial, outcomes[trial.name], stopping=stop.signal is not None,
                                   retries=retries, bar=bar):
                        todo.append(trial)  # resumes from its checkpoint
                    else:
                        changed(capacity)
            if stop.signal is not None and running:
                _cancel(running, outcomes, bar)
            for outcome in outcomes.values():  # a Ray error on the way out leaves none marked running
                if outcome.status == "running":
                    outcome.status = "interrupted"
        finally:
            show()
            bar.close()
            if ours:
                ray.shutdown()
    for trial in trials:  # a trial cancelled just as it finished counts as done
        if outcomes[trial.name].status == "interrupted" and command.finished(trial.output_dir):
            outcomes[trial.name].status = "done"
    return outcomes, stop.signal
