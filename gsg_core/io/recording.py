"""Write frames into an mcap file in the ROS 2 schema the ``mcap`` source reads (``gsg record``).

Topics (defaults of ``McapTopics``; the mcap source's auto-detection finds them):
  color        sensor_msgs/msg/Image rgb8, or sensor_msgs/msg/CompressedImage jpeg/png
  depth        sensor_msgs/msg/Image 16UC1 in millimetres (aligned to colour)
  camera_info  sensor_msgs/msg/CameraInfo (plumb_bob, k = colour intrinsics)
  depth_info   the same CameraInfo beside the depth topic: depth is in the colour camera
  odom         nav_msgs/msg/Odometry of the colour optical frame in the world, when a frame has a pose

The message definitions below are the ROS 2 ones, concatenated with their dependencies the way
rosbag2 stores them, so any ROS 2 tool (Foxglove, ros2 bag) can read the recording.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from gsg_core.errors import SourceError
from gsg_core.types import Frame

_SEP = "=" * 80 + "\n"

_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = (
    "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
)


def _msgdef(main: str, *deps: str) -> str:
    return main + "".join(_SEP + d for d in deps)


MSGDEFS: dict[str, str] = {
    "sensor_msgs/msg/Image": _msgdef(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
        _HEADER,
        _TIME,
    ),
    "sensor_msgs/msg/CompressedImage": _msgdef(
        "std_msgs/Header header\nstring format\nuint8[] data\n", _HEADER, _TIME
    ),
    "sensor_msgs/msg/CameraInfo": _msgdef(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
        _HEADER,
        _TIME,
        "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
        "uint32 width\nbool do_rectify\n",
    ),
    "nav_msgs/msg/Odometry": _msgdef(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n",
        _HEADER,
        _TIME,
        "MSG: geometry_msgs/PoseWithCovariance\ngeometry_msgs/Pose pose\nfloat64[36] covariance\n",
        _POSE,
        _POINT,
        _QUAT,
        "MSG: geometry_msgs/TwistWithCovariance\ngeometry_msgs/Twist twist\nfloat64[36] covariance\n",
        "MSG: geometry_msgs/Twist\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
        _VECTOR3,
    ),
    "geometry_msgs/msg/PoseStamped": _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n", _HEADER, _TIME, _POSE, _POINT, _QUAT
    ),
    "tf2_msgs/msg/TFMessage": _msgdef(
        "geometry_msgs/TransformStamped[] transforms\n",
        "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/Transform transform\n",
        _HEADER,
        _TIME,
        "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n"
        "geometry_msgs/Quaternion rotation\n",
        _VECTOR3,
        _QUAT,
    ),
}
"""ROS 2 message definitions (datatype -> concatenated .msg text) for mcap_ros2's writer."""


def ros_stamp(t: float) -> dict:
    """Seconds -> builtin_interfaces/Time (sec, nanosec)."""
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def pose_msg(T: np.ndarray) -> dict:
    """4x4 -> geometry_msgs/Pose (quaternion x y z w)."""
    from gsg_core.geometry import rotmat_to_quat_np

    w, x, y, z = rotmat_to_quat_np(T[:3, :3])
    px, py, pz = (float(v) for v in T[:3, 3])
    return {
        "position": {"x": px, "y": py, "z": pz},
        "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
    }


@dataclass
class McapTopics:
    """Topic and frame names of a recording."""

    color: str = "/camera/color/image_raw"
    """Colour images."""
    depth: str = "/camera/aligned_depth_to_color/image_raw"
    """Depth images aligned to colour."""
    camera_info: str = "/camera/color/camera_info"
    """Intrinsics of the colour stream."""
    depth_info: str = "/camera/aligned_depth_to_color/camera_info"
    """Intrinsics of the depth stream: the colour camera's (the depth is aligned to colour)."""
    odom: str = "/odom"
    """Camera poses (nav_msgs/Odometry), when frames have them."""
    world_frame: str = "world"
    """frame_id of the poses."""
    camera_frame: str = "camera_color_optical_frame"
    """frame_id of the images and child_frame_id of the poses."""


class FrameMcapWriter:
    """Append frames to an mcap file (``with FrameMcapWriter(path) as w: w.write(frame)``).

    The file is written beside ``path`` and renamed into place on ``close`` (a crash leaves the
    previous file, or a ``.partial`` one the mcap source can still read up to the damage).
    """

    def __init__(
        self,
        path: str | Path,
        topics: McapTopics | None = None,
        color_format: Literal["raw", "jpeg", "png"] = "raw",
        depth_scale: float = 1000.0,
    ) -> None:
        from mcap_ros2.writer import Writer

        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        self.topics = topics or McapTopics()
        self.color_format = color_format
        self.depth_scale = depth_scale
        self.count = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.tmp, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file)
        self._schemas = {
            name: self._writer.register_msgdef(name, text) for name, text in MSGDEFS.items()
        }

    def __enter__(self) -> FrameMcapWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)

    def _header(self, t: float, frame_id: str) -> dict:
        return {"stamp": ros_stamp(t), "frame_id": frame_id}

    def write(self, frame: Frame) -> None:
        """Write one frame: camera infos, colour, depth (mm) and, if it has one, its pose."""
        import cv2

        t, tp = frame.timestamp, self.topics
        ns = int(round(t * 1e9))
        cam = frame.camera
        h, w = cam.height, cam.width
        info = {
            "header": self._header(t, tp.camera_frame),
            "height": h,
            "width": w,
            "distortion_model": "plumb_bob",
            "d": [0.0] * 5,
            "k": cam.K.reshape(-1).tolist(),
            "r": np.eye(3).reshape(-1).tolist(),
            "p": np.hstack([cam.K, np.zeros((3, 1))]).reshape(-1).tolist(),
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }
        self._put(tp.camera_info, "sensor_msgs/msg/CameraInfo", info, ns)
        self._put(tp.depth_info, "sensor_msgs/msg/CameraInfo", info, ns)
        if self.color_format == "raw":
            msg = {
                "header": self._header(t, tp.camera_frame),
                "height": h,
                "width": w,
                "encoding": "rgb8",
                "is_bigendian": 0,
                "step": 3 * w,
                "data": np.ascontiguousarray(frame.rgb).tobytes(),
            }
            self._put(tp.color, "sensor_msgs/msg/Image", msg, ns)
        else:
            ext = ".jpg" if self.color_format == "jpeg" else ".png"
            ok, buf = cv2.imencode(ext, cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
            if not ok:
                raise SourceError(
                    f"frame {frame.index}: could not encode colour as {self.color_format}"
                )
            msg = {
                "header": self._header(t, tp.camera_frame),
                "format": self.color_format,
                "data": buf.tobytes(),
            }
            self._put(tp.color, "sensor_msgs/msg/CompressedImage", msg, ns)
        mm = np.clip(np.round(frame.depth * self.depth_scale), 0, 65535).astype("<u2")
        depth = {
            "header": self._header(t, tp.camera_frame),
            "height": h,
            "width": w,
            "encoding": "16UC1",
            "is_bigendian": 0,
            "step": 2 * w,
            "data": mm.tobytes(),
        }
        self._put(tp.depth, "sensor_msgs/msg/Image", depth, ns)
        if frame.pose is not None:
            odom = {
                "header": self._header(t, tp.world_frame),
                "child_frame_id": tp.camera_frame,
                "pose": {"pose": pose_msg(frame.pose), "covariance": [0.0] * 36},
                "twist": {
                    "twist": {
                        "linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0},
                    },
                    "covariance": [0.0] * 36,
                },
            }
            self._put(tp.odom, "nav_msgs/msg/Odometry", odom, ns)
        self.count += 1

    def _put(self, topic: str, datatype: str, msg: dict, ns: int) -> None:
        self._writer.write_message(
            topic, self._schemas[datatype], msg, log_time=ns, publish_time=ns
        )

    def close(self, keep: bool = True) -> Path:
        """Finish the file and move it into place (``keep=False`` leaves the ``.partial`` file)."""
        import os

        if self._file.closed:
            return self.path
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        if keep:
            os.replace(self.tmp, self.path)
            return self.path
        return self.tmp


def record_frames(frames, writer: FrameMcapWriter, max_frames: int = 0, on_frame=None) -> dict:
    """Write frames from an iterable until it ends, ``max_frames`` are written, or Ctrl-C (the
    file is finished either way). Returns {frames, seconds, interrupted}."""
    import time

    t0 = time.monotonic()
    interrupted = False
    try:
        for frame in frames:
            writer.write(frame)
            if on_frame is not None:
                on_frame(writer.count)
            if max_frames and writer.count >= max_frames:
                break
    except KeyboardInterrupt:
        interrupted = True
    return {"frames": writer.count, "seconds": time.monotonic() - t0, "interrupted": interrupted}
