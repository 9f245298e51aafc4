"""Change detection and the local map/graph update (issue: dynamic updates)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class UpdateConfig:
    """Change-detection parameters."""

    detect_changes: bool = False
    """In ``gsg run``: also detect changes within one long sequence (always on in ``gsg update``)."""
    change_threshold: float = 0.15
    """delta_change: SSIM below this between the rendered object and the observation = changed."""
    frustum_fraction: float = 0.5
    """An object is a candidate when more than this fraction of its Gaussians is in the frustum."""
