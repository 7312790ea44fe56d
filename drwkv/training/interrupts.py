"""Stopping a long run cleanly on Ctrl-C (SIGINT) or SIGTERM.

Inside ``stop_on_signals()`` the first SIGINT or SIGTERM is only recorded; the training loops (the
decision-model ``Trainer``, lifelong learning, the SAC experts) look at ``pending()`` after each update,
write a checkpoint and raise ``Interrupted``. The command-line entry points turn that into one line saying
where the run stopped and which command resumes it, and a non-zero exit status (128 + the signal number,
as a shell reports a process killed by it). A second signal stops at once, with Python's usual
``KeyboardInterrupt``.
"""
from __future__ import annotations

import shlex
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_received: int | None = None
_depth = 0


class Interrupted(Exception):
    """A run stopped by a signal after checkpointing; ``where`` says how far it got."""

    def __init__(self, signum: int, where: str):
        super().__init__(f"stopped by {signal.Signals(signum).name} {where}")
        self.signum, self.where = signum, where

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def report(self, program: str, argv: list[str] | None) -> str:
        """The one line an entry point prints: where it stopped and the command that resumes it."""
        args = sys.argv[1:] if argv is None else argv
        return f"{program}: {self}; checkpoint written; resume with: python -m {program} {shlex.join(args)}".rstrip()


def _record(signum, frame) -> None:
    global _received
    if _received is not None:  # the second signal: stop now
        for sig in SIGNALS:
            signal.signal(sig, signal.default_int_handler if sig == signal.SIGINT else signal.SIG_DFL)
        raise KeyboardInterrupt
    _received = signum
    print(f"\n{signal.Signals(signum).name} received: stopping after the current update "
          "(send it again to stop at once)", file=sys.stderr, flush=True)


def pending() -> int | None:
    """The signal received inside ``stop_on_signals`` and not yet acted on, if any."""
    return _received


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Records SIGINT / SIGTERM instead of raising; nests (the outermost block restores the handlers)."""
    global _received, _depth
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set in the main thread; there, signals act as usual
        return
    previous = {sig: signal.getsignal(sig) for sig in SIGNALS} if _depth == 0 else None
    if _depth == 0:
        _received = None
        for sig in SIGNALS:
            signal.signal(sig, _record)
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if previous is not None:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            _received = None
