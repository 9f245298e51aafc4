"""Shared building blocks of the frame sources: the common options (stride, start/end, resize,
depth truncation, undistortion, what to do with a bad frame), image reading with errors that name
the file, pose checks, and an indexed-dataset base class the file-based sources share.

Every function here is plain; :class:`IndexedSource` is a thin loop around them.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np

from gsg_core.errors import ShapeError, SourceError
from gsg_core.types import Camera, Frame, PoseSource, check_pose

log = logging.getLogger(__name__)


@dataclass(kw_only=True)
class FrameOptions:
    """Options every frame source understands. Source configs inherit from this class."""

    stride: int = 1
    """Use every stride-th frame."""
    start: int = 0
    """First frame to use (position in the dataset's own order, before stride)."""
    end: Optional[int] = None
    """One past the last frame to use (null = to the end)."""
    resize: Optional[tuple[int, int]] = None
    """Output size (width, height); intrinsics are scaled to match. null = native size."""
    downscale: float = 1.0
    """Divide width and height by this factor (applied when resize is null)."""
    depth_trunc: float = 0.0
    """Depth beyond this many metres is set to 0 (invalid); 0 = no truncation."""
    undistort: bool = False
    """Undistort colour and depth with the format's distortion coefficients, where it has them."""
    on_error: Literal["raise", "skip"] = "raise"
    """A bad frame (missing/unreadable file, size mismatch, bad pose): raise SourceError, or skip
    it with a warning and count it."""

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise SourceError(f"stride must be >= 1, got {self.stride}")
        if self.start < 0:
            raise SourceError(f"start must be >= 0, got {self.start}")
        if self.end is not None and self.end <= self.start:
            raise SourceError(f"end ({self.end}) must be greater than start ({self.start})")
        if self.resize is not None and (self.resize[0] <= 0 or self.resize[1] <= 0):
            raise SourceError(f"resize must be positive (width, height), got {self.resize}")
        if not (self.downscale > 0 and math.isfinite(self.downscale)):
            raise SourceError(f"downscale must be a positive number, got {self.downscale}")
        if self.depth_trunc < 0:
            raise SourceError(f"depth_trunc must be >= 0, got {self.depth_trunc}")


PoseMode = Literal["ground_truth", "odometry", "none"]
"""How a dataset's trajectory is handed on: as exact poses, as an initial estimate the tracker
refines, or not at all (the tracker estimates every pose; the trajectory stays as gt_pose)."""


def select_indices(n: int, opts: FrameOptions) -> list[int]:
    """Positions ``start, start+stride, ...`` below ``min(end, n)``."""
    stop = n if opts.end is None else min(opts.end, n)
    return list(range(opts.start, stop, opts.stride))


def output_size(width: int, height: int, opts: FrameOptions) -> tuple[int, int]:
    """(width, height) of the frames a source yields, from its native size and the options."""
    if opts.resize is not None:
        return int(opts.resize[0]), int(opts.resize[1])
    if opts.downscale != 1.0:
        return max(1, round(width / opts.downscale)), max(1, round(height / opts.downscale))
    return width, height


# ---------------------------------------------------------------------------------------------
# timestamps


def associate(a: list[float], b: list[float], max_dt: float) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) with |a[i] - b[j]| <= max_dt, closest first; sorted by i."""
    b_sorted = sorted(range(len(b)), key=lambda j: b[j])
    bt = [b[j] for j in b_sorted]
    cands = []
    for i, t in enumerate(a):
        k = bisect.bisect_left(bt, t - max_dt)
        while k < len(bt) and bt[k] <= t + max_dt:
            cands.append((abs(bt[k] - t), i, b_sorted[k]))
            k += 1
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def nearest(times: np.ndarray, t: float, max_dt: float) -> int | None:
    """Index of the value of sorted ``times`` nearest to ``t`` within ``max_dt``, or None."""
    k = int(np.searchsorted(times, t))
    best = None
    for j in (k - 1, k):
        if 0 <= j < len(times) and abs(times[j] - t) <= max_dt:
            if best is None or abs(times[j] - t) < abs(times[best] - t):
                best = j
    return best


# ---------------------------------------------------------------------------------------------
# image reading


def read_color(path: Path, what: str = "") -> np.ndarray:
    """[H,W,3] uint8 RGB from an image file; SourceError naming the file (and ``what``)."""
    import cv2

    where = f"{what}: " if what else ""
    if not path.is_file():
        raise SourceError(f"{where}colour image not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SourceError(f"{where}cannot read colour image (corrupt or unknown format): {path}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise SourceError(f"{where}colour image must be 8-bit, got {img.dtype}: {path}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    raise SourceError(f"{where}colour image has {img.shape[2]} channels: {path}")


def read_uint16(path: Path, what: str = "", kind: str = "depth image") -> np.ndarray:
    """[H,W] uint16 from a single-channel 16-bit PNG (depth, instance ids)."""
    import cv2

    where = f"{what}: " if what else ""
    if not path.is_file():
        raise SourceError(f"{where}{kind} not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SourceError(f"{where}cannot read {kind} (corrupt or unknown format): {path}")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise SourceError(
            f"{where}{kind} must be single-channel uint16, got {img.dtype} shape {list(img.shape)}: "
            f"{path}"
        )
    return img


def depth_from_uint16(raw: np.ndarray, scale: float, invalid: Sequence[int] = (0,)) -> np.ndarray:
    """[H,W] uint16 -> float32 metres (value / scale); the ``invalid`` codes become 0."""
    depth = raw.astype(np.float32) / np.float32(scale)
    for code in invalid:
        depth[raw == code] = 0.0
    return depth


def read_matrix(path: Path, shape: tuple[int, ...], what: str = "") -> np.ndarray:
    """A whitespace-separated text matrix of ``shape`` (e.g. a 4x4 pose, a 3x3 K), float64."""
    where = f"{what}: " if what else ""
    if not path.is_file():
        raise SourceError(f"{where}file not found: {path}")
    try:
        vals = np.array(path.read_text(encoding="utf-8").split(), dtype=np.float64)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SourceError(f"{where}cannot parse numbers in {path}: {exc}") from None
    if vals.size != int(np.prod(shape)):
        raise SourceError(
            f"{where}expected {int(np.prod(shape))} numbers in {path}, got {vals.size}"
        )
    return vals.reshape(shape)


def rigid_pose(pose: np.ndarray, what: str, tol: float = 1e-2) -> np.ndarray:
    """A 4x4 pose checked to be rigid within ``tol`` (else SourceError naming ``what``), with its
    rotation projected onto SO(3): dataset files store ~7 digits, downstream code wants exact."""
    try:
        T = check_pose(pose, what, tol=tol)
    except ShapeError as exc:
        raise SourceError(str(exc)) from None
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.eye(4)
    out[:3, :3] = U @ Vt  # det > 0 is guaranteed by the check above
    out[:3, 3] = T[:3, 3]
    return out


def pose_from_tum(values: Sequence[float], what: str) -> np.ndarray:
    """tx ty tz qx qy qz qw (TUM / ROS order) -> 4x4 camera-to-world; the quaternion must be unit
    to within 1 % (it is then normalised)."""
    from gsg_core.geometry import pose_from_quat_trans_np

    v = np.asarray(values, dtype=np.float64).reshape(7)
    if not np.all(np.isfinite(v)):
        raise SourceError(f"{what}: pose contains NaN or inf: {v.tolist()}")
    q = np.array([v[6], v[3], v[4], v[5]])  # (w, x, y, z)
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-2:
        raise SourceError(f"{what}: quaternion is not unit (norm {n:.4f}): not a rigid transform")
    return pose_from_quat_trans_np(q / n, v[:3])


# ---------------------------------------------------------------------------------------------
# per-frame processing


def undistort_maps(K: np.ndarray, dist: Sequence[float], width: int, height: int):
    """OpenCV remap tables that undistort an image of this size, keeping the same K."""
    import cv2

    d = np.asarray(dist, dtype=np.float64)
    return cv2.initUndistortRectifyMap(K, d, None, K, (width, height), cv2.CV_32FC1)


def undistort_pair(
    rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, dist: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """Undistort colour (bilinear) and depth (nearest, so no depth is invented at edges), keeping
    the same K. ``dist`` is OpenCV's (k1, k2, p1, p2[, k3...])."""
    import cv2

    h, w = depth.shape
    m1, m2 = undistort_maps(K, dist, w, h)
    rgb_u = cv2.remap(rgb, m1, m2, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    depth_u = cv2.remap(
        depth, m1, m2, interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT
    )
    return rgb_u, depth_u


def undistort_nearest(img: np.ndarray, K: np.ndarray, dist: Sequence[float]) -> np.ndarray:
    """Nearest-neighbour undistortion of an id image (int32 kept exact through float32 <= 2^24)."""
    import cv2

    h, w = img.shape
    m1, m2 = undistort_maps(K, dist, w, h)
    out = cv2.remap(img.astype(np.float32), m1, m2, interpolation=cv2.INTER_NEAREST)
    return out.astype(np.int32)


def resize_color(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-average when shrinking, bilinear when enlarging."""
    import cv2

    if rgb.shape[1] == width and rgb.shape[0] == height:
        return rgb
    shrink = width < rgb.shape[1] and height < rgb.shape[0]
    return cv2.resize(
        rgb, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    )


def resize_nearest(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """Nearest-neighbour resize (depth, ids): never blends two surfaces into a phantom one."""
    import cv2

    if img.shape[1] == width and img.shape[0] == height:
        return img
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_NEAREST)


def truncate_depth(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Depth beyond ``max_depth`` metres -> 0; ``max_depth`` 0 leaves it unchanged."""
    if max_depth <= 0:
        return depth
    return np.where(depth > max_depth, np.float32(0.0), depth).astype(np.float32)


@dataclass
class RawFrame:
    """What a source reads for one frame before the common processing.

    rgb [H,W,3] uint8 RGB at native size; depth [H,W] float32 metres aligned with rgb;
    pose / gt_pose [4,4] camera-to-world or None; instance_ids [H,W] int32 or None.
    """

    rgb: np.ndarray
    depth: np.ndarray
    timestamp: float
    pose: np.ndarray | None = None
    pose_source: PoseSource = PoseSource.NONE
    gt_pose: np.ndarray | None = None
    instance_ids: np.ndarray | None = None
    instance_labels: dict[int, str] | None = None
    name: str = ""


def check_sizes(raw: RawFrame, camera: Camera, what: str) -> None:
    """SourceError when colour, depth (or ids) do not have the camera's native size."""
    h, w = camera.height, camera.width
    if raw.rgb.shape[:2] != (h, w):
        raise SourceError(
            f"{what}: colour is {raw.rgb.shape[1]}x{raw.rgb.shape[0]}, expected {w}x{h}"
        )
    if raw.depth.shape != (h, w):
        raise SourceError(
            f"{what}: depth is {raw.depth.shape[1]}x{raw.depth.shape[0]}, colour/camera is {w}x{h} "
            "(depth/colour size mismatch)"
        )
    if raw.instance_ids is not None and raw.instance_ids.shape != (h, w):
        raise SourceError(
            f"{what}: instance image is {raw.instance_ids.shape[::-1]}, expected {w}x{h}"
        )


def finish_frame(
    raw: RawFrame,
    index: int,
    native: Camera,
    opts: FrameOptions,
    dist: Sequence[float] | None = None,
) -> Frame:
    """Apply undistortion (when enabled and ``dist`` is given), resize and depth truncation."""
    rgb, depth, ids = raw.rgb, raw.depth.astype(np.float32, copy=False), raw.instance_ids
    if opts.undistort and dist is not None and np.any(np.asarray(dist) != 0):
        rgb, depth = undistort_pair(rgb, depth, native.K, dist)
        if ids is not None:
            ids = undistort_nearest(ids, native.K, dist)
    w, h = output_size(native.width, native.height, opts)
    camera = native if (w, h) == (native.width, native.height) else native.resized(w, h)
    rgb = resize_color(rgb, w, h)
    depth = resize_nearest(depth, w, h)
    if ids is not None:
        ids = resize_nearest(ids.astype(np.int32), w, h)
    depth = truncate_depth(depth, opts.depth_trunc)
    return Frame(
        index=index,
        timestamp=raw.timestamp,
        rgb=np.ascontiguousarray(rgb),
        depth=np.ascontiguousarray(depth),
        camera=camera,
        pose=raw.pose,
        pose_source=raw.pose_source,
        gt_pose=raw.gt_pose,
        instance_ids=ids,
        instance_labels=raw.instance_labels,
        name=raw.name,
    )


def assign_pose(gt: np.ndarray | None, mode: PoseMode, raw: RawFrame) -> RawFrame:
    """Fill pose / pose_source / gt_pose of ``raw`` from a dataset trajectory and the pose mode."""
    raw.gt_pose = gt
    if gt is None or mode == "none":
        raw.pose, raw.pose_source = None, PoseSource.NONE
    elif mode == "odometry":
        raw.pose, raw.pose_source = gt.copy(), PoseSource.ODOMETRY
    else:
        raw.pose, raw.pose_source = gt.copy(), PoseSource.GROUND_TRUTH
    return raw


# ---------------------------------------------------------------------------------------------
# the loop shared by file-based datasets


@dataclass
class SkipLog:
    """Frames skipped (or dropped at indexing time) and why, for warnings and ``sources inspect``."""

    skipped: list[tuple[str, str]] = field(default_factory=list)
    """(frame name, reason) of every skipped frame."""

    def add(self, name: str, reason: str) -> None:
        self.skipped.append((name, reason))
        log.warning("skipping %s: %s (%d skipped so far)", name, reason, len(self.skipped))

    @property
    def count(self) -> int:
        return len(self.skipped)


class IndexedSource:
    """A dataset whose frames are known up front: ``self.items`` (one per selected frame) and a
    ``load(item) -> RawFrame`` that subclasses provide. Handles on_error, counting, processing.

    Subclasses set ``self.opts``, ``self.native`` (Camera at native size), ``self.items`` and
    optionally ``self.dist`` before calling ``_check_nonempty``.
    """

    opts: FrameOptions
    native: Camera
    items: list
    dist: Sequence[float] | None = None
    root: Path

    def _init_log(self) -> None:
        self.skips = SkipLog()

    def _check_nonempty(self, what: str) -> None:
        if not self.items:
            raise SourceError(
                f"{what}: no frames selected (start={self.opts.start}, end={self.opts.end}, "
                f"stride={self.opts.stride}, {self.skips.count} skipped) in {self.root}"
            )

    def item_name(self, item) -> str:
        return str(item)

    def load(self, item) -> RawFrame:  # pragma: no cover - abstract
        raise NotImplementedError

    def __len__(self) -> int:
        return len(self.items)

    @property
    def camera(self) -> Camera:
        w, h = output_size(self.native.width, self.native.height, self.opts)
        return (
            self.native
            if (w, h) == (self.native.width, self.native.height)
            else self.native.resized(w, h)
        )

    def __iter__(self) -> Iterator[Frame]:
        out = 0
        for item in self.items:
            try:
                raw = self.load(item)
                check_sizes(raw, self.native, self.item_name(item))
                frame = finish_frame(raw, out, self.native, self.opts, self.dist)
            except (SourceError, ShapeError) as exc:
                if self.opts.on_error == "skip":
                    self.skips.add(self.item_name(item), str(exc))
                    continue
                if isinstance(exc, SourceError):
                    raise
                raise SourceError(f"{self.item_name(item)}: {exc}") from None
            out += 1
            yield frame


def drop_or_raise(opts: FrameOptions, skips: SkipLog, name: str, exc: SourceError) -> None:
    """At indexing time: record a bad frame when on_error is skip, raise otherwise."""
    if opts.on_error == "skip":
        skips.add(name, str(exc))
        return
    raise exc


def filter_items(
    items: Sequence,
    check: Callable[[object], None],
    opts: FrameOptions,
    skips: SkipLog,
    name: Callable[[object], str],
) -> list:
    """Keep the items for which ``check`` raises no SourceError (or raise, per on_error)."""
    kept = []
    for it in items:
        try:
            check(it)
        except SourceError as exc:
            drop_or_raise(opts, skips, name(it), exc)
            continue
        kept.append(it)
    return kept
