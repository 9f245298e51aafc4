"""gsg eval graph: category accuracy and 'on'-edge precision/recall against ground truth."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.evaluation.graph import evaluate_graph
from gsg_core.evaluation.retrieval import load_ground_truth, match_ground_truth
from gsg_core.graph.retrieval import load_query_config, read_query_map
from gsg_core.pipeline import build_one

HELP = "scene-graph category accuracy and 'on'-edge precision/recall against ground truth"
DESCRIPTION = """Compare a map's scene graph with ground-truth objects (instances/objects.json of
a gsg synth scene: label, category, parent, box). Ground-truth objects are matched to map
objects by label and box first.

Example:
  gsg eval graph maps/demo --gt data/demo/instances/objects.json --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder")
    p.add_argument("--gt", required=True, metavar="objects.json", help="ground-truth objects")
    p.add_argument("--margin", type=float, default=0.1,
                   help="a map object matches when its centre is in the grown true box (m)")  # fmt: skip
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    config = load_query_config(args.map, args.config, args.overrides)
    qmap = read_query_map(args.map, config.graph, build_one(config, "llm"))
    gt = load_ground_truth(args.gt)
    res = evaluate_graph(qmap, gt, match_ground_truth(gt, qmap, args.margin))
    if args.json:
        emit_json({"map": str(args.map), "gt": str(args.gt), **res})
        return 0
    o, e = res["objects"], res["on_edges"]
    print(
        f"objects: {o['matched']}/{o['ground_truth']} ground-truth objects matched, {o['map']} in the map"
    )
    acc = res["category_accuracy"]
    print(f"category accuracy: {'n/a' if acc is None else f'{acc:.3f}'}")
    fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
    print(f"'on' edges: precision {fmt(e['precision'])}, recall {fmt(e['recall'])} "
          f"({e['true_positives']} of {e['predicted']} predicted, {e['ground_truth']} true); "
          f"precision between matched objects {fmt(e['precision_matched'])}")  # fmt: skip
    return 0
