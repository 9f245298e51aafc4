"""Trivial perception stages: the ``none`` detector (everything is background) and the ``none``
segmenter (keeps the masks the detector made, e.g. the ground_truth detector's)."""

from __future__ import annotations

from dataclasses import dataclass

from gsg_core.errors import ConfigError
from gsg_core.registry import PluginSpec
from gsg_core.types import Detection, Frame


@dataclass
class NoDetectorConfig:
    """The ``none`` detector has no options."""


class NoDetector:
    """Detects nothing: the map holds geometry and colour only (pure reconstruction)."""

    def detect(self, frame: Frame) -> list[Detection]:
        return []


@dataclass
class KeepMasksConfig:
    """The ``none`` segmenter has no options."""

    require_masks: bool = True
    """Fail when a detection arrives without a mask (a box-only detector needs a real segmenter)."""


class KeepMasks:
    """Passes detections through; each must already carry a mask."""

    def __init__(self, cfg: KeepMasksConfig) -> None:
        self.cfg = cfg

    def segment(self, frame: Frame, detections: list[Detection]) -> list[Detection]:
        if self.cfg.require_masks:
            for d in detections:
                if d.mask is None:
                    raise ConfigError(
                        f"frame {frame.index}: detection '{d.label}' has no mask and segmenter.type "
                        "is 'none'; choose a segmenter (e.g. segmenter.type=sam) or a detector with masks"
                    )
        return detections


PLUGIN_SPECS = [
    PluginSpec(
        "none",
        "detector",
        NoDetectorConfig,
        lambda cfg: NoDetector(),
        "no detections: geometry and colour only, everything is background",
    ),
    PluginSpec(
        "none",
        "segmenter",
        KeepMasksConfig,
        KeepMasks,
        "keep the detector's own masks (for detectors that output masks)",
    ),
]
