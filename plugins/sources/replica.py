"""``replica`` source: the NICE-SLAM Replica layout (also what ``gsg synth`` writes).

The files, their units and their readers are in :mod:`gsg_core.io.replica`. The sequence is every
frame number that has a colour or a depth image in results/ (line k of traj.txt is frame k); a
frame that misses its colour, depth or instance image is left out when on_error is skip (with a
warning naming the frame and the file) and is a SourceError naming both otherwise.
cam_params.json is read here or one folder up, as in NICE-SLAM's Replica download. With
instances/objects.json, frames carry the instance images and labels, and ``ground_truth()``
returns the folder's ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from gsg_core.errors import ConfigError, SourceError
from gsg_core.ground_truth import SceneGroundTruth
from gsg_core.io import frames as fr
from gsg_core.io.frames import FrameFiles, FrameOptions, IndexedSource, PoseMode, RawFrame
from gsg_core.io.replica import (
    DEPTH_SCALE,
    NICE_SLAM_CAMERA,
    OBJECTS,
    TRAJ,
    TRAJ_ODOMETRY,
    TrajLine,
    color_path,
    depth_path,
    find_cam_params,
    instance_path,
    read_cam_params,
    read_ground_truth,
    read_objects_json,
    read_traj_lines,
    scan_results,
)
from gsg_core.registry import PluginSpec
from gsg_core.types import Camera, PoseSource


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
    """Depth PNG units per metre (null = cam_params.json 'scale', else the layout's DEPTH_SCALE)."""
    poses: PoseMode = "ground_truth"
    """traj.txt as exact poses, as odometry the tracker refines (traj_odometry.txt when the folder
    has one, with traj.txt kept as gt_pose), or none (traj.txt kept as gt_pose)."""
    fps: float = 30.0
    """Frame rate used to make timestamps (the layout has none)."""
    instances: bool = True
    """Read instances/ ground truth (instance ids and labels) when present."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for key in ("fx", "fy", "depth_scale"):
            v = getattr(self, key)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"source.{key} must be a positive number, got {v}")
        for key in ("cx", "cy"):
            v = getattr(self, key)
            if v is not None and not math.isfinite(v):
                raise ConfigError(f"source.{key} must be a finite number, got {v}")


def _pose(line: TrajLine) -> np.ndarray:
    """The rigid pose of a traj.txt line; SourceError naming the file, line and frame."""
    if line.pose is None:
        raise SourceError(line.error)
    return fr.rigid_pose(line.pose, line.where)


class ReplicaSource(IndexedSource):
    """Frames of a Replica-layout folder (see the module docstring)."""

    def __init__(self, cfg: ReplicaConfig) -> None:
        self.cfg = self.opts = cfg
        self.root = Path(cfg.path).expanduser()
        self._init_log()
        try:
            colors, depths = scan_results(self.root)
        except SourceError as exc:
            raise SourceError(f"replica: {exc}") from None
        if not colors:
            raise SourceError(
                f"replica: no frame*.jpg images in {self.root / 'results'} (empty sequence)"
            )
        traj = read_traj_lines(self.root / TRAJ)
        odo_file = self.root / TRAJ_ODOMETRY
        odometry = (
            read_traj_lines(odo_file) if cfg.poses == "odometry" and odo_file.is_file() else None
        )
        self.cam_params_file = find_cam_params(self.root)
        self.native, self.depth_scale = self._camera(next(iter(colors.values())))

        self.labels: dict[int, str] | None = None
        if cfg.instances and (self.root / OBJECTS).is_file():
            self.labels = {o.id: o.label for o in read_objects_json(self.root / OBJECTS)}
        numbers = fr.frame_numbers(colors, depths)
        suffix = fr.common_suffix(colors.values(), ".jpg")
        self.n_total = len(numbers)

        self.items: list[FrameFiles] = []
        self._odometry: dict[int, np.ndarray] = {}
        for pos in fr.select_indices(len(numbers), cfg):
            n = numbers[pos]
            color = colors.get(n, color_path(self.root, n, suffix))
            try:
                for lines, file in ((traj, self.root / TRAJ), (odometry, odo_file)):
                    if lines is not None and n >= len(lines):
                        raise SourceError(f"frame {n}: no pose, {file} has {len(lines)} lines")
                pose = _pose(traj[n])
                if odometry is not None:
                    self._odometry[n] = _pose(odometry[n])
            except SourceError as exc:
                fr.drop_or_raise(cfg, self.skips, f"frame {n} ({color})", exc)
                continue
            self.items.append(FrameFiles(n, color, depth_path(self.root, n), pose))
        self._drop_incomplete(self._files, "replica")
        self._check_nonempty("replica")

    def _files(self, item: FrameFiles) -> dict[str, Path]:
        """The files a frame needs (its instance image too when the folder has objects.json)."""
        files = {"colour image": item.color, "depth image": item.depth}
        if self.labels is not None:
            files["instance image"] = instance_path(self.root, item.number)
        return files

    def _camera(self, first: Path) -> tuple[Camera, float]:
        """Native camera and depth scale: cam_params.json, else NICE-SLAM's camera for images of
        its size; each of fx/fy/cx/cy/depth_scale in the config overrides."""
        cfg = self.cfg
        if self.cam_params_file is not None:
            base, scale = read_cam_params(self.cam_params_file)
            size = (base.width, base.height)
        else:
            h, w = fr.read_color(first, "replica").shape[:2]
            size = (w, h)
            known = size == (NICE_SLAM_CAMERA.width, NICE_SLAM_CAMERA.height)
            base, scale = (NICE_SLAM_CAMERA if known else None), DEPTH_SCALE
        vals = {}
        for key in ("fx", "fy", "cx", "cy"):
            v = getattr(cfg, key)
            if v is None and base is not None:
                v = getattr(base, key)
            if v is None:
                raise SourceError(
                    f"replica: intrinsic '{key}' is not given: set source.{key} or provide "
                    f"cam_params.json ({self.root} has none)"
                )
            vals[key] = float(v)
        if cfg.depth_scale is not None:
            scale = cfg.depth_scale
        return Camera(vals["fx"], vals["fy"], vals["cx"], vals["cy"], *size), scale

    def ground_truth(self) -> SceneGroundTruth | None:
        """The folder's ground truth (:func:`gsg_core.io.replica.read_ground_truth`), or None
        without instances/objects.json."""
        return read_ground_truth(self.root) if (self.root / OBJECTS).is_file() else None

    def item_name(self, item: FrameFiles) -> str:
        return f"frame {item.number} ({item.color})"

    def load(self, item: FrameFiles) -> RawFrame:
        what = f"frame {item.number}"
        rgb = fr.read_color(item.color, what)
        depth = fr.depth_from_uint16(fr.read_uint16(item.depth, what), self.depth_scale)
        raw = RawFrame(rgb, depth, item.number / self.cfg.fps, name=str(item.color))
        if self.labels is not None:
            inst = instance_path(self.root, item.number)
            raw.instance_ids = fr.read_uint16(inst, what, "instance image").astype(np.int32)
            raw.instance_labels = dict(self.labels)
        raw = fr.assign_pose(item.pose, self.cfg.poses, raw)
        odo = self._odometry.get(item.number)
        if odo is not None:
            raw.pose, raw.pose_source = odo.copy(), PoseSource.ODOMETRY
        return raw


PLUGIN_SPECS = [
    PluginSpec(
        "replica",
        "source",
        ReplicaConfig,
        ReplicaSource,
        "Replica / NICE-SLAM layout (results/frame*.jpg, depth*.png, traj.txt), also gsg synth "
        "output",
    )
]
