"""The map as it stands after a frame, for readers in other threads (a server, a viewer).

A :class:`MapSnapshot` never changes after it is taken, so a reader always sees a whole frame's
update. The Gaussians' float parameters are shared with the live map: the mapper and the change
detector replace those tensors and never write into them; the object ids (which change detection
relabels in place) and the object table are copied.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from gsg_core.gaussians import Gaussians, ObjectTable
from gsg_core.types import Camera


@dataclass(frozen=True)
class MapSnapshot:
    """The map after one frame of a run."""

    frame_index: int
    """The frame just mapped."""
    frames_seen: int
    gaussians: Gaussians
    """Read-only: no one writes into these tensors."""
    objects: ObjectTable
    """A copy of the run's object table (categories are set only at the end of a run)."""
    camera: Camera
    """The camera of the frame just mapped."""
    pose: np.ndarray
    """[4,4] float64 camera-to-world pose the frame was mapped with."""


def take_snapshot(gaussians: Gaussians, objects: ObjectTable, *, frame_index: int,
                  frames_seen: int, camera: Camera, pose: np.ndarray) -> MapSnapshot:  # fmt: skip
    """A snapshot of the live map (see the module docstring for what is shared)."""
    g = Gaussians(gaussians.means, gaussians.log_radii, gaussians.opacity_logits,
                  gaussians.colors, gaussians.features, gaussians.object_ids.clone())  # fmt: skip
    return MapSnapshot(frame_index, frames_seen, g, copy.deepcopy(objects), camera,
                       np.array(pose, dtype=np.float64))  # fmt: skip
