"""gsg query: find objects in a saved map from a text query."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.errors import ConfigError
from gsg_core.graph.retrieval import MODES, load_query_config, read_query_map, retrieve
from gsg_core.pipeline import build_one

HELP = "find objects in a map by a text query (semantic, llm or hierarchical)"
DESCRIPTION = """Rank the objects of a saved map for a text query.

Modes:
  semantic      cosine between the query's text embedding and the objects' features
  hierarchical  split "X on Y" into target and anchor, score anchors among the graph's parents,
                then targets among their children (falls back to semantic)
  llm           the configured LLM gets the object list and hierarchy and names the objects
                (needs a real LLM, e.g. --set llm.type=openai --set llm.base_url=...)

The embedder is the one the map was built with (its manifest), unless -c/--set choose another.

Example:
  gsg query maps/demo "the pillow on the sofa" --mode hierarchical --top-k 3 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder (gsg run --out ...)")
    p.add_argument("text", help="the query, e.g. 'the book on the side table'")
    p.add_argument("--mode", choices=MODES, default="hierarchical", help="retrieval mode")
    p.add_argument("--top-k", type=int, default=3, help="number of objects to return (3)")
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    if args.top_k < 1:
        raise ConfigError(f"--top-k must be at least 1, got {args.top_k}")
    config = load_query_config(args.map, args.config, args.overrides)
    llm = build_one(config, "llm")
    qmap = read_query_map(args.map, config.graph, llm)
    embedder = build_one(config, "embedder") if args.mode != "llm" else None
    res = retrieve(qmap, args.text, args.mode, args.top_k, embedder, llm, config.graph.retrieval)
    if args.json:
        emit_json(res.to_dict())
        return 0
    if res.parsed is not None and res.parsed.anchor:
        print(
            f"target: {res.parsed.target!r}  anchor: {res.parsed.anchor!r} ({res.parsed.relation})"
        )
    if res.note:
        print(f"note: {res.note}")
    for rank, h in enumerate(res.hits, 1):
        c = ", ".join(f"{v:.2f}" for v in h.center)
        on = f"on {h.parent_label} #{h.parent}" if h.parent else "in the room"
        print(f"{rank}. {h.label} #{h.id} ({h.category}) {on}  centre ({c})  score {h.score:.3f}")
    if not res.hits:
        print("no objects")
    return 0
