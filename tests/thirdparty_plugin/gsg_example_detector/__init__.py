"""A tiny third-party detector plugin: every connected region of strongly red pixels is a 'red thing'.

It registers exactly like gsg's built-in plugins: a ``gsg`` entry point pointing at this module,
whose ``gsg_register_detectors`` hook returns a PluginSpec. It also shows a run-phase hook:
``gsg_frame_done`` appends one line per mapped frame to the file named by $GSG_EXAMPLE_FRAME_LOG.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from gsg_core import hookimpl
from gsg_core.registry import PluginSpec
from gsg_core.types import Detection, Frame


@dataclass
class RedConfig:
    """Options of the red-region detector."""

    min_area: int = 20
    """Smallest region, in pixels, that counts as a detection."""
    label: str = "red thing"
    """Label given to every detection."""


class RedRegionDetector:
    def __init__(self, cfg: RedConfig) -> None:
        self.cfg = cfg

    def detect(self, frame: Frame) -> list[Detection]:
        rgb = frame.rgb.astype(np.int32)
        red = (rgb[..., 0] > 150) & (rgb[..., 1] < 90) & (rgb[..., 2] < 90)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(red.astype(np.uint8), connectivity=4)
        out = []
        for i in range(1, n):
            x, y, w, h, area = stats[i]
            if area >= self.cfg.min_area:
                out.append(
                    Detection(
                        box=np.array([x, y, x + w, y + h]),
                        label=self.cfg.label,
                        score=1.0,
                        mask=labels == i,
                    )
                )
        return out


@hookimpl
def gsg_register_detectors():
    return [
        PluginSpec(
            "example_red",
            "detector",
            RedConfig,
            RedRegionDetector,
            "example third-party detector: connected regions of red pixels",
        )
    ]


@hookimpl
def gsg_frame_done(frame_index: int, n_gaussians: int, n_objects: int) -> None:
    path = os.environ.get("GSG_EXAMPLE_FRAME_LOG")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"{frame_index} {n_gaussians} {n_objects}\n")
