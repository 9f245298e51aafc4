"""Reconstruction quality of a map: PSNR, SSIM and depth L1 on training and held-out views.

Each view is rendered from the frame's true pose; where the source has none, from the pose the map
mapped the frame with (its trajectory.txt: tracked, or the source's), else from the source's pose;
a frame with none of them (a held-out frame of a stream without poses) is skipped and counted in
``no_pose``. PSNR and SSIM compare the rendered colour clamped to [0, 1] with the frame's colour, per
view, then averaged over views (the 3DGS / SplaTAM convention); depth L1 is the mean absolute
difference in metres over pixels with valid observed depth, averaged over views.

Training views are the frames the map was built from (frames seen and not held out); held-out views
are the frames the mapper skipped (``mapping.holdout_every``). LPIPS needs pretrained backbone
weights; it is computed only when the ``lpips`` package and its AlexNet weights are already on disk
(no download, never random weights), otherwise reported as unavailable with the reason.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gsg_core.errors import ShapeError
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
    poses: dict[str, int] = field(default_factory=dict)
    """Views rendered from each kind of pose: ``true``, ``mapped`` (the map's trajectory),
    ``source``."""
    no_pose: list[int] = field(default_factory=list)
    """Frames skipped because no pose of them is known."""

    def to_json(self) -> dict[str, Any]:
        return {"n_views": self.n_views, "psnr": self.psnr, "ssim": self.ssim,
                "depth_l1_m": self.depth_l1, "depth_l1_cm": self.depth_l1 * 100,
                "lpips": self.lpips, "frames": self.frames, "poses": self.poses,
                "no_pose": self.no_pose}  # fmt: skip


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


def view_pose(frame: Frame, mapped: Mapping[int, np.ndarray]) -> tuple[np.ndarray | None, str]:
    """The pose to evaluate ``frame`` from and its kind: the true pose, else the pose the map
    mapped it with (``mapped``: source frame index -> [4,4]), else the source's; (None, "") when
    none is known."""
    if frame.gt_pose is not None:
        return frame.gt_pose, "true"
    if frame.index in mapped:
        return mapped[frame.index], "mapped"
    if frame.pose is not None:
        return frame.pose, "source"
    return None, ""


def view_metrics(
    renderer: Renderer, gaussians: Gaussians, frame: Frame, lpips_model: Any = None,
    pose: np.ndarray | None = None,
) -> dict[str, float]:
    """psnr, ssim, depth_l1 (and lpips) of one view, rendered from ``pose`` (default: the frame's
    true pose, else its source pose); ShapeError naming the frame when it has no pose."""
    if pose is None:
        pose = view_pose(frame, {})[0]
    if pose is None:
        raise ShapeError(f"frame {frame.index} ({frame.name or 'unnamed'}): no pose to render "
                         "it from")  # fmt: skip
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


@dataclass
class _ViewSet:
    """The views of one set as they are evaluated."""

    rows: list[dict[str, float]] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    poses: Counter = field(default_factory=Counter)
    no_pose: list[int] = field(default_factory=list)

    def add(self, renderer: Renderer, gaussians: Gaussians, frame: Frame, model: Any,
            mapped: Mapping[int, np.ndarray]) -> None:  # fmt: skip
        pose, kind = view_pose(frame, mapped)
        if pose is None:
            self.no_pose.append(frame.index)
            return
        self.rows.append(view_metrics(renderer, gaussians, frame, model, pose))
        self.frames.append(frame.index)
        self.poses[kind] += 1

    def average(self) -> ViewSetMetrics:
        rows = self.rows
        out = ViewSetMetrics(poses=dict(self.poses), no_pose=self.no_pose)
        if not rows:
            return out
        mean = lambda k: float(np.nanmean([r[k] for r in rows]))  # noqa: E731
        return replace(out, n_views=len(rows), psnr=mean("psnr"), ssim=mean("ssim"),
                       depth_l1=mean("depth_l1"),
                       lpips=mean("lpips") if "lpips" in rows[0] else None,
                       frames=self.frames)  # fmt: skip


def evaluate_recon(
    renderer: Renderer,
    gaussians: Gaussians,
    source: FrameSource,
    *,
    frames_seen: int,
    holdout_every: int,
    train_every: int = 1,
    mapped_poses: Mapping[int, np.ndarray] | None = None,
) -> dict[str, Any]:
    """Metrics on the training views (every ``train_every``-th of them) and on all held-out views
    among the first ``frames_seen`` frames of ``source``; ``mapped_poses`` (source frame index ->
    [4,4]) are the poses the map mapped its frames with, used where a frame has no true pose."""
    from gsg_core.mapping.mapper import is_held_out

    mapped = mapped_poses or {}
    ok, note = lpips_availability()
    model = _lpips_model() if ok else None
    train, held = _ViewSet(), _ViewSet()
    k = 0
    for f in source:
        if f.index >= frames_seen:
            break
        if is_held_out(f.index, holdout_every):
            held.add(renderer, gaussians, f, model, mapped)
        else:
            if k % max(train_every, 1) == 0:
                train.add(renderer, gaussians, f, model, mapped)
            k += 1
    return {
        "train": train.average().to_json(),
        "held_out": held.average().to_json(),
        "lpips_available": ok,
        "lpips_note": note,
    }
