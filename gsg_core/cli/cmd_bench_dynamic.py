"""gsg bench dynamic: change detection, pose refinement and local updates over two-visit scenes."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, add_set_arg, emit_json

HELP = "dynamic updates on built-in scenes with scripted edits: success per type, false events, ATE"
DESCRIPTION = """For each scene: map the first visit (true poses), then run gsg update over the
second visit (edited room, new trajectory, VIO-like pose drift) and match the detected events to
the true changes. Reports success per change type and in total, false events per scene, ATE before
and after pose refinement, seconds per frame, and unaffected objects whose Gaussians changed.

The defaults (10 small scenes, 320x240, 30 frames per visit, 3 disappear + 3 relocate + 2 appear
per scene, an asset moved with its contents in every third) give 84+ changes and finish in tens of
minutes on 2 CPU cores.

Examples:
  gsg bench dynamic --json
  gsg bench dynamic --scenes 2 --frames 20 --json
  gsg bench dynamic --width 160 --height 120 --frames 60 --out /tmp/dyn --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenes", type=int, default=10, help="number of scenes (seeds 0..N-1)")
    p.add_argument("--frames", type=int, default=30, help="frames per visit")
    p.add_argument("--preset", default="small", choices=("small", "medium", "large"))
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--disappear", type=int, default=3, help="objects removed per scene")
    p.add_argument("--relocate", type=int, default=3, help="objects moved per scene")
    p.add_argument("--appear", type=int, default=2, help="objects added per scene")
    p.add_argument(
        "--move-assets-every",
        type=int,
        default=3,
        help="move one asset with its contents in every k-th scene (0 = never)",
    )
    p.add_argument(
        "--no-pose-noise",
        action="store_true",
        help="second visit with true poses (isolates change detection from tracking)",
    )
    p.add_argument("--out", metavar="DIR", help="keep the maps here (default: a temporary folder)")
    add_set_arg(p, "config override for both visits, e.g. --set tracking.iterations=20")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.dynamic import run_dynamic_bench
    from gsg_core.errors import ConfigError

    if args.scenes < 1 or args.frames < 2:
        raise ConfigError(
            f"--scenes must be >= 1 and --frames >= 2, got {args.scenes}, {args.frames}"
        )
    rep = run_dynamic_bench(
        scenes=args.scenes,
        frames=args.frames,
        preset=args.preset,
        width=args.width,
        height=args.height,
        disappear=args.disappear,
        relocate=args.relocate,
        appear=args.appear,
        move_assets_every=args.move_assets_every,
        pose_noise=not args.no_pose_noise,
        workdir=args.out,
        extra=args.overrides,
    )
    if args.json:
        emit_json(rep)
        return 0
    for k in (
        "changes",
        "detected",
        "success_rate",
        "false_events_per_scene",
        "ate_before_m",
        "ate_after_m",
        "seconds_per_frame_update",
        "unaffected_objects_changed",
    ):
        print(f"{k:28s} {rep[k]}")
    return 0
