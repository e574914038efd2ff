"""Keep freed memory in a sweep worker's heap: the policy's activations are reused, not
re-faulted.

Each policy forward of a 510-row chunk allocates tens of MB of activations; glibc's malloc
serves blocks that large with ``mmap`` and gives them back with ``munmap`` (or trims the
heap), so every step faults fresh zeroed pages in again: ~1 M minor page faults a chunk.
:func:`keep_freed_memory` raises the ``mmap`` threshold to its 32 MiB maximum and the trim
threshold to 1 GiB, so freed blocks stay in the heap and are reused. It changes where
memory comes from, never a value: the records are the same. Measured on the paper's first
observation and action chunks (one process, two alternated rounds each): 7-12 % less CPU
time, page faults down 30-100x (docs/experiments.md). The sweep's worker processes call it
at start; it is not applied to the caller's own process.
"""

from __future__ import annotations

import ctypes
import sys

__all__ = ["keep_freed_memory"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 << 20
"""glibc's upper limit for ``M_MMAP_THRESHOLD`` on 64-bit systems."""
TRIM_THRESHOLD_BYTES = 1 << 30


def keep_freed_memory() -> bool:
    """Set this process's glibc malloc thresholds (module docstring). Returns whether they
    were set (``False`` off Linux or without glibc: nothing changes)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD,
                                                                                      TRIM_THRESHOLD_BYTES))
