"""The per-frame mapping loop (issue: incremental object-centric mapping).

Only the configuration lives here so far; the loop is built on it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class MappingConfig:
    """Mapping parameters; defaults are the DynamicGSG paper's values."""

    visible_pixels: int = 200
    """delta_pix: an object is visible in a view if it owns more than this many rendered pixels."""
    sim_threshold: float = 0.55
    """delta_sim: a detection whose best association score is below this starts a new object."""
    w_geo: float = 0.5
    """Weight of the mask IoU in the association score (the semantic weight is 1 - w_geo)."""
    silhouette_threshold: float = 0.5
    """Pixels whose rendered silhouette is below this get new Gaussians."""
    depth_error_factor: float = 50.0
    """New geometry in front: |D_obs - D_rend| > this x median depth error."""
    w_color: float = 0.5
    """Weight of the colour loss."""
    w_depth: float = 1.0
    """Weight of the depth loss."""
    w_feature: float = 0.5
    """Weight of the instance-feature loss."""
    seed: int = 0
    """Random seed for subsampling and keyframe choice."""
