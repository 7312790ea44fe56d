"""This process's memory, as the training summaries and benchmarks report it.

Linux only reports a process's peak resident set (``ru_maxrss``) over its whole life, so a training
run's peak is meaningful in a process of its own: ``drwkv.train`` run from the shell, or a sweep trial
(the sweep starts every trial in a fresh worker). The increase over the resident set before the first
update is the training step's own memory (activations, gradients, optimiser state), without the
interpreter, torch and the dataset.
"""
from __future__ import annotations

import resource
from pathlib import Path


def rss_mb() -> float:
    """The resident set now (VmRSS), in MB; NaN where /proc is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def peak_rss_mb() -> float:
    """The largest resident set this process has had, in MB (ru_maxrss is in kB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
