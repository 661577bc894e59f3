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
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["fix_mmap_threshold"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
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
