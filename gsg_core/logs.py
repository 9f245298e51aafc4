"""Logging and progress for the CLI: logs on stderr, progress bars only on a terminal."""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def setup_logging(verbosity: int) -> None:
    """verbosity: -1 quiet (warnings), 0 info, 1 debug."""
    level = {-1: logging.WARNING, 0: logging.INFO}.get(verbosity, logging.DEBUG)
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s", force=True
    )
    # numba's and onnxruntime's own debug logs drown gsg's at -v
    for noisy in ("numba", "matplotlib", "PIL", "urllib3"):
        logging.getLogger(noisy).setLevel(max(level, logging.WARNING))


def progress(items: Iterable[T], total: int | None = None, desc: str = "") -> Iterator[T]:
    """Iterate with a progress bar (frames done, frames/s, ETA) on stderr when both stdout and
    stderr are terminals and logging is not quieted; otherwise silently."""
    quiet = (
        not (sys.stdout.isatty() and sys.stderr.isatty())
        or logging.getLogger().level > logging.INFO
    )
    if quiet:
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(
        items,
        total=total if total and total > 0 else None,
        desc=desc,
        unit="frame",
        file=sys.stderr,
        dynamic_ncols=True,
    )
