"""gsg eval retrieval: R@1/R@2/R@3 of the retrieval modes on a queries file."""

from __future__ import annotations

import argparse
import logging

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.evaluation.retrieval import (
    evaluate_retrieval,
    load_ground_truth,
    load_queries,
    match_ground_truth,
)
from gsg_core.graph.retrieval import MODES, load_query_config, read_query_map
from gsg_core.pipeline import build_one

HELP = "retrieval recall (R@1, R@2, R@3) per query kind, query type and mode"
DESCRIPTION = """Evaluate text queries against a map.

The queries file has one JSON object per line:
  {"query": "the pillow on the sofa", "type": "hierarchical", "kind": "descriptive", "targets": [13]}
kind: descriptive | affordance | negation (default descriptive); type: hierarchical | simple.
Integer targets are map object ids, or ground-truth ids when --gt gives the ground-truth objects
(instances/objects.json of a gsg synth scene; matched to map objects by label and box); string
targets are labels. A mode the configured LLM cannot serve (llm with the offline 'rules') is
reported as unavailable with the reason. The 'chance' row is the expected R@k of a random
ranking of the map's located objects over the same queries.

Example:
  gsg eval retrieval maps/demo --queries data/demo/queries.jsonl --gt data/demo/instances/objects.json --json
"""

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder")
    p.add_argument("--queries", required=True, metavar="FILE.jsonl", help="queries (JSON lines)")
    p.add_argument("--gt", metavar="objects.json", help="ground-truth objects for integer targets")
    p.add_argument("--modes", default=",".join(MODES), help="comma-separated modes (all three)")
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    queries = load_queries(args.queries)
    config = load_query_config(args.map, args.config, args.overrides)
    llm = build_one(config, "llm")
    qmap = read_query_map(args.map, config.graph, llm)
    embedder = build_one(config, "embedder") if set(modes) - {"llm"} else None
    gt_match = None
    if not args.gt and any(isinstance(t, int) for q in queries for t in q.targets):
        # a gsg synth queries.jsonl names ground-truth ids: without --gt they score nonsense
        log.warning("%s: integer targets are read as map object ids; pass --gt "
                    "instances/objects.json if they are ground-truth ids", args.queries)  # fmt: skip
    if args.gt:
        gt = load_ground_truth(args.gt)
        gt_match = match_ground_truth(gt, qmap)
    report = evaluate_retrieval(
        qmap, queries, modes, embedder, llm, config.graph.retrieval, gt_match
    )
    report = {"map": str(args.map), "queries": str(args.queries), **report}
    if gt_match is not None:
        report["ground_truth_objects_matched"] = f"{len(gt_match)}/{len(gt)}"
    if args.json:
        emit_json(report)
        return 0
    print_report(report, str(args.map))
    return 0


def _cells(v: dict, ks: list[int]) -> str:
    return " ".join(f"{v[f'R@{k}']:5.2f}" for k in ks)


def print_report(report: dict, map_name: str) -> None:
    """The per-kind table (one row per mode, then chance), then per-type rows and latency."""
    ks = report["ks"]
    print(f"{report['n_queries']} queries on {map_name} ({report['located_objects']} located "
          f"objects; {report['queries_without_target_in_map']} queries without a target in it)")  # fmt: skip
    groups = [*report["chance"]["by_kind"], "all"]
    names = [f"{g} (n={_n(report['chance'], g)})" for g in groups]
    widths = [max(len(n), 6 * len(ks) - 1) for n in names]
    print(f"{'':<13} " + "  ".join(n.ljust(w) for n, w in zip(names, widths, strict=True)))
    ks_head = " ".join(f"{f'R@{k}':>5}" for k in ks)
    print(f"{'':<13} " + "  ".join(ks_head.ljust(w) for w in widths))
    rows = [(m, r) for m, r in report["modes"].items()] + [("chance", report["chance"])]
    for mode, r in rows:
        if "unavailable" in r:
            print(f"{mode:<13} unavailable: {r['unavailable']}")
            continue
        cells = [_cells(r["by_kind"][g] if g != "all" else r["all"], ks) for g in groups]
        print(f"{mode:<13} " + "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)))
    for mode, r in report["modes"].items():
        if "unavailable" in r:
            continue
        for t, v in r["by_type"].items():
            print(f"{mode:<13} type {t:<14} n={v['n']:<4} {_cells(v, ks)}")
        print(f"{mode:<13} latency mean {r['latency_ms']['mean']:.2f} ms, max "
              f"{r['latency_ms']['max']:.2f} ms")  # fmt: skip


def _n(chance: dict, group: str) -> int:
    return chance["all"]["n"] if group == "all" else chance["by_kind"][group]["n"]
