"""gsg detect: the configured perception chain on one image (gsg_core.bench.perception)."""

from __future__ import annotations

import argparse
import logging

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json

HELP = "run the configured detector -> segmenter -> embedder on one image and show the result"
DESCRIPTION = """Run the configured detector -> segmenter -> (mask cleaning) -> embedder chain on one
image and print each detection: box, label, score, mask area, feature norm. The way to check a
model before a long run. --out draws the masks, boxes and labels over the image.

Examples:
  gsg detect kitchen.png -c configs/models.yaml --out overlay.png
  gsg detect kitchen.png --set detector.type=yolo_world --set detector.model=models/yw.onnx \\
      --set segmenter.type=sam --set embedder.type=clip --json
"""

log = logging.getLogger("gsg.detect")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("image", metavar="IMAGE", help="image file (PNG, JPEG, ...)")
    add_config_args(p)
    add_json_arg(p)
    p.add_argument("--out", metavar="OVERLAY.png", help="write the detections drawn over the image")
    p.add_argument(
        "--no-clean",
        action="store_true",
        help="keep the segmenter's masks as they are (no overlap resolution, no fragment removal)",
    )


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.perception import (
        build_perception,
        clean_config,
        detection_rows,
        frame_from_image,
        run_chain,
    )
    from gsg_core.config import load_run_config, to_dict

    config = load_run_config(args.config, args.overrides)
    frame = frame_from_image(args.image)
    perception = build_perception(config)
    res = run_chain(perception, frame, None if args.no_clean else clean_config(config))
    rows = detection_rows(res.detections)
    if args.out:
        from gsg_core.io.overlay import draw_detections, save_image

        save_image(args.out, draw_detections(frame.rgb, res.detections))
        log.info("overlay written to %s", args.out)
    if args.json:
        emit_json(
            {
                "image": str(args.image),
                "size": [frame.camera.width, frame.camera.height],
                "components": {
                    s: to_dict(getattr(config, s)) for s in ("detector", "segmenter", "embedder")
                },
                "times_ms": res.times_ms,
                "detections": rows,
                "overlay": str(args.out) if args.out else None,
            }
        )
        return 0
    t = res.times_ms
    print(
        f"{args.image}: {frame.camera.width}x{frame.camera.height}, {len(rows)} detections "
        f"(detector {t['detector']:.1f} ms, segmenter {t['segmenter']:.1f} ms, masks "
        f"{t['masks']:.1f} ms, embedder {t['embedder']:.1f} ms)"
    )
    for i, r in enumerate(rows):
        box = ", ".join(f"{v:.1f}" for v in r["box"])
        area = "-" if r["mask_area"] is None else str(r["mask_area"])
        norm = (
            "-" if r["feature_norm"] is None else f"{r['feature_norm']:.3f} ({r['feature_dim']}-d)"
        )
        print(
            f"  {i:>3}  {r['label']:<20} {r['score']:.3f}  box [{box}]  mask {area} px  |f| {norm}"
        )
    return 0
