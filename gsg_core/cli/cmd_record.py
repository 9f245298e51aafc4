"""gsg record: write a frame source (by default a live RealSense camera) into an mcap file."""

from __future__ import annotations

import argparse
import logging

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.errors import ConfigError
from gsg_core.io.frames import load_source
from gsg_core.io.recording import FrameMcapWriter, record_frames

HELP = "record a RealSense stream (or any source) into an mcap file the mcap source replays"
DESCRIPTION = """Record colour, depth (aligned, 16UC1 mm), CameraInfo and, when frames have one,
the pose (nav_msgs/Odometry) into a ROS 2 mcap file, in the schema the 'mcap' source reads.
The source is the config's 'source' section; without one, a live RealSense camera. Ctrl-C stops
and finishes the file.

Example:
  gsg record --out lab.mcap --frames 300
  gsg record --out room0.mcap --set source.type=replica --set source.path=data/room0 --color jpeg
"""

log = logging.getLogger("gsg.record")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="mcap file to write")
    p.add_argument(
        "--frames", type=int, default=0, metavar="N", help="stop after N frames (0 = all)"
    )
    p.add_argument(
        "--color",
        choices=("raw", "jpeg", "png"),
        default="raw",
        help="colour as raw rgb8 Image (default) or CompressedImage",
    )
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    if args.frames < 0:
        raise ConfigError(f"--frames must be >= 0, got {args.frames}")
    name, _, source = load_source(args.config, args.overrides, default_type="realsense")
    log.info("recording source '%s' into %s", name, args.out)
    with FrameMcapWriter(args.out, color_format=args.color) as writer:
        stats = record_frames(iter(source), writer, args.frames)
    if hasattr(source, "close"):
        source.close()
    result = {"out": str(args.out), "source": name, **stats}
    if args.json:
        emit_json(result)
    else:
        print(
            f"wrote {stats['frames']} frames to {args.out} in {stats['seconds']:.1f} s"
            + (" (interrupted)" if stats["interrupted"] else "")
        )
    return 0
