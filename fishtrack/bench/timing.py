"""Timing with the first (compiling) call kept apart, medians of repeats, device sync."""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable, NamedTuple


class Timing(NamedTuple):
    """Seconds of one call: the first call (includes jit compilation), then the repeats."""

    first_s: float
    median_s: float
    min_s: float
    repeats: int


def block_until_ready(out: Any) -> Any:
    """The backends' seam returns host numpy arrays, copied back after the device finished, so
    the clock already includes the device's work; peers run on the host. Kept as the one place
    to add a wait for an asynchronous result."""
    return out


def time_call(fn: Callable[[], Any], *, repeats: int = 5, warmup: int = 1,
              min_seconds: float = 0.0) -> tuple[Timing, Any]:
    """Time ``fn()``: the first call alone (compile + run), ``warmup - 1`` more untimed calls,
    then ``repeats`` timed calls (more while their total stays under ``min_seconds``).

    Returns the timing and the first call's output (for the caller's correctness check)."""
    t0 = time.perf_counter()
    first_out = block_until_ready(fn())
    first = time.perf_counter() - t0
    for _ in range(max(warmup - 1, 0)):
        block_until_ready(fn())
    samples: list[float] = []
    while len(samples) < repeats or sum(samples) < min_seconds:
        t0 = time.perf_counter()
        block_until_ready(fn())
        samples.append(time.perf_counter() - t0)
        if len(samples) >= 50 * max(repeats, 1):
            break
    return Timing(first, statistics.median(samples), min(samples), len(samples)), first_out
