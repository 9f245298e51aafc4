"""Reconstruction quality of a map: PSNR, SSIM and depth L1 on training and held-out views.

Each view is rendered from the frame's true pose (the source's pose where there is no ground
truth). PSNR and SSIM compare the rendered colour clamped to [0, 1] with the frame's colour, per
view, then averaged over views (the 3DGS / SplaTAM convention); depth L1 is the mean absolute
difference in metres over pixels with valid observed depth, averaged over views.

Training views are the frames the map was built from (frames seen and not held out); held-out views
are the frames the mapper skipped (``mapping.holdout_every``). LPIPS needs pretrained backbone
weights; it is computed only when the ``lpips`` package and its AlexNet weights are already on disk
(no download, never random weights), otherwise reported as unavailable with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gsg_core.gaussians import Gaussians
from gsg_core.interfaces import FrameSource
from gsg_core.metrics import psnr, ssim
from gsg_core.rendering import Renderer
from gsg_core.types import Frame


@dataclass
class ViewSetMetrics:
    """Averages over one set of views."""

    n_views: int = 0
    psnr: float = math.nan
    ssim: float = math.nan
    depth_l1: float = math.nan
    """Metres."""
    lpips: float | None = None
    frames: list[int] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"n_views": self.n_views, "psnr": self.psnr, "ssim": self.ssim,
                "depth_l1_m": self.depth_l1, "depth_l1_cm": self.depth_l1 * 100,
                "lpips": self.lpips, "frames": self.frames}  # fmt: skip


def lpips_availability() -> tuple[bool, str]:
    """(usable, reason): the ``lpips`` package and AlexNet weights already on disk."""
    try:
        import lpips  # noqa: F401
    except ImportError:
        return False, "LPIPS unavailable: the 'lpips' package is not installed"
    ckpt = Path(torch.hub.get_dir()) / "checkpoints" / "alexnet-owt-7be5be79.pth"
    if not ckpt.is_file():
        return False, f"LPIPS unavailable: AlexNet weights are not on disk ({ckpt})"
    return True, ""


def _lpips_model() -> Any:
    import lpips

    return lpips.LPIPS(net="alex", pretrained=True, verbose=False).eval()


def view_metrics(
    renderer: Renderer, gaussians: Gaussians, frame: Frame, lpips_model: Any = None
) -> dict[str, float]:
    """psnr, ssim, depth_l1 (and lpips) of one view."""
    pose = frame.gt_pose if frame.gt_pose is not None else frame.pose
    with torch.no_grad():
        out = renderer.render(gaussians, frame.camera, torch.as_tensor(pose, dtype=torch.float32),
                              outputs=frozenset({"color", "depth"}))  # fmt: skip
        gt = torch.from_numpy(np.ascontiguousarray(frame.rgb)).float() / 255.0
        d = torch.from_numpy(frame.depth)
        c = out.color.clamp(0, 1)
        valid = d > 0
        res = {
            "psnr": psnr(c, gt),
            "ssim": float(ssim(c, gt)),
            "depth_l1": float((out.depth - d).abs()[valid].mean()) if valid.any() else math.nan,
        }
        if lpips_model is not None:
            to = lambda x: x.permute(2, 0, 1)[None] * 2 - 1  # noqa: E731
            res["lpips"] = float(lpips_model(to(c), to(gt)))
    return res


def _average(rows: list[dict[str, float]], frames: list[int]) -> ViewSetMetrics:
    if not rows:
        return ViewSetMetrics()
    mean = lambda k: float(np.nanmean([r[k] for r in rows]))  # noqa: E731
    return ViewSetMetrics(len(rows), mean("psnr"), mean("ssim"), mean("depth_l1"),
                          mean("lpips") if "lpips" in rows[0] else None, frames)  # fmt: skip


def evaluate_recon(
    renderer: Renderer,
    gaussians: Gaussians,
    source: FrameSource,
    *,
    frames_seen: int,
    holdout_every: int,
    train_every: int = 1,
) -> dict[str, Any]:
    """Metrics on the training views (every ``train_every``-th of them) and on all held-out views
    among the first ``frames_seen`` frames of ``source``."""
    from gsg_core.mapping.mapper import is_held_out

    ok, note = lpips_availability()
    model = _lpips_model() if ok else None
    train, held, tf, hf = [], [], [], []
    k = 0
    for f in source:
        if f.index >= frames_seen:
            break
        if is_held_out(f.index, holdout_every):
            held.append(view_metrics(renderer, gaussians, f, model))
            hf.append(f.index)
        else:
            if k % max(train_every, 1) == 0:
                train.append(view_metrics(renderer, gaussians, f, model))
                tf.append(f.index)
            k += 1
    return {
        "train": _average(train, tf).to_json(),
        "held_out": _average(held, hf).to_json(),
        "lpips_available": ok,
        "lpips_note": note,
    }
