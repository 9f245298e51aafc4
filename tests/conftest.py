"""Shared test setup: one torch thread, the shared data folder, small helpers."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture
def shared_dir() -> Path:
    """../shared beside the checkout; tests that need it skip when it is absent."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED


@pytest.fixture
def redkitchen(shared_dir: Path) -> Path:
    p = shared_dir / "data" / "sevenscenes-redkitchen"
    if not p.is_dir():
        pytest.skip("7-Scenes redkitchen frames are not present")
    return p



@pytest.fixture(autouse=True)
def _root_logging_restored():
    """The CLI run in-process points the root logger at this test's captured stderr; take that
    handler off afterwards so a later test does not log into a closed capture file."""
    root = logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    yield
    for h in list(root.handlers):
        if type(h) is logging.StreamHandler and h not in handlers:
            root.removeHandler(h)
    root.setLevel(level)
