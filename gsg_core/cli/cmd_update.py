"""gsg update: run a saved map over a new sequence of the changed room and write the updated map."""

from __future__ import annotations

import argparse

from gsg_core.cli.cmd_serve import add_serve_options, live_server
from gsg_core.cli.common import add_config_args, add_json_arg, emit_json

HELP = "update a saved map with a new sequence of the (changed) room; writes MAP2 + changes.jsonl"
DESCRIPTION = """Load MAP, refine each new frame's pose against it, detect objects that disappeared,
moved or appeared, update the map locally and write MAP2 (map format v1) with MAP2/changes.jsonl
(one event per line: type, object_id, label, center, previous_center for moves, frame, timestamp).

The source of the new sequence comes from the config (-c/--set), as for gsg run.

Examples:
  gsg synth --preset small --out scenes/s0 --changed-out scenes/s0b --disappear 2 --relocate 2
  gsg run --set source.type=replica --set source.path=scenes/s0 --out maps/day1
  gsg update maps/day1 --set source.type=replica --set source.path=scenes/s0b --out maps/day2
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", metavar="MAP", help="the saved map to update")
    add_config_args(p)
    p.add_argument("--out", metavar="MAP2", required=True, help="where to write the updated map: a "
                   "new or empty folder or a gsg map, which is replaced (MAP itself: in place)")  # fmt: skip
    add_json_arg(p)
    add_serve_options(p, live=True)


def run(args: argparse.Namespace) -> int:
    from gsg_core.config import load_run_config
    from gsg_core.io.outputs import check_output, output_lock, source_paths
    from gsg_core.logs import progress
    from gsg_core.run import run_update

    config = load_run_config(args.config, args.overrides)
    # MAP2 may be MAP itself: run_update reads MAP completely before its first save
    check_output(args.out, sources=source_paths(config), inputs=[("the input map MAP", args.map)])
    with live_server(args, config, initial=args.map) as served, output_lock(args.out):
        res = run_update(config, args.map, args.out, progress=None if args.json else progress,
                         listeners=served.listeners)
    if args.json:
        emit_json({**res.summary(), "changes": [e.to_json() for e in res.events]})
        return served.linger()
    c = res.counts
    print(
        f"updated with {res.frames} frames ({res.seconds_per_frame:.2f} s/frame): "
        f"{c['disappeared']} disappeared, {c['moved']} moved, {c['appeared']} appeared"
    )
    if res.ate_after is not None:
        print(
            f"ATE {res.ate_before * 100:.2f} cm (source) -> {res.ate_after * 100:.2f} cm (refined)"
        )
    print(f"{res.n_gaussians} Gaussians, {res.n_objects} objects; map: {res.map_dir}")
    return served.linger()
