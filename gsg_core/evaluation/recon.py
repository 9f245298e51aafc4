"""Reconstruction quality of a map: PSNR, SSIM and depth L1 on training and held-out views.

A map lives in the frame of the poses it was mapped with, so a frame the map mapped is rendered
from that pose (its trajectory.txt), or from the frame's true pose where the two agree (a map made
from true poses). A frame the map did not map (held out) is rendered from its true pose when the
map was made from true poses, else from the source's pose; a frame with no pose in the map's frame
(a held-out frame of a map made from tracked poses without source poses) is skipped and counted in
``no_pose``. PSNR and SSIM compare the rendered colour clamped to [0, 1] with the frame's colour, per
view, then averaged over views (the 3DGS / SplaTAM convention); depth L1 is the mean absolute
difference in metres over pixels with valid observed depth, averaged over views.

Training views are the frames the map was built from (frames seen, not held out, and mapped);
held-out views are the frames the mapper skipped (``mapping.holdout_every``); tracked views are
the frames a keyframe run (``mapping.frames: keyframes``) tracked but did not map, rendered from
their tracked pose: views between the keyframes, never optimised on. LPIPS needs pretrained backbone
weights; it is computed only when the ``lpips`` package and its AlexNet weights are already on disk
(no download, never random weights), otherwise reported as unavailable with the reason.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Collection, Mapping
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


SAME_POSE_TOL = 1e-6
"""A mapped pose within this (max abs difference of the [4,4] entries) of the true pose is the
true pose: the map was made from true poses."""


def view_pose(frame: Frame, mapped: Mapping[int, np.ndarray],
              true_frame: bool = True) -> tuple[np.ndarray | None, str]:  # fmt: skip
    """The pose to evaluate ``frame`` from and its kind (module docstring): ``mapped`` is source
    frame index -> [4,4] pose the map mapped it with; ``true_frame`` says whether the map was made
    from true poses (so true poses of frames it did not map are in its frame). (None, "") when no
    pose in the map's frame is known."""
    gt = frame.gt_pose
    if frame.index in mapped:
        m = mapped[frame.index]
        if gt is not None and np.abs(np.asarray(gt) - m).max() <= SAME_POSE_TOL:
            return gt, "true"
        return m, "mapped"
    if gt is not None and true_frame:
        return gt, "true"
    if frame.pose is not None:
        return frame.pose, "source"
    return None, ""


def made_from_true_poses(mapped: Mapping[int, np.ndarray], frame: Frame) -> bool | None:
    """Whether ``frame`` shows the map was made from true poses: None when it cannot tell (the
    frame was not mapped, or has no true pose)."""
    if frame.index not in mapped or frame.gt_pose is None:
        return None
    return bool(np.abs(np.asarray(frame.gt_pose) - mapped[frame.index]).max() <= SAME_POSE_TOL)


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
            mapped: Mapping[int, np.ndarray], true_frame: bool) -> None:  # fmt: skip
        pose, kind = view_pose(frame, mapped, true_frame)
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
    tracked_only: Collection[int] = (),
) -> dict[str, Any]:
    """Metrics on the training views (every ``train_every``-th of them) and on all held-out views
    among the first ``frames_seen`` frames of ``source``; ``mapped_poses`` (source frame index ->
    [4,4]) are the poses the map mapped its frames with (module docstring); ``tracked_only``
    the source frame indices among them that were tracked but not mapped (scored as
    ``tracked``, not as training views)."""
    from gsg_core.mapping.mapper import is_held_out

    mapped = mapped_poses or {}
    ok, note = lpips_availability()
    model = _lpips_model() if ok else None
    train, held, tracked = _ViewSet(), _ViewSet(), _ViewSet()
    tracked_only = set(tracked_only)
    true_frame = True  # until a mapped frame shows otherwise (they come before held-out ones)
    k = 0
    for f in source:
        if f.index >= frames_seen:
            break
        seen = made_from_true_poses(mapped, f)
        if seen is not None:
            true_frame = seen
        if is_held_out(f.index, holdout_every):
            held.add(renderer, gaussians, f, model, mapped, true_frame)
        elif f.index in tracked_only:
            tracked.add(renderer, gaussians, f, model, mapped, true_frame)
        else:
            if k % max(train_every, 1) == 0:
                train.add(renderer, gaussians, f, model, mapped, true_frame)
            k += 1
    return {
        "train": train.average().to_json(),
        "held_out": held.average().to_json(),
        "tracked": tracked.average().to_json(),
        "lpips_available": ok,
        "lpips_note": note,
    }
