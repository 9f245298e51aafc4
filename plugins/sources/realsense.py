"""``realsense`` (live camera) and ``realsense_bag`` (recorded file) sources, through pyrealsense2.

Colour (rgb8) and depth (z16) streams; the depth scale comes from the device's depth sensor and
the intrinsics from the colour stream profile. Frames carry no pose: the tracker estimates it.

Live camera (and ``use_pipeline``): rs.pipeline pairs the frames, ``rs.align`` maps depth into
the colour camera. A recording (.bag, or .db3 for librealsense >= 2.57) by default: the playback
device's sensors deliver colour and depth frames, paired by nearest timestamp within ``max_dt``,
and depth is registered into the colour camera with the recording's own intrinsics and
extrinsics (``gsg_core.io.register``).

pyrealsense2 needs libusb on Linux, even for playback: the system's (``apt-get install
libusb-1.0-0``) or, where there is none, the copy of the ``libusb-package`` wheel (the
``realsense`` extra installs it; gsg_plugins.sources._librealsense loads it).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from gsg_core.errors import ConfigError, SourceError
from gsg_core.io.frames import (
    FrameOptions,
    RawFrame,
    SkipLog,
    StreamEvent,
    Unpaired,
    camera_dict,
    check_sizes,
    describe_unpaired,
    finish_frame,
    output_camera,
    pair_streams,
    pair_summary,
    rigid_pose,
    unpaired_example,
)
from gsg_core.io.register import register_depth
from gsg_core.registry import Availability, PluginSpec, requires_modules
from gsg_core.types import Camera, Frame
from gsg_plugins.sources._librealsense import load_pyrealsense2

log = logging.getLogger(__name__)

_END_GRACE_MS = 500
"""After a recording reports its end, how long a frame still on its way is waited for."""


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
    max_dt: Optional[float] = None
    """Largest colour/depth timestamp difference for a pair, seconds; null = one frame period of
    the slower stream (the SDK's recorder writes the two sensors' frames up to that far apart)."""
    use_pipeline: bool = False
    """Play back through rs.pipeline + rs.config.enable_device_from_file (the live code path:
    rs.pipeline's syncer pairs the frames, rs.align registers depth; max_dt does not apply).
    Off: read the playback device's sensors and pair colour and depth by nearest timestamp."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_dt is not None and not (self.max_dt > 0 and math.isfinite(self.max_dt)):
            raise ConfigError(
                f"source.max_dt must be a positive number of seconds, got {self.max_dt}"
            )


def available_live() -> Availability:
    """pyrealsense2 loads and at least one device enumerates, asked in a child process so that
    listing the plugins does not load librealsense into this one."""
    import subprocess
    import sys

    base = requires_modules("pyrealsense2", extra="realsense")()
    if not base.ok:
        return base
    query = (
        "from gsg_plugins.sources._librealsense import load_pyrealsense2 as load; "
        "print(len(load().context().query_devices()))"
    )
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


def _rgb_of(data: np.ndarray, fmt: Any, name: str) -> np.ndarray:
    """[H,W,3] uint8 RGB of an rgb8 or bgr8 colour image."""
    rs = load_pyrealsense2()

    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(data[:, :, ::-1])
    if fmt != rs.format.rgb8:
        raise SourceError(f"{name}: colour format {fmt} is not rgb8/bgr8")
    return np.ascontiguousarray(data)


def raw_from_frameset(frameset: Any, depth_scale: float, name: str) -> RawFrame | None:
    """Colour [H,W,3] uint8 RGB and depth [H,W] float32 metres of an aligned rs.composite_frame;
    None when the frameset lacks one of the two."""
    color, depth = frameset.get_color_frame(), frameset.get_depth_frame()
    if not color or not depth:
        return None
    rgb = _rgb_of(np.asanyarray(color.get_data()), color.get_profile().format(), name)
    d = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(depth_scale)
    return RawFrame(rgb, d, frameset.get_timestamp() / 1000.0, name=name)


class RealSenseSource:
    """Frames from anything with ``try_wait_for_frames(timeout_ms)``: a started ``rs.pipeline``
    (camera or recording) or an ``rs.syncer`` fed by a sensor (e.g. a ``software_device``);
    depth is aligned to colour with ``rs.align``.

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
        self.live = False
        """Frames arrive in real time from a camera (gsg_core.interfaces.source_is_live)."""
        self.ended = ended
        self._stop = stop
        self.skips = SkipLog()
        self.incomplete = 0
        """Framesets without both colour and depth (dropped)."""
        self.incomplete_examples: list[dict] = []
        """The first of them: the stream a frameset had and its time, seconds."""
        self.depth_registration: dict = {
            "mode": "rs_align",
            "why": "rs.align maps depth into the colour camera with the device's calibration",
        }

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

    def _wait(self, timeout_ms: int) -> tuple[bool, Any]:
        return self.frames.try_wait_for_frames(timeout_ms)

    def _arrivals(self) -> Iterator[Any]:
        """What ``_wait`` delivers, until the recording ends (or SourceError after timeout_ms)."""
        slice_ms = min(100, self.cfg.timeout_ms)
        while True:
            waited = 0
            while True:  # short waits, so the end of a recording is noticed at once
                ok, fs = self._wait(slice_ms)
                if ok:
                    break
                waited += slice_ms
                if self.ended():
                    # the player reports the end once it has read the file, which can be before
                    # its sensors have handed over their last frames: wait for stragglers
                    ok, fs = self._wait(_END_GRACE_MS)
                    if not ok:
                        return
                    break
                if waited >= self.cfg.timeout_ms:
                    raise SourceError(
                        f"{self.name}: no frames within {self.cfg.timeout_ms} ms (camera unplugged, "
                        "or USB bandwidth too low for the requested resolution/fps?)"
                    )
            yield fs

    def _items(self) -> Iterator[Any]:
        """One item per candidate frame, for ``_to_raw``: here the framesets."""
        yield from self._arrivals()

    def _to_raw(self, fs: Any, name: str) -> RawFrame | None:
        """The frame of an item, or None (counted) when it lacks colour or depth."""
        aligned = self.align.process(fs.as_frameset() if hasattr(fs, "as_frameset") else fs)
        raw = raw_from_frameset(aligned, self.depth_scale, name)
        if raw is None:
            self.incomplete += 1
            if len(self.incomplete_examples) < 10:
                has = "color" if aligned.get_color_frame() else "depth"
                self.incomplete_examples.append(
                    unpaired_example(has, fs.get_timestamp() / 1000.0, None)
                )
        return raw

    def _nothing_paired(self) -> str:
        """Why no frame had both colour and depth (empty when some had)."""
        if not self.incomplete:
            return ""
        shown = ", ".join(
            f"{e['stream']} only at {e['time']:.3f} s" for e in self.incomplete_examples
        )
        return f"{self.incomplete} framesets lacked colour or depth ({shown})"

    def __iter__(self) -> Iterator[Frame]:
        cfg = self.cfg
        pos, out, dropped = 0, 0, 0
        try:
            for item in self._items():
                if dropped < cfg.warmup:
                    dropped += 1
                    continue
                name = f"{self.name} frame {pos}"
                try:
                    raw = self._to_raw(item, name)
                    if raw is None:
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
            why = self._nothing_paired() if pos == 0 else ""
            if why:
                raise SourceError(f"{self.name}: no frame with both colour and depth: {why}")
        finally:
            self._stop()


class RealSensePlayback(RealSenseSource):
    """A recording's colour and depth frames as the playback device's sensors deliver them,
    paired by nearest timestamp within ``max_dt`` (:func:`gsg_core.io.frames.pair_streams`) and
    depth registered into the colour camera with the recording's intrinsics and extrinsics
    (:func:`gsg_core.io.register.register_depth`)."""

    def __init__(
        self,
        cfg: RealSenseBagConfig,
        queues: list[Any],
        depth_scale: float,
        color_profile: Any,
        depth_profile: Any,
        **kw: Any,
    ) -> None:
        super().__init__(cfg, queues, depth_scale, color_profile, **kw)
        self.depth_native, _ = camera_from_profile(depth_profile)
        ext = depth_profile.get_extrinsics_to(color_profile)
        T = np.eye(4)
        T[:3, :3] = np.array(ext.rotation, dtype=np.float64).reshape(3, 3).T  # column-major
        T[:3, 3] = ext.translation
        self.color_from_depth = rigid_pose(T, f"{self.name}: depth-to-colour extrinsics")
        fps = min(color_profile.fps(), depth_profile.fps())
        self.max_dt = cfg.max_dt if cfg.max_dt is not None else 1.0 / max(fps, 1)
        self.incomplete = None  # frames come one by one and are paired here, not in framesets
        self.pairs = 0
        self.unpaired = 0
        """Colour and depth frames without a partner within max_dt (dropped)."""
        self.unpaired_examples: list[dict] = []
        """The first of them (:func:`gsg_core.io.frames.unpaired_example`)."""
        self._dts: list[float] = []
        self._turn = 0
        """The queue ``_wait`` polls next."""
        self.depth_registration = {
            "mode": "registered",
            "why": "the recording's depth and colour streams are two cameras",
            "depth_intrinsics": camera_dict(self.depth_native),
            "extrinsic_from": "recording",
            "color_from_depth": self.color_from_depth.tolist(),
        }

    def _wait(self, timeout_ms: int) -> tuple[bool, Any]:
        """The next frame of any sensor's queue (``self.frames``), polled in turn."""
        deadline = time.monotonic() + timeout_ms / 1000.0
        while True:
            for _ in range(len(self.frames)):
                self._turn = (self._turn + 1) % len(self.frames)
                f = self.frames[self._turn].poll_for_frame()
                if f:
                    return True, f
            if time.monotonic() >= deadline:
                return False, None
            time.sleep(0.001)

    def _events(self) -> Iterator[StreamEvent]:
        rs = load_pyrealsense2()

        for f in self._arrivals():
            kind = f.get_profile().stream_type()
            if kind not in (rs.stream.color, rs.stream.depth):
                continue
            data = np.array(np.asanyarray(f.get_data()))  # a copy: the frame goes back to the SDK
            t = f.get_timestamp() / 1000.0
            if kind == rs.stream.color:
                yield StreamEvent(0, t, (data, f.get_profile().format()))
            else:
                yield StreamEvent(1, t, data)

    def _items(self) -> Iterator[Any]:
        for res in pair_streams(self._events(), self.max_dt):
            if isinstance(res, Unpaired):
                self.unpaired += 1
                if len(self.unpaired_examples) < 10:
                    stream = "color" if res.event.stream == 0 else "depth"
                    self.unpaired_examples.append(
                        unpaired_example(stream, res.event.t, res.nearest_dt)
                    )
                continue
            self.pairs += 1
            self._dts.append(abs(res[0].t - res[1].t))
            yield res
        if self.unpaired:
            log.warning("%s: %s (dropped)", self.name, self._unpaired_text())

    @property
    def pair_dt(self) -> dict:
        """The tolerance and the colour-depth time differences of the pairs so far, seconds."""
        return pair_summary(self.max_dt, self._dts)

    def _unpaired_text(self) -> str:
        return describe_unpaired(self.unpaired_examples, self.unpaired, self.max_dt)

    def _nothing_paired(self) -> str:
        if not self.unpaired:
            return ""
        return self._unpaired_text() + "; a larger source.max_dt pairs them"

    def _to_raw(self, pair: Any, name: str) -> RawFrame | None:
        (color, depth) = pair
        rgb = _rgb_of(*color.payload, name)
        d = depth.payload.astype(np.float32) * np.float32(self.depth_scale)
        if d.shape != (self.depth_native.height, self.depth_native.width):
            raise SourceError(
                f"{name}: depth is {d.shape[1]}x{d.shape[0]}, its stream profile "
                f"{self.depth_native.width}x{self.depth_native.height}"
            )
        reg = register_depth(d, self.depth_native, self.native, self.color_from_depth, 0.0)
        return RawFrame(rgb, reg, color.t, name=name)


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
    source = _start_pipeline(cfg, None)
    source.live = True
    return source


def _start_sensors(cfg: RealSenseBagConfig, path: Path) -> RealSensePlayback:
    """Playback device from ``rs.context().load_device`` with real time off, its colour and depth
    sensors started, each into its own ``rs.frame_queue``."""
    rs = load_pyrealsense2()

    if not path.is_file():
        raise SourceError(f"realsense_bag: recording not found: {path}")
    try:
        dev = rs.context().load_device(str(path))
    except RuntimeError as exc:
        raise SourceError(f"realsense_bag: cannot open recording {path}: {exc}") from None
    playback = dev.as_playback()
    playback.set_real_time(False)
    sensors, color, depth, depth_scale = [], None, None, None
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
                color = color or p
            else:
                depth = depth or p
                depth_scale = float(sensor.as_depth_sensor().get_depth_scale())
        sensors.append((sensor, profiles))
    if color is None or depth is None or depth_scale is None:
        found = [str(p.stream_type()) for _, ps in sensors for p in ps]
        raise SourceError(
            f"realsense_bag: {path} needs a colour and a depth stream; it has {found or 'none'}"
        )
    # The player reads only the streams of opened sensors, starts reading when the first sensor
    # starts and drops the frames of a sensor not started yet: open all, start all while it is
    # paused, then let it read.
    queues = [rs.frame_queue(64, keep_frames=True) for _ in sensors]
    for sensor, profiles in sensors:
        sensor.open(profiles)
    playback.pause()
    for (sensor, _), queue in zip(sensors, queues, strict=True):
        sensor.start(queue)
    playback.resume()

    stopped = []

    def stop() -> None:
        if stopped:
            return
        stopped.append(True)
        # Stopped mid-file, non-real-time playback blocks handing its next frame over and
        # sensor.stop() would wait for it forever: keep draining the queue while stopping.
        done = threading.Event()

        def drain() -> None:
            while not done.is_set():
                for queue in queues:
                    queue.poll_for_frame()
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

    return RealSensePlayback(
        cfg, queues, depth_scale, color, depth, name=f"realsense_bag {path}", ended=ended, stop=stop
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
        "RealSense recording (.bag/.db3) played back through pyrealsense2: colour and depth paired "
        "by time, depth registered into the colour camera",
        requires_modules("pyrealsense2", extra="realsense"),
    ),
]
