"""Keeps freed memory in the process for reuse, so large training activations do not page-fault anew.

glibc serves every allocation above its mmap threshold (at most 32 MiB) with a fresh ``mmap`` and gives
it back with ``munmap`` when freed. At K = 200 (B*T = 38,400 tokens) most activations of an RWKV block are
larger than that, so each update re-faults, and the kernel zeroes, every page of them: measured here, a
third of a DRWKV6 update, and why its time grew 11.5x for 10x the tokens. With mmap disabled and trimming
off, freed blocks stay in the heap and the next update reuses them (the usual advice for PyTorch on CPU
is the same thing by another allocator, jemalloc or tcmalloc). Peak memory is unchanged; it is simply
not returned to the system before the process ends.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
_M_MMAP_MAX = -4
_applied = False


def keep_freed_memory() -> bool:
    """Applies the policy once per process (glibc only); returns whether it is in force."""
    global _applied
    if _applied or not sys.platform.startswith("linux"):
        return _applied
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl): leave the allocator as it is
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    # The trim threshold is an int: the largest one keeps up to 2 GiB free at the top of the heap.
    _applied = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _applied
