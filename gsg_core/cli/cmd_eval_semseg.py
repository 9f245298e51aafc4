"""gsg eval semseg: 3D semantic segmentation (mIoU, mAcc, F-mIoU) of a map against labelled points."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.errors import ConfigError

HELP = "3D semantic segmentation of a map against labelled ground-truth points (mIoU, mAcc)"
DESCRIPTION = """The paper's protocol: each object takes the class whose text embedding
("an image of {class}") is nearest its feature (or its label when the map has no features),
each Gaussian its object's class, each ground-truth point its nearest Gaussian's class.
Ground truth: --gt FILE (gt/semantic_points.npz of a gsg synth folder), or, for a map of the
built-in synthetic source, the source's own ground truth when --gt is left out.

Examples:
  gsg eval semseg out/map --gt data/demo/gt/semantic_points.npz --json
  gsg eval semseg out/map
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder")
    p.add_argument("--gt", metavar="semantic_points.npz", help="labelled ground-truth points")
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.evaluation.semseg import evaluate_semseg
    from gsg_core.io.map_render import map_config
    from gsg_core.io.replica import read_semantic_points
    from gsg_core.io.store import load_map
    from gsg_core.pipeline import build_one

    saved = load_map(args.map)
    config = map_config(args.map, args.config, args.overrides)
    if args.gt:
        gt = read_semantic_points(args.gt)
    else:
        source = build_one(config, "source")
        truth = source.ground_truth() if hasattr(source, "ground_truth") else None
        if truth is None or truth.semantic is None:
            raise ConfigError(f"the map's source ({config.source.type}) has no labelled points; "
                              "give --gt semantic_points.npz")  # fmt: skip
        gt = truth.semantic
    res = evaluate_semseg(saved.gaussians, saved.objects, gt, build_one(config, "embedder"))
    if args.json:
        emit_json({"map": str(args.map), "gt": args.gt or "source", **res})
        return 0
    nb = res["without_background"]
    print(
        f"{res['n_points']} points, {res['n_objects']} objects (classes by {res['class_method']})"
    )
    print(f"mIoU {res['miou']:.3f}  mAcc {res['macc']:.3f}  F-mIoU {res['fmiou']:.3f}")
    if nb["miou"] is not None:
        print(f"without background: mIoU {nb['miou']:.3f}  mAcc {nb['macc']:.3f}")
    return 0
