"""``mcap`` source: ROS 2 recordings in mcap files, read with mcap + mcap-ros2-support (no ROS).

Colour: sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage (jpeg, png).
Depth: sensor_msgs/Image 16UC1 (mm, ``depth_scale``) or 32FC1 (m). Depth with a CameraInfo of its
own that differs from colour's is registered into the colour camera (gsg_core.io.register) with
the extrinsic from the config, /tf, or a RealSense recording's per-stream tf; without any, it is
refused with a message that says how to give one.
Intrinsics: sensor_msgs/CameraInfo (k, d, width, height) or ``intrinsics`` in the config.
Pose: nav_msgs/Odometry or geometry_msgs/PoseStamped on ``pose_topic``, or the tf2_msgs/TFMessage
chain (/tf, /tf_static) from ``world_frame`` to ``camera_frame``.

The file is read twice as a stream: a first pass indexes stamps and decodes the small messages
(poses, TF, camera info); the second decodes only the images of the frames it yields. Colour and
depth pair one-to-one by nearest header stamps within ``max_dt``; a frame without a pose within
``pose_max_dt`` gets none (the tracker estimates it). A truncated or corrupt file yields the frames
before the damage, with a warning saying where it stopped.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np

from gsg_core.errors import ShapeError, SourceError
from gsg_core.io.frames import (
    FrameOptions,
    RawFrame,
    SkipLog,
    associate,
    camera_dict,
    check_sizes,
    describe_unpaired,
    finish_frame,
    nearest,
    output_camera,
    pair_summary,
    rigid_pose,
    select_indices,
    unpaired_frames,
)
from gsg_core.io.register import register_depth
from gsg_core.registry import PluginSpec, requires_modules
from gsg_core.types import Camera, Frame, PoseSource
from gsg_plugins.sources import _mcap_msgs as M

log = logging.getLogger(__name__)


@dataclass(kw_only=True)
class McapConfig(FrameOptions):
    """Options of the ``mcap`` source. Empty topic names are detected from the message types."""

    path: Path
    """The .mcap file."""
    color_topic: str = ""
    """Colour topic (Image or CompressedImage); empty = the one image topic without 'depth'."""
    depth_topic: str = ""
    """Depth topic (Image 16UC1/32FC1); empty = the image topic with 'depth' in its name."""
    camera_info_topic: str = ""
    """CameraInfo of the colour stream; empty = the CameraInfo topic nearest the colour topic."""
    depth_camera_info_topic: str = ""
    """CameraInfo of the depth stream; empty = the CameraInfo topic nearest the depth topic, when
    that is another one than the colour's (none: depth is taken to be in the colour camera)."""
    depth_aligned: Optional[bool] = None
    """Whether depth is already in the colour camera (registered, e.g. aligned_depth_to_color).
    null = from the CameraInfos: aligned unless depth has its own with other intrinsics or size;
    true = use depth as it is; false = always register it into the colour camera."""
    color_from_depth: Optional[list[float]] = None
    """16 numbers, row-major: the rigid transform (metres) taking points from the depth camera's
    optical frame into the colour camera's, for registering depth; null = from /tf (the depth and
    colour images' frame_ids) or a RealSense recording's per-stream extrinsics."""
    pose_topic: str = ""
    """Odometry or PoseStamped topic; empty = the only one in the file (or none, or TF)."""
    world_frame: str = ""
    """With camera_frame: take poses from the TF chain world_frame -> camera_frame."""
    camera_frame: str = ""
    """Camera (optical) frame for the TF chain."""
    body_to_camera: Optional[list[float]] = None
    """16 numbers, row-major T_body_camera applied on the right of each pose (null = identity)."""
    max_dt: float = 0.02
    """Largest colour/depth stamp difference for a pair, seconds."""
    pose_max_dt: float = 0.05
    """Largest frame/pose stamp difference, seconds; beyond it the frame has no pose."""
    pose_source: Literal["odometry", "ground_truth"] = "odometry"
    """How the recorded poses are used: an initial estimate the tracker refines, or exact."""
    depth_scale: float = 1000.0
    """16-bit depth units per metre."""
    intrinsics: Optional[tuple[float, float, float, float]] = None
    """(fx, fy, cx, cy) when the recording has no CameraInfo (or to override it)."""


def _shared_prefix(a: str, b: str) -> int:
    """Length of the common prefix of two topic names."""
    n = 0
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        n += 1
    return n


def _mcap_available():
    return requires_modules("mcap", "mcap_ros2", extra="mcap")()


@dataclass
class _Stamp:
    t: float
    pos: int
    """Position of the message among its topic's messages, in file order."""


@dataclass
class _Item:
    t: float
    color_pos: int
    depth_pos: int
    pose: np.ndarray | None


@dataclass
class _Index:
    """What the first pass learned."""

    types: dict[str, str] = field(default_factory=dict)
    stamps: dict[str, list[_Stamp]] = field(default_factory=dict)
    infos: dict[str, object] = field(default_factory=dict)
    poses: dict[str, list[tuple[float, np.ndarray]]] = field(default_factory=dict)
    bad_poses: int = 0
    first: dict[str, tuple[str, object]] = field(default_factory=dict)
    """The first decoded message of each image topic (for the image size)."""
    transforms: dict[str, np.ndarray] = field(default_factory=dict)
    """The first geometry_msgs/Transform of each topic (a RealSense recording's extrinsics)."""
    messages: int = 0
    damage: str = ""


_READ_ERRORS: tuple[type[BaseException], ...] = (ValueError, struct.error, EOFError, OSError)
"""Besides McapError (and the decompressors' errors, added at run time): what a damaged stream
raises while records are parsed."""


def _read_errors() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError

    errs: list[type[BaseException]] = [McapError, *_READ_ERRORS]
    try:
        import zstandard

        errs.append(zstandard.ZstdError)
    except ImportError:
        pass
    return tuple(errs)


class McapSource:
    """Frames of a ROS 2 mcap recording (see the module docstring)."""

    def __init__(self, cfg: McapConfig) -> None:
        self.cfg = self.opts = cfg
        self.path = Path(cfg.path).expanduser()
        self.root = self.path
        self.skips = SkipLog()
        if not self.path.is_file():
            raise SourceError(f"mcap: file not found: {self.path}")
        self.extrinsic = np.eye(4)
        if cfg.body_to_camera is not None:
            if len(cfg.body_to_camera) != 16:
                raise SourceError(
                    f"mcap: body_to_camera needs 16 numbers, got {len(cfg.body_to_camera)}"
                )
            self.extrinsic = rigid_pose(
                np.array(cfg.body_to_camera).reshape(4, 4), "body_to_camera"
            )
        self.tf = M.TfBuffer()
        idx = self._scan()
        self.index = idx
        self.damage = idx.damage
        self.color_topic, self.depth_topic = self._image_topics(idx)
        self.info_topic = self._info_topic(idx)
        self.native, self.dist = self._camera(idx)
        self.pose_mode, pose_lookup = self._pose_lookup(idx)

        self.depth_registration = self._depth_mapping(idx)
        """How depth gets into the colour camera (``gsg sources inspect`` shows it)."""

        colors, depths = idx.stamps[self.color_topic], idx.stamps[self.depth_topic]
        ct, dt = [s.t for s in colors], [s.t for s in depths]
        pairs = associate(ct, dt, cfg.max_dt)
        missed = unpaired_frames(ct, dt, pairs)
        if not pairs:
            gaps = [e["nearest_dt"] for e in missed if e["nearest_dt"] is not None]
            closest = (
                f"; the nearest colour and depth stamps are {min(gaps):.3f} s apart (a larger "
                "source.max_dt pairs them)"
                if gaps
                else ""
            )
            raise SourceError(
                f"mcap: {self.path}: no colour/depth pairs within {cfg.max_dt} s "
                f"({len(colors)} on {self.color_topic}, {len(depths)} on {self.depth_topic})"
                f"{closest}: empty sequence" + (f"; {self.damage}" if self.damage else "")
            )
        self.n_total = len(pairs)
        self.unpaired = len(missed)
        """Colour and depth messages without a partner within max_dt (dropped by the recorder or
        the camera); ``gsg sources inspect`` reports them."""
        self.unpaired_examples = missed[:10]
        self.pair_dt = pair_summary(cfg.max_dt, [ct[i] - dt[j] for i, j in pairs])
        if missed:
            log.warning(
                "mcap: %s: %s (dropped)",
                self.path,
                describe_unpaired(missed, len(missed), cfg.max_dt),
            )
        self.no_pose = 0
        self.items: list[_Item] = []
        for k in select_indices(len(pairs), cfg):
            c, d = colors[pairs[k][0]], depths[pairs[k][1]]
            pose = pose_lookup(c.t)
            if pose is None and self.pose_mode != "none":
                self.no_pose += 1
            self.items.append(_Item(c.t, c.pos, d.pos, pose))
        if not self.items:
            raise SourceError(
                f"mcap: {self.path}: no frames selected (start={cfg.start}, end={cfg.end}, "
                f"stride={cfg.stride}) of {len(pairs)}"
            )

    # -- first pass ----------------------------------------------------------------------------
    def _messages(
        self, decode: Callable[[str, str], bool]
    ) -> Iterator[tuple[str, str, object, int, object]]:
        """(topic, datatype, raw Message, position within topic, decoded or None) in file order;
        a message is decoded when ``decode(topic, datatype)`` says so.

        Stops at the first damaged record; sets self._damage_msg. A topic to decode whose schema
        cannot be read, or whose messages are not ROS 2 (CDR), is a SourceError naming it."""
        from mcap.reader import NonSeekingReader

        decoders = M.SchemaDecoders(self.path)
        counts: dict[str, int] = {}
        n = 0
        self._damage_msg = ""
        with open(self.path, "rb") as f:
            reader = NonSeekingReader(f, validate_crcs=True)
            it = reader.iter_messages(log_time_order=False)
            while True:
                try:
                    schema, channel, message = next(it)
                except StopIteration:
                    return
                except _read_errors() as exc:
                    self._damage_msg = (
                        f"{self.path} is damaged or truncated after {n} messages "
                        f"({type(exc).__name__}: {exc or 'unexpected end of file'}); using what came before"
                    )
                    return
                n += 1
                topic = channel.topic
                dtype = M.normalise_type(schema.name) if schema is not None else ""
                pos = counts.get(topic, 0)
                counts[topic] = pos + 1
                decoded = None
                if decode(topic, dtype):
                    dec = decoders(topic, channel, schema)
                    if dec is None:
                        raise SourceError(
                            f"mcap: {self.path}: cannot read topic {topic} ({dtype or 'no type'}): "
                            + M.SchemaDecoders.unsupported(channel, schema)
                        )
                    try:
                        decoded = dec(message.data)
                    except (ValueError, struct.error, IndexError, KeyError) as exc:
                        log.warning(
                            "mcap: %s message %d on %s (%s) cannot be decoded: %s",
                            self.path,
                            pos,
                            topic,
                            dtype,
                            exc,
                        )
                yield topic, dtype, message, pos, decoded

    def _scan(self) -> _Index:
        idx = _Index()
        for topic, dtype, message, pos, msg in self._messages(lambda t, d: d in M.USED_TYPES):
            idx.messages += 1
            idx.types.setdefault(topic, dtype)
            if msg is None:
                continue
            if dtype in M.IMAGE_TYPES:
                idx.stamps.setdefault(topic, []).append(
                    _Stamp(M.stamp_seconds(msg.header, message.log_time), pos)
                )
                idx.first.setdefault(topic, (dtype, msg))
            elif dtype == M.CAMERA_INFO:
                idx.infos.setdefault(topic, msg)
            elif dtype in M.POSE_TYPES:
                what = f"{self.path}: {topic} message {pos}"
                try:
                    T = M.pose_of(msg, dtype, what)
                except SourceError as exc:
                    idx.bad_poses += 1
                    self.skips.add(what, str(exc))
                    continue
                idx.poses.setdefault(topic, []).append(
                    (M.stamp_seconds(msg.header, message.log_time), T)
                )
            elif dtype == M.TRANSFORM:
                what = f"{self.path}: {topic} message {pos}"
                try:
                    idx.transforms.setdefault(topic, M.transform_of(msg, what))
                except SourceError as exc:
                    self.skips.add(what, str(exc))
            elif dtype == M.TF:
                self.tf.add(
                    msg,
                    topic.endswith("tf_static"),
                    message.log_time,
                    f"{self.path}: {topic} message {pos}",
                )
        if self._damage_msg:
            idx.damage = self._damage_msg
            log.warning("mcap: %s", idx.damage)
        if idx.messages == 0:
            raise SourceError(
                f"mcap: {self.path}: no messages could be read"
                + (f" ({idx.damage})" if idx.damage else " (empty recording)")
            )
        self.tf.finalise()
        for v in idx.poses.values():
            v.sort(key=lambda e: e[0])
        return idx

    # -- topic choice -----------------------------------------------------------------------
    def _image_topics(self, idx: _Index) -> tuple[str, str]:
        images = sorted(t for t, d in idx.types.items() if d in M.IMAGE_TYPES)
        listing = ", ".join(f"{t} ({idx.types[t]})" for t in sorted(idx.types)) or "(none)"

        def pick(given: str, cands: list[str], what: str) -> str:
            if given:
                if given not in idx.types:
                    raise SourceError(
                        f"mcap: {self.path}: {what} topic {given!r} not found; topics: {listing}"
                    )
                if idx.types[given] not in M.IMAGE_TYPES:
                    raise SourceError(
                        f"mcap: {self.path}: {given} is {idx.types[given]}, not an image"
                    )
                if given not in idx.stamps:
                    raise SourceError(f"mcap: {self.path}: no readable messages on {given}")
                return given
            if len(cands) > 1:
                aligned = [c for c in cands if "aligned" in c]
                cands = aligned if len(aligned) == 1 else cands
            if len(cands) != 1:
                raise SourceError(
                    f"mcap: {self.path}: cannot choose the {what} topic among {cands or 'none'}; "
                    f"set source.{what}_topic (topics: {listing})"
                )
            if cands[0] not in idx.stamps:
                raise SourceError(f"mcap: {self.path}: no readable messages on {cands[0]}")
            return cands[0]

        depth = pick(self.cfg.depth_topic, [t for t in images if "depth" in t.lower()], "depth")
        color = pick(
            self.cfg.color_topic,
            [t for t in images if "depth" not in t.lower() and t != depth],
            "color",
        )
        return color, depth

    def _info_topic(self, idx: _Index) -> str:
        if self.cfg.camera_info_topic:
            if self.cfg.camera_info_topic not in idx.infos:
                raise SourceError(
                    f"mcap: {self.path}: no CameraInfo on {self.cfg.camera_info_topic}"
                )
            return self.cfg.camera_info_topic
        if not idx.infos:
            return ""
        return max(sorted(idx.infos), key=lambda t: _shared_prefix(t, self.color_topic))

    def _depth_info_topic(self, idx: _Index) -> str:
        """The depth stream's own CameraInfo topic, or "" when it has none."""
        given = self.cfg.depth_camera_info_topic
        if given:
            if given not in idx.infos:
                raise SourceError(f"mcap: {self.path}: no CameraInfo on {given}")
            return given
        if not idx.infos:
            return ""
        best = max(sorted(idx.infos), key=lambda t: _shared_prefix(t, self.depth_topic))
        return "" if best == self.info_topic else best

    def _image_size(self, idx: _Index, topic: str) -> tuple[int, int]:
        dtype, first = idx.first[topic]
        if dtype == M.IMAGE:
            return int(first.width), int(first.height)
        what = f"{self.path}: first message on {topic}"
        if topic == self.depth_topic:
            img = M.decode_depth(first, dtype, what, self.cfg.depth_scale)
        else:
            img = M.decode_color(first, dtype, what)
        return img.shape[1], img.shape[0]

    def _info_camera(
        self, idx: _Index, info_topic: str, image_topic: str
    ) -> tuple[Camera, list[float] | None]:
        """Camera (K, at the images' size) and OpenCV distortion (or None) of a CameraInfo."""
        w, h = self._image_size(idx, image_topic)
        info = idx.infos[info_topic]
        iw, ih = int(info.width) or w, int(info.height) or h
        if (iw, ih) != (w, h):
            raise SourceError(
                f"mcap: {self.path}: CameraInfo on {info_topic} is {iw}x{ih} but images on "
                f"{image_topic} are {w}x{h}"
            )
        dist = None
        if info.distortion_model in ("plumb_bob", "rational_polynomial") and len(info.d):
            dist = [float(v) for v in info.d]
        try:
            return Camera.from_K(np.array(info.k, dtype=np.float64).reshape(3, 3), w, h), dist
        except (ShapeError, ValueError) as exc:  # a zero, non-finite or short K
            raise SourceError(f"mcap: {self.path}: CameraInfo on {info_topic}: {exc}") from None

    def _camera(self, idx: _Index) -> tuple[Camera, list[float] | None]:
        self.info_camera: Camera | None = None
        dist = None
        if self.info_topic:
            self.info_camera, dist = self._info_camera(idx, self.info_topic, self.color_topic)
            if self.cfg.intrinsics is None:
                return self.info_camera, dist
        if self.cfg.intrinsics is None:
            raise SourceError(
                f"mcap: {self.path}: no CameraInfo topic; set source.intrinsics: [fx, fy, cx, cy]"
            )
        w, h = self._image_size(idx, self.color_topic)
        fx, fy, cx, cy = self.cfg.intrinsics
        return Camera(fx, fy, cx, cy, w, h), dist

    # -- depth in the colour camera --------------------------------------------------------------
    def _depth_mapping(self, idx: _Index) -> dict:
        """Whether depth is used as it is or registered into the colour camera (then
        ``self._registration`` holds the depth camera and T_color_depth), and why."""
        cfg = self.cfg
        self._registration: tuple[Camera, np.ndarray] | None = None
        topic = self._depth_info_topic(idx)
        if cfg.depth_aligned:
            return {"mode": "aligned", "why": "source.depth_aligned is true"}
        if not topic:
            if cfg.depth_aligned is False:
                raise SourceError(
                    f"mcap: {self.path}: source.depth_aligned is false but depth on "
                    f"{self.depth_topic} has no CameraInfo of its own to register it with; "
                    "set source.depth_camera_info_topic"
                )
            return {
                "mode": "aligned",
                "why": f"{self.depth_topic} has no CameraInfo of its own: taken to be in the "
                "colour camera",
            }
        dcam, _ = self._info_camera(idx, topic, self.depth_topic)
        if cfg.depth_aligned is None and dcam == self.info_camera:
            return {"mode": "aligned", "why": f"its CameraInfo ({topic}) is the colour camera's"}
        T, origin, why = self._color_from_depth(idx)
        if T is None:
            ccam = self.info_camera or self.native
            raise SourceError(
                f"mcap: {self.path}: depth on {self.depth_topic} is not in the colour camera (its "
                f"CameraInfo on {topic}: fx {dcam.fx:.1f}, {dcam.width}x{dcam.height}; colour: fx "
                f"{ccam.fx:.1f}, {ccam.width}x{ccam.height}) and the recording has no "
                f"depth-to-colour extrinsic ({why}); set source.color_from_depth (16 numbers, "
                "row-major T_color_depth) to register it, or source.depth_aligned=true if it is "
                "registered already"
            )
        self._registration = (dcam, T)
        return {
            "mode": "registered",
            "why": f"depth has its own camera ({topic}); extrinsic: {why}",
            "depth_intrinsics": camera_dict(dcam),
            "extrinsic_from": origin,
            "color_from_depth": T.tolist(),
        }

    def _color_from_depth(self, idx: _Index) -> tuple[np.ndarray | None, str, str]:
        """(T_color_depth or None, where from: config / tf / realsense, in words)."""
        cfg = self.cfg
        if cfg.color_from_depth is not None:
            if len(cfg.color_from_depth) != 16:
                raise SourceError(
                    f"mcap: source.color_from_depth needs 16 numbers, got {len(cfg.color_from_depth)}"
                )
            T = np.array(cfg.color_from_depth, dtype=np.float64).reshape(4, 4)
            return rigid_pose(T, "source.color_from_depth"), "config", "source.color_from_depth"
        fc, fd = (self._frame_id(idx, t) for t in (self.color_topic, self.depth_topic))
        if fc and fd and fc != fd:
            chain = self.tf.chain(fc, fd)
            T = None if chain is None else self.tf.lookup(chain, idx.stamps[self.color_topic][0].t,
                                                          math.inf)  # fmt: skip
            if T is not None:
                return T, "tf", f"tf from {fd} to {fc}"
            tf_why = f"no tf between the images' frames {fd!r} and {fc!r}"
        else:
            tf_why = f"the images' frame_ids {fd!r} and {fc!r} name no two frames"
        T = M.realsense_extrinsic(idx.transforms, self.color_topic, self.depth_topic)
        if T is not None:
            return T, "realsense", "the RealSense recording's per-stream tf"
        return None, "", f"{tf_why}; no RealSense <stream>/tf topics"

    @staticmethod
    def _frame_id(idx: _Index, topic: str) -> str:
        header = getattr(idx.first[topic][1], "header", None)
        return str(getattr(header, "frame_id", "") or "").strip("/")

    def _pose_lookup(self, idx: _Index):
        cfg = self.cfg
        if cfg.world_frame or cfg.camera_frame:
            if not (cfg.world_frame and cfg.camera_frame):
                raise SourceError("mcap: set both world_frame and camera_frame for TF poses")
            chain = self.tf.chain(cfg.world_frame, cfg.camera_frame)
            if chain is None:
                raise SourceError(
                    f"mcap: {self.path}: no TF chain from {cfg.world_frame!r} to {cfg.camera_frame!r}"
                )
            return "tf", lambda t: self._post(self.tf.lookup(chain, t, cfg.pose_max_dt))
        topic = cfg.pose_topic
        if not topic:
            cands = sorted(t for t, d in idx.types.items() if d in M.POSE_TYPES)
            if len(cands) > 1:
                raise SourceError(
                    f"mcap: {self.path}: several pose topics {cands}; set source.pose_topic"
                )
            if not cands:
                return "none", lambda t: None
            topic = cands[0]
        elif topic not in idx.types:
            raise SourceError(f"mcap: {self.path}: pose topic {topic!r} not found")
        samples = idx.poses.get(topic, [])
        times = np.array([t for t, _ in samples])
        self.pose_topic = topic

        def lookup(t: float) -> np.ndarray | None:
            k = nearest(times, t, cfg.pose_max_dt) if len(times) else None
            return None if k is None else self._post(samples[k][1])

        return "topic", lookup

    def _post(self, T: np.ndarray | None) -> np.ndarray | None:
        return None if T is None else T @ self.extrinsic

    # -- FrameSource ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.items)

    def index_times(self) -> list[float]:
        """Colour stamps of every selected frame (for gap reports)."""
        return [it.t for it in self.items]

    @property
    def camera(self) -> Camera:
        return output_camera(self.native, self.opts)

    def __iter__(self) -> Iterator[Frame]:
        want_c = {it.color_pos: i for i, it in enumerate(self.items)}
        want_d = {it.depth_pos: i for i, it in enumerate(self.items)}
        topics = {self.color_topic, self.depth_topic}
        pending: dict[int, dict[str, tuple[str, object]]] = {}
        ready: dict[int, Frame | None] = {}
        nxt, out = 0, 0
        for topic, dtype, _message, pos, msg in self._messages(lambda t, d: t in topics):
            if topic not in topics or msg is None:
                continue
            table = want_c if topic == self.color_topic else want_d
            i = table.get(pos)
            if i is None:
                continue
            slot = pending.setdefault(i, {})
            slot["color" if topic == self.color_topic else "depth"] = (dtype, msg)
            if len(slot) < 2:
                continue
            del pending[i]
            ready[i] = self._frame(i, slot)
            while nxt in ready:
                frame = ready.pop(nxt)
                nxt += 1
                if frame is not None:
                    frame.index = out
                    out += 1
                    yield frame
        for i in sorted(ready):
            frame = ready[i]
            if frame is not None:
                frame.index = out
                out += 1
                yield frame
        if self._damage_msg:
            log.warning("mcap: %s (%d of %d frames read)", self._damage_msg, out, len(self.items))

    def _register(self, depth: np.ndarray, name: str) -> np.ndarray:
        dcam, T = self._registration
        if depth.shape != (dcam.height, dcam.width):
            raise SourceError(
                f"{name}: depth is {depth.shape[1]}x{depth.shape[0]}, its CameraInfo "
                f"{dcam.width}x{dcam.height}"
            )
        # CameraInfo K puts pixel centres at integer coordinates (OpenCV)
        return register_depth(depth, dcam, self.native, T, pixel_centre=0.0)

    def _frame(self, i: int, slot: dict) -> Frame | None:
        item = self.items[i]
        name = f"{self.path} frame {i} (t={item.t:.6f})"
        try:
            cdt, cmsg = slot["color"]
            ddt, dmsg = slot["depth"]
            rgb = M.decode_color(cmsg, cdt, f"{name} {self.color_topic}")
            depth = M.decode_depth(dmsg, ddt, f"{name} {self.depth_topic}", self.cfg.depth_scale)
            if self._registration is not None:
                depth = self._register(depth, name)
            raw = RawFrame(rgb, depth, item.t, name=name)
            if item.pose is not None:
                raw.pose = item.pose
                raw.pose_source = (
                    PoseSource.GROUND_TRUTH
                    if self.cfg.pose_source == "ground_truth"
                    else PoseSource.ODOMETRY
                )
                if self.cfg.pose_source == "ground_truth":
                    raw.gt_pose = item.pose
            check_sizes(raw, self.native, name)
            return finish_frame(raw, i, self.native, self.opts, self.dist)
        except SourceError as exc:
            if self.opts.on_error == "skip":
                self.skips.add(name, str(exc))
                return None
            raise


PLUGIN_SPECS = [
    PluginSpec(
        "mcap",
        "source",
        McapConfig,
        McapSource,
        "ROS 2 mcap recording: Image/CompressedImage colour, 16UC1/32FC1 depth, CameraInfo, "
        "Odometry/PoseStamped/TF poses",
        _mcap_available,
    )
]
