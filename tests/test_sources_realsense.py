"""The realsense sources without hardware: frames injected through pyrealsense2's own
software_device (real syncer, real rs.align), a recording made from it with rs.recorder and played
back through rs.pipeline + enable_device_from_file, and the availability probe."""

from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
import pytest

from gsg_plugins.sources._librealsense import load_pyrealsense2  # noqa: E402

try:
    rs = load_pyrealsense2()
except ImportError as exc:  # not installed, or no libusb-1.0 (neither the system's nor the wheel's)
    pytest.skip(f"pyrealsense2 cannot be imported here: {exc}", allow_module_level=True)

from gsg_core.errors import ConfigError, SourceError  # noqa: E402
from gsg_plugins.sources.realsense import (  # noqa: E402
    RealSenseBagConfig,
    RealSenseConfig,
    RealSenseSource,
    available_live,
    open_bag,
)

W, H = 32, 24
UNITS = 0.001


def _intr(cx: float) -> rs.intrinsics:
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, 20.0, 20.0, cx, 11.5
    i.model, i.coeffs = rs.distortion.none, [0.0] * 5
    return i


def _depth_raw(k: int) -> np.ndarray:
    d = np.full((H, W), 1000 + 10 * k, np.uint16)  # fronto-parallel planes: 1.0 m left ...
    d[:, W // 2 :] = 1500 + 10 * k  # ... 1.5 m right of the middle column
    return d


def _color(k: int) -> np.ndarray:
    c = np.zeros((H, W, 3), np.uint8)
    c[..., 0] = 10 * k + 5
    c[..., 1] = np.arange(W, dtype=np.uint8)[None, :] * 4
    c[..., 2] = 200
    return c


class SoftCam:
    """A software_device with a depth and a colour sensor; depth principal point shifted by
    ``shift`` pixels from colour's, identity extrinsics."""

    def __init__(self, shift: float = 0.0) -> None:
        self.dev = rs.software_device()
        self.ds, self.cs = self.dev.add_sensor("Depth"), self.dev.add_sensor("Color")

        def stream(kind, uid, bpp, fmt, intr):
            v = rs.video_stream()
            v.type, v.index, v.uid, v.width, v.height = kind, 0, uid, W, H
            v.fps, v.bpp, v.fmt, v.intrinsics = 30, bpp, fmt, intr
            return v

        self.dp = self.ds.add_video_stream(
            stream(rs.stream.depth, 0, 2, rs.format.z16, _intr(15.5 + shift))
        )
        self.cp = self.cs.add_video_stream(
            stream(rs.stream.color, 1, 3, rs.format.rgb8, _intr(15.5))
        )
        self.ds.add_read_only_option(rs.option.depth_units, UNITS)
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
        self.dp.register_extrinsics_to(self.cp, ext)
        self.dev.create_matcher(rs.matchers.default)
        self._keep: list = []
        self.dt_ms = 33.0

    def start(self, sink, sensors=None) -> None:
        ds, cs = sensors or (self.ds, self.cs)
        ds.open(self.dp)
        cs.open(self.cp)
        ds.start(sink)
        cs.start(sink)
        self._started = (ds, cs)

    def stop(self) -> None:
        for s in self._started:
            s.stop()
            s.close()

    def inject(self, k: int) -> None:
        for sensor, prof, arr, bpp in (
            (self.ds, self.dp, _depth_raw(k), 2),
            (self.cs, self.cp, _color(k), 3),
        ):
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = arr, W * bpp, bpp
            f.timestamp, f.domain, f.frame_number = (
                self.dt_ms * k,
                rs.timestamp_domain.hardware_clock,
                k,
            )
            f.profile = prof.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = UNITS
            self._keep.append(arr)
            sensor.on_video_frame(f)


class Feeder:
    """try_wait_for_frames that injects the next synthetic pair into the software device first."""

    def __init__(self, cam: SoftCam, n: int) -> None:
        self.cam, self.n, self.k = cam, n, 0
        self.sync = rs.syncer()
        cam.start(self.sync)

    def try_wait_for_frames(self, timeout_ms: int):
        if self.k >= self.n:
            return False, None
        self.cam.inject(self.k)
        self.k += 1
        return self.sync.try_wait_for_frames(timeout_ms)


def _frame_k(rgb: np.ndarray) -> int:
    return (int(rgb[0, 0, 0]) - 5) // 10


def test_software_device_frames_through_align(tmp_path: Path) -> None:
    cam = SoftCam(shift=2.0)  # depth principal point 2 px right of colour's
    feeder = Feeder(cam, 6)
    cfg = RealSenseConfig(warmup=0, timeout_ms=1000)
    src = RealSenseSource(
        cfg, feeder, UNITS, cam.cp, ended=lambda: feeder.k >= feeder.n, stop=cam.stop
    )
    c = src.camera
    assert (c.fx, c.fy, c.cx, c.cy, c.width, c.height) == (20.0, 20.0, 15.5, 11.5, W, H)
    frames = list(iter(src))  # len() is -1 for a stream: list(src) would reject it
    assert len(frames) >= 4 and src.incomplete + len(frames) >= 5
    ks = [_frame_k(f.rgb) for f in frames]
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    for f, k in zip(frames, ks, strict=True):
        np.testing.assert_array_equal(f.rgb, _color(k))
        assert f.timestamp == pytest.approx(33.0 * k / 1000.0)
        assert f.pose is None
        # same focal length, identity extrinsics: depth column u lands at u - 2 in colour
        row = f.depth[H // 2]
        near, far = (1000 + 10 * k) * UNITS, (1500 + 10 * k) * UNITS
        np.testing.assert_allclose(row[2 : W // 2 - 3], near, rtol=1e-5)
        np.testing.assert_allclose(row[W // 2 - 1 : W - 3], far, rtol=1e-5)


class DepthOnlyFeeder(Feeder):
    """A camera whose colour sensor delivers nothing: every frameset has depth only."""

    def try_wait_for_frames(self, timeout_ms: int):
        if self.k >= self.n:
            return False, None
        f = rs.software_video_frame()
        arr = _depth_raw(self.k)
        f.pixels, f.stride, f.bpp = arr, W * 2, 2
        f.timestamp, f.domain, f.frame_number = (
            33.0 * self.k,
            rs.timestamp_domain.hardware_clock,
            self.k,
        )
        f.profile, f.depth_units = self.cam.dp.as_video_stream_profile(), UNITS
        self.cam._keep.append(arr)
        self.cam.ds.on_video_frame(f)
        self.k += 1
        return self.sync.try_wait_for_frames(timeout_ms)


def test_framesets_without_colour_are_counted_and_named(tmp_path: Path) -> None:
    cam = SoftCam()
    feeder = DepthOnlyFeeder(cam, 4)
    src = RealSenseSource(
        RealSenseConfig(warmup=0, timeout_ms=1000), feeder, UNITS, cam.cp,
        ended=lambda: feeder.k >= feeder.n, stop=cam.stop,
    )  # fmt: skip
    with pytest.raises(SourceError, match=r"no frame with both colour and depth: 4 framesets") as e:
        list(iter(src))
    assert "depth only at 0.000 s, depth only at 0.033 s" in str(e.value)
    assert src.incomplete == 4
    assert [x["stream"] for x in src.incomplete_examples] == ["depth"] * 4
    assert src.incomplete_examples[1]["time"] == pytest.approx(0.033)


def test_playback_pairs_by_time_and_registers_with_identity_extrinsics(tmp_path: Path) -> None:
    """The synthetic recording (same camera for both streams, identity extrinsics, equal
    timestamps): every pair at 0 s offset and depth copied pixel for pixel."""
    path = make_recording(tmp_path / "rec.db3")
    src = open_bag(RealSenseBagConfig(path=path, timeout_ms=1000))
    assert src.max_dt == pytest.approx(1 / 30)
    frames = list(iter(src))
    assert len(frames) == 8 and src.unpaired == 0
    assert src.pair_dt["pairs"] == 8 and src.pair_dt["max"] == 0.0
    np.testing.assert_array_equal(src.depth_registration["color_from_depth"], np.eye(4))
    for k, f in enumerate(frames):
        assert _frame_k(f.rgb) == k
        np.testing.assert_array_equal(
            f.depth, (_depth_raw(k) * np.float32(UNITS)).astype(np.float32)
        )
    with pytest.raises(ConfigError, match="max_dt"):
        RealSenseBagConfig(path=path, max_dt=0.0)


def make_recording(path: Path, n: int = 8) -> Path:
    """A RealSense recording of n synthetic frames: software_device -> rs.recorder."""
    cam = SoftCam()
    rec = rs.recorder(str(path), cam.dev)
    sensors = rec.query_sensors()
    sync = rs.syncer()
    cam.start(sync, (sensors[0], sensors[1]))
    for k in range(n):
        cam.inject(k)
        sync.try_wait_for_frames(500)
    cam.stop()
    cam._started = ()
    del rec, sensors
    gc.collect()  # the recorder writes its file when the last reference goes
    return path


def test_recording_played_back_through_pipeline(tmp_path: Path) -> None:
    path = make_recording(tmp_path / "rec.db3")
    src = open_bag(RealSenseBagConfig(path=path, timeout_ms=1000, resize=(16, 12)))
    assert src.depth_scale == pytest.approx(UNITS)
    assert src.camera.width == 16 and src.camera.fx == pytest.approx(10.0)
    frames = list(iter(src))  # len() is -1 for a stream: list(src) would reject it
    assert len(frames) >= 5
    ks = [_frame_k(f.rgb) for f in frames]
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    for f, k in zip(frames, ks, strict=True):
        assert f.rgb.shape == (12, 16, 3) and f.depth.shape == (12, 16)
        ref = [(1000 + 10 * k) * UNITS, (1500 + 10 * k) * UNITS]
        valid = f.depth[f.depth > 0]  # rs.align leaves a few holes at the depth step
        assert valid.size > 0.9 * f.depth.size
        np.testing.assert_allclose(np.unique(valid), ref, rtol=1e-5)  # nearest resize: no blends
    stride = list(
        iter(open_bag(RealSenseBagConfig(path=path, timeout_ms=1000, stride=2, max_frames=2)))
    )
    assert len(stride) == 2 and _frame_k(stride[1].rgb) > _frame_k(stride[0].rgb)
    # The pipeline path (enable_device_from_file) opens the same file with the same camera. On
    # this 8-frame synthetic file how many frames it delivers, and whether colour k is paired with
    # depth k or a neighbour, varies run to run (its syncer), so only check what each image is.
    with open_bag(RealSenseBagConfig(path=path)) as unused:
        cam_sensors = unused.camera
    pipe = open_bag(RealSenseBagConfig(path=path, timeout_ms=500, use_pipeline=True))
    assert pipe.camera == cam_sensors
    assert pipe.depth_scale == pytest.approx(UNITS)
    try:
        for f in iter(pipe):
            np.testing.assert_array_equal(f.rgb, _color(_frame_k(f.rgb)))
            kd = round((float(f.depth[H // 2, 0]) / UNITS - 1000) / 10)
            hit = f.depth > 0
            np.testing.assert_allclose(f.depth[hit], (_depth_raw(kd) * UNITS)[hit], rtol=1e-5)
    except SourceError as exc:  # the pipeline's syncer delivered no complete frameset this time
        assert "no frame with both colour and depth" in str(exc)


def test_missing_recording_and_no_device() -> None:
    with pytest.raises(SourceError, match="not found"):
        open_bag(RealSenseBagConfig(path=Path("/nonexistent/x.bag")))
    with pytest.raises(SourceError, match="not found"):
        open_bag(RealSenseBagConfig(path=Path("/nonexistent/x.bag"), use_pipeline=True))
    avail = available_live()
    if len(rs.context().query_devices()) == 0:
        assert not avail.ok and "no device connected" in avail.reason
    else:
        assert avail.ok


def test_registry_lists_both_and_reports_unavailable_live() -> None:
    from gsg_core.errors import PluginUnavailableError
    from gsg_core.registry import default_registry

    reg = default_registry()
    assert {"realsense", "realsense_bag"} <= set(reg.names("source"))
    assert reg.get("source", "realsense_bag").available().ok
    if len(rs.context().query_devices()) == 0:
        with pytest.raises(PluginUnavailableError, match="no device connected"):
            reg.create("source", "realsense", RealSenseConfig())


def test_gsg_record_writes_a_realsense_stream_to_mcap(tmp_path: Path, capsys) -> None:
    pytest.importorskip("mcap_ros2")
    import json

    from gsg_core.cli.main import main
    from gsg_plugins.sources.mcap_source import McapConfig, McapSource

    path = make_recording(tmp_path / "rec.db3")
    out = tmp_path / "lab.mcap"
    rc = main(
        [
            "record",
            "--out",
            str(out),
            "--set",
            "source.type=realsense_bag",
            "--set",
            f"source.path={path}",
            "--json",
        ]
    )
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["frames"] >= 5
    src = McapSource(McapConfig(path=out))
    assert src.camera.fx == 20.0 and src.camera.cx == 15.5 and len(src) == res["frames"]
    for f in src:
        k = _frame_k(f.rgb)
        np.testing.assert_array_equal(f.rgb, _color(k))
        hit = f.depth > 0
        assert hit.mean() > 0.9
        np.testing.assert_allclose(f.depth[hit], (_depth_raw(k) * UNITS)[hit], atol=1e-6)
        assert f.pose is None
