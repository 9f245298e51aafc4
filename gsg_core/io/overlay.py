"""Detections drawn over an image (masks tinted, boxes, labels), for ``gsg detect --out``."""

from __future__ import annotations

import colorsys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from gsg_core.errors import ConfigError
from gsg_core.io.atomic import atomic_write_bytes
from gsg_core.types import Detection


def palette(i: int) -> tuple[int, int, int]:
    """A distinct, bright RGB colour for index ``i`` (golden-ratio hue steps)."""
    r, g, b = colorsys.hsv_to_rgb((i * 0.618033988749895) % 1.0, 0.75, 1.0)
    return int(r * 255), int(g * 255), int(b * 255)


def draw_detections(
    rgb: np.ndarray, detections: Sequence[Detection], alpha: float = 0.45
) -> np.ndarray:
    """[H,W,3] uint8 copy of ``rgb`` with each mask tinted by ``alpha``, its box outlined and
    'label score' written above the box."""
    out = rgb.astype(np.float32).copy()
    for i, d in enumerate(detections):
        if d.mask is not None and d.mask.shape == rgb.shape[:2]:
            out[d.mask] = (1 - alpha) * out[d.mask] + alpha * np.array(palette(i), np.float32)
    img = np.ascontiguousarray(out.clip(0, 255).astype(np.uint8))
    scale = max(0.35, min(img.shape[:2]) / 800)
    for i, d in enumerate(detections):
        c = palette(i)
        x0, y0, x1, y1 = (int(round(float(v))) for v in d.box)
        cv2.rectangle(img, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), c, 1)
        text = f"{d.label} {d.score:.2f}"
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        ty = max(th + base, y0)
        cv2.rectangle(img, (x0, ty - th - base), (x0 + tw, ty), c, -1)
        cv2.putText(
            img, text, (x0, ty - base), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA
        )
    return img


def save_image(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image atomically; the format follows the suffix (.png, .jpg, ...)."""
    p = Path(path)
    try:
        ok, buf = cv2.imencode(p.suffix or ".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    except cv2.error:
        ok = False
    if not ok:
        raise ConfigError(f"cannot write an image with suffix '{p.suffix}': {p}")
    return atomic_write_bytes(p, buf.tobytes())
