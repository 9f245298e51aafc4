"""gsg bench synth: time the built-in synthetic scene generator (gsg_core.bench.synth)."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, emit_json

HELP = "time the built-in synthetic scene generator (frames/s; target: 120 frames 320x240 < 30 s)"
DESCRIPTION = """Render N frames of a synthetic scene (no disk output) and report the seconds
(wall clock and CPU), frames per second and whether the target (120 frames at 320x240 in under
30 s on 2 cores, scaled to the requested size) is met.

Example:
  gsg bench synth --frames 120 --width 320 --height 240 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=120, help="frames to render")
    p.add_argument("--width", type=int, default=320, help="image width, pixels")
    p.add_argument("--height", type=int, default=240, help="image height, pixels")
    p.add_argument(
        "--preset", default="medium", choices=["small", "medium", "large"], help="scene size"
    )
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument(
        "--ground-truth",
        action="store_true",
        help="also time the ground truth (semantic surface points)",
    )
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.synth import bench_synth

    res = bench_synth(
        args.frames, args.width, args.height, args.preset, args.seed, args.ground_truth
    )
    if args.json:
        emit_json(res.to_dict())
        return 0
    for k, v in res.to_dict().items():
        print(f"{k:<16} {v:.3f}" if isinstance(v, float) else f"{k:<16} {v}")
    return 0
