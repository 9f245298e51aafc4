"""Recordings as cameras and robots write them, and the two operations they need: colour/depth
pairing by time and depth registration into the colour camera.

Real bytes: Intel's librealsense unit-test recording (../shared/data/realsense-bag, ROS bag v2.0
from the RealSense SDK recorder: one rgb8 colour frame, two z16 depth frames about 0.1 s from it,
depth with its own intrinsics and extrinsics), played back by the ``realsense_bag`` source and,
converted with rosbags-convert (ROS 1 message definitions kept, or ROS 2 humble types), read by
the ``mcap`` source. References are computed here, in float64, from the bag's messages read with
rosbags (not through gsg's readers). Tests skip when ../shared, pyrealsense2 or rosbags is absent.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gsg_core.errors import SourceError
from gsg_core.io.frames import StreamEvent, Unpaired, pair_streams
from gsg_core.io.register import register_depth
from gsg_core.types import Camera

BAG = "single_depth_color_640x480.bag"
COLOR_T, DEPTH_T = (360.713523,), (360.815089, 360.981765)
"""Header stamps of the recording's frames (seconds)."""


@pytest.fixture
def rs_bag(shared_dir: Path) -> Path:
    p = shared_dir / "data" / "realsense-bag" / BAG
    if not p.is_file():
        pytest.skip("the RealSense test recording is not present")
    return p


def _rs():
    from gsg_plugins.sources._librealsense import load_pyrealsense2

    try:
        return load_pyrealsense2()
    except ImportError as exc:
        pytest.skip(f"pyrealsense2 cannot be imported here: {exc}")


def _quat_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def bag_reference(path: Path) -> dict:
    """The bag's depth images (uint16), colour image, both CameraInfo K and the per-stream
    extrinsics, read with rosbags; T_color_depth = tf(colour) tf(depth)^-1 in float64."""
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader

    out: dict = {"depth": [], "K": {}, "tf": {}}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            stream = "depth" if "/Depth_0/" in conn.topic else "color"
            if "/Depth_0/" not in conn.topic and "/Color_0/" not in conn.topic:
                continue
            if conn.topic.endswith("image/data"):
                m = reader.deserialize(raw, conn.msgtype)
                if stream == "depth":
                    out["depth"].append(np.frombuffer(m.data, "<u2").reshape(m.height, m.width))
                else:
                    out["color"] = np.frombuffer(m.data, np.uint8).reshape(m.height, m.width, 3)
            elif conn.topic.endswith("camera_info"):
                m = reader.deserialize(raw, conn.msgtype)
                out["K"][stream] = np.asarray(m.K, np.float64).reshape(3, 3)
            elif "/tf/" in conn.topic:
                m = reader.deserialize(raw, conn.msgtype)
                T = np.eye(4)
                q = m.rotation
                T[:3, :3] = _quat_matrix(q.x, q.y, q.z, q.w)
                T[:3, 3] = [m.translation.x, m.translation.y, m.translation.z]
                out["tf"][stream] = T
    out["T"] = out["tf"]["color"] @ np.linalg.inv(out["tf"]["depth"])
    return out


def reference_pixels(ref: dict, picks: int = 40) -> list[tuple[float, float, float]]:
    """(u, v, z_colour) of depth pixels of the first depth image on smooth surfaces (their 5x5
    neighbourhood within 5 mm), projected by hand: pixel centres at integer coordinates."""
    d = ref["depth"][0].astype(np.float64) * 1e-3
    Kd, Kc, T = ref["K"]["depth"], ref["K"]["color"], ref["T"]
    rng = np.random.default_rng(3)
    out: list[tuple[float, float, float]] = []
    while len(out) < picks:
        y, x = int(rng.integers(20, 460)), int(rng.integers(20, 620))
        win = d[y - 2 : y + 3, x - 2 : x + 3]
        if (win <= 0).any() or win.max() - win.min() > 0.005:
            continue
        z = d[y, x]
        p = np.array([(x - Kd[0, 2]) / Kd[0, 0] * z, (y - Kd[1, 2]) / Kd[1, 1] * z, z, 1.0])
        q = T @ p
        u, v = Kc[0, 0] * q[0] / q[2] + Kc[0, 2], Kc[1, 1] * q[1] / q[2] + Kc[1, 2]
        if 2 <= u < 638 and 2 <= v < 478:
            out.append((u, v, q[2]))
    return out


def assert_points_land(depth: np.ndarray, pixels: list[tuple[float, float, float]]) -> None:
    """Each reference point's depth is found within 1 px of where it projects (1 mm)."""
    for u, v, z in pixels:
        iu, iv = round(u), round(v)
        win = depth[iv - 1 : iv + 2, iu - 1 : iu + 2]
        assert np.abs(win - z).min() < 1e-3, (u, v, z, win)


def _convert(src: Path, dst: Path, typestore: str | None) -> Path:
    pytest.importorskip("rosbags")
    cmd = [sys.executable, "-m", "rosbags.convert", "--src", str(src), "--dst", str(dst)]
    cmd += ["--dst-storage", "mcap"]
    if typestore:
        cmd += ["--dst-typestore", typestore]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    (out,) = dst.glob("*.mcap")
    return out


# ---------------------------------------------------------------------------------- realsense_bag


def test_realsense_bag_pairs_the_sdk_recording_and_registers_depth(rs_bag: Path) -> None:
    rs = _rs()
    from gsg_plugins.sources.realsense import RealSenseBagConfig, open_bag

    ref = bag_reference(rs_bag)
    src = open_bag(RealSenseBagConfig(path=rs_bag))
    assert src.max_dt == pytest.approx(1 / 6)  # both streams run at 6 fps
    frames = list(iter(src))
    assert len(frames) == 1
    f = frames[0]
    assert f.timestamp == pytest.approx(COLOR_T[0])
    np.testing.assert_array_equal(f.rgb, ref["color"])
    assert src.pair_dt["pairs"] == 1
    assert src.pair_dt["median"] == pytest.approx(DEPTH_T[0] - COLOR_T[0], abs=1e-6)
    assert src.unpaired == 1
    (miss,) = src.unpaired_examples
    assert miss["stream"] == "depth" and miss["time"] == pytest.approx(DEPTH_T[1])
    assert miss["nearest_dt"] == pytest.approx(DEPTH_T[1] - COLOR_T[0], abs=1e-6)
    # the extrinsic the SDK reports is the one in the file
    reg = src.depth_registration
    assert reg["mode"] == "registered" and reg["depth_intrinsics"]["fx"] == pytest.approx(
        390.431, abs=1e-3
    )
    np.testing.assert_allclose(reg["color_from_depth"], ref["T"], atol=1e-6)
    # depth is in the colour camera: every checked point is where the float64 projection puts it
    assert_points_land(f.depth, reference_pixels(ref))
    assert (f.depth > 0).mean() > 0.95  # the wider depth camera covers the colour image
    raw = ref["depth"][0] * 1e-3
    # unregistered depth would not pass: depth fx 390 against colour fx 613
    with pytest.raises(AssertionError):
        assert_points_land(raw.astype(np.float32), reference_pixels(ref, 10))
    del rs


def test_realsense_bag_through_the_cli(rs_bag: Path, capsys) -> None:
    _rs()
    from gsg_core.cli.main import main

    argv = [
        "sources",
        "inspect",
        "--set",
        "source.type=realsense_bag",
        "--set",
        f"source.path={rs_bag}",
    ]
    assert main([*argv, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert len(info["depth"]) == 1 and info["depth"][0]["valid_fraction"] > 0.9
    assert info["unpaired"] == 1 and info["unpaired_examples"][0]["stream"] == "depth"
    assert info["pair_dt"]["max_dt"] == pytest.approx(1 / 6)
    assert info["depth_registration"]["mode"] == "registered"
    # a tolerance the offset does not fit: the error says which frames and how far apart
    assert main([*argv, "--set", "source.max_dt=0.05", "--json"]) == 1
    err = capsys.readouterr().err
    assert "no frame with both colour and depth" in err and "max_dt 0.050" in err
    assert "color at 360.714 s (nearest depth 0.102 s away)" in err
    assert "source.max_dt" in err


# ------------------------------------------------------------------------------- mcap conversions


@pytest.mark.parametrize("typestore", [None, "ros2_humble"], ids=["ros1-definitions", "humble"])
def test_mcap_converted_from_the_ros1_bag(rs_bag: Path, tmp_path: Path, typestore, capsys) -> None:
    pytest.importorskip("mcap_ros2")
    from gsg_core.cli.main import main
    from gsg_plugins.sources.mcap_source import McapConfig, McapSource

    path = _convert(rs_bag, tmp_path / "conv", typestore)
    if typestore is None:  # the ROS 1 field names are kept: the case the decoder must handle
        assert b"float64[9] K" in path.read_bytes()
    ref = bag_reference(rs_bag)
    # the default tolerance (20 ms) does not fit; the error says by how much
    with pytest.raises(SourceError, match=r"nearest colour and depth stamps are 0\.102 s apart"):
        McapSource(McapConfig(path=path))
    src = McapSource(McapConfig(path=path, max_dt=0.15))
    assert src.color_topic == "/device_0/sensor_1/Color_0/image/data"
    assert src.depth_topic == "/device_0/sensor_0/Depth_0/image/data"
    assert src.camera.fx == pytest.approx(ref["K"]["color"][0, 0])
    reg = src.depth_registration
    assert reg["mode"] == "registered" and reg["extrinsic_from"] == "realsense"
    assert reg["depth_intrinsics"]["fx"] == pytest.approx(ref["K"]["depth"][0, 0])
    np.testing.assert_allclose(reg["color_from_depth"], ref["T"], atol=1e-12)
    (f,) = list(src)
    np.testing.assert_array_equal(f.rgb, ref["color"])
    assert_points_land(f.depth, reference_pixels(ref))
    assert src.unpaired == 1 and src.unpaired_examples[0]["time"] == pytest.approx(DEPTH_T[1])
    # the CLI: exit 0 with frames, and nothing but JSON on stdout
    rc = main(["sources", "inspect", "--set", "source.type=mcap", "--set", f"source.path={path}",
               "--set", "source.max_dt=0.15", "--json"])  # fmt: skip
    info = json.loads(capsys.readouterr().out)
    assert rc == 0 and info["frames"] == 1 and info["depth_registration"]["mode"] == "registered"


def test_mcap_and_realsense_bag_give_the_same_frame(rs_bag: Path, tmp_path: Path) -> None:
    _rs()
    pytest.importorskip("mcap_ros2")
    from gsg_plugins.sources.mcap_source import McapConfig, McapSource
    from gsg_plugins.sources.realsense import RealSenseBagConfig, open_bag

    path = _convert(rs_bag, tmp_path / "conv", None)
    (a,) = list(iter(open_bag(RealSenseBagConfig(path=rs_bag))))
    (b,) = list(McapSource(McapConfig(path=path, max_dt=0.15)))
    np.testing.assert_array_equal(a.rgb, b.rgb)
    # the same registration from float32 (SDK) and float64 (quaternion) extrinsics
    same = np.abs(a.depth - b.depth) < 1e-5
    assert same.mean() > 0.995


# ------------------------------------------------------------------------- registration, synthetic


def _step_scene() -> tuple[np.ndarray, Camera, Camera, np.ndarray]:
    """Depth camera 16x12 (f 10) sees a step: 1 m left of column 8, 2 m right of it; the colour
    camera 32x24 (f 20) sits 0.1 m along -x of it (points move +0.1 m in x)."""
    depth = np.full((12, 16), 2.0, np.float32)
    depth[:, :8] = 1.0
    dcam, ccam = Camera(10, 10, 8, 6, 16, 12), Camera(20, 20, 16, 12, 32, 24)
    T = np.eye(4)
    T[0, 3] = 0.1
    return depth, dcam, ccam, T


def test_register_depth_parallax_and_occlusion_exact() -> None:
    depth, dcam, ccam, T = _step_scene()
    out = register_depth(depth, dcam, ccam, T, pixel_centre=0.0)
    # depth pixel x (centre at x) at z: u = 20 (x - 8) z / 10 / z + 20 * 0.1 / z + 16, footprint
    # +-1: near (z=1) -> colour columns 2x+1 .. 2x+3, far (z=2) -> 2x .. 2x+2. Near covers 1..17,
    # far 16..31: the overlap shows the near surface, column 0 is seen only by colour (no depth).
    expected = np.zeros((24, 32), np.float32)
    expected[:, 1:18] = 1.0
    expected[:, 18:] = 2.0
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("centre", [0.0, 0.5])
def test_register_depth_rotation_and_axis_shift_exact(centre: float) -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, (12, 16)).astype(np.float32)
    depth[3, 5] = 0.0
    cam = Camera(10, 10, 7.5 + centre, 5.5 + centre, 16, 12)  # principal point at the centre
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # colour camera turned 180 degrees about the axis
    out = register_depth(depth, cam, cam, flip, pixel_centre=centre)
    np.testing.assert_array_equal(out, depth[::-1, ::-1])
    # moved 0.5 m back along the axis: the depth read by colour is 0.5 m more, the image shrinks
    plane = np.full((12, 16), 2.0, np.float32)
    back = np.eye(4)
    back[2, 3] = 0.5
    out = register_depth(plane, cam, cam, back, pixel_centre=centre)
    assert set(np.unique(out)) == {0.0, 2.5}
    hit = np.nonzero(out[6] > 0)[0]
    # column x lands at u = (x - 7.5) * 2 / 2.5 + 7.5: x = 0 .. 15 -> 1.5 .. 13.5 (+- 0.4)
    assert hit.min() == 1 and hit.max() == 14
    assert register_depth(np.zeros((12, 16), np.float32), cam, cam, back).max() == 0.0


def test_register_depth_rejects_bad_input() -> None:
    from gsg_core.errors import ShapeError

    depth, dcam, ccam, T = _step_scene()
    with pytest.raises(ShapeError, match="its camera is 16x12"):
        register_depth(depth.T, dcam, ccam, T)
    with pytest.raises(ShapeError, match="4x4"):
        register_depth(depth, dcam, ccam, np.eye(3))


# ------------------------------------------------------------------------------ pairing by time


def _pair(color: list[float], depth: list[float], max_dt: float):
    events = [StreamEvent(0, t, i) for i, t in enumerate(color)]
    events += [StreamEvent(1, t, i) for i, t in enumerate(depth)]
    events.sort(key=lambda e: e.t)  # arrival order
    out = list(pair_streams(events, max_dt))
    pairs = [(a.payload, b.payload) for a, b in (o for o in out if not isinstance(o, Unpaired))]
    missed = [o for o in out if isinstance(o, Unpaired)]
    return pairs, missed


def test_pair_streams_the_recordings_offsets() -> None:
    pairs, missed = _pair(list(COLOR_T), list(DEPTH_T), 1 / 6)
    assert pairs == [(0, 0)]
    (m,) = missed
    assert m.event.stream == 1 and m.nearest_dt == pytest.approx(DEPTH_T[1] - COLOR_T[0])
    pairs, missed = _pair(list(COLOR_T), list(DEPTH_T), 0.05)
    assert pairs == [] and len(missed) == 3


def test_pair_streams_mutual_nearest_against_brute_force() -> None:
    """Against a reference that sees all frames at once: repeatedly take the earliest frame;
    pair it with the other stream's earliest unpaired frame when that one is its nearest, within
    max_dt, and no later frame of the first stream is nearer to it."""

    def reference(c: list[float], d: list[float], tol: float) -> list[tuple[int, int]]:
        c_left, d_left, out = list(range(len(c))), list(range(len(d))), []
        while c_left and d_left:
            if c[c_left[0]] <= d[d_left[0]]:
                xs, ys, xt, yt, flip = c_left, d_left, c, d, False
            else:
                xs, ys, xt, yt, flip = d_left, c_left, d, c, True
            x, y = xs[0], ys[0]
            gap = yt[y] - xt[x]
            if gap > tol or any(abs(xt[k] - yt[y]) < gap for k in xs[1:]):
                xs.pop(0)
                continue
            xs.pop(0)
            ys.pop(0)
            out.append((y, x) if flip else (x, y))
        return sorted(out)

    rng = np.random.default_rng(7)
    for _ in range(300):
        c = sorted(rng.uniform(0, 2, rng.integers(0, 15)).round(3).tolist())
        d = sorted(rng.uniform(0, 2, rng.integers(0, 15)).round(3).tolist())
        tol = float(rng.uniform(0.01, 0.3))
        pairs, missed = _pair(c, d, tol)
        assert sorted(pairs) == reference(c, d, tol)
        assert 2 * len(pairs) + len(missed) == len(c) + len(d)
        assert all(abs(c[i] - d[j]) <= tol for i, j in pairs)
    # a steady 30 Hz pair of streams 11 ms apart: every frame pairs with its own partner
    c = [k / 30 for k in range(90)]
    pairs, missed = _pair(c, [t + 0.011 for t in c], 1 / 30)
    assert pairs == [(k, k) for k in range(90)] and missed == []


def test_gsg_record_of_the_sdk_recording_replays_frame_exact(
    rs_bag: Path, tmp_path: Path, capsys
) -> None:
    _rs()
    pytest.importorskip("mcap_ros2")
    from gsg_core.cli.main import main
    from gsg_plugins.sources.mcap_source import McapConfig, McapSource
    from gsg_plugins.sources.realsense import RealSenseBagConfig, open_bag

    out = tmp_path / "lab.mcap"
    argv = ["record", "--out", str(out), "--set", "source.type=realsense_bag",
            "--set", f"source.path={rs_bag}", "--json"]  # fmt: skip
    assert main(argv) == 0 and json.loads(capsys.readouterr().out)["frames"] == 1
    (a,) = list(iter(open_bag(RealSenseBagConfig(path=rs_bag))))
    src = McapSource(McapConfig(path=out))
    assert src.depth_registration["mode"] == "aligned"  # registered once, by the bag source
    (b,) = list(src)
    assert b.camera == a.camera and b.timestamp == pytest.approx(a.timestamp, abs=1e-9)
    np.testing.assert_array_equal(b.rgb, a.rgb)
    np.testing.assert_array_equal(b.depth > 0, a.depth > 0)
    np.testing.assert_allclose(b.depth, a.depth, atol=0.5e-3)  # millimetres on disk
