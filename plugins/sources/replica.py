"""``replica`` source: the NICE-SLAM Replica layout (also what ``gsg synth`` writes).

<path>/results/frame000000.jpg   colour
<path>/results/depth000000.png   uint16, metres = value / scale (6553.5)
<path>/traj.txt                  one camera-to-world 4x4 per line, row-major (16 numbers)
<path>/cam_params.json           {"camera": {"w","h","fx","fy","cx","cy","scale"}} (here or
                                 one folder up, as in NICE-SLAM's Replica download)
<path>/instances/inst000000.png  optional uint16 object id per pixel (0 = room)
<path>/instances/objects.json    optional {"<id>": {"label", "category", "parent", ...}}
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from gsg_core.errors import SourceError
from gsg_core.io.frames import (
    FrameFiles,
    FrameOptions,
    IndexedSource,
    PoseMode,
    RawFrame,
    assign_pose,
    depth_from_uint16,
    drop_or_raise,
    read_color,
    read_uint16,
    rigid_pose,
    select_indices,
)
from gsg_core.registry import PluginSpec
from gsg_core.types import Camera

REPLICA_DEFAULT = {
    "w": 1200,
    "h": 680,
    "fx": 600.0,
    "fy": 600.0,
    "cx": 599.5,
    "cy": 339.5,
    "scale": 6553.5,
}
"""NICE-SLAM's Replica camera (used when no cam_params.json or config intrinsics are given and the
images have this size)."""


@dataclass(kw_only=True)
class ReplicaConfig(FrameOptions):
    """Options of the ``replica`` source."""

    path: Path
    """Scene folder holding results/, traj.txt (and cam_params.json, instances/)."""
    fx: Optional[float] = None
    """Focal length x in pixels (overrides cam_params.json)."""
    fy: Optional[float] = None
    """Focal length y in pixels (overrides cam_params.json)."""
    cx: Optional[float] = None
    """Principal point x in pixels (overrides cam_params.json)."""
    cy: Optional[float] = None
    """Principal point y in pixels (overrides cam_params.json)."""
    depth_scale: Optional[float] = None
    """Depth PNG units per metre (null = cam_params.json 'scale', else 6553.5)."""
    poses: PoseMode = "ground_truth"
    """traj.txt as exact poses, as odometry the tracker refines, or none (kept as gt_pose)."""
    fps: float = 30.0
    """Frame rate used to make timestamps (the layout has none)."""
    instances: bool = True
    """Read instances/ ground truth (instance ids and labels) when present."""


_FRAME_RE = re.compile(r"^frame(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)


def read_cam_params(root: Path) -> tuple[dict | None, Path | None]:
    """The "camera" block of cam_params.json in ``root`` or its parent, and the file it came from."""
    for p in (root / "cam_params.json", root.parent / "cam_params.json"):
        if p.is_file():
            try:
                data = json.loads(p.read_text(encoding="utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise SourceError(f"{p}: not valid JSON: {exc}") from None
            cam = data.get("camera") if isinstance(data, dict) else None
            if not isinstance(cam, dict):
                raise SourceError(f'{p}: expected {{"camera": {{...}}}}')
            return cam, p
    return None, None


def read_traj(path: Path) -> list[np.ndarray | str]:
    """One [4,4] per line of traj.txt; a line that does not parse becomes an error string."""
    if not path.is_file():
        raise SourceError(f"trajectory not found: {path}")
    out: list[np.ndarray | str] = []
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines()):
        if not line.strip():
            continue
        what = f"{path} line {k + 1} (frame {len(out)})"
        try:
            vals = np.array(line.split(), dtype=np.float64)
        except ValueError:
            out.append(f"{what}: cannot parse numbers")
            continue
        if vals.size != 16:
            out.append(f"{what}: expected 16 numbers, got {vals.size}")
            continue
        try:
            out.append(rigid_pose(vals.reshape(4, 4), what))
        except SourceError as exc:
            out.append(str(exc))
    return out


def read_objects(path: Path) -> dict[int, str]:
    """{id: label} from instances/objects.json."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise SourceError(f"{path}: expected an object keyed by instance id")
    labels = {}
    for key, obj in data.items():
        try:
            oid = int(key)
        except ValueError:
            raise SourceError(f"{path}: instance id {key!r} is not an integer") from None
        if not isinstance(obj, dict) or not isinstance(obj.get("label"), str):
            raise SourceError(f"{path}: object {key} has no string 'label'")
        labels[oid] = obj["label"]
    return labels


class ReplicaSource(IndexedSource):
    """Frames of a Replica-layout folder (see the module docstring)."""

    def __init__(self, cfg: ReplicaConfig) -> None:
        self.cfg = self.opts = cfg
        self.root = Path(cfg.path).expanduser()
        self._init_log()
        results = self.root / "results"
        if not results.is_dir():
            raise SourceError(f"replica: folder not found: {results} (expected results/frame*.jpg)")
        frames = sorted(
            (int(m.group(1)), p) for p in results.iterdir() if (m := _FRAME_RE.match(p.name))
        )
        if not frames:
            raise SourceError(f"replica: no frame*.jpg images in {results} (empty sequence)")
        traj = read_traj(self.root / "traj.txt")
        cam, cam_file = read_cam_params(self.root)
        self.cam_params_file = cam_file
        self.native, self.depth_scale = self._camera(cam, cam_file, frames[0][1])

        self.labels: dict[int, str] | None = None
        inst_dir = self.root / "instances"
        if cfg.instances and (inst_dir / "objects.json").is_file():
            self.labels = read_objects(inst_dir / "objects.json")
        self.n_total = len(frames)

        self.items: list[FrameFiles] = []
        for pos in select_indices(len(frames), cfg):
            number, color = frames[pos]
            name = str(color)
            if number >= len(traj):
                exc = SourceError(
                    f"frame {number} ({color}): no pose, {self.root / 'traj.txt'} has {len(traj)} lines"
                )
                drop_or_raise(cfg, self.skips, name, exc)
                continue
            pose = traj[number]
            if isinstance(pose, str):
                drop_or_raise(cfg, self.skips, name, SourceError(pose))
                continue
            depth = results / f"depth{number:06d}.png"
            self.items.append(FrameFiles(number, color, depth, pose))
        self._check_nonempty("replica")

    def _camera(self, cam: dict | None, cam_file: Path | None, first: Path) -> tuple[Camera, float]:
        cfg = self.cfg
        src = dict(cam or {})
        if cam is None:
            h, w = read_color(first, "replica").shape[:2]
            if (w, h) == (REPLICA_DEFAULT["w"], REPLICA_DEFAULT["h"]):
                src = dict(REPLICA_DEFAULT)
            src.setdefault("w", w)
            src.setdefault("h", h)
        vals = {}
        for key in ("fx", "fy", "cx", "cy"):
            v = getattr(cfg, key)
            if v is None:
                v = src.get(key)
            if v is None:
                where = cam_file or f"{self.root} (no cam_params.json)"
                raise SourceError(
                    f"replica: intrinsic '{key}' is not given: set source.{key} or provide "
                    f"cam_params.json ({where})"
                )
            vals[key] = float(v)
        try:
            w, h = int(src["w"]), int(src["h"])
        except (KeyError, TypeError, ValueError):
            raise SourceError(f"replica: {cam_file}: camera needs integer 'w' and 'h'") from None
        scale = cfg.depth_scale if cfg.depth_scale is not None else float(src.get("scale", 6553.5))
        if not scale > 0:
            raise SourceError(f"replica: depth scale must be positive, got {scale}")
        return Camera(vals["fx"], vals["fy"], vals["cx"], vals["cy"], w, h), scale

    def item_name(self, item: FrameFiles) -> str:
        return f"frame {item.number} ({item.color})"

    def load(self, item: FrameFiles) -> RawFrame:
        what = f"frame {item.number}"
        rgb = read_color(item.color, what)
        depth = depth_from_uint16(read_uint16(item.depth, what), self.depth_scale)
        raw = RawFrame(rgb, depth, item.number / self.cfg.fps, name=str(item.color))
        if self.labels is not None:
            inst = self.root / "instances" / f"inst{item.number:06d}.png"
            raw.instance_ids = read_uint16(inst, what, "instance image").astype(np.int32)
            raw.instance_labels = dict(self.labels)
        return assign_pose(item.pose, self.cfg.poses, raw)


PLUGIN_SPECS = [
    PluginSpec(
        "replica",
        "source",
        ReplicaConfig,
        ReplicaSource,
        "Replica / NICE-SLAM layout (results/frame*.jpg, depth*.png, traj.txt), also gsg synth output",
    )
]
