"""Events for ``GET /events`` (Server-Sent Events): published from any thread, read in the server's
event loop.

Each event has an increasing id. The last :data:`HISTORY` events are kept, so a client that
connects late (or reconnects with ``Last-Event-ID``) is sent what it missed first. A subscriber
that does not keep up loses its oldest queued events, never blocks the publisher.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

HISTORY = 512
"""Events kept for late subscribers."""
QUEUE = 1024
"""Events queued per subscriber before its oldest are dropped."""


def plain(obj: Any) -> Any:
    """``obj`` with numpy values as Python ones and non-finite floats as None (JSON-safe)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [plain(v) for v in (obj.tolist() if isinstance(obj, np.ndarray) else obj)]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


@dataclass(frozen=True)
class Event:
    """One published event."""

    id: int
    kind: str
    """``run_started``, ``frame``, ``map_saved``, ``change``, ``run_finished``."""
    data: dict[str, Any]

    def sse(self) -> str:
        """The event as an SSE message (``id:``, ``event:``, one ``data:`` line of JSON)."""
        return f"id: {self.id}\nevent: {self.kind}\ndata: {json.dumps(self.data)}\n\n"


class Subscription:
    """One client's queue (belongs to the event loop it was made in)."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.queue: asyncio.Queue[Event | None] = asyncio.Queue()
        self.dropped = 0

    def offer(self, ev: Event | None) -> None:
        """Queue ``ev`` (None: the stream ends); runs in the subscriber's loop."""
        if ev is not None and self.queue.qsize() >= QUEUE:
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(ev)


class EventBroadcaster:
    """Fan-out of events to every subscriber, with a short history."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._next = 1
        self._history: deque[Event] = deque(maxlen=HISTORY)
        self._subs: list[Subscription] = []
        self._closed = False

    def publish(self, kind: str, data: dict[str, Any]) -> Event:
        """Send an event to every subscriber (thread-safe, never blocks)."""
        with self._lock:
            ev = Event(self._next, kind, {"time": time.time(), **plain(data)})
            self._next += 1
            self._history.append(ev)
            subs = list(self._subs)
        for sub in subs:
            self._deliver(sub, ev)
        return ev

    def subscribe(self, after: int = 0) -> tuple[Subscription, list[Event]]:
        """A new subscription (call it in the event loop that will read it) and the kept events
        with an id above ``after``, to send first; nothing is lost or doubled between the two."""
        sub = Subscription(asyncio.get_running_loop())
        with self._lock:
            backlog = [e for e in self._history if e.id > after]
            if self._closed:
                sub.offer(None)
            else:
                self._subs.append(sub)
        return sub, backlog

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def subscribers(self) -> int:
        with self._lock:
            return len(self._subs)

    def close(self) -> None:
        """End every stream (the server is stopping); later subscribers get an ended stream."""
        with self._lock:
            self._closed = True
            subs, self._subs = self._subs, []
        for sub in subs:
            self._deliver(sub, None)

    def _deliver(self, sub: Subscription, ev: Event | None) -> None:
        try:
            sub.loop.call_soon_threadsafe(sub.offer, ev)
        except RuntimeError:  # its loop is closed: the client is gone
            self.unsubscribe(sub)
            log.debug("dropped a subscriber whose event loop is closed")
