"""Camera pose refinement by rendering with the Gaussians fixed (issue: dynamic updates)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class TrackingConfig:
    """Pose refinement parameters."""

    enabled: bool = True
    """Refine poses whose source is odometry or none (ground-truth poses are used as given)."""
    iterations: int = 40
    """Maximum optimisation steps per frame."""
    silhouette_threshold: float = 0.99
    """Only pixels with rendered silhouette above this enter the tracking loss."""
    w_color: float = 0.5
    """Weight of the colour L1 term."""
    w_depth: float = 1.0
    """Weight of the depth L1 term."""
