"""Decoding of the ROS 2 messages the mcap source reads: images, camera info, poses, TF chains,
and the schemas they come with.

Plain functions on decoded mcap_ros2 messages (attribute access, ROS 2 field names). Schemas that
carry ROS 1 field names (a ROS 1 bag converted to mcap keeps sensor_msgs/CameraInfo's ``D``,
``K``, ``R``, ``P``) are read with the names lower-cased: CDR is positional, so the bytes decode
the same.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import re
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gsg_core.errors import SourceError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF = "tf2_msgs/msg/TFMessage"
TRANSFORM = "geometry_msgs/msg/Transform"
"""A RealSense SDK recording's per-stream extrinsics (``<stream>/tf/<reference>``)."""
IMAGE_TYPES = (IMAGE, COMPRESSED)
POSE_TYPES = (ODOMETRY, POSE_STAMPED)
USED_TYPES = (*IMAGE_TYPES, CAMERA_INFO, *POSE_TYPES, TF, TRANSFORM)
"""The message types the mcap source decodes; other topics are only counted."""

_ROS2_NAME = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
_FIELD = re.compile(r"^(\s*)(\S+)(\s+)([A-Za-z][A-Za-z0-9_]*)(\s.*)?$")


def ros2_field_names(text: str) -> str:
    """A concatenated message definition with every field name that is not a valid ROS 2 name
    lower-cased (``float64[9] K`` -> ``float64[9] k``). Constants (``uint8 MONO=0``), comments,
    ``MSG:`` lines and separators are kept as they are."""
    out = []
    for line in text.splitlines():
        code = line.split("#", 1)[0]
        m = _FIELD.match(code)
        if m and "=" not in code and m.group(2) != "MSG:" and not _ROS2_NAME.match(m.group(4)):
            rest = line[m.end(4) :]
            line = f"{m.group(1)}{m.group(2)}{m.group(3)}{m.group(4).lower()}{rest}"
        out.append(line)
    return "\n".join(out) + ("\n" if text.endswith("\n") else "")


class SchemaDecoders:
    """CDR decoders of a file's ros2msg schemas, one per schema id (mcap_ros2's parser), reading
    ROS 1 field names as lower case. A schema that still cannot be parsed is a SourceError
    naming the file, the topic, the schema and the parser's complaint."""

    def __init__(self, path: object) -> None:
        from mcap_ros2.decoder import DecoderFactory

        self.path = path
        self._factory = DecoderFactory()
        self._cache: dict[int, Callable | None] = {}

    def __call__(self, topic: str, channel, schema) -> Callable | None:
        """The decoder of a channel's messages; None when they are not CDR with a ros2msg
        schema (``unsupported`` says why)."""
        if schema is None or channel.message_encoding != "cdr" or schema.encoding != "ros2msg":
            return None
        if schema.id in self._cache:
            return self._cache[schema.id]
        from mcap.records import Schema

        text = schema.data.decode("utf-8", errors="replace")
        fixed = ros2_field_names(text)
        if fixed != text:  # renamed before parsing: the parser prints what it rejects
            schema = Schema(id=schema.id, name=schema.name, encoding=schema.encoding,
                            data=fixed.encode())  # fmt: skip
        said = io.StringIO()  # the parser prints the line it rejects to stderr
        try:
            with contextlib.redirect_stderr(said):
                dec = self._factory.decoder_for(channel.message_encoding, schema)
        except Exception as exc:  # the vendored rosidl parser raises NameError, ValueError, ...
            line = said.getvalue().strip().splitlines()
            raise SourceError(
                f"mcap: {self.path}: topic {topic}: cannot read its schema {schema.name} "
                f"({schema.encoding}): {type(exc).__name__}: {exc}"
                + (f" [{line[-1]}]" if line else "")
            ) from None
        self._cache[schema.id] = dec
        return dec

    @staticmethod
    def unsupported(channel, schema) -> str:
        """Why a channel has no decoder (empty when it has one or may have one)."""
        if schema is None:
            return "it has no schema"
        if channel.message_encoding != "cdr" or schema.encoding != "ros2msg":
            return (
                f"its messages are {channel.message_encoding!r} with a {schema.encoding!r} schema; "
                "the mcap source reads ROS 2 recordings (cdr, ros2msg), e.g. a ROS 1 bag "
                "converted with rosbags-convert --dst-storage mcap"
            )
        return ""


def normalise_type(name: str) -> str:
    """'sensor_msgs/Image' (ROS 1 style) -> 'sensor_msgs/msg/Image'."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def stamp_seconds(header, log_time_ns: int) -> float:
    """header.stamp in seconds; the log time when the stamp is zero (unset)."""
    st = getattr(header, "stamp", None)
    if st is not None and (st.sec or st.nanosec):
        return st.sec + st.nanosec * 1e-9
    return log_time_ns * 1e-9


def _rows(msg, dtype: np.dtype, channels: int, what: str) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = bytes(msg.data)
    item = np.dtype(dtype).itemsize * channels
    if step < w * item or len(data) < step * h:
        raise SourceError(
            f"{what}: image data too short for {w}x{h} {msg.encoding} (step {step}, {len(data)} bytes)"
        )
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    rows = np.frombuffer(data, np.uint8, count=step * h).reshape(h, step)[:, : w * item]
    img = (
        np.ascontiguousarray(rows).view(dt).reshape(h, w, channels)
        if channels > 1
        else (np.ascontiguousarray(rows).view(dt).reshape(h, w))
    )
    return img.astype(np.dtype(dtype).newbyteorder("="))


def decode_color(msg, datatype: str, what: str) -> np.ndarray:
    """sensor_msgs Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage -> [H,W,3] uint8 RGB."""
    import cv2

    if datatype == COMPRESSED:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise SourceError(f"{what}: cannot decode compressed colour image ({msg.format!r})")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    enc = msg.encoding.lower()
    if enc in ("rgb8", "bgr8"):
        img = _rows(msg, np.uint8, 3, what)
        return img if enc == "rgb8" else img[:, :, ::-1].copy()
    if enc in ("rgba8", "bgra8"):
        img = _rows(msg, np.uint8, 4, what)[:, :, :3]
        return np.ascontiguousarray(img if enc == "rgba8" else img[:, :, ::-1])
    if enc in ("mono8", "8uc1"):
        return np.repeat(_rows(msg, np.uint8, 1, what)[:, :, None], 3, axis=2)
    raise SourceError(
        f"{what}: unsupported colour encoding {msg.encoding!r} (rgb8, bgr8, rgba8, mono8)"
    )


def decode_depth(msg, datatype: str, what: str, scale_16u: float) -> np.ndarray:
    """Image 16UC1/mono16 (units of 1/scale_16u m) or 32FC1 (metres), or a PNG CompressedImage
    (incl. compressed_depth_image_transport's 'compressedDepth') -> [H,W] float32 metres."""
    import cv2

    if datatype == COMPRESSED:
        data = bytes(msg.data)
        if "compresseddepth" in msg.format.lower():
            data = data[12:]  # the transport's config header precedes the PNG
        raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            raise SourceError(f"{what}: compressed depth must be a 16-bit PNG ({msg.format!r})")
        return raw.astype(np.float32) / np.float32(scale_16u)
    enc = msg.encoding.lower()
    if enc in ("16uc1", "mono16"):
        return _rows(msg, np.uint16, 1, what).astype(np.float32) / np.float32(scale_16u)
    if enc == "32fc1":
        d = _rows(msg, np.float32, 1, what)
        return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
    raise SourceError(f"{what}: unsupported depth encoding {msg.encoding!r} (16UC1 mm, 32FC1 m)")


def pose_to_matrix(position, orientation, what: str) -> np.ndarray:
    """geometry_msgs Point/Vector3 + Quaternion (x y z w) -> 4x4."""
    from gsg_core.io.frames import pose_from_tum

    vals = [
        position.x,
        position.y,
        position.z,
        orientation.x,
        orientation.y,
        orientation.z,
        orientation.w,
    ]
    return pose_from_tum(vals, what)


def transform_of(msg, what: str) -> np.ndarray:
    """4x4 of a geometry_msgs Transform (translation + rotation quaternion x y z w)."""
    return pose_to_matrix(msg.translation, msg.rotation, what)


def realsense_extrinsic(
    transforms: dict[str, np.ndarray], color_topic: str, depth_topic: str
) -> np.ndarray | None:
    """T_color_depth from a RealSense SDK recording's per-stream extrinsics, or None.

    Beside ``<stream>/image/data`` the SDK writes ``<stream>/tf/<ref>`` (geometry_msgs/Transform,
    first message of each in ``transforms``): the transform taking points from the reference
    stream ``ref``'s frame into that stream's. With the same reference for both streams,
    T_color_depth = tf(colour) @ tf(depth)^-1.
    """
    from gsg_core.geometry import invert_pose_np

    def of(topic: str) -> dict[str, np.ndarray]:
        if "/image/" not in topic:
            return {}
        prefix = topic.rsplit("/image/", 1)[0] + "/tf/"
        return {t[len(prefix) :]: T for t, T in transforms.items() if t.startswith(prefix)}

    c, d = of(color_topic), of(depth_topic)
    common = sorted(set(c) & set(d))
    if not common:
        return None
    return c[common[0]] @ invert_pose_np(d[common[0]])


def pose_of(msg, datatype: str, what: str) -> np.ndarray:
    """World-from-body 4x4 of an Odometry or PoseStamped message."""
    p = msg.pose.pose if datatype == ODOMETRY else msg.pose
    return pose_to_matrix(p.position, p.orientation, what)


@dataclass
class TfBuffer:
    """Time-stamped parent->child transforms from /tf and /tf_static, and chain look-up."""

    dynamic: dict[tuple[str, str], list[tuple[float, np.ndarray]]] = field(
        default_factory=lambda: defaultdict(list)
    )
    static: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)

    def add(self, msg, is_static: bool, log_time_ns: int, what: str) -> None:
        for tr in msg.transforms:
            parent = tr.header.frame_id.lstrip("/")
            child = tr.child_frame_id.lstrip("/")
            T = pose_to_matrix(tr.transform.translation, tr.transform.rotation, what)
            if is_static:
                self.static[(parent, child)] = T
            else:
                self.dynamic[(parent, child)].append((stamp_seconds(tr.header, log_time_ns), T))

    def finalise(self) -> None:
        for edges in self.dynamic.values():
            edges.sort(key=lambda e: e[0])
        self._times = {k: [t for t, _ in v] for k, v in self.dynamic.items()}

    def _edge(self, parent: str, child: str, t: float, max_dt: float) -> np.ndarray | None:
        if (parent, child) in self.static:
            return self.static[(parent, child)]
        times = self._times.get((parent, child))
        if not times:
            return None
        k = bisect.bisect_left(times, t)
        best = min((j for j in (k - 1, k) if 0 <= j < len(times)), key=lambda j: abs(times[j] - t))
        if abs(times[best] - t) > max_dt:
            return None
        return self.dynamic[(parent, child)][best][1]

    def chain(self, world: str, camera: str) -> list[tuple[str, str, bool]] | None:
        """Edges (parent, child, forward) from ``world`` to ``camera`` through the TF tree."""
        adj: dict[str, list[tuple[str, str, str, bool]]] = defaultdict(list)
        for parent, child in [*self.static, *self.dynamic]:
            adj[parent].append((child, parent, child, True))
            adj[child].append((parent, parent, child, False))
        prev: dict[str, tuple[str, tuple[str, str, bool]] | None] = {world: None}
        queue = deque([world])
        while queue:
            node = queue.popleft()
            if node == camera:
                break
            for nxt, parent, child, fwd in adj[node]:
                if nxt not in prev:
                    prev[nxt] = (node, (parent, child, fwd))
                    queue.append(nxt)
        if camera not in prev:
            return None
        path = []
        node = camera
        while prev[node] is not None:
            node, edge = prev[node]
            path.append(edge)
        return path[::-1]

    def lookup(
        self, chain: list[tuple[str, str, bool]], t: float, max_dt: float
    ) -> np.ndarray | None:
        """World-from-camera at time ``t``: every dynamic edge within ``max_dt``, else None."""
        from gsg_core.geometry import invert_pose_np

        T = np.eye(4)
        for parent, child, fwd in chain:
            E = self._edge(parent, child, t, max_dt)
            if E is None:
                return None
            T = T @ (E if fwd else invert_pose_np(E))
        return T
