"""The frame read-ahead: order, errors at their position, stopping the thread, passthrough."""

from __future__ import annotations

import threading
import time

import pytest

from gsg_core.errors import ConfigError, SourceError
from gsg_core.io.prefetch import prefetch
from gsg_core.mapping.mapper import MappingConfig


def _reader_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "gsg-prefetch"]


def _wait_gone(timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not _reader_threads():
            return True
        time.sleep(0.01)
    return False


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_items_arrive_in_order(depth):
    assert list(prefetch(iter(range(50)), depth)) == list(range(50))


def test_reads_ahead_at_most_depth_items():
    read: list[int] = []

    def source():
        for i in range(100):
            read.append(i)
            yield i

    it = prefetch(source(), 3)
    assert next(it) == 0
    time.sleep(0.3)
    # one taken, three waiting in the queue, at most one more held by the blocked thread
    assert 4 <= len(read) <= 5
    it.close()
    assert _wait_gone()


def test_source_error_is_raised_where_it_happened():
    def source():
        yield 0
        yield 1
        raise SourceError("frame 2: corrupt image /data/rgb/2.png")

    got = []
    with pytest.raises(SourceError, match="frame 2: corrupt image"):
        for x in prefetch(source(), 2):
            got.append(x)
    assert got == [0, 1]
    assert _wait_gone()


def test_breaking_out_stops_the_reader_thread():
    def endless():
        i = 0
        while True:
            yield i
            i += 1

    it = prefetch(endless(), 2)
    for x in it:
        if x == 5:
            break
    it.close()
    assert _wait_gone()


def test_depth_zero_reads_in_the_callers_thread():
    seen = []

    def source():
        seen.append(threading.current_thread())
        yield 1

    assert list(prefetch(source(), 0)) == [1]
    assert seen == [threading.current_thread()]


def test_negative_read_ahead_is_a_config_error():
    with pytest.raises(ConfigError, match=r"mapping\.prefetch_frames must be >= 0"):
        MappingConfig(prefetch_frames=-1)
