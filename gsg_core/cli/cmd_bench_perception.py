"""gsg bench perception: per-frame latency of each perception stage (gsg_core.bench.perception)."""

from __future__ import annotations

import argparse
import itertools

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json

HELP = "per-frame latency of detector, segmenter, mask cleaning and embedder with the configured models"
DESCRIPTION = """Time the configured detector -> segmenter -> mask cleaning -> embedder chain per frame.

Frames come from the configured source (first --frames frames), or from --image files (cycled
until --frames frames). The first --warmup frames are run but not counted. Reports mean,
median, p90 and max milliseconds per stage, detections per frame and frames per second.

Examples:
  gsg bench perception --json
  gsg bench perception -c configs/models.yaml --image kitchen.png --frames 20 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_args(p)
    p.add_argument(
        "--image",
        action="append",
        default=[],
        metavar="FILE",
        help="use this image instead of the source (repeatable)",
    )
    p.add_argument("--frames", type=int, default=20, help="frames timed (default 20)")
    p.add_argument("--warmup", type=int, default=2, help="frames run first and not timed")
    p.add_argument("--no-clean", action="store_true", help="skip the mask-cleaning stage")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.perception import (
        bench_perception,
        build_perception,
        clean_config,
        frame_from_image,
    )
    from gsg_core.config import load_run_config, to_dict
    from gsg_core.errors import ConfigError
    from gsg_core.pipeline import build_one

    if args.frames < 1 or args.warmup < 0:
        raise ConfigError("--frames must be >= 1 and --warmup >= 0")
    config = load_run_config(args.config, args.overrides)
    perception = build_perception(config)
    n = args.frames + args.warmup
    if args.image:
        images = [frame_from_image(p, i) for i, p in enumerate(args.image)]
        frames = (images[i % len(images)] for i in range(n))
        origin = {"images": list(args.image)}
    else:
        frames = itertools.islice(iter(build_one(config, "source")), n)
        origin = {"source": to_dict(config.source)}
    res = bench_perception(
        perception, frames, args.warmup, None if args.no_clean else clean_config(config)
    )
    out = {
        **res.to_dict(),
        "frames_from": origin,
        "components": {
            s: to_dict(getattr(config, s)) for s in ("detector", "segmenter", "embedder")
        },
    }
    if args.json:
        emit_json(out)
        return 0
    print(
        f"{res.frames} frames of {res.image_size[0]}x{res.image_size[1]}, "
        f"{res.detections_per_frame:.1f} detections per frame"
    )
    for stage, st in res.stages.items():
        print(
            f"  {stage:<10} mean {st['mean_ms']:8.2f} ms  median {st['median_ms']:8.2f}  "
            f"p90 {st['p90_ms']:8.2f}  max {st['max_ms']:8.2f}"
        )
    return 0
