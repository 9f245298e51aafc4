"""gsg eval recon: PSNR, SSIM, depth L1 of a map on its training and held-out views."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json

HELP = "reconstruction quality (PSNR, SSIM, depth L1) on training and held-out views"
DESCRIPTION = """Render the map from the pose of every frame it has seen and compare with the
frames: the true pose where the source has one, else the pose the map mapped the frame with (its
trajectory), else the source's; frames with none (held out from a stream without poses) are listed
as no_pose. Held-out views are the frames left out of mapping (mapping.holdout_every); tracked
views the frames a keyframe run tracked but did not map (mapping.frames). The images
come from the source: the map's own (from its manifest) unless --source DIR (a Replica-layout
folder) or -c/--set say otherwise; a source that is gone is an error naming it.

Examples:
  gsg eval recon out/map --json
  gsg eval recon out/map --source data/room0 --train-every 5
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder")
    p.add_argument("--source", metavar="DIR", help="Replica-layout folder to compare with "
                   "(default: the map's own source)")  # fmt: skip
    p.add_argument("--train-every", type=int, default=1, metavar="K",
                   help="evaluate every K-th training view (default 1: all)")  # fmt: skip
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.evaluation.recon import evaluate_recon
    from gsg_core.io.map_render import map_config, mapped_poses, open_source, tracked_only_frames
    from gsg_core.io.store import load_map
    from gsg_core.pipeline import build_one

    overrides = list(args.overrides)
    if args.source:
        overrides = ["source.type=replica", f"source.path={args.source}", *overrides]
    saved = load_map(args.map)
    config = map_config(args.map, args.config, overrides)
    renderer = build_one(config, "renderer")
    source = open_source(config, "gsg eval recon (it compares the map with the source's images)")
    res = evaluate_recon(
        renderer, saved.gaussians, source, frames_seen=saved.manifest.frames_seen,
        holdout_every=config.mapping.holdout_every, train_every=args.train_every,
        mapped_poses=mapped_poses(saved), tracked_only=tracked_only_frames(saved),
    )  # fmt: skip
    if args.json:
        emit_json({"map": str(args.map), **res})
        return 0
    for name in ("train", "held_out", "tracked"):
        r = res[name]
        if name == "tracked" and r["n_views"] == 0 and not r["no_pose"]:
            continue  # every frame was mapped
        if r["no_pose"]:
            print(f"{name}: {len(r['no_pose'])} frames without a pose skipped")
        if r["n_views"] == 0:
            print(f"{name}: no views")
            continue
        print(f"{name}: {r['n_views']} views, PSNR {r['psnr']:.2f} dB, SSIM {r['ssim']:.4f}, "
              f"depth L1 {r['depth_l1_cm']:.2f} cm")  # fmt: skip
    if not res["lpips_available"]:
        print(res["lpips_note"])
    return 0
