"""Read a frame source ahead of the mapping loop in a background thread.

Decoding images, reading a recording or ray casting a synthetic frame then overlaps with the
mapper's work (which leaves part of the CPU idle between its kernels). Items arrive in order; an
error raised by the source reaches the consumer at the position where it happened, and closing
the consumer (``break``, an exception, garbage collection) stops the thread.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_POLL_S = 0.05


class _End:
    """Marks the end of the items (or, with an error, where the source failed)."""

    def __init__(self, error: BaseException | None = None) -> None:
        self.error = error


def _lower_priority() -> None:
    """Run this thread at the lowest CPU priority (Linux: threads have their own nice value).

    The read-ahead should fill the cores the mapper leaves idle, not slow down its parallel
    kernels, whose threads wait for the slowest one.
    """
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    except (AttributeError, OSError):  # not Linux, or not permitted: run at normal priority
        pass


def prefetch(items: Iterable[T], depth: int) -> Iterator[T]:
    """Yield ``items`` in order while a daemon thread reads up to ``depth`` items ahead.

    depth: how many items may wait read but not yet taken; 0 reads them in the caller's thread.
    """
    if depth <= 0:
        yield from items
        return
    ready: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                ready.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        _lower_priority()
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as e:  # handed to the consumer, which re-raises it
            put(_End(e))
            return
        put(_End())

    thread = threading.Thread(target=work, name="gsg-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item = ready.get()
            if isinstance(item, _End):
                if item.error is not None:
                    raise item.error
                return
            yield item
    finally:
        stop.set()
        thread.join(timeout=5.0)
