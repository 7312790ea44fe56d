"""The lock on a run folder: one process at a time trains a run (drwkv.train, drwkv.lifelong, experts train).

Two processes writing one folder would interleave their CSV rows and overwrite each other's checkpoints, so
the second is refused with one line naming the first's pid. The lock is an flock on a small file in the
folder, holding the holder's pid: the OS drops it when its process dies, so a killed run leaves no stale lock.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import time
from pathlib import Path

LOCK_FILE = "run.lock"


class RunFolderInUse(ValueError):
    """Another process holds the run folder's lock."""


@contextlib.contextmanager
def run_lock(folder: Path, what: str, hint: str, lock_name: str = LOCK_FILE):
    """Holds ``folder``'s lock (creating the folder) while the block runs; ``RunFolderInUse`` if another
    process holds it: "<what> is already being trained (pid N since ...); <hint>". A folder that holds nothing
    but the lock afterwards (the run failed before writing anything) is removed again."""
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / lock_name
    with open(path, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise RunFolderInUse(f"{what} is already being trained ({holder}); {hint}") from None
        handle.truncate(0)
        handle.write(f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        handle.flush()
        try:
            yield
        finally:
            handle.truncate(0)
            fcntl.flock(handle, fcntl.LOCK_UN)
            if created and [p.name for p in folder.iterdir()] == [lock_name]:
                path.unlink()
                folder.rmdir()


def run_folder_locked(folder: Path, lock_name: str = LOCK_FILE) -> bool:
    """Whether a process holds ``folder``'s lock now (see ``run_lock``)."""
    path = Path(folder) / lock_name
    if not path.is_file():
        return False
    with open(path) as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
    return False
