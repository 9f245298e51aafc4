"""Rendering a saved map for people and for evaluation: pictures of a view, frame lookup.

A view of a mapped frame needs only the map: its trajectory (trajectory.txt, views.json,
trajectory_gt.txt) holds each mapped frame's camera, the pose it was mapped with and its true
pose where the source had one. The source is opened only for frames the map did not map (held
out) or maps saved without a trajectory."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch

from gsg_core.codebook import instance_feature
from gsg_core.errors import ConfigError, MapFormatError, ShapeError, SourceError
from gsg_core.gaussians import Gaussians
from gsg_core.types import Camera, Frame

Mode = Literal["color", "depth", "objects"]


def map_config(map_dir: str | Path, config_path: str | Path | None, overrides: list[str]) -> Any:
    """The RunConfig to use with a saved map: ``config_path`` if given, else the map's own
    resolved config; ``--set`` overrides on top. A renderer recorded in the map that is not
    available here is replaced by ``auto``. A manifest without a config (the map's source is then
    unknown) is a MapFormatError unless ``config_path`` is given."""
    from gsg_core.config import load_run_config
    from gsg_core.io.store import MANIFEST, read_manifest
    from gsg_core.registry import default_registry

    if config_path is not None:
        return load_run_config(config_path, overrides)
    reg = default_registry()
    data = dict(read_manifest(map_dir).config)
    if not data:
        raise MapFormatError(
            f"{Path(map_dir) / MANIFEST}: key 'config' is missing or empty, so the source the map "
            "was built from is unknown; give its run config with -c FILE"
        )
    r = data.get("renderer") or {}
    name = r.get("type", "auto")
    if name != "auto" and (name not in reg.names("renderer")
                           or not reg.get("renderer", name).available().ok):  # fmt: skip
        data["renderer"] = {"type": "auto"}
    return load_run_config(None, overrides, reg, base=data,
                           base_origin=f"{map_dir}/manifest.json")  # fmt: skip


def open_source(config: Any, what: str) -> Any:
    """The configured source, or a SourceError saying that ``what`` (the command) needs it and
    naming the source (type and path) that cannot be opened, e.g. a recording deleted after
    mapping."""
    from gsg_core.pipeline import build_one

    try:
        return build_one(config, "source")
    except (SourceError, OSError) as exc:
        where = f"source.type={config.source.type}"
        path = getattr(config.source.options, "path", None)
        if path is not None:
            where += f", source.path={path}"
        raise SourceError(f"{what} needs the map's source ({where}), which cannot be opened: "
                          f"{exc}; give it with --set source.path=PATH or -c FILE") from None  # fmt: skip


def mapped_poses(saved: Any) -> dict[int, np.ndarray]:
    """Source frame index -> [4,4] pose the map mapped that frame with, for the frames of the
    map's last visit (those of the source in its manifest); empty without a trajectory."""
    traj = saved.trajectory
    if traj is None:
        return {}
    rows = traj.rows(traj.last_visit)
    return {int(traj.frames[r]): traj.poses[r] for r in rows}


def tracked_only_frames(saved: Any) -> set[int]:
    """Source frame indices of the map's last visit that were tracked but not mapped
    (``mapping.frames: keyframes``); empty without a trajectory."""
    traj = saved.trajectory
    if traj is None:
        return set()
    rows = traj.rows(traj.last_visit)
    return {int(traj.frames[r]) for r in rows if not traj.mapped[r]}


def map_camera(saved: Any) -> Camera | None:
    """The camera of the map's last mapped frame (None without a trajectory)."""
    traj = saved.trajectory
    return traj.camera(len(traj) - 1) if traj is not None and len(traj) else None


def map_view(saved: Any, index: int) -> tuple[np.ndarray, Camera, str] | None:
    """Pose, camera and pose kind (``true`` or ``mapped``) of frame ``index`` of the map's last
    visit as the map holds them: the true pose where it stores one, else the pose the frame was
    mapped with; None when the map did not map that frame."""
    traj = saved.trajectory
    row = None if traj is None else traj.row_of_frame(index)
    if row is None:
        return None
    if traj.has_true[row]:
        return traj.true_poses[row], traj.camera(row), "true"
    return traj.poses[row], traj.camera(row), "mapped"


def frame_view(saved: Any, config: Any, index: int) -> tuple[np.ndarray, Camera, str]:
    """Pose, camera and pose kind of frame ``index``: from the map (:func:`map_view`), else from
    frame ``index`` of the source (its true pose, else its own; kind ``true`` or ``source``).
    ConfigError when neither has a pose."""
    view = map_view(saved, index)
    if view is not None:
        return view
    source = open_source(config, f"gsg render --frame {index} (a frame the map did not map)")
    frame = frame_at(source, index)
    if frame.gt_pose is not None:
        return frame.gt_pose, frame.camera, "true"
    if frame.pose is None:
        raise ConfigError(f"frame {index}: the map did not map it and the source has no pose "
                          "for it; use --pose FILE")  # fmt: skip
    return frame.pose, frame.camera, "source"


def frames_at(source: Any, indices: set[int] | None = None) -> Iterator[Frame]:
    """Frames of ``source`` with these indices (all when None), in stream order."""
    last = max(indices) if indices else None
    for f in source:
        if indices is None or f.index in indices:
            yield f
        if last is not None and f.index >= last:
            return


def frame_at(source: Any, index: int) -> Frame:
    """Frame ``index`` of a source (SourceError when the stream is shorter)."""
    if hasattr(source, "frame") and callable(source.frame):
        try:
            return source.frame(index)
        except (IndexError, KeyError):
            pass
    for f in frames_at(source, {index}):
        return f
    raise SourceError(f"the source has no frame {index} (it has {len(source)})")


def read_pose_file(path: str | Path) -> np.ndarray:
    """A camera-to-world pose from a text file: 16 numbers (4x4 row-major) or 12 (3x4)."""
    from gsg_core.types import check_pose

    p = Path(path)
    try:
        vals = np.array(p.read_text().split(), dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot read a pose: {exc}") from None
    if vals.size == 12:
        vals = np.concatenate([vals, [0, 0, 0, 1]])
    if vals.size != 16:
        raise ShapeError(f"{p}: a pose needs 16 numbers (4x4) or 12 (3x4), got {vals.size}")
    return check_pose(vals.reshape(4, 4), str(p))


def render_picture(
    renderer: Any,
    gaussians: Gaussians,
    camera: Camera,
    pose: np.ndarray,
    mode: Mode = "color",
    max_depth: float | None = None,
) -> np.ndarray:
    """[H,W,3] uint8 RGB picture of the map from ``pose``: colour, depth (turbo colour map,
    0..max_depth, black = empty) or object ids (codebook colours, black = background/empty)."""
    outputs = {"color": {"color"}, "depth": {"depth", "silhouette"}, "objects": {"object_id"}}
    if mode not in outputs:
        raise ConfigError(f"render mode must be color, depth or objects, got {mode!r}")
    with torch.no_grad():
        out = renderer.render(gaussians, camera, torch.as_tensor(pose, dtype=torch.float32),
                              outputs=frozenset(outputs[mode]))  # fmt: skip
    if mode == "color":
        return (out.color.clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)
    if mode == "objects":
        ids = out.object_id.cpu().numpy()
        return (instance_feature(ids) * 255).round().astype(np.uint8)
    d = out.depth.cpu().numpy()
    empty = out.silhouette.cpu().numpy() < 0.5
    top = max_depth or (float(np.percentile(d[~empty], 99)) if (~empty).any() else 1.0)
    u8 = (np.clip(d / max(top, 1e-6), 0, 1) * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[empty] = 0
    return rgb


def check_out_file(path: str | Path, option: str = "--out") -> Path:
    """``path`` as a Path; ConfigError naming ``option`` when it is an existing directory."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option} {p} is a directory, give a file name like {p / 'x.png'}")
    return p


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image as PNG (atomically)."""
    from gsg_core.io.atomic import atomic_write_bytes

    path = check_out_file(path, "output")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ShapeError(f"cannot encode a PNG of shape {rgb.shape}")
    return atomic_write_bytes(path, buf.tobytes())
