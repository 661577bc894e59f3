"""Decode ahead: frame batches from a background thread through a bounded queue.

OpenCV's decoder and the perception stage's XLA program both release the GIL, so a thread
decoding the next batch while the current one is in compute overlaps the two. The queue
holds at most ``depth`` batches, so memory is bounded by ``depth + 1`` batches whatever the
recording's length (``BatchConfig.prefetch_batches``).
"""

from __future__ import annotations

import queue
import threading
from typing import Iterable, Iterator, TypeVar

__all__ = ["prefetch"]

T = TypeVar("T")
_END = object()


class _Failure:
    def __init__(self, exc: BaseException):
        self.exc = exc


def prefetch(items: Iterable[T], depth: int = 2) -> Iterator[T]:
    """Iterate *items* (e.g. ``dive.frames(16)``) produced by a background thread.

    An exception raised while producing is re-raised in the consumer at the point it would
    have come. Closing the iterator early (``break``, an exception in the consumer) stops
    the producer and closes *items* (so a video file is released).
    """
    if depth < 1:
        raise ValueError(f"depth must be >= 1, got {depth}")
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        it = iter(items)
        try:
            for item in it:
                if not put(item):
                    break
            else:
                put(_END)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            put(_Failure(exc))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                try:
                    close()
                except Exception:  # noqa: BLE001 - already finishing
                    pass

    thread = threading.Thread(target=produce, name="fishtrack-decode", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is _END:
                return
            if isinstance(item, _Failure):
                raise item.exc
            yield item
    finally:
        stop.set()
        thread.join(timeout=5.0)
