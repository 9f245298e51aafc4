"""gsg bench graph: scene graph and retrieval on synthetic scenes with an oracle map."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.config import load_run_config

HELP = "scene-graph categories, 'on' edges and retrieval R@k on synthetic scenes (oracle map)"
DESCRIPTION = """For N built-in synthetic scenes, take the ground truth seen by the trajectory as
the map (one Gaussian per labelled surface point, true labels embedded by the configured
embedder), classify the objects with the configured LLM plugin, build the scene graph and run
the scene's descriptive queries in every retrieval mode. Reports category accuracy, 'on'-edge
precision/recall and R@1/2/3 per mode and query type, pooled over the scenes.

Targets: category accuracy >= 0.95 with rules, 'on' precision and recall
>= 0.95, hierarchical R@1 >= 0.9 on the hierarchical queries.

Example:
  gsg bench graph --scenes 10 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenes", type=int, default=10, help="number of scenes (seeds)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed")
    p.add_argument("--preset", default="medium", choices=["small", "medium", "large"])
    p.add_argument("--frames", type=int, default=80, help="trajectory frames (what is seen)")
    p.add_argument("--modes", default="semantic,hierarchical,llm", help="retrieval modes")
    add_config_args(p)
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.graph import bench_graph

    config = load_run_config(args.config, args.overrides)
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    res = bench_graph(config, args.scenes, args.preset, args.seed, args.frames, modes)
    if args.json:
        emit_json(res)
        return 0
    print(f"{res['scenes']} scenes ({res['preset']}), embedder {res['embedder']}, llm {res['llm']}")
    print(f"category accuracy {res['category_accuracy']:.3f}")
    e = res["on_edges"]
    print(f"'on' edges precision {e['precision']:.3f} recall {e['recall']:.3f} "
          f"({e['predicted']} predicted, {e['ground_truth']} true)")  # fmt: skip
    for mode, r in res["retrieval"].items():
        if "unavailable" in r:
            print(f"{mode:<13} unavailable: {r['unavailable']}")
            continue
        for t, v in r["by_type"].items():
            ks = "  ".join(f"{k} {x:.3f}" for k, x in v.items() if k.startswith("R@"))
            print(f"{mode:<13} {t:<13} n={v['n']:<4} {ks}")
    return 0
