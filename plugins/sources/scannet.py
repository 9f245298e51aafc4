"""``scannet`` source: an exported ScanNet scene (the SensReader output).

    <path>/color/0.jpg ...             colour (1296x968 in ScanNet)
    <path>/depth/0.png ...             uint16 millimetres (640x480)
    <path>/pose/0.txt ...              4x4 camera-to-world; some are inf/NaN (tracking lost)
    <path>/intrinsic/intrinsic_color.txt, intrinsic_depth.txt   4x4 K matrices

Colour is resized to the depth resolution and its intrinsics scaled accordingly. Frames whose
pose is inf/NaN are always skipped (with a warning) and counted. A frame number with a colour or
a depth image but not both is a frame with a missing file (source.on_error decides).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from gsg_core.errors import SourceError
from gsg_core.io import frames as fr
from gsg_core.io.frames import FrameFiles, FrameOptions, IndexedSource, PoseMode, RawFrame
from gsg_core.registry import PluginSpec
from gsg_core.types import Camera


@dataclass(kw_only=True)
class ScanNetConfig(FrameOptions):
    """Options of the ``scannet`` source."""

    path: Path
    """Scene folder holding color/, depth/, pose/, intrinsic/."""
    depth_scale: float = 1000.0
    """Depth PNG units per metre (ScanNet: millimetres)."""
    intrinsics: Literal["color", "depth"] = "color"
    """Which K to use for the output frames: intrinsic_color scaled to the depth resolution
    (colour is resized onto it), or intrinsic_depth as is."""
    poses: PoseMode = "ground_truth"
    """pose/*.txt as exact poses, as odometry the tracker refines, or none (kept as gt_pose)."""
    fps: float = 30.0
    """Frame rate used to make timestamps (the export has none)."""


def _numbered(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    out = {}
    for p in folder.iterdir():
        if p.suffix.lower() in suffixes and p.stem.isdigit():
            out[int(p.stem)] = p
    return out


class ScanNetSource(IndexedSource):
    """Frames of an exported ScanNet scene (see the module docstring)."""

    def __init__(self, cfg: ScanNetConfig) -> None:
        self.cfg = self.opts = cfg
        self.root = Path(cfg.path).expanduser()
        self._init_log()
        for sub in ("color", "depth", "pose", "intrinsic"):
            if not (self.root / sub).is_dir():
                raise SourceError(f"scannet: folder not found: {self.root / sub}")
        colors = _numbered(self.root / "color", (".jpg", ".jpeg", ".png"))
        depths = _numbered(self.root / "depth", (".png",))
        if not colors:
            raise SourceError(f"scannet: no images in {self.root / 'color'} (empty sequence)")
        if not depths:
            raise SourceError(f"scannet: no depth images in {self.root / 'depth'}")
        numbers = fr.frame_numbers(colors, depths)
        suffix = fr.common_suffix(colors.values(), ".jpg")
        first_depth = min(depths)
        dh, dw = fr.read_uint16(depths[first_depth], f"frame {first_depth}").shape
        self.color_size = fr.read_color(colors[min(colors)], f"frame {min(colors)}").shape[1::-1]
        self.native = self._camera(dw, dh)
        self.depth_scale = cfg.depth_scale
        self.n_total = len(numbers)
        self.invalid_poses = 0
        """Frames dropped because their pose is inf/NaN (ScanNet's 'tracking lost')."""

        self.items: list[FrameFiles] = []
        for pos in fr.select_indices(len(numbers), cfg):
            n = numbers[pos]
            pose_file = self.root / "pose" / f"{n}.txt"
            what = f"frame {n} ({pose_file})"
            try:
                M = fr.read_matrix(pose_file, (4, 4), what)
                if not np.all(np.isfinite(M)):
                    self.invalid_poses += 1
                    self.skips.add(what, "invalid pose (inf/NaN)")
                    continue
                pose = fr.rigid_pose(M, what)
            except SourceError as exc:
                fr.drop_or_raise(cfg, self.skips, what, exc)
                continue
            color = colors.get(n, self.root / "color" / f"{n}{suffix}")
            depth = depths.get(n, self.root / "depth" / f"{n}.png")
            self.items.append(FrameFiles(n, color, depth, pose))
        self._drop_incomplete(
            lambda f: {"colour image": f.color, "depth image": f.depth}, "scannet"
        )
        self._check_nonempty("scannet")

    def _camera(self, dw: int, dh: int) -> Camera:
        which = self.cfg.intrinsics
        f = self.root / "intrinsic" / f"intrinsic_{which}.txt"
        K = fr.read_matrix(f, (4, 4), "scannet")[:3, :3]
        if which == "depth":
            return Camera.from_K(K, dw, dh)
        cw, ch = self.color_size
        return Camera.from_K(K, int(cw), int(ch)).resized(dw, dh)

    def item_name(self, item: FrameFiles) -> str:
        return f"frame {item.number} ({item.color})"

    def load(self, item: FrameFiles) -> RawFrame:
        what = f"frame {item.number}"
        rgb = fr.read_color(item.color, what)
        rgb = fr.resize_color(rgb, self.native.width, self.native.height)
        depth = fr.depth_from_uint16(fr.read_uint16(item.depth, what), self.depth_scale)
        raw = RawFrame(rgb, depth, item.number / self.cfg.fps, name=str(item.color))
        return fr.assign_pose(item.pose, self.cfg.poses, raw)


PLUGIN_SPECS = [
    PluginSpec(
        "scannet",
        "source",
        ScanNetConfig,
        ScanNetSource,
        "exported ScanNet scene (color/, depth/ mm, pose/, intrinsic/); colour resized to depth",
    )
]
