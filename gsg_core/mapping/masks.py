"""Mask post-processing for one frame's detections: no overlaps, no small fragments.

Plain functions on numpy arrays (plus OpenCV's connected components); the mapping loop calls
:func:`clean_detections` on every frame, so everything works inside each mask's bounding box
rather than on the whole image.

Overlap rule (``OverlapRule``):

- ``smaller`` (default): a pixel claimed by several masks goes to the detection whose mask has the
  smallest area (ties: the higher score, then the earlier detection). A box-prompted segmenter
  gives a support (table, shelf) a mask that swallows what stands on it, and the thing on top is
  almost always the smaller mask in the image, so the smaller mask is the one to trust at the
  shared pixels.
- ``score``: the pixel goes to the detection with the higher score (ties: the smaller mask, then
  the earlier detection).

Fragments: after overlaps are resolved, each mask's 8-connected components smaller than
``min_fragment_area`` pixels, or smaller than ``min_fragment_fraction`` of the mask's largest
component, are removed; their pixels belong to no detection (they are not handed to another
mask). A detection whose mask ends smaller than ``min_mask_area`` is dropped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from gsg_core.errors import ShapeError
from gsg_core.types import Detection

OverlapRule = Literal["smaller", "score"]


@dataclass
class MaskCleanConfig:
    """How one frame's masks are made non-overlapping and cleaned (the rules are in the module
    docstring). The paper does not give values; these suit 320x240 to 640x480 frames."""

    overlap_rule: OverlapRule = "smaller"
    """Who gets a pixel claimed by several masks: 'smaller' mask or higher 'score'."""
    min_fragment_area: int = 25
    """Connected pieces of a mask with fewer pixels than this are removed."""
    min_fragment_fraction: float = 0.05
    """Pieces smaller than this fraction of the mask's largest piece are removed."""
    min_mask_area: int = 64
    """Detections whose cleaned mask has fewer pixels than this are dropped."""
    refit_boxes: bool = True
    """Replace each box by the bounding box of its cleaned mask."""

    def __post_init__(self) -> None:
        if self.overlap_rule not in ("smaller", "score"):
            raise ValueError(
                f"overlap_rule must be 'smaller' or 'score', got {self.overlap_rule!r}"
            )
        if self.min_fragment_area < 0 or self.min_mask_area < 0:
            raise ValueError("min_fragment_area and min_mask_area must be >= 0")
        if not 0.0 <= self.min_fragment_fraction <= 1.0:
            raise ValueError(
                f"min_fragment_fraction must be in [0, 1], got {self.min_fragment_fraction}"
            )


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1), x1/y1 exclusive, of the True pixels of a [H,W] bool mask; None if empty."""
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    if w == 0 or h == 0:
        return None
    return x, y, x + w, y + h


def priority_order(areas: Sequence[int], scores: Sequence[float], rule: OverlapRule) -> list[int]:
    """Indices from the highest priority to the lowest under ``rule`` (see the module docstring)."""
    idx = range(len(areas))
    if rule == "smaller":
        return sorted(idx, key=lambda i: (areas[i], -scores[i], i))
    if rule == "score":
        return sorted(idx, key=lambda i: (-scores[i], areas[i], i))
    raise ShapeError(f"unknown overlap rule {rule!r}; use 'smaller' or 'score'")


def resolve_overlaps(
    masks: Sequence[np.ndarray], scores: Sequence[float], rule: OverlapRule = "smaller"
) -> list[np.ndarray]:
    """Make masks disjoint: every pixel keeps at most one owner, chosen by ``rule``.

    masks: N x [H,W] bool. Returns N new [H,W] bool masks; mask i is a subset of input mask i, and
    their union equals the input union.
    """
    if len(masks) != len(scores):
        raise ShapeError(f"{len(masks)} masks but {len(scores)} scores")
    if not masks:
        return []
    shape = masks[0].shape
    for i, m in enumerate(masks):
        if m.shape != shape or m.ndim != 2:
            raise ShapeError(f"mask {i} has shape {m.shape}, expected {shape}")
    masks = [np.ascontiguousarray(m, dtype=bool) for m in masks]
    boxes = [mask_bbox(m) for m in masks]
    areas = [
        int(np.count_nonzero(m[b[1] : b[3], b[0] : b[2]])) if b else 0
        for m, b in zip(masks, boxes, strict=True)
    ]
    order = priority_order(areas, [float(s) for s in scores], rule)
    owner = np.full(shape, -1, dtype=np.int32)
    # paint from the lowest priority to the highest: the last writer owns the pixel
    for i in reversed(order):
        b = boxes[i]
        if b is None:
            continue
        x0, y0, x1, y1 = b
        owner[y0:y1, x0:x1][masks[i][y0:y1, x0:x1]] = i
    out = []
    for i, b in enumerate(boxes):
        m = np.zeros(shape, dtype=bool)
        if b is not None:
            x0, y0, x1, y1 = b
            m[y0:y1, x0:x1] = owner[y0:y1, x0:x1] == i
        out.append(m)
    return out


def remove_fragments(
    mask: np.ndarray, min_area: int = 25, min_fraction: float = 0.05
) -> np.ndarray:
    """Drop 8-connected pieces of ``mask`` [H,W] bool with fewer than ``min_area`` pixels or
    fewer than ``min_fraction`` x the largest piece's pixels. Returns a new [H,W] bool mask."""
    b = mask_bbox(mask)
    out = np.zeros(mask.shape, dtype=bool)
    if b is None:
        return out
    x0, y0, x1, y1 = b
    crop = np.ascontiguousarray(mask[y0:y1, x0:x1]).view(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(crop, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]  # component 0 is the background
    if areas.size == 0:
        return out
    keep_min = max(float(min_area), float(min_fraction) * float(areas.max()))
    keep = np.zeros(n, dtype=bool)
    keep[1:] = areas >= keep_min
    out[y0:y1, x0:x1] = keep[labels]
    return out


def clean_detections(
    detections: Sequence[Detection], cfg: MaskCleanConfig | None = None
) -> list[Detection]:
    """Non-overlapping, fragment-free masks for one frame's detections (rules: module docstring).

    Every detection must carry a mask of the same [H,W]. Returns new Detection objects (inputs are
    not modified), in input order, without the ones whose mask became too small.
    """
    cfg = cfg or MaskCleanConfig()
    for d in detections:
        if d.mask is None:
            raise ShapeError(
                f"detection '{d.label}' has no mask; masks are cleaned after the segmenter"
            )
    masks = resolve_overlaps(
        [d.mask for d in detections], [d.score for d in detections], cfg.overlap_rule
    )
    out = []
    for d, m in zip(detections, masks, strict=True):
        m = remove_fragments(m, cfg.min_fragment_area, cfg.min_fragment_fraction)
        b = mask_bbox(m)
        area = 0 if b is None else int(np.count_nonzero(m[b[1] : b[3], b[0] : b[2]]))
        if area < max(cfg.min_mask_area, 1):
            continue
        box = np.asarray(b, dtype=np.float32) if cfg.refit_boxes else d.box.copy()
        out.append(dataclasses.replace(d, box=box, mask=m, extras=dict(d.extras)))
    return out
