"""Every config under configs/ resolves against the installed plugins (no stale keys)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gsg_core.config import load_run_config

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_config_resolves(path):
    cfg = load_run_config(path)
    assert cfg.source.type and cfg.renderer.type


def test_the_default_run_is_the_synthetic_config():
    default = load_run_config(None)
    shipped = load_run_config(CONFIGS[0].parent / "synthetic.yaml")
    for section in ("source", "detector", "segmenter", "embedder", "renderer", "llm"):
        assert getattr(default, section) == getattr(shipped, section), section
