"""Perception on single frames: the detector -> segmenter -> mask cleaning -> embedder chain with
each stage timed (used by ``gsg detect`` and ``gsg bench perception``).

The chain cleans the masks (gsg_core.mapping.masks: no overlaps, no small fragments) *before* the
embedder, so that an image embedder sees the final masks. Times are wall-clock per stage, in
milliseconds, with ``time.perf_counter``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gsg_core.config import RunConfig
from gsg_core.errors import SourceError
from gsg_core.mapping.masks import MaskCleanConfig, clean_detections
from gsg_core.pipeline import Perception, build_one
from gsg_core.registry import Registry
from gsg_core.types import Camera, Detection, Frame

STAGES = ("detector", "segmenter", "masks", "embedder", "total")


@dataclass
class TimedResult:
    """One frame through the chain."""

    detections: list[Detection]
    times_ms: dict[str, float]
    """Milliseconds per stage (keys: STAGES)."""


def run_chain(
    perception: Perception, frame: Frame, clean: MaskCleanConfig | None = None
) -> TimedResult:
    """detector -> segmenter -> clean_detections (skipped when ``clean`` is None) -> embedder."""
    t = {s: 0.0 for s in STAGES}
    t0 = time.perf_counter()
    dets = perception.detector.detect(frame)
    t1 = time.perf_counter()
    t["detector"] = (t1 - t0) * 1e3
    if dets:
        dets = perception.segmenter.segment(frame, dets)
        t2 = time.perf_counter()
        t["segmenter"] = (t2 - t1) * 1e3
        if clean is not None:
            dets = clean_detections(dets, clean)
        t3 = time.perf_counter()
        t["masks"] = (t3 - t2) * 1e3
        if dets:
            dets = perception.embedder.embed_detections(frame, dets)
        t["embedder"] = (time.perf_counter() - t3) * 1e3
    t["total"] = (time.perf_counter() - t0) * 1e3
    return TimedResult(dets, t)


def build_perception(config: RunConfig, registry: Registry | None = None) -> Perception:
    """The configured detector, segmenter and embedder (nothing else is built)."""
    return Perception(
        *(build_one(config, s, registry) for s in ("detector", "segmenter", "embedder"))
    )


def clean_config(config: RunConfig) -> MaskCleanConfig:
    """The mask-cleaning options of a run: ``mapping.masks`` where the mapping config has such a
    section, else the defaults."""
    cfg = getattr(config.mapping, "masks", None)
    return cfg if isinstance(cfg, MaskCleanConfig) else MaskCleanConfig()


def frame_from_image(path: str | Path, index: int = 0) -> Frame:
    """A Frame from an image file (RGB from the file, depth all zero = invalid, no pose).

    The camera is a placeholder (fx = fy = the larger side, principal point at the centre):
    perception never reads it.
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise SourceError(f"image not found: {p}")
    bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SourceError(f"cannot read {p} as an image (OpenCV could not decode it)")
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    h, w = rgb.shape[:2]
    f = float(max(w, h))
    cam = Camera(f, f, w / 2.0, h / 2.0, w, h)
    return Frame(index, 0.0, rgb, np.zeros((h, w), np.float32), cam, name=str(p))


def detection_rows(dets: list[Detection]) -> list[dict[str, Any]]:
    """Plain-data summary per detection: label, score, box, mask area, feature norm and size."""
    rows = []
    for d in dets:
        rows.append(
            {
                "label": d.label,
                "score": float(d.score),
                "box": [float(v) for v in d.box],
                "mask_area": int(np.count_nonzero(d.mask)) if d.mask is not None else None,
                "feature_norm": float(np.linalg.norm(d.feature)) if d.feature is not None else None,
                "feature_dim": int(d.feature.shape[0]) if d.feature is not None else None,
            }
        )
    return rows


@dataclass
class PerceptionBench:
    """Latency statistics of the chain over several frames (warm-up frames excluded)."""

    frames: int
    warmup: int
    image_size: tuple[int, int]
    detections_per_frame: float
    stages: dict[str, dict[str, float]] = field(default_factory=dict)
    """stage -> mean_ms, median_ms, p90_ms, max_ms."""

    def to_dict(self) -> dict[str, Any]:
        total = self.stages.get("total", {}).get("mean_ms", 0.0)
        return {
            "frames": self.frames,
            "warmup": self.warmup,
            "image_size": list(self.image_size),
            "detections_per_frame": self.detections_per_frame,
            "fps": 1000.0 / total if total > 0 else None,
            "stages": self.stages,
        }


def _stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    return {
        "mean_ms": float(v.mean()),
        "median_ms": float(statistics.median(values)),
        "p90_ms": float(np.percentile(v, 90)),
        "max_ms": float(v.max()),
    }


def bench_perception(
    perception: Perception,
    frames: Iterable[Frame],
    warmup: int = 1,
    clean: MaskCleanConfig | None = None,
) -> PerceptionBench:
    """Run the chain on every frame; statistics over the frames after the first ``warmup``."""
    times: dict[str, list[float]] = {s: [] for s in STAGES}
    n_dets: list[int] = []
    size = (0, 0)
    seen = 0
    for i, frame in enumerate(frames):
        res = run_chain(perception, frame, clean)
        seen += 1
        size = (frame.camera.width, frame.camera.height)
        if i < warmup:
            continue
        for s in STAGES:
            times[s].append(res.times_ms[s])
        n_dets.append(len(res.detections))
    if not n_dets:
        raise SourceError(
            f"perception benchmark got {seen} frames, needs more than warmup={warmup}"
        )
    return PerceptionBench(
        frames=len(n_dets),
        warmup=min(warmup, seen),
        image_size=size,
        detections_per_frame=float(np.mean(n_dets)),
        stages={s: _stats(times[s]) for s in STAGES},
    )
