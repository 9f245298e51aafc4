"""``tum`` source: TUM RGB-D sequences.

    <path>/rgb.txt           "timestamp filename" per line ('#' comments), e.g. rgb/1305031102.175304.png
    <path>/depth.txt         same, depth PNGs: uint16, metres = value / 5000
    <path>/groundtruth.txt   "timestamp tx ty tz qx qy qz qw" (camera-to-world, quaternion x y z w)

Colour and depth are associated one-to-one by nearest timestamps within ``max_dt`` (as TUM's
associate.py does); each pair takes the ground-truth pose nearest in time within ``pose_max_dt``
and has no pose otherwise. Intrinsics default by sequence name (freiburg1/2/3). A listed image
that is not on disk is a frame with a missing file (source.on_error decides).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import numpy as np

from gsg_core.errors import SourceError
from gsg_core.io.frames import (
    FrameOptions,
    IndexedSource,
    PoseMode,
    RawFrame,
    assign_pose,
    associate,
    depth_from_uint16,
    drop_or_raise,
    nearest,
    pose_from_tum,
    read_color,
    read_uint16,
    select_indices,
)
from gsg_core.registry import PluginSpec
from gsg_core.types import Camera

TUM_CAMERAS = {
    # fx, fy, cx, cy, (d0..d4) from the TUM RGB-D "file formats" page
    "fr1": (517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "fr2": (520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "fr3": (535.4, 539.2, 320.1, 247.6, (0.0, 0.0, 0.0, 0.0, 0.0)),
    "ros_default": (525.0, 525.0, 319.5, 239.5, (0.0, 0.0, 0.0, 0.0, 0.0)),
}


@dataclass(kw_only=True)
class TumConfig(FrameOptions):
    """Options of the ``tum`` source."""

    path: Path
    """Sequence folder holding rgb.txt, depth.txt, groundtruth.txt."""
    camera: Literal["auto", "fr1", "fr2", "fr3", "ros_default"] = "auto"
    """Intrinsics preset; auto picks fr1/fr2/fr3 from 'freiburgN' in the folder name."""
    intrinsics: Optional[tuple[float, float, float, float]] = None
    """(fx, fy, cx, cy) overriding the preset."""
    depth_scale: float = 5000.0
    """Depth PNG units per metre."""
    max_dt: float = 0.02
    """Largest colour/depth timestamp difference, seconds, for a pair."""
    pose_max_dt: float = 0.02
    """Largest difference between a frame and its ground-truth pose, seconds."""
    poses: PoseMode = "ground_truth"
    """groundtruth.txt as exact poses, as odometry the tracker refines, or none (kept as gt_pose)."""


def read_list(path: Path) -> list[tuple[float, str]]:
    """(timestamp, rest of line) of a TUM list file, skipping comments and blank lines."""
    if not path.is_file():
        raise SourceError(f"tum: file not found: {path}")
    out = []
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines()):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        head, _, rest = s.partition(" ")
        try:
            out.append((float(head), rest.strip()))
        except ValueError:
            raise SourceError(f"tum: {path} line {k + 1}: bad timestamp {head!r}") from None
    return out


@dataclass(frozen=True)
class _Item:
    number: int
    """Position of the frame among the sequence's colour/depth pairs."""
    t: float
    color: Path
    depth: Path
    pose: np.ndarray | None


class TumSource(IndexedSource):
    """Frames of a TUM RGB-D sequence (see the module docstring)."""

    def __init__(self, cfg: TumConfig) -> None:
        self.cfg = self.opts = cfg
        self.root = Path(cfg.path).expanduser()
        self._init_log()
        rgb = read_list(self.root / "rgb.txt")
        depth = read_list(self.root / "depth.txt")
        pairs = associate([t for t, _ in rgb], [t for t, _ in depth], cfg.max_dt)
        if not pairs:
            raise SourceError(
                f"tum: no colour/depth pairs within {cfg.max_dt} s in {self.root} "
                f"({len(rgb)} colour, {len(depth)} depth entries): empty sequence"
            )
        self.unpaired = len(rgb) + len(depth) - 2 * len(pairs)
        """Colour and depth entries without a partner within max_dt."""
        gt_file = self.root / "groundtruth.txt"
        gt_t, gt = np.zeros(0), []
        if gt_file.is_file():
            rows = read_list(gt_file)
            order = np.argsort([t for t, _ in rows], kind="stable")
            gt_t = np.array([rows[i][0] for i in order])
            gt = [rows[i][1] for i in order]
        fx, fy, cx, cy, dist = self._intrinsics()
        # the image size from the first colour image that is there (a missing one is reported
        # with the others below)
        i0 = next((i for i, _ in pairs if (self.root / rgb[i][1]).is_file()), pairs[0][0])
        h, w = read_color(self.root / rgb[i0][1], f"frame at t={rgb[i0][0]:.6f}").shape[:2]
        self.native = Camera(fx, fy, cx, cy, w, h)
        self.dist = dist
        self.n_total = len(pairs)
        self.no_pose = 0
        """Selected frames without a ground-truth pose within pose_max_dt."""
        self.items: list[_Item] = []
        for pos in select_indices(len(pairs), cfg):
            i, j = pairs[pos]
            t = rgb[i][0]
            color = self.root / rgb[i][1]
            pose = None
            k = nearest(gt_t, t, cfg.pose_max_dt) if len(gt_t) else None
            if k is None:
                self.no_pose += 1
            else:
                what = f"frame at t={t:.6f} ({color}): {gt_file} pose at t={gt_t[k]:.6f}"
                try:
                    vals = np.array(gt[k].split(), dtype=np.float64)
                    if vals.size != 7:
                        raise SourceError(f"{what}: expected tx ty tz qx qy qz qw, got {gt[k]!r}")
                    pose = pose_from_tum(vals, what)
                except ValueError:
                    exc = SourceError(f"{what}: cannot parse {gt[k]!r}")
                    drop_or_raise(cfg, self.skips, str(color), exc)
                    continue
                except SourceError as exc:
                    drop_or_raise(cfg, self.skips, str(color), exc)
                    continue
            self.items.append(_Item(pos, t, color, self.root / depth[j][1], pose))
        self._drop_incomplete(lambda it: {"colour image": it.color, "depth image": it.depth}, "tum")
        self._check_nonempty("tum")

    def _intrinsics(self) -> tuple[float, float, float, float, tuple[float, ...]]:
        name = self.cfg.camera
        if name == "auto":
            low = str(self.root.resolve()).lower()
            name = next(
                (f"fr{n}" for n in "123" if f"freiburg{n}" in low or f"fr{n}_" in low),
                "ros_default",
            )
        fx, fy, cx, cy, dist = TUM_CAMERAS[name]
        self.preset = name
        if self.cfg.intrinsics is not None:
            fx, fy, cx, cy = self.cfg.intrinsics
        return fx, fy, cx, cy, dist

    def item_name(self, item: _Item) -> str:
        return f"frame at t={item.t:.6f} ({item.color})"

    def frame_label(self, item: _Item) -> str:
        return f"frame {item.number} (t={item.t:.6f})"

    def load(self, item: _Item) -> RawFrame:
        what = f"frame at t={item.t:.6f}"
        rgb = read_color(item.color, what)
        depth = depth_from_uint16(read_uint16(item.depth, what), self.cfg.depth_scale)
        raw = RawFrame(rgb, depth, item.t, name=str(item.color))
        return assign_pose(item.pose, self.cfg.poses, raw)


PLUGIN_SPECS = [
    PluginSpec(
        "tum",
        "source",
        TumConfig,
        TumSource,
        "TUM RGB-D (rgb.txt, depth.txt, groundtruth.txt; depth / 5000; fr1/fr2/fr3 intrinsics)",
    )
]
