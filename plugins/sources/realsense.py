"""``realsense`` (live camera) and ``realsense_bag`` (recorded file) sources, through pyrealsense2.

Colour (rgb8) and depth (z16) streams; depth is aligned to colour with ``rs.align``; the depth
scale comes from the device's depth sensor and the intrinsics from the colour stream profile.
Frames carry no pose: the tracker estimates it. Playback of a RealSense recording (.bag, or .db3
for librealsense >= 2.57) goes through the same code via ``rs.config.enable_device_from_file``.

pyrealsense2 needs libusb on Linux, even for playback: the system's (``apt-get install
libusb-1.0-0``) or, where there is none, the copy of the ``libusb-package`` wheel (the
``realsense`` extra installs it; gsg_plugins.sources._librealsense loads it).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gsg_core.errors import SourceError
from gsg_core.io.frames import (
    FrameOptions,
    RawFrame,
    SkipLog,
    check_sizes,
    finish_frame,
    output_camera,
)
from gsg_core.registry import Availability, PluginSpec, requires_modules
from gsg_core.types import Camera, Frame
from gsg_plugins.sources._librealsense import load_pyrealsense2

log = logging.getLogger(__name__)


@dataclass(kw_only=True)
class RealSenseConfig(FrameOptions):
    """Options of the live ``realsense`` source."""

    width: int = 640
    """Colour and depth stream width, pixels."""
    height: int = 480
    """Colour and depth stream height, pixels."""
    fps: int = 30
    """Stream frame rate."""
    serial: str = ""
    """Serial number of the camera to open (empty = the first one found)."""
    warmup: int = 15
    """Frames dropped after start while auto-exposure settles (live only)."""
    max_frames: int = 0
    """Stop after this many frames (0 = until interrupted, or the end of a recording)."""
    timeout_ms: int = 5000
    """How long to wait for a frame before giving up, milliseconds."""


@dataclass(kw_only=True)
class RealSenseBagConfig(RealSenseConfig):
    """Options of ``realsense_bag``: the live options, plus the recording to play back."""

    path: Path
    """RealSense recording (.bag, or .db3 from librealsense >= 2.57)."""
    warmup: int = 0
    """Frames dropped at the start of the recording."""
    use_pipeline: bool = False
    """Play back through rs.pipeline + rs.config.enable_device_from_file (the live code path).
    Off: read the playback device's sensors into a syncer, which with librealsense 2.59 dropped
    fewer frames of short recordings (the pipeline sometimes delivered none of them)."""


def available_live() -> Availability:
    """pyrealsense2 loads and at least one device enumerates, asked in a child process so that
    listing the plugins does not load librealsense into this one."""
    import subprocess
    import sys

    base = requires_modules("pyrealsense2", extra="realsense")()
    if not base.ok:
        return base
    query = ("from gsg_plugins.sources._librealsense import load_pyrealsense2 as load; "
             "print(len(load().context().query_devices()))")
    try:
        proc = subprocess.run(
            [sys.executable, "-c", query], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        return Availability(False, "cannot query RealSense devices: no answer within 60 s")
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
        return Availability(False, f"cannot query RealSense devices: {last}")
    n = int(proc.stdout.split()[-1])
    if n == 0:
        return Availability(False, "no device connected (pyrealsense2 found no RealSense camera)")
    return Availability(True)


def camera_from_profile(profile: Any) -> tuple[Camera, list[float] | None]:
    """Camera and OpenCV distortion (or None) of an rs.video_stream_profile."""
    rs = load_pyrealsense2()

    intr = profile.as_video_stream_profile().get_intrinsics()
    cam = Camera(
        float(intr.fx),
        float(intr.fy),
        float(intr.ppx),
        float(intr.ppy),
        int(intr.width),
        int(intr.height),
    )
    coeffs = [float(c) for c in intr.coeffs]
    # Brown-Conrady has OpenCV's order (k1, k2, p1, p2, k3); the inverse model does not.
    dist = coeffs if intr.model == rs.distortion.brown_conrady and any(coeffs) else None
    return cam, dist


def raw_from_frameset(frameset: Any, depth_scale: float, name: str) -> RawFrame | None:
    """Colour [H,W,3] uint8 RGB and depth [H,W] float32 metres of an aligned rs.composite_frame;
    None when the frameset lacks one of the two."""
    rs = load_pyrealsense2()

    color, depth = frameset.get_color_frame(), frameset.get_depth_frame()
    if not color or not depth:
        return None
    rgb = np.asanyarray(color.get_data())
    fmt = color.get_profile().format()
    if fmt == rs.format.bgr8:
        rgb = rgb[:, :, ::-1]
    elif fmt != rs.format.rgb8:
        raise SourceError(f"{name}: colour format {fmt} is not rgb8/bgr8")
    d = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(depth_scale)
    return RawFrame(np.ascontiguousarray(rgb), d, frameset.get_timestamp() / 1000.0, name=name)


class RealSenseSource:
    """Frames from anything with ``try_wait_for_frames(timeout_ms)``: a started ``rs.pipeline``
    (camera or recording) or an ``rs.syncer`` fed by a sensor (e.g. a ``software_device``).

    ``ended()`` says whether a recording has finished (then a timeout ends the stream instead of
    raising); ``stop()`` is called when iteration ends.
    """

    def __init__(
        self,
        cfg: RealSenseConfig,
        frames: Any,
        depth_scale: float,
        color_profile: Any,
        *,
        name: str = "realsense",
        ended: Callable[[], bool] = lambda: False,
        stop: Callable[[], None] = lambda: None,
    ) -> None:
        rs = load_pyrealsense2()

        self.cfg = self.opts = cfg
        self.frames = frames
        self.depth_scale = depth_scale
        self.native, self.dist = camera_from_profile(color_profile)
        self.align = rs.align(rs.stream.color)
        self.name = name
        self.ended = ended
        self._stop = stop
        self.skips = SkipLog()
        self.incomplete = 0
        """Framesets without both colour and depth (dropped)."""

    def close(self) -> None:
        """Stop streaming (also done when iteration ends); call it for a source never iterated."""
        self._stop()

    def __enter__(self) -> RealSenseSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        """-1 (a live stream or a recording of unknown length) unless max_frames or end bound it."""
        cfg = self.cfg
        bounds = [cfg.max_frames] if cfg.max_frames > 0 else []
        if cfg.end is not None:
            bounds.append(len(range(cfg.start, cfg.end, cfg.stride)))
        return min(bounds) if bounds else -1

    @property
    def camera(self) -> Camera:
        return output_camera(self.native, self.opts)

    def _framesets(self) -> Iterator[Any]:
        slice_ms = min(100, self.cfg.timeout_ms)
        while True:
            waited = 0
            while True:  # short waits, so the end of a recording is noticed at once
                ok, fs = self.frames.try_wait_for_frames(slice_ms)
                if ok:
                    break
                waited += slice_ms
                if self.ended():
                    return
                if waited >= self.cfg.timeout_ms:
                    raise SourceError(
                        f"{self.name}: no frames within {self.cfg.timeout_ms} ms (camera unplugged, "
                        "or USB bandwidth too low for the requested resolution/fps?)"
                    )
            yield fs

    def __iter__(self) -> Iterator[Frame]:
        cfg = self.cfg
        pos, out, dropped = 0, 0, 0
        try:
            for fs in self._framesets():
                if dropped < cfg.warmup:
                    dropped += 1
                    continue
                aligned = self.align.process(fs.as_frameset() if hasattr(fs, "as_frameset") else fs)
                name = f"{self.name} frame {pos}"
                try:
                    raw = raw_from_frameset(aligned, self.depth_scale, name)
                    if raw is None:
                        self.incomplete += 1
                        continue
                    k = pos
                    pos += 1
                    if cfg.end is not None and k >= cfg.end:
                        return
                    if k < cfg.start or (k - cfg.start) % cfg.stride:
                        continue
                    check_sizes(raw, self.native, name)
                    frame = finish_frame(raw, out, self.native, cfg, self.dist)
                except SourceError as exc:
                    if cfg.on_error == "skip":
                        self.skips.add(name, str(exc))
                        continue
                    raise
                out += 1
                yield frame
                if cfg.max_frames and out >= cfg.max_frames:
                    return
        finally:
            self._stop()


def _start_pipeline(cfg: RealSenseConfig, path: Path | None) -> RealSenseSource:
    rs = load_pyrealsense2()

    pipe = rs.pipeline()
    config = rs.config()
    if path is not None:
        if not path.is_file():
            raise SourceError(f"realsense_bag: recording not found: {path}")
        config.enable_device_from_file(str(path), repeat_playback=False)
    elif cfg.serial:
        config.enable_device(cfg.serial)
    if path is None:
        config.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
        config.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
    where = str(path) if path is not None else (cfg.serial or "the first camera")
    try:
        profile = pipe.start(config)
    except RuntimeError as exc:
        raise SourceError(f"realsense: cannot start streaming from {where}: {exc}") from None
    playback = None
    if path is not None:
        playback = profile.get_device().as_playback()
        playback.set_real_time(False)
    try:
        depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        color = profile.get_stream(rs.stream.color)
        profile.get_stream(rs.stream.depth)
    except RuntimeError as exc:
        pipe.stop()
        raise SourceError(f"realsense: {where} has no colour and depth streams: {exc}") from None

    stopped = []

    def stop() -> None:
        if not stopped:
            stopped.append(True)
            try:
                pipe.stop()
            except RuntimeError:
                pass

    def ended() -> bool:
        return playback is not None and playback.current_status() == rs.playback_status.stopped

    return RealSenseSource(
        cfg, pipe, depth_scale, color, name=f"realsense {where}", ended=ended, stop=stop
    )


def open_live(cfg: RealSenseConfig) -> RealSenseSource:
    """Start the camera (``serial`` or the first one) with colour and depth at the configured size."""
    return _start_pipeline(cfg, None)


def _start_sensors(cfg: RealSenseBagConfig, path: Path) -> RealSenseSource:
    """Playback device from ``rs.context().load_device`` with real time off, its colour and depth
    sensors started into an ``rs.syncer``."""
    rs = load_pyrealsense2()

    if not path.is_file():
        raise SourceError(f"realsense_bag: recording not found: {path}")
    try:
        dev = rs.context().load_device(str(path))
    except RuntimeError as exc:
        raise SourceError(f"realsense_bag: cannot open recording {path}: {exc}") from None
    playback = dev.as_playback()
    playback.set_real_time(False)
    sensors, color, depth_scale = [], None, None
    for sensor in dev.query_sensors():
        profiles = [
            p
            for p in sensor.get_stream_profiles()
            if p.stream_type() in (rs.stream.color, rs.stream.depth)
        ]
        if not profiles:
            continue
        for p in profiles:
            if p.stream_type() == rs.stream.color:
                color = p
            else:
                depth_scale = float(sensor.as_depth_sensor().get_depth_scale())
        sensors.append((sensor, profiles))
    if color is None or depth_scale is None:
        raise SourceError(f"realsense_bag: {path} has no colour and depth streams")
    sync = rs.syncer()
    for sensor, profiles in sensors:
        sensor.open(profiles)
        sensor.start(sync)

    stopped = []

    def stop() -> None:
        if stopped:
            return
        stopped.append(True)
        # Stopped mid-file, non-real-time playback blocks handing its next frame to the syncer and
        # sensor.stop() would wait for it forever: keep draining the syncer while stopping.
        done = threading.Event()

        def drain() -> None:
            while not done.is_set():
                sync.poll_for_frames()
                time.sleep(0.001)

        drainer = threading.Thread(target=drain, daemon=True)
        drainer.start()
        try:
            for sensor, _ in sensors:
                try:
                    sensor.stop()
                    sensor.close()
                except RuntimeError:
                    pass
        finally:
            done.set()
            drainer.join()

    def ended() -> bool:
        return playback.current_status() == rs.playback_status.stopped

    return RealSenseSource(
        cfg, sync, depth_scale, color, name=f"realsense_bag {path}", ended=ended, stop=stop
    )


def open_bag(cfg: RealSenseBagConfig) -> RealSenseSource:
    """Play back a RealSense recording in order (see ``use_pipeline``)."""
    path = Path(cfg.path).expanduser()
    return _start_pipeline(cfg, path) if cfg.use_pipeline else _start_sensors(cfg, path)


PLUGIN_SPECS = [
    PluginSpec(
        "realsense",
        "source",
        RealSenseConfig,
        open_live,
        "live Intel RealSense camera (colour + depth aligned to colour; no pose)",
        available_live,
    ),
    PluginSpec(
        "realsense_bag",
        "source",
        RealSenseBagConfig,
        open_bag,
        "RealSense recording (.bag/.db3) played back through pyrealsense2, same frame path as live",
        requires_modules("pyrealsense2", extra="realsense"),
    ),
]
