"""``ground_truth`` detector: the oracle. Masks, boxes and labels from the source's instance image.

It reads ``Frame.instance_ids`` and ``Frame.instance_labels`` (the synthetic source, or instances/
next to a Replica-layout dataset) and emits one Detection per object in view, with score 1. It never
passes the ground-truth id on (not in the detection, not in its extras, not in the order, which is
by decreasing mask area), so association is still the pipeline's job.

Realism knobs, all off by default and seeded per frame (the same frame always gets the same
detections), applied in this order: a minimum mask area; missed detections (``drop_prob``);
merged neighbours (``merge_prob``: two objects whose masks touch reported as one detection);
label confusion with a similar label; dilated or eroded masks (``mask_morph``, varied per
detection by ``morph_jitter``); a mask split in two (``split_prob``). The knobs of the first
release (drop, confusion, split) draw their random numbers from one generator and the merge
and jitter knobs from a second, so switching one of the latter on leaves the others' draws as
they were.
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
    """Pixels of dilation (> 0) or erosion (< 0) of every mask (square structuring element)."""
    morph_jitter: int = 0
    """Each detection's dilation is ``mask_morph`` plus an integer drawn uniformly from
    [-morph_jitter, morph_jitter] (so ``mask_morph: 0, morph_jitter: 2`` mixes masks eroded and
    dilated by up to 2 px); 0 = every mask gets exactly ``mask_morph``."""
    split_prob: float = 0.0
    """Probability that a mask is cut in two across its longer box side (two detections)."""
    merge_prob: float = 0.0
    """Probability that an object is merged with a neighbour: one detection whose mask is the
    union of both masks, with the label of the larger of the two (by visible pixels). A
    neighbour is another detected object whose mask comes within ``merge_gap`` pixels; the
    object picks the neighbour it shares the longest border with, and each object takes part in
    at most one merge per frame (objects visited by decreasing area)."""
    merge_gap: int = 1
    """Pixels (square neighbourhood) within which two masks count as neighbours (>= 1)."""
    seed: int = 0
    """Seed of the random knobs (combined with the frame index)."""
    score: float = 1.0
    """Score given to every detection."""

    def __post_init__(self) -> None:
        for k in ("drop_prob", "confusion_prob", "split_prob", "merge_prob"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"detector.{k}: must be in [0, 1], got {v}")
        if self.min_area < 0:
            raise ConfigError(f"detector.min_area: must be >= 0, got {self.min_area}")
        if self.morph_jitter < 0:
            raise ConfigError(f"detector.morph_jitter: must be >= 0, got {self.morph_jitter}")
        if self.merge_gap < 1:
            raise ConfigError(f"detector.merge_gap: must be >= 1, got {self.merge_gap}")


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


def merge_pairs(
    masks: list[np.ndarray], merge: list[bool], gap: int
) -> list[tuple[int, int]]:
    """Pairs (i, j) of masks to report as one detection: every i with ``merge[i]`` (in list
    order) takes the not yet paired neighbour j (a mask within ``gap`` pixels, square
    neighbourhood) with which it shares the most pixels of ``i`` dilated by ``gap``; masks
    without such a neighbour stay alone."""
    paired: set[int] = set()
    pairs: list[tuple[int, int]] = []
    for i, m in enumerate(masks):
        if not merge[i] or i in paired:
            continue
        grown = morph(m, gap) & ~m
        best, best_n = -1, 0
        for j, o in enumerate(masks):
            if j == i or j in paired:
                continue
            n = int((grown & o).sum())
            if n > best_n:
                best, best_n = j, n
        if best >= 0:
            paired.update((i, best))
            pairs.append((i, best))
    return pairs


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
        rng2 = np.random.default_rng([cfg.seed, frame.index, 1])  # merge and jitter knobs
        present, counts = np.unique(ids[ids > 0], return_counts=True)
        kept: list[tuple[int, int, str, np.ndarray, np.ndarray]] = []
        for oid, count in zip(present.tolist(), counts.tolist(), strict=True):
            # draw every random number for every object so that one knob does not shift another
            u = rng.random(4)  # drop, confusion, split, label pick
            u2 = rng2.random(2)  # merge, morph jitter
            if count < cfg.min_area or u[0] < cfg.drop_prob:
                continue
            label = labels.get(int(oid))
            if label is None:
                raise ConfigError(
                    f"frame {frame.index} ({frame.name or 'unnamed'}): instance id {oid} has no label "
                    "in instance_labels"
                )
            kept.append((count, oid, label, u, u2))
        masks = [ids == k[1] for k in kept]
        by_area = sorted(range(len(kept)), key=lambda i: -kept[i][0])
        pairs = merge_pairs([masks[i] for i in by_area],
                            [kept[i][4][0] < cfg.merge_prob for i in by_area], cfg.merge_gap)
        absorbed: dict[int, int] = {}  # object position -> the position of the one it joins
        for a, b in pairs:
            lead, other = sorted((by_area[a], by_area[b]), key=lambda i: (-kept[i][0], i))
            absorbed[other] = lead
            masks[lead] = masks[lead] | masks[other]
        out: list[tuple[int, Detection]] = []
        for i, (_, _, label, u, u2) in enumerate(kept):
            if i in absorbed:
                continue
            if u[1] < cfg.confusion_prob:
                alts = _similar(label)
                if alts:
                    label = alts[int(u[3] * len(alts)) % len(alts)]
            j = cfg.morph_jitter
            px = cfg.mask_morph + (min(int(u2[1] * (2 * j + 1)), 2 * j) - j if j else 0)
            mask = morph(masks[i], px)
            split = u[2] < cfg.split_prob and mask.sum() >= 2
            for m in list(split_mask(mask)) if split else [mask]:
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
