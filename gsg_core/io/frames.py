"""Shared building blocks of the frame sources: the common options (stride, start/end, resize,
depth truncation, undistortion, what to do with a bad frame), image reading with errors that name
the file, pose checks, and an indexed-dataset base class the file-based sources share.

Every function here is plain; :class:`IndexedSource` is a thin loop around them.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np

from gsg_core.errors import ConfigError, ShapeError, SourceError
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
        """Range checks of the common options, and of ``fps`` in the source configs that have one
        (file layouts without timestamps make them from it; a camera streams at it)."""
        if self.stride < 1:
            raise ConfigError(f"source.stride must be >= 1, got {self.stride}")
        if self.start < 0:
            raise ConfigError(f"source.start must be >= 0, got {self.start}")
        if self.end is not None and self.end <= self.start:
            raise ConfigError(f"source.end ({self.end}) must be greater than start ({self.start})")
        if self.resize is not None and (self.resize[0] <= 0 or self.resize[1] <= 0):
            raise ConfigError(f"source.resize must be positive (width, height), got {self.resize}")
        if not (self.downscale > 0 and math.isfinite(self.downscale)):
            raise ConfigError(f"source.downscale must be a positive number, got {self.downscale}")
        if not self.depth_trunc >= 0:
            raise ConfigError(f"source.depth_trunc must be >= 0, got {self.depth_trunc}")
        fps = getattr(self, "fps", None)
        if fps is not None and not (fps > 0 and math.isfinite(fps)):
            raise ConfigError(f"source.fps must be > 0, got {fps}")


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


def camera_dict(cam: Camera) -> dict:
    """{fx, fy, cx, cy, width, height} of a camera (for reports)."""
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "width": cam.width, "height": cam.height}  # fmt: skip


def output_camera(native: Camera, opts: FrameOptions) -> Camera:
    """The camera of the frames a source yields: ``native`` (the camera at the recorded size,
    after undistortion when enabled, which keeps K) with its intrinsics scaled to
    :func:`output_size`; ``native`` itself when the size does not change."""
    w, h = output_size(native.width, native.height, opts)
    return native if (w, h) == (native.width, native.height) else native.resized(w, h)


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


@dataclass
class StreamEvent:
    """One frame of a two-stream recording as it arrives: ``stream`` 0 (colour) or 1 (depth),
    its time in seconds, and whatever the caller attaches (the image)."""

    stream: int
    t: float
    payload: Any = None


@dataclass
class Unpaired:
    """A frame :func:`pair_streams` left without a partner, and the time to the nearest frame of
    the other stream it saw (None when it saw none)."""

    event: StreamEvent
    nearest_dt: float | None


def pair_streams(
    events: Iterable[StreamEvent], max_dt: float
) -> Iterator[tuple[StreamEvent, StreamEvent] | Unpaired]:
    """Pair two interleaved streams (each in non-decreasing time) as they arrive.

    A frame of stream 0 and one of stream 1 pair when each is the other's nearest unpaired frame
    and they are at most ``max_dt`` seconds apart (ties go to the earlier frame), so pairs never
    cross. Yields ``(event0, event1)`` pairs and :class:`Unpaired` frames in time order; only the
    frames of the last ~2 ``max_dt`` seconds are held.
    """
    queues: tuple[list[StreamEvent], list[StreamEvent]] = ([], [])
    latest = [-math.inf, -math.inf]
    last_done = [math.nan, math.nan]

    def miss(s: int) -> Unpaired:
        e = queues[s].pop(0)
        other = [abs(x - e.t) for x in (last_done[1 - s],) if not math.isnan(x)]
        other += [abs(q.t - e.t) for q in queues[1 - s][:1]]
        last_done[s] = e.t
        return Unpaired(e, min(other) if other else None)

    def resolve() -> Iterator[tuple[StreamEvent, StreamEvent] | Unpaired]:
        while queues[0] or queues[1]:
            if not (queues[0] and queues[1]):
                s = 0 if queues[0] else 1  # the other stream's next frame comes at latest[1-s]
                if latest[1 - s] - queues[s][0].t > max_dt:
                    yield miss(s)
                    continue
                return
            s = 0 if queues[0][0].t <= queues[1][0].t else 1  # the earliest waiting frame
            x, y = queues[s][0], queues[1 - s][0]
            gap = y.t - x.t  # y is x's nearest: every other frame of y's stream comes later
            if gap > max_dt:
                yield miss(s)
                continue
            if any(abs(q.t - y.t) < gap for q in queues[s][1:]):
                yield miss(s)  # a later frame of x's stream is nearer to y: x has no partner
                continue
            if latest[s] < y.t + gap:
                return  # a frame of x's stream nearer to y may still come
            queues[s].pop(0)
            queues[1 - s].pop(0)
            last_done[s], last_done[1 - s] = x.t, y.t
            yield (x, y) if s == 0 else (y, x)

    for ev in events:
        queues[ev.stream].append(ev)
        latest[ev.stream] = max(latest[ev.stream], ev.t)
        yield from resolve()
    latest[0] = latest[1] = math.inf
    yield from resolve()


def unpaired_example(stream: str, t: float, nearest_dt: float | None) -> dict:
    """How ``gsg sources inspect`` lists a frame left without a partner: its stream ("color" or
    "depth"), its time and the time to the other stream's nearest frame (seconds, or None)."""
    return {"stream": stream, "time": float(t), "nearest_dt": nearest_dt}


def pair_summary(max_dt: float, dts: Sequence[float]) -> dict:
    """The pairing tolerance and the |colour - depth| time differences of the pairs (seconds)."""
    d = np.abs(np.asarray(dts, dtype=np.float64))
    return {
        "max_dt": float(max_dt),
        "pairs": int(d.size),
        "median": float(np.median(d)) if d.size else None,
        "max": float(d.max()) if d.size else None,
    }


def unpaired_frames(
    color: Sequence[float], depth: Sequence[float], pairs: Sequence[tuple[int, int]]
) -> list[dict]:
    """:func:`unpaired_example` of every colour and depth time not in ``pairs`` (index pairs, as
    :func:`associate` gives), in time order."""
    out = []
    for name, times, other, used in (
        ("color", color, depth, {i for i, _ in pairs}),
        ("depth", depth, color, {j for _, j in pairs}),
    ):
        ref = np.sort(np.asarray(other, dtype=np.float64))
        for i, t in enumerate(times):
            if i in used:
                continue
            k = int(np.searchsorted(ref, t))
            near = [abs(ref[j] - t) for j in (k - 1, k) if 0 <= j < len(ref)]
            out.append(unpaired_example(name, t, float(min(near)) if near else None))
    return sorted(out, key=lambda e: e["time"])


def describe_unpaired(examples: Sequence[dict], count: int, max_dt: float, shown: int = 3) -> str:
    """One sentence about the frames left without a partner, naming the first ``shown``."""

    def one(e: dict) -> str:
        other = "depth" if e["stream"] == "color" else "colour"
        near = (f"nearest {other} {e['nearest_dt']:.3f} s away" if e["nearest_dt"] is not None
                else f"no {other} frame")  # fmt: skip
        return f"{e['stream']} at {e['time']:.3f} s ({near})"

    listed = "; ".join(one(e) for e in examples[:shown])
    return f"{count} frame(s) had no partner within max_dt {max_dt:.3f} s: {listed}"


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


def _imread(path: Path, where: str, kind: str) -> np.ndarray:
    """The image file as OpenCV reads it (unchanged depth and channels); SourceError naming the
    file when it is missing or cannot be decoded. ``where`` is a message prefix."""
    import cv2

    if not path.is_file():
        raise SourceError(f"{where}{kind} not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SourceError(f"{where}cannot read {kind} (corrupt or unknown format): {path}")
    return img


def read_color(path: Path, what: str = "") -> np.ndarray:
    """[H,W,3] uint8 RGB from an image file; SourceError naming the file (and ``what``)."""
    import cv2

    where = f"{what}: " if what else ""
    img = _imread(path, where, "colour image")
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
    where = f"{what}: " if what else ""
    img = _imread(path, where, kind)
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
    """A text matrix of ``shape`` (e.g. a 4x4 pose, a 3x3 K), float64: numbers separated by
    whitespace, commas, or both (``a b c d`` and ``a,b,c,d`` lines alike)."""
    where = f"{what}: " if what else ""
    if not path.is_file():
        raise SourceError(f"{where}file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
        vals = np.array(text.replace(",", " ").split(), dtype=np.float64)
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
    camera = output_camera(native, opts)
    w, h = camera.width, camera.height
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


def frame_numbers(*kinds: Mapping[int, Path]) -> list[int]:
    """Sorted frame numbers that have a file of any of these kinds ({number: path} of the colour
    images, of the depth images, ...): a number with a depth image but no colour image is a frame
    whose colour image is missing, not a frame that does not exist."""
    return sorted(set().union(*kinds))


def common_suffix(paths: Iterable[Path], default: str = ".png") -> str:
    """The most frequent file suffix among ``paths`` (to name the file a missing frame lacks)."""
    counts = Counter(p.suffix for p in paths)
    return counts.most_common(1)[0][0] if counts else default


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


@dataclass(frozen=True)
class FrameFiles:
    """One numbered frame of a file-per-frame dataset: its colour and depth files and its pose."""

    number: int
    color: Path
    depth: Path
    pose: np.ndarray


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

    def frame_label(self, item) -> str:
        """Short name of an item in messages about its files: ``frame N``."""
        number = getattr(item, "number", None)
        return f"frame {number}" if number is not None else self.item_name(item)

    def _drop_incomplete(self, files: Callable[[Any], Mapping[str, Path]], what: str) -> None:
        """Leave the frames that miss a file out of ``self.items``; ``files(item)`` maps a kind
        ("colour image", "depth image") to the file the frame needs. on_error raise: one
        SourceError naming the frames and their missing files; skip: a warning per frame, which
        ``self.skips`` counts. ``self.missing`` lists (frame label, missing file) for inspect."""
        self.missing: list[tuple[str, Path]] = []
        kept, reasons = [], []
        for item in self.items:
            lacks = [(kind, p) for kind, p in files(item).items() if not p.is_file()]
            if not lacks:
                kept.append(item)
                continue
            label = self.frame_label(item)
            self.missing.append((label, lacks[0][1]))
            reasons.append((label, ", ".join(f"{kind} not found: {p}" for kind, p in lacks)))
            if self.opts.on_error == "skip":
                self.skips.add(*reasons[-1])
        if reasons and self.opts.on_error == "raise":
            listed = "; ".join(f"{label}: {why}" for label, why in reasons[:5])
            more = f"; and {len(reasons) - 5} more" if len(reasons) > 5 else ""
            raise SourceError(
                f"{what}: {len(reasons)} frame(s) in {self.root} miss a file: {listed}{more} "
                "(source.on_error=skip leaves them out)"
            )
        self.items = kept

    def load(self, item) -> RawFrame:  # pragma: no cover - abstract
        raise NotImplementedError

    def __len__(self) -> int:
        return len(self.items)

    @property
    def camera(self) -> Camera:
        return output_camera(self.native, self.opts)

    def item_time(self, item) -> float:
        """Timestamp of an item without reading its images."""
        t = getattr(item, "t", None)
        if t is not None:
            return float(t)
        return float(item.number) / float(getattr(self.opts, "fps", 30.0))

    def index_times(self) -> list[float]:
        """Timestamps of every selected frame (for gap reports)."""
        return [self.item_time(it) for it in self.items]

    def frames_at(self, positions: Sequence[int]) -> Iterator[Frame]:
        """The frames at these positions of ``items`` (random access; same checks as iteration)."""
        yield from self._frames([(p, self.items[p]) for p in positions], renumber=False)

    def __iter__(self) -> Iterator[Frame]:
        yield from self._frames(list(enumerate(self.items)), renumber=True)

    def _frames(self, pairs: list, renumber: bool) -> Iterator[Frame]:
        out = 0
        for pos, item in pairs:
            try:
                raw = self.load(item)
                check_sizes(raw, self.native, self.item_name(item))
                frame = finish_frame(
                    raw, out if renumber else pos, self.native, self.opts, self.dist
                )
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


# ---------------------------------------------------------------------------------------------
# building a source from a run config, and what ``gsg sources inspect`` reports


def load_source(
    path: str | Path | None,
    overrides: Sequence[str] = (),
    default_type: str | None = None,
    registry=None,
):
    """Build only the ``source`` section of a run config (file + ``--set``), through the registry.

    Returns (plugin name, options, source). Other sections are not resolved, so inspecting or
    recording a source does not need the detector/renderer plugins of a full run.
    """
    from gsg_core.config import DEFAULT_TYPES, config_data, from_dict
    from gsg_core.registry import default_registry

    reg = registry or default_registry()
    data, origin = config_data(path, overrides)
    body = data.get("source") or {}
    if not isinstance(body, dict):
        raise ConfigError(f"{origin}: source: expected a mapping with 'type', got {body!r}")
    body = dict(body)
    name = body.pop("type", default_type or DEFAULT_TYPES["source"])
    spec = reg.get("source", name, where=f"{origin}: source.type")
    options = from_dict(spec.config_cls, body, f"{origin}: source")
    return name, options, reg.create("source", name, options)


def _depth_stats(frame: Frame) -> dict:
    d = frame.depth
    valid = d[d > 0]
    out = {"index": frame.index, "name": frame.name, "valid_fraction": float(valid.size / d.size)}
    if valid.size:
        out.update(min=float(valid.min()), median=float(np.median(valid)), max=float(valid.max()))
    return out


def _pose_summary(pose: np.ndarray | None) -> dict | None:
    if pose is None:
        return None
    return {"position": pose[:3, 3].tolist(), "matrix": pose.tolist()}


def inspect_source(source, sample: int = 5) -> dict:
    """What a run would see: count, size, intrinsics, depth scale, depth range of ``sample``
    frames, first/last pose, pose source, timestamp gaps, frames that miss a file (a source's
    ``missing``) and skipped frames.

    Indexed datasets are sampled evenly without reading every image; streams (mcap, cameras)
    read their first ``sample`` frames.
    """
    from gsg_core.interfaces import source_length

    cam = source.camera
    n = source_length(source)
    info: dict = {
        "frames": n,
        "resolution": [cam.width, cam.height],
        "intrinsics": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        "depth_scale": getattr(source, "depth_scale", None),
    }
    native = getattr(source, "native", None)
    if native is not None and (native.width, native.height) != (cam.width, cam.height):
        info["native_resolution"] = [native.width, native.height]
    frames: list[Frame] = []
    if isinstance(source, IndexedSource):
        k = min(sample, n)  # evenly spread, the first and the last frame included
        picks = sorted({round(i * (n - 1) / max(k - 1, 1)) for i in range(k)})
        for i in picks:
            frames.extend(source.frames_at([i]))
    else:
        for f in source:
            frames.append(f)
            if len(frames) >= sample:
                break
        if hasattr(source, "close"):
            source.close()
    info["depth"] = [_depth_stats(f) for f in frames]
    valid = [s for s in info["depth"] if "min" in s]
    if valid:
        info["depth_range"] = [min(s["min"] for s in valid), max(s["max"] for s in valid)]
    items = getattr(source, "items", None)
    poses = [getattr(it, "pose", None) for it in items] if items is not None else None
    if poses:
        with_pose = [p for p in poses if p is not None]
        info["frames_with_pose"] = len(with_pose)
        info["frames_without_pose"] = len(poses) - len(with_pose)
        info["first_pose"] = _pose_summary(with_pose[0] if with_pose else None)
        info["last_pose"] = _pose_summary(with_pose[-1] if with_pose else None)
    elif frames:
        info["first_pose"] = _pose_summary(frames[0].pose)
        info["last_pose"] = _pose_summary(frames[-1].pose)
    if frames:
        info["pose_source"] = frames[0].pose_source.value
    times = (
        source.index_times() if hasattr(source, "index_times") else [f.timestamp for f in frames]
    )
    info["gaps"] = find_gaps(times)
    missing = getattr(source, "missing", None)
    if missing is not None:
        info["missing_files"] = len(missing)
        info["missing_examples"] = [{"frame": a, "file": str(b)} for a, b in missing[:10]]
    skips = getattr(source, "skips", None)
    if skips is not None:
        info["skipped"] = skips.count
        info["skipped_examples"] = [{"frame": a, "reason": b} for a, b in skips.skipped[:10]]
    for key in (
        "invalid_poses",
        "no_pose",
        "unpaired",
        "unpaired_examples",
        "pair_dt",
        "incomplete",
        "incomplete_examples",
        "depth_registration",
        "damage",
        "preset",
        "color_topic",
        "depth_topic",
        "pose_topic",
        "cam_params_file",
        "n_total",
    ):
        if getattr(source, key, None) not in (None, ""):
            v = getattr(source, key)
            info[key] = str(v) if isinstance(v, Path) else v
    return info


def find_gaps(times: Sequence[float], factor: float = 3.0) -> list[dict]:
    """Steps between consecutive timestamps longer than ``factor`` x the median step."""
    if len(times) < 3:
        return []
    t = np.asarray(times, dtype=np.float64)
    dt = np.diff(t)
    med = float(np.median(dt))
    if med <= 0:
        return []
    return [
        {"after_index": int(i), "seconds": float(dt[i])} for i in np.nonzero(dt > factor * med)[0]
    ]
