"""The served map's current state: one :class:`~gsg_core.serve.view.MapView`, swapped atomically.

Readers take the current view under a lock and then work on it without the lock (a view never
changes). Writers (the live listener's indexer, a final reload) publish whole views; a view older
than the one in place is refused, so a slow build of an old snapshot never replaces a newer map.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from gsg_core.serve.view import MapView
from gsg_core.types import Camera

MAX_FRAMES_KEPT = 100_000
"""Frame poses remembered for ``GET /render?frame=K`` (the oldest are forgotten first)."""


class Lru:
    """A bounded map that forgets the least recently used entry first (callers hold a lock)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.items: OrderedDict[Any, Any] = OrderedDict()

    def get(self, key: Any) -> Any:
        if key in self.items:
            self.items.move_to_end(key)
        return self.items.get(key)

    def put(self, key: Any, value: Any) -> Any:
        self.items[key] = value
        self.items.move_to_end(key)
        while len(self.items) > self.size:
            self.items.popitem(last=False)
        return value


@dataclass(frozen=True)
class RunStatus:
    """What the server knows of the run that feeds it."""

    phase: str
    """``serving`` (a saved map, no run), ``mapping`` (a run is under way), ``finished`` or
    ``failed`` (the run ended; the last map stays served)."""
    command: str | None = None
    """``run`` or ``update`` (None: no run)."""
    last_frame: int | None = None
    """The last frame the run mapped."""
    started: float | None = None
    """time.time() when the run started."""


class MapStore:
    """The current view, the run status and the poses of the frames seen (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._view: MapView | None = None
        self._versions = itertools.count(1)
        self._frames = Lru(MAX_FRAMES_KEPT)
        self._status = RunStatus("serving")
        self._changed = threading.Condition(self._lock)

    # -- the view ------------------------------------------------------------------------------
    def next_version(self) -> int:
        """A version number larger than every one handed out before (take it when the state a
        view is built from is taken, so that views of later states get larger numbers)."""
        with self._lock:
            return next(self._versions)

    def publish(self, view: MapView) -> bool:
        """Make ``view`` the current one unless a newer one is in place; True if it was."""
        with self._changed:
            if self._view is not None and view.version <= self._view.version:
                return False
            self._view = view
            self._changed.notify_all()
            return True

    def current(self) -> MapView | None:
        """The view in place (None before the first one)."""
        with self._lock:
            return self._view

    def wait_for(self, version: int, timeout: float) -> MapView | None:
        """The current view once its version is at least ``version`` (None after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while self._view is None or self._view.version < version:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._changed.wait(left)
            return self._view

    # -- frames --------------------------------------------------------------------------------
    def add_frame(self, index: int, pose: np.ndarray, camera: Camera) -> None:
        """Remember frame ``index``'s [4,4] camera-to-world pose and camera."""
        with self._lock:
            self._frames.put(int(index), (np.array(pose, dtype=np.float64), camera))

    def frame(self, index: int) -> tuple[np.ndarray, Camera] | None:
        """(pose [4,4], camera) of frame ``index`` as the run mapped it, or None."""
        with self._lock:
            return self._frames.get(int(index))

    # -- run status ----------------------------------------------------------------------------
    def set_status(self, status: RunStatus) -> None:
        with self._lock:
            self._status = status

    def status(self) -> RunStatus:
        with self._lock:
            return self._status
