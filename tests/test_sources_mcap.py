"""The mcap source on recordings written here with mcap_ros2's writer (ROS 2 message definitions
as text), read back and checked numerically; truncated and corrupt files; gsg's own writer."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("mcap_ros2")

from mcap_ros2.writer import Writer  # noqa: E402

from gsg_core.errors import SourceError  # noqa: E402
from gsg_core.geometry import rotmat_to_quat_np  # noqa: E402
from gsg_core.io.recording import MSGDEFS, FrameMcapWriter, McapTopics, ros_stamp  # noqa: E402
from gsg_core.types import Camera, Frame, PoseSource  # noqa: E402
from gsg_plugins.sources.mcap_source import McapConfig, McapSource  # noqa: E402

W, H = 32, 24
CAM = Camera(20.0, 21.0, 15.5, 11.5, W, H)


def _rgb(k: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return np.stack([(xx * 8 + k) % 256, (yy * 10) % 256, np.full_like(xx, 30 * k)], -1).astype(
        np.uint8
    )


def _depth_mm(k: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    d = (800 + 25 * xx + 9 * yy + 50 * k).astype(np.uint16)
    d[0, 0] = 0
    return d


def _pose(k: int) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]) * (k + 1))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.3 * k, -0.1, 1.2 + 0.05 * k]
    return T


def _header(t: float, frame: str = "camera_color_optical_frame") -> dict:
    return {"stamp": ros_stamp(t), "frame_id": frame}


def _pose_dict(T: np.ndarray) -> dict:
    w, x, y, z = rotmat_to_quat_np(T[:3, :3])
    return {
        "position": dict(zip("xyz", map(float, T[:3, 3]), strict=True)),
        "orientation": {"x": x, "y": y, "z": z, "w": w},
    }


def _tf(parent: str, child: str, T: np.ndarray, t: float) -> dict:
    """A geometry_msgs/msg/TransformStamped of child in parent at time t."""
    w, x, y, z = rotmat_to_quat_np(T[:3, :3])
    return {
        "header": _header(t, parent),
        "child_frame_id": child,
        "transform": {
            "translation": dict(zip("xyz", map(float, T[:3, 3]), strict=True)),
            "rotation": {"x": x, "y": y, "z": z, "w": w},
        },
    }


def _image(t: float, width: int, encoding: str, step: int, data: bytes) -> dict:
    """A sensor_msgs/msg/Image message of H rows."""
    return {"header": _header(t), "height": H, "width": width, "encoding": encoding,
            "is_bigendian": 0, "step": step, "data": data}  # fmt: skip


def _info(t: float) -> dict:
    K = CAM.K
    return {
        "header": _header(t),
        "height": H,
        "width": W,
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": K.reshape(-1).tolist(),
        "r": np.eye(3).reshape(-1).tolist(),
        "p": np.hstack([K, np.zeros((3, 1))]).reshape(-1).tolist(),
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


class Rec:
    """A tiny wrapper over mcap_ros2.writer.Writer with the ROS 2 schemas registered."""

    def __init__(self, path: Path, chunk_size: int = 1024 * 1024) -> None:
        self.f = open(path, "wb")  # noqa: SIM115
        self.w = Writer(self.f, chunk_size=chunk_size)
        self.s = {n: self.w.register_msgdef(n, t) for n, t in MSGDEFS.items()}

    def put(self, topic: str, datatype: str, msg: dict, t: float) -> None:
        ns = int(round(t * 1e9))
        self.w.write_message(topic, self.s[datatype], msg, log_time=ns, publish_time=ns)

    def close(self) -> None:
        self.w.finish()
        self.f.close()


def t_of(k: int) -> float:
    return 10.0 + 0.1 * k


def write_basic(
    path: Path,
    n: int = 5,
    no_pose: tuple[int, ...] = (2,),
    chunk_size: int = 1 << 20,
    depth_w: int = W,
) -> Path:
    """bgr8 colour with a padded row stride, 16UC1 depth 5 ms late, CameraInfo, Odometry."""
    r = Rec(path, chunk_size)
    for k in range(n):
        t = t_of(k)
        r.put("/cam/color/camera_info", "sensor_msgs/msg/CameraInfo", _info(t), t)
        bgr = _rgb(k)[:, :, ::-1]
        step = 3 * W + 4
        rows = np.zeros((H, step), np.uint8)
        rows[:, : 3 * W] = bgr.reshape(H, -1)
        r.put(
            "/cam/color/image_raw",
            "sensor_msgs/msg/Image",
            _image(t, W, "bgr8", step, rows.tobytes()),
            t,
        )
        d = _depth_mm(k) if depth_w == W else np.zeros((H, depth_w), np.uint16)
        r.put(
            "/cam/depth/image_rect_raw",
            "sensor_msgs/msg/Image",
            {
                "header": _header(t + 0.005),
                "height": H,
                "width": d.shape[1],
                "encoding": "16UC1",
                "is_bigendian": 0,
                "step": 2 * d.shape[1],
                "data": d.tobytes(),
            },
            t + 0.005,
        )
        if k not in no_pose:
            odom = {
                "header": _header(t + 0.01, "odom"),
                "child_frame_id": "cam",
                "pose": {"pose": _pose_dict(_pose(k)), "covariance": [0.0] * 36},
                "twist": {
                    "twist": {
                        "linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0},
                    },
                    "covariance": [0.0] * 36,
                },
            }
            r.put("/odom", "nav_msgs/msg/Odometry", odom, t + 0.01)
    r.close()
    return path


def test_image_16uc1_camerainfo_odometry(tmp_path: Path) -> None:
    src = McapSource(McapConfig(path=write_basic(tmp_path / "a.mcap")))
    assert (
        src.color_topic == "/cam/color/image_raw" and src.depth_topic == "/cam/depth/image_rect_raw"
    )
    assert src.camera == CAM and len(src) == 5 and src.no_pose == 1
    frames = list(src)
    assert len(frames) == 5
    for k, f in enumerate(frames):
        assert f.index == k and f.timestamp == pytest.approx(t_of(k))
        np.testing.assert_array_equal(f.rgb, _rgb(k))  # bgr8 with padding -> exact RGB
        np.testing.assert_allclose(f.depth, _depth_mm(k) / 1000.0, rtol=1e-6)
        if k == 2:
            assert f.pose is None and f.pose_source == PoseSource.NONE
        else:
            np.testing.assert_allclose(f.pose, _pose(k), atol=1e-9)
            assert f.pose_source == PoseSource.ODOMETRY and f.gt_pose is None
    gt = list(
        McapSource(
            McapConfig(path=tmp_path / "a.mcap", pose_source="ground_truth", pose_max_dt=0.005)
        )
    )
    assert all(f.pose is None for f in gt)  # poses are 10 ms off: beyond the tolerance
    sub = McapSource(McapConfig(path=tmp_path / "a.mcap", stride=2, resize=(16, 12)))
    assert len(sub) == 3 and sub.camera == CAM.resized(16, 12)
    fr = list(sub)
    assert [f.timestamp for f in fr] == pytest.approx([t_of(0), t_of(2), t_of(4)])
    assert fr[0].rgb.shape == (12, 16, 3)


def test_compressed_png_32fc1_posestamped_and_extrinsic(tmp_path: Path) -> None:
    p = tmp_path / "b.mcap"
    r = Rec(p)
    ext = _pose(7)
    for k in range(3):
        t = t_of(k)
        ok, png = cv2.imencode(".png", cv2.cvtColor(_rgb(k), cv2.COLOR_RGB2BGR))
        r.put(
            "/color/compressed",
            "sensor_msgs/msg/CompressedImage",
            {"header": _header(t), "format": "png", "data": png.tobytes()},
            t,
        )
        dm = (_depth_mm(k) / 1000.0).astype(np.float32)
        dm[1, 1] = np.nan
        r.put(
            "/depth/image",
            "sensor_msgs/msg/Image",
            _image(t, W, "32FC1", 4 * W, dm.tobytes()),
            t,
        )
        r.put(
            "/pose",
            "geometry_msgs/msg/PoseStamped",
            {"header": _header(t, "map"), "pose": _pose_dict(_pose(k))},
            t,
        )
    r.close()
    with pytest.raises(SourceError, match="intrinsics"):
        McapSource(McapConfig(path=p))
    cfg = McapConfig(
        path=p,
        intrinsics=(20.0, 21.0, 15.5, 11.5),
        body_to_camera=ext.reshape(-1).tolist(),
        pose_source="ground_truth",
    )
    frames = list(McapSource(cfg))
    assert len(frames) == 3
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.rgb, _rgb(k))
        ref = _depth_mm(k) / 1000.0
        ref[1, 1] = 0.0  # NaN -> invalid
        np.testing.assert_allclose(f.depth, ref, rtol=1e-6)
        np.testing.assert_allclose(f.pose, _pose(k) @ ext, atol=1e-9)
        assert f.pose_source == PoseSource.GROUND_TRUTH


def test_tf_chain_world_to_camera(tmp_path: Path) -> None:
    p = tmp_path / "tf.mcap"
    r = Rec(p)

    map_odom, base_cam = _pose(10), _pose(11)
    optical = np.eye(4)
    optical[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera_link -> optical frame (REP 103)
    r.put(
        "/tf_static",
        "tf2_msgs/msg/TFMessage",
        {
            "transforms": [
                _tf("map", "odom", map_odom, 0.0),
                _tf("base_link", "camera_link", base_cam, 0.0),
                _tf("camera_link", "camera_optical", optical, 0.0),
            ]
        },
        t_of(0) - 1,
    )
    for k in range(3):
        t = t_of(k)
        for dt in (-0.05, 0.0, 0.05):  # odom -> base_link at 20 Hz; the exact one at t
            r.put(
                "/tf",
                "tf2_msgs/msg/TFMessage",
                {
                    "transforms": [
                        _tf("odom", "base_link", _pose(k) if dt == 0 else _pose(20), t + dt)
                    ]
                },
                t + dt,
            )
        r.put("/cam/color/camera_info", "sensor_msgs/msg/CameraInfo", _info(t), t)
        r.put(
            "/cam/color/image_raw",
            "sensor_msgs/msg/Image",
            _image(t, W, "rgb8", 3 * W, _rgb(k).tobytes()),
            t,
        )
        r.put(
            "/cam/depth/image_raw",
            "sensor_msgs/msg/Image",
            _image(t, W, "16UC1", 2 * W, _depth_mm(k).tobytes()),
            t,
        )
    r.close()
    src = McapSource(
        McapConfig(path=p, world_frame="map", camera_frame="camera_optical", pose_max_dt=0.01)
    )
    for k, f in enumerate(src):
        ref = map_odom @ _pose(k) @ base_cam @ optical
        np.testing.assert_allclose(f.pose, ref, atol=1e-9)
    with pytest.raises(SourceError, match="no TF chain"):
        McapSource(McapConfig(path=p, world_frame="map", camera_frame="nowhere"))


@pytest.mark.parametrize("damage", ["truncate", "corrupt"])
def test_damaged_file_yields_frames_before_the_damage(tmp_path: Path, damage: str, caplog) -> None:
    p = write_basic(tmp_path / "d.mcap", n=8, no_pose=(), chunk_size=2048)  # ~one frame per chunk
    data = bytearray(p.read_bytes())
    cut = int(len(data) * 0.55)
    if damage == "truncate":
        p.write_bytes(bytes(data[:cut]))
    else:
        data[cut : cut + 64] = bytes(64)
        p.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING):
        src = McapSource(McapConfig(path=p))
        frames = list(src)
    assert 0 < len(frames) < 8
    assert "damaged or truncated" in src.damage and str(p) in src.damage
    assert "damaged or truncated" in caplog.text
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.rgb, _rgb(k))
        np.testing.assert_allclose(f.depth, _depth_mm(k) / 1000.0, rtol=1e-6)
        np.testing.assert_allclose(f.pose, _pose(k), atol=1e-9)


def test_bad_input(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="not found"):
        McapSource(McapConfig(path=tmp_path / "missing.mcap"))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(SourceError, match="no messages could be read"):
        McapSource(McapConfig(path=junk))
    p = write_basic(tmp_path / "m.mcap", n=3, depth_w=W // 2)
    with pytest.raises(SourceError, match=r"frame 0 .*mismatch"):
        list(McapSource(McapConfig(path=p)))
    src = McapSource(McapConfig(path=p, on_error="skip"))
    assert list(src) == [] and src.skips.count == 3
    with pytest.raises(SourceError, match="color topic '/nope' not found"):
        McapSource(McapConfig(path=p, color_topic="/nope"))


def test_gsg_writer_round_trip(tmp_path: Path) -> None:
    frames = [
        Frame(
            index=k,
            timestamp=t_of(k),
            rgb=_rgb(k),
            depth=(_depth_mm(k) / 1000.0).astype(np.float32),
            camera=CAM,
            pose=None if k == 1 else _pose(k),
            pose_source=PoseSource.NONE if k == 1 else PoseSource.ODOMETRY,
        )
        for k in range(3)
    ]
    for fmt in ("raw", "png", "jpeg"):
        out = tmp_path / f"rec_{fmt}.mcap"
        with FrameMcapWriter(out, color_format=fmt) as w:
            for f in frames:
                w.write(f)
        assert out.is_file() and not (tmp_path / f"rec_{fmt}.mcap.partial").exists()
        src = McapSource(McapConfig(path=out))
        assert src.camera == CAM and src.color_topic == McapTopics().color
        back = list(src)
        assert len(back) == 3
        for f, g in zip(frames, back, strict=True):
            np.testing.assert_allclose(g.depth, f.depth, atol=0.5e-3)
            if fmt == "jpeg":
                assert np.abs(g.rgb.astype(int) - f.rgb).mean() < 6
            else:
                np.testing.assert_array_equal(g.rgb, f.rgb)
            if f.pose is None:
                assert g.pose is None
            else:
                np.testing.assert_allclose(g.pose, f.pose, atol=1e-9)


# ------------------------------------------------------------------ depth with its own camera


def _cam_info(cam: Camera, t: float, frame: str) -> dict:
    K = cam.K
    return {**_info(t), "header": _header(t, frame), "height": cam.height, "width": cam.width,
            "k": K.reshape(-1).tolist(), "p": np.hstack([K, np.zeros((3, 1))]).reshape(-1).tolist()}  # fmt: skip


STEP_COLOR, STEP_DEPTH = Camera(20, 20, 16, 12, 32, 24), Camera(10, 10, 8, 6, 16, 12)


def write_unaligned(path: Path, tf: bool) -> Path:
    """A 32x24 colour camera and a 16x12 depth camera with their own CameraInfo; depth sees a
    step (1 m left of its column 8, 2 m right); the colour camera is 0.1 m along -x of it, in
    /tf_static from the images' frame_ids when ``tf``."""
    r = Rec(path)
    T = np.eye(4)
    T[0, 3] = 0.1  # T_color_depth: depth-frame points move +0.1 m in x
    if tf:
        r.put("/tf_static", "tf2_msgs/msg/TFMessage",
              {"transforms": [_tf("cam_color_optical", "cam_depth_optical", T, 0.0)]}, t_of(0))  # fmt: skip
    mm = np.full((12, 16), 2000, np.uint16)
    mm[:, :8] = 1000
    for k in range(2):
        t = t_of(k)
        r.put("/cam/color/camera_info", "sensor_msgs/msg/CameraInfo",
              _cam_info(STEP_COLOR, t, "cam_color_optical"), t)  # fmt: skip
        r.put("/cam/depth/camera_info", "sensor_msgs/msg/CameraInfo",
              _cam_info(STEP_DEPTH, t, "cam_depth_optical"), t)  # fmt: skip
        rgb = np.zeros((24, 32, 3), np.uint8)
        msg = {**_image(t, 32, "rgb8", 96, rgb.tobytes()), "height": 24,
               "header": _header(t, "cam_color_optical")}  # fmt: skip
        r.put("/cam/color/image_raw", "sensor_msgs/msg/Image", msg, t)
        msg = {**_image(t, 16, "16UC1", 32, mm.tobytes()), "height": 12,
               "header": _header(t, "cam_depth_optical")}  # fmt: skip
        r.put("/cam/depth/image_rect_raw", "sensor_msgs/msg/Image", msg, t)
    r.close()
    return path


def _step_expected() -> np.ndarray:
    """Depth pixel x at z lands on colour columns 20 (x - 8) / 10 + 2 / z + 16 +- 1 (parallax of
    the 0.1 m baseline): near 1 .. 17, far 16 .. 31; near wins the overlap, column 0 has none."""
    out = np.zeros((24, 32), np.float32)
    out[:, 1:18] = 1.0
    out[:, 18:] = 2.0
    return out


def test_unaligned_depth_is_registered_with_tf_or_the_config(tmp_path: Path) -> None:
    p = write_unaligned(tmp_path / "tf.mcap", tf=True)
    src = McapSource(McapConfig(path=p))
    reg = src.depth_registration
    assert reg["mode"] == "registered" and reg["extrinsic_from"] == "tf"
    assert reg["depth_intrinsics"]["width"] == 16 and src.camera == STEP_COLOR
    frames = list(src)
    assert len(frames) == 2
    for f in frames:
        np.testing.assert_array_equal(f.depth, _step_expected())
    T = np.eye(4)
    T[0, 3] = 0.1
    q = write_unaligned(tmp_path / "plain.mcap", tf=False)
    src = McapSource(McapConfig(path=q, color_from_depth=T.reshape(-1).tolist()))
    assert src.depth_registration["extrinsic_from"] == "config"
    np.testing.assert_array_equal(next(iter(src)).depth, _step_expected())


def test_unaligned_depth_without_extrinsic_is_refused(tmp_path: Path) -> None:
    p = write_unaligned(tmp_path / "plain.mcap", tf=False)
    with pytest.raises(SourceError) as err:
        McapSource(McapConfig(path=p))
    msg = str(err.value)
    assert "/cam/depth/image_rect_raw is not in the colour camera" in msg
    assert "fx 10.0, 16x12" in msg and "fx 20.0, 32x24" in msg
    assert "source.color_from_depth" in msg and "source.depth_aligned=true" in msg
    # declared aligned: used as it is, so a depth of another size is a frame error
    src = McapSource(McapConfig(path=p, depth_aligned=True))
    assert src.depth_registration["mode"] == "aligned"
    with pytest.raises(SourceError, match="mismatch"):
        list(src)
    with pytest.raises(SourceError, match="16 numbers"):
        McapSource(McapConfig(path=p, color_from_depth=[1.0, 0.0]))


def test_gsg_record_output_says_its_depth_is_aligned(tmp_path: Path) -> None:
    out = tmp_path / "rec.mcap"
    frame = Frame(index=0, timestamp=1.0, rgb=_rgb(0), depth=(_depth_mm(0) / 1e3).astype(np.float32),
                  camera=CAM)  # fmt: skip
    with FrameMcapWriter(out) as w:
        w.write(frame)
    src = McapSource(McapConfig(path=out))
    reg = src.depth_registration
    assert reg["mode"] == "aligned" and McapTopics().depth_info in reg["why"]
    np.testing.assert_allclose(next(iter(src)).depth, frame.depth, atol=0.5e-3)


# ------------------------------------------------------------------------- schemas it cannot read


def test_ros1_field_names_are_read_lower_case() -> None:
    from gsg_plugins.sources._mcap_msgs import ros2_field_names

    text = ("std_msgs/Header header\nfloat64[] D  # distortion\nfloat64[9] K\nuint8 MONO=0\n"
            "=" * 80 + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\n")  # fmt: skip
    out = ros2_field_names(text)
    assert "float64[] d  # distortion\nfloat64[9] k\n" in out
    assert "uint8 MONO=0" in out and "MSG: std_msgs/Header" in out and "header\n" in out


def _raw_mcap(path: Path, channels: list[tuple[str, str, str, str, str]]) -> Path:
    """(topic, schema name, schema encoding, schema text, message encoding) channels with one
    message each of junk bytes, written with mcap's own writer."""
    from mcap.writer import Writer as RawWriter

    with open(path, "wb") as f:
        w = RawWriter(f)
        w.start()
        for topic, name, enc, text, msg_enc in channels:
            sid = w.register_schema(name=name, encoding=enc, data=text.encode())
            cid = w.register_channel(topic=topic, message_encoding=msg_enc, schema_id=sid)
            w.add_message(channel_id=cid, log_time=1, data=b"\x00\x01\x00\x00", publish_time=1)
        w.finish()
    return path


def test_unreadable_schemas_name_the_topic_schema_and_cause(tmp_path: Path) -> None:
    bad = _raw_mcap(tmp_path / "bad.mcap", [
        ("/diag", "foo_msgs/msg/Odd", "ros2msg", "float64[9 x\n", "cdr"),  # not read: ignored
        ("/cam/color/camera_info", "sensor_msgs/msg/CameraInfo", "ros2msg",
         "std_msgs/Header header\nfloat64[9 K\n", "cdr"),
    ])  # fmt: skip
    with pytest.raises(SourceError) as err:
        McapSource(McapConfig(path=bad))
    msg = str(err.value)
    assert "topic /cam/color/camera_info" in msg and "sensor_msgs/msg/CameraInfo (ros2msg)" in msg
    assert "float64[9 K" in msg or "Error" in msg  # the parser's complaint
    assert "/diag" not in msg
    ros1 = _raw_mcap(tmp_path / "ros1.mcap", [
        ("/cam/color/image_raw", "sensor_msgs/Image", "ros1msg", "uint32 height\n", "ros1"),
    ])  # fmt: skip
    with pytest.raises(SourceError, match=r"/cam/color/image_raw .*'ros1'.*rosbags-convert"):
        McapSource(McapConfig(path=ros1))
    only_other = _raw_mcap(tmp_path / "other.mcap", [
        ("/diag", "foo_msgs/msg/Odd", "ros2msg", "float64[9 x\n", "cdr"),
    ])  # fmt: skip
    with pytest.raises(SourceError, match="cannot choose the depth topic"):
        McapSource(McapConfig(path=only_other))
