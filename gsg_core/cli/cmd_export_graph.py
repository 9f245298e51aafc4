"""gsg export graph: write a map's scene graph as GraphML (or node-link JSON)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.graph.retrieval import load_query_config, read_query_map
from gsg_core.graph.scene_graph import IN, ON, export_graphml, object_ids, save_graph
from gsg_core.pipeline import build_one

HELP = "export a map's scene graph (GraphML or node-link JSON)"
DESCRIPTION = """Write the scene graph of a map for other tools.

GraphML (default for a .graphml name) holds one node per object with label, category, name,
n_gaussians and center_x/y/z, bbox_min_x/.., bbox_max_x/..; edges point from an object to its
parent (the asset it stands on, or the room, node 0) with attribute relation = on | in.
A .json name writes the node-link JSON (the format of MAP/scene_graph.json).

Example:
  gsg export graph maps/demo --out demo_graph.graphml
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder")
    p.add_argument("--out", required=True, help="output file (.graphml or .json)")
    p.add_argument("--format", choices=("auto", "graphml", "json"), default="auto",
                   help="output format (auto: from the file name)")  # fmt: skip
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    config = load_query_config(args.map, args.config, args.overrides)
    g = read_query_map(args.map, config.graph, build_one(config, "llm")).graph
    fmt = args.format
    if fmt == "auto":
        fmt = "json" if Path(args.out).suffix.lower() == ".json" else "graphml"
    out = save_graph(g, args.out) if fmt == "json" else export_graphml(g, args.out)
    rels = [r for _, _, r in g.edges(data="relation")]
    summary = {"out": str(out), "format": fmt, "objects": len(object_ids(g)),
               "on_edges": rels.count(ON), "in_edges": rels.count(IN)}  # fmt: skip
    if args.json:
        emit_json(summary)
    else:
        print(f"wrote {out} ({fmt}): {summary['objects']} objects, {summary['on_edges']} 'on' "
              f"and {summary['in_edges']} 'in' edges")  # fmt: skip
    return 0
