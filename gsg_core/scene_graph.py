"""The multi-layer scene graph (issue: scene graph, LLM classifiers, retrieval)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class GraphConfig:
    """Scene-graph construction parameters."""

    on_height_band: float = 0.3
    """An Ordinary object is 'on' an Asset if its centre is at most this far (m) above the top."""
