"""Fix glibc malloc's mmap threshold for a batch run, so stage 1's peak does not creep.

glibc serves an allocation above its mmap threshold with its own ``mmap`` (returned to the
system on free), and below it from a heap arena. The threshold is dynamic: each freed mmapped
block raises it to that block's size (up to 32 MiB), so after the first frame batches are
freed, every later batch (0.9 MB at 160×120, 3.7 MB at 320×240, for 16 frames) comes from the
arenas — which the decode thread allocates and the main thread frees — and fragmentation
there makes the high-water mark rise in steps, transiently, at random chunks: RSS after each
chunk stayed at 619–623 MiB over the 10-minute 160×120 dive while the peak stepped 641 → 686
MiB. With the threshold fixed (``mallopt(M_MMAP_THRESHOLD)``, which also turns the dynamic
adjustment off), the same run's peak stayed at 647 MiB. Only glibc has ``mallopt``; elsewhere
this does nothing.

``keep_freed_memory`` (round 18) is the other way round, for a process that allocates and
frees blocks above glibc's 32 MiB mmap ceiling again and again — XLA:CPU's output of the
Gabor bank's all-K responses, 79 MB a batch of 8 at 640×480, and its scratch: each such block
is a fresh ``mmap`` that the kernel zero-fills page by page at first touch, ≈ 19,000–30,000
page faults and a third of ``filter2d``'s CPU a call (docs/batch.md, "Round 18"). Not used by
``fishtrack run``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["fix_mmap_threshold", "keep_freed_memory"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8
_done: set[int] = set()


def fix_mmap_threshold(threshold_bytes: int) -> bool:
    """Set glibc's mmap and trim thresholds to *threshold_bytes* for this process (once);
    0 leaves malloc alone. Returns whether it was set."""
    if threshold_bytes <= 0 or not sys.platform.startswith("linux"):
        return False
    if threshold_bytes in _done:
        return True
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = bool(mallopt(_M_MMAP_THRESHOLD, int(threshold_bytes))) and bool(
        mallopt(_M_TRIM_THRESHOLD, int(threshold_bytes)))
    if ok:
        _done.add(threshold_bytes)
    return ok


def keep_freed_memory() -> bool:
    """Make glibc keep what the process frees, for the process's lifetime (once; process-wide).

    Three ``mallopt`` settings: no block by ``mmap`` (``M_MMAP_MAX`` 0: every block from the
    heap), no trimming of the heap's free top back to the system (``M_TRIM_THRESHOLD`` at its
    maximum), and one arena for every thread (``M_ARENA_MAX`` 1: a thread's arena other than
    the main one could not hold a block above 64 MiB and would ``mmap`` it anyway). A freed
    block is then reused, already mapped, by the next allocation of its size: ``filter2d`` of
    a batch of 8 frames at 640×480 with 8 filters went from ≈ 27,000 page faults and 137 CPU-ms
    a call to none and 82 (load ≈ 15). The cost: the process's resident memory never falls
    below its high-water mark, and the heap can fragment. Call it before the work starts
    (before JAX's first computation: threads choose their arena at their first allocation).
    Only glibc has ``mallopt``; elsewhere this does nothing and returns False.
    """
    if not sys.platform.startswith("linux"):
        return False
    if "keep" in _done_keep:
        return True
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = all(bool(mallopt(opt, val)) for opt, val in (
        (_M_ARENA_MAX, 1), (_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, 2**31 - 1)))
    if ok:
        _done_keep.add("keep")
    return ok


_done_keep: set[str] = set()
