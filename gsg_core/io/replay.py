"""Frame-source wrappers that time the run loop: when it takes each frame and when it asks for
the next, and a live replay that delivers recorded frames the way a camera does.

- :class:`TimedSource` hands on a source's frames as the loop asks for them and records, per
  frame, when the loop took it and when it came back for the next one (so the span between is
  the loop's work on that frame). Use it with ``mapping.prefetch_frames=0``: a read-ahead thread
  would take the frames early.
- :class:`LiveReplay` plays a list of frames at their recorded times (``Frame.timestamp``, scaled
  by ``speed``) from the moment the loop first asks. A camera keeps one frame waiting: a frame
  that arrives while the loop is busy replaces the waiting one, which is dropped. When the loop
  asks and no frame is waiting, it waits for the next arrival.

Times are seconds of a :class:`Clock` (``time.perf_counter`` by default; tests pass a fake one).
"""

from __future__ import annotations

import bisect
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from gsg_core.errors import SourceError
from gsg_core.interfaces import FrameSource, source_length
from gsg_core.types import Camera, Frame


class Clock(Protocol):
    """Seconds on a monotonic clock, and a way to wait."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """``time.perf_counter`` and ``time.sleep``."""

    def now(self) -> float:
        return time.perf_counter()

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds))


@dataclass
class FrameTiming:
    """When one frame reached the loop (clock seconds)."""

    index: int
    arrived: float
    """When the frame was there to take (a live replay: its arrival; else when it was asked for
    and read)."""
    taken: float
    """When the loop took it."""
    released: float | None = None
    """When the loop asked for the next frame (None: it never did, e.g. it stopped early)."""


@dataclass
class _Record:
    timings: list[FrameTiming] = field(default_factory=list)

    def _hand_on(self, frame: Frame, arrived: float, clock: Clock) -> Iterator[Frame]:
        t = FrameTiming(frame.index, arrived, clock.now())
        self.timings.append(t)
        yield frame
        t.released = clock.now()


class TimedSource(_Record):
    """A frame source whose frames record when the loop took them (module docstring)."""

    def __init__(self, source: FrameSource, clock: Clock | None = None) -> None:
        super().__init__()
        self.source = source
        self.clock = clock or WallClock()

    def __iter__(self) -> Iterator[Frame]:
        for frame in self.source:
            yield from self._hand_on(frame, self.clock.now(), self.clock)

    def __len__(self) -> int:
        n = source_length(self.source)
        return -1 if n is None else n

    @property
    def camera(self) -> Camera:
        return self.source.camera


class LiveReplay(_Record):
    """Recorded frames delivered at their recorded rate, newest first (module docstring).

    frames: in recording order, timestamps non-decreasing; speed: replay rate (1 = as recorded,
    0.5 = half as fast, so twice the time between frames)."""

    def __init__(self, frames: Sequence[Frame], *, speed: float = 1.0,
                 clock: Clock | None = None) -> None:  # fmt: skip
        if not frames:
            raise SourceError("live replay: no frames to replay")
        if not speed > 0:
            raise SourceError(f"live replay: speed must be > 0, got {speed}")
        super().__init__()
        self.frames = list(frames)
        t0 = self.frames[0].timestamp
        self.offsets = [(f.timestamp - t0) / speed for f in self.frames]
        """Arrival of each frame after the start, seconds."""
        if any(b < a for a, b in zip(self.offsets[:-1], self.offsets[1:], strict=True)):
            raise SourceError("live replay: frame timestamps go backwards")
        self.clock = clock or WallClock()
        self.dropped: list[int] = []
        """Indices of the frames replaced by a newer one before the loop took them."""
        self.start: float | None = None
        """Clock time of the first frame's arrival (when the loop first asked)."""

    def __iter__(self) -> Iterator[Frame]:
        clock = self.clock
        start = self.start = clock.now()
        nxt = 0  # first frame neither delivered nor dropped
        while nxt < len(self.frames):
            now = clock.now() - start
            newest = bisect.bisect_right(self.offsets, now) - 1
            if newest < nxt:  # nothing waiting: wait for the next arrival (it has arrived
                # after the sleep, whatever the rounding of clock times; later ones may have too)
                clock.sleep(self.offsets[nxt] - now)
                newest = max(nxt, bisect.bisect_right(self.offsets, clock.now() - start) - 1)
            self.dropped.extend(f.index for f in self.frames[nxt:newest])
            nxt = newest + 1
            yield from self._hand_on(self.frames[newest], start + self.offsets[newest], clock)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def camera(self) -> Camera:
        return self.frames[0].camera
