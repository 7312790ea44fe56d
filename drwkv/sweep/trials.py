"""One trial, as a Ray worker runs it: the run command on the trial's config, its output in ``trial.log``.

Resuming is the run command's own: a trial that was interrupted finds its checkpoint in its run
directory and continues from it; the sweep never starts a finished trial at all.
"""
from __future__ import annotations

import contextlib
import datetime
import os
import socket
import traceback
from pathlib import Path
from typing import Any

from drwkv.sweep.commands import get_command

LOG_NAME = "trial.log"


def run_trial(command_name: str, config: Any, threads: int) -> dict[str, Any]:
    """Runs (or resumes) one trial and returns its metrics; everything it prints goes to its trial.log."""
    import torch

    command = get_command(command_name)
    run_dir = Path(config.out)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(threads)
    with open(run_dir / LOG_NAME, "a", buffering=1) as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        started = datetime.datetime.now().isoformat(timespec="seconds")
        print(f"--- {started} on {socket.gethostname()}, Ray node {_node_id()} (pid {os.getpid()}, "
              f"{threads} thread(s)) ---", flush=True)
        try:
            command.run(config)
        except BaseException:
            traceback.print_exc(file=log)
            raise
    return command.metrics(run_dir)


def _node_id() -> str:
    import ray

    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else "none"


def error_line(error: BaseException) -> str:
    """A failed trial's error in one line: the trial's own exception where Ray wraps it."""
    cause = getattr(error, "cause", None) or error
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}".strip()
