"""``ground_truth`` detector: the oracle. Masks, boxes and labels from the source's instance image.

It reads ``Frame.instance_ids`` and ``Frame.instance_labels`` (the synthetic source, or instances/
next to a Replica-layout dataset) and emits one Detection per object in view, with score 1. It never
passes the ground-truth id on (not in the detection, not in its extras, not in the order, which is
by decreasing mask area), so association is still the pipeline's job.

Realism knobs, all off by default and seeded per frame (the same frame always gets the same
detections): a minimum mask area, dropping detections, confusing a label with a similar one,
eroding or dilating masks, and splitting a mask in two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsg_core.errors import ConfigError
from gsg_core.registry import PluginSpec
from gsg_core.types import Detection, Frame

SIMILAR_LABELS: tuple[tuple[str, ...], ...] = (
    ("table", "desk", "counter"),
    ("cabinet", "shelf"),
    ("sofa", "bed"),
    ("cup", "bowl", "vase", "bottle"),
    ("book", "box", "laptop"),
    ("picture", "window"),
    ("stool", "floor lamp"),
)
"""Groups of labels a detector plausibly confuses."""


@dataclass
class GroundTruthDetectorConfig:
    """Options of the ``ground_truth`` oracle detector."""

    min_area: int = 1
    """Drop objects with fewer visible pixels than this."""
    drop_prob: float = 0.0
    """Probability that a detection is missed."""
    confusion_prob: float = 0.0
    """Probability that a label is replaced by a similar one (SIMILAR_LABELS)."""
    mask_morph: int = 0
    """Pixels of dilation (> 0) or erosion (< 0) of every mask."""
    split_prob: float = 0.0
    """Probability that a mask is cut in two across its longer box side (two detections)."""
    seed: int = 0
    """Seed of the random knobs (combined with the frame index)."""
    score: float = 1.0
    """Score given to every detection."""

    def __post_init__(self) -> None:
        for k in ("drop_prob", "confusion_prob", "split_prob"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"detector.{k}: must be in [0, 1], got {v}")
        if self.min_area < 0:
            raise ConfigError(f"detector.min_area: must be >= 0, got {self.min_area}")


def mask_box(mask: np.ndarray) -> np.ndarray:
    """[4] x0, y0, x1, y1 (exclusive) of a non-empty boolean mask."""
    ys = np.nonzero(mask.any(1))[0]
    xs = np.nonzero(mask.any(0))[0]
    return np.array([xs[0], ys[0], xs[-1] + 1, ys[-1] + 1], dtype=np.float32)


def morph(mask: np.ndarray, px: int) -> np.ndarray:
    """Dilate (px > 0) or erode (px < 0) by |px| pixels with a square structuring element."""
    if px == 0:
        return mask
    import cv2

    k = np.ones((2 * abs(px) + 1, 2 * abs(px) + 1), np.uint8)
    m = mask.astype(np.uint8)
    out = cv2.dilate(m, k) if px > 0 else cv2.erode(m, k)
    return out.astype(bool)


def split_mask(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cut a mask in two halves of about equal area across the longer side of its box."""
    x0, y0, x1, y1 = mask_box(mask).astype(int)
    ys, xs = np.nonzero(mask)
    a, b = mask.copy(), mask.copy()
    if x1 - x0 >= y1 - y0:
        cut = int(np.sort(xs)[len(xs) // 2])
        a[:, cut:] = False
        b[:, :cut] = False
    else:
        cut = int(np.sort(ys)[len(ys) // 2])
        a[cut:, :] = False
        b[:cut, :] = False
    return a, b


def _similar(label: str) -> tuple[str, ...]:
    for g in SIMILAR_LABELS:
        if label in g:
            return tuple(x for x in g if x != label)
    return ()


class GroundTruthDetector:
    """Detections from the instance-id image of a frame."""

    def __init__(self, cfg: GroundTruthDetectorConfig) -> None:
        self.cfg = cfg

    def detect(self, frame: Frame) -> list[Detection]:
        cfg = self.cfg
        if frame.instance_ids is None:
            raise ConfigError(
                f"frame {frame.index} ({frame.name or 'unnamed'}): the ground_truth detector needs "
                "instance ids from the source (the synthetic source, or instances/ beside a "
                "Replica-layout dataset); choose another detector for this source"
            )
        ids = frame.instance_ids
        labels = frame.instance_labels or {}
        rng = np.random.default_rng([cfg.seed, frame.index])
        present, counts = np.unique(ids[ids > 0], return_counts=True)
        out: list[tuple[int, Detection]] = []
        for oid, count in zip(present.tolist(), counts.tolist(), strict=True):
            # draw every random number for every object so that one knob does not shift another
            u_drop, u_conf, u_split = rng.random(3)
            pick = rng.random()
            if count < cfg.min_area or u_drop < cfg.drop_prob:
                continue
            label = labels.get(int(oid))
            if label is None:
                raise ConfigError(
                    f"frame {frame.index} ({frame.name or 'unnamed'}): instance id {oid} has no label "
                    "in instance_labels"
                )
            if u_conf < cfg.confusion_prob:
                alts = _similar(label)
                if alts:
                    label = alts[int(pick * len(alts)) % len(alts)]
            mask = morph(ids == oid, cfg.mask_morph)
            masks = (
                list(split_mask(mask)) if (u_split < cfg.split_prob and mask.sum() >= 2) else [mask]
            )
            for m in masks:
                area = int(m.sum())
                if area == 0 or area < cfg.min_area:
                    continue
                out.append((area, Detection(mask_box(m), label, cfg.score, mask=m)))
        out.sort(key=lambda t: -t[0])
        return [d for _, d in out]


PLUGIN_SPECS = [
    PluginSpec(
        "ground_truth",
        "detector",
        GroundTruthDetectorConfig,
        GroundTruthDetector,
        "oracle: masks and labels from the source's instance ids (never the id itself)",
    ),
]
