"""gsg bench mapping: reconstruction, segmentation, speed and memory of mapping on the built-in scene."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json

HELP = ("mapping targets on the built-in scene: PSNR, depth L1, mIoU/mAcc (feature loss on/off), "
        "s/frame, RSS; --ablation: feature loss under imperfect masks")
DESCRIPTION = """Map the synthetic preset (default medium, 320x240, true poses, ground_truth
detector) twice, with and without the feature loss, evaluate both, and optionally time a longer run
(--speed-frames, e.g. 300). Maps are kept in --out (default: a temporary folder).

--ablation adds the feature-loss ablation under imperfect masks: the oracle detector's masks
corrupted (--ablation-masks, default: eroded/dilated by up to 2 px per detection, 10 % split, 5 %
merged with a neighbour, 5 % missed), mapped with the feature loss off, on, and on with the
feature-driven membership rule; --ablation-only runs just that.

Examples:
  gsg bench mapping --json
  gsg bench mapping --frames 40 --speed-frames 300 --json
  gsg bench mapping --ablation-only --preset small --frames 40 --set source.width=160 \
      --set source.height=120 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=80, help="frames of the quality runs (default 80)")
    p.add_argument("--holdout-every", type=int, default=8, help="hold out every k-th frame")
    p.add_argument("--speed-frames", type=int, default=0,
                   help="also time a run of this many frames (e.g. 300; default 0 = skip)")  # fmt: skip
    p.add_argument("--train-every", type=int, default=2, help="evaluate every k-th training view")
    p.add_argument("--preset", default="medium", choices=("small", "medium", "large"))
    p.add_argument("--revisit-frames", type=int, default=10,
                   help="map this many first frames again on the finished map (growth check)")  # fmt: skip
    p.add_argument(
        "--no-feature-off", action="store_true", help="skip the run without feature loss"
    )
    p.add_argument("--ablation", action="store_true",
                   help="also run the feature-loss ablation under imperfect masks")  # fmt: skip
    p.add_argument("--ablation-only", action="store_true",
                   help="run only the ablation (no quality, revisit or speed runs)")  # fmt: skip
    p.add_argument("--ablation-masks", nargs="+", metavar="KEY=VALUE",
                   help="detector overrides of the ablation, e.g. detector.mask_morph=2 "
                        "detector.split_prob=0.1 (default: the bench's ABLATION_MASKS)")  # fmt: skip
    p.add_argument("--out", metavar="DIR", help="keep the maps here")
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.mapping import bench_mapping

    rep = bench_mapping(frames=args.frames, holdout_every=args.holdout_every,
                        speed_frames=args.speed_frames, train_every=args.train_every,
                        preset=args.preset, extra=args.overrides, config_path=args.config,
                        out_dir=args.out, feature_off_run=not args.no_feature_off,
                        revisit_frames=args.revisit_frames,
                        ablation=args.ablation or args.ablation_only,
                        ablation_masks=args.ablation_masks,
                        quality_runs=not args.ablation_only)  # fmt: skip
    if args.json:
        emit_json(rep)
        return 0
    for k, v in rep["summary"].items():
        print(f"{k:32s} {v}")
    print(f"maps: {rep['maps']}")
    return 0
