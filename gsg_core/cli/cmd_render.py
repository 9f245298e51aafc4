"""gsg render: a picture of a map from a frame's pose or a pose file; or the scene-graph plan."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args
from gsg_core.errors import ConfigError

HELP = "render a map view to PNG (colour, depth or objects), or 'render graph MAP' for the plan"
DESCRIPTION = """Render a saved map as seen from frame K of its source (or from a camera-to-world
pose in a text file: 16 numbers, row-major) into a PNG, for people to look at. A frame the map
mapped needs only the map: its camera and pose (the true pose where the source had one, else the
pose it was mapped with) are in the map's trajectory; --pose uses the map's camera. The source is
opened only for frames the map did not map (held out) and maps without a trajectory.
`gsg render graph MAP --out g.png` draws the scene graph as a top-down plan instead.

Examples:
  gsg render out/map --frame 10 --out view.png
  gsg render out/map --frame 10 --mode objects --out ids.png
  gsg render out/map --pose pose.txt --mode depth --out depth.png
  gsg render graph out/map --out graph.png
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder (or the word 'graph' followed by the map folder)")
    p.add_argument("graph_map", nargs="?", help=argparse.SUPPRESS)
    which = p.add_mutually_exclusive_group()
    which.add_argument("--frame", type=int, metavar="K", help="the pose and camera of frame K "
                       "of the map's source, as the map holds them")  # fmt: skip
    which.add_argument("--pose", metavar="FILE", help="camera-to-world pose file (4x4 or 3x4)")
    p.add_argument("--mode", choices=("color", "depth", "objects"), default="color")
    p.add_argument("--out", required=True, metavar="x.png", help="PNG to write")
    add_config_args(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.io.map_render import check_out_file

    check_out_file(args.out)
    if args.map == "graph" and args.graph_map is not None:
        try:
            from gsg_core.graph.graph_plot import render_graph_png
        except ImportError as exc:
            raise ConfigError(f"gsg render graph needs gsg_core.graph.graph_plot, which is not "
                              f"available in this installation: {exc}") from None  # fmt: skip
        render_graph_png(args.graph_map, args.out)
        print(f"wrote {args.out}")
        return 0
    if args.graph_map is not None:
        raise ConfigError(f"unexpected argument {args.graph_map!r} (did you mean "
                          f"'gsg render graph {args.graph_map}'?)")  # fmt: skip
    if args.frame is None and args.pose is None:
        raise ConfigError("give --frame K or --pose FILE")
    from gsg_core.io.map_render import (
        frame_view,
        map_camera,
        map_config,
        open_source,
        read_pose_file,
        render_picture,
        write_png,
    )
    from gsg_core.io.store import load_map
    from gsg_core.pipeline import build_one

    saved = load_map(args.map)
    config = map_config(args.map, args.config, args.overrides)
    renderer = build_one(config, "renderer")
    if args.frame is not None:
        pose, camera, kind = frame_view(saved, config, args.frame)
    else:
        pose, kind = read_pose_file(args.pose), "file"
        camera = map_camera(saved) or open_source(config, "gsg render --pose (the map holds no camera)").camera
    write_png(args.out, render_picture(renderer, saved.gaussians, camera, pose, args.mode))
    print(f"wrote {args.out} ({args.mode}, {camera.width}x{camera.height}, {kind} pose)")
    return 0
