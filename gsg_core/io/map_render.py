"""Rendering a saved map for people and for evaluation: pictures of a view, frame lookup."""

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
