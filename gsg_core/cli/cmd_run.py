"""gsg run: build the object-centric Gaussian map from a posed RGB-D stream and save it."""

from __future__ import annotations

import argparse

from gsg_core.cli.cmd_serve import add_serve_options, live_server
from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.errors import ConfigError

HELP = "map a posed RGB-D stream into an object-centric Gaussian map (default: the built-in scene)"
DESCRIPTION = """Map the configured frame source (default: the built-in synthetic room, ground-truth
detector) into a map directory (format v1, docs/map-format.md), then print a summary.

Examples:
  gsg run                                   # built-in scene -> out/map
  gsg run --set source.frames=40 --out maps/quick
  gsg run -c my.yaml --checkpoint-every 20 --out maps/kitchen
  gsg run --resume maps/kitchen             # continue a run that was stopped
  gsg run --serve --out maps/live           # serve it while it is built (docs/serve.md)
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_args(p)
    p.add_argument("--out", metavar="DIR", help="map directory to write: a new or empty folder or "
                   "a gsg map, which is replaced (default: out/map, or the resumed map itself "
                   "with --resume)")  # fmt: skip
    p.add_argument("--checkpoint-every", type=int, metavar="N",
                   help="save the map every N mapped frames (overrides mapping.checkpoint_every)")  # fmt: skip
    p.add_argument("--resume", metavar="MAP", help="continue from a saved map (skips the frames "
                   "it has seen; uses its config unless -c is given)")  # fmt: skip
    add_json_arg(p)
    add_serve_options(p, live=True)


def run(args: argparse.Namespace) -> int:
    from gsg_core.io.outputs import check_output, output_lock, source_paths
    from gsg_core.logs import progress
    from gsg_core.run import resolve_run_config, run_mapping, summary_dict

    overrides = list(args.overrides)
    if args.checkpoint_every is not None:
        if args.checkpoint_every < 0:
            raise ConfigError(f"--checkpoint-every must be >= 0, got {args.checkpoint_every}")
        overrides.append(f"mapping.checkpoint_every={args.checkpoint_every}")
    config = resolve_run_config(args.config, overrides, args.resume)
    out = args.out or args.resume or "out/map"
    resumed = [("the resumed map --resume", args.resume)] if args.resume else []
    check_output(out, sources=source_paths(config), inputs=resumed)
    with live_server(args, config, initial=args.resume) as served, output_lock(out):
        res = run_mapping(config, out, resume=args.resume, progress=progress,
                          listeners=served.listeners)
    summary = summary_dict(res)
    if args.json:
        emit_json(summary)
        return served.linger()
    labels = ", ".join(f"{k} {v}" for k, v in res.objects_by_label.items()) or "none"
    held = f" ({res.frames_held_out} held out)" if res.frames_held_out else ""
    print(
        f"mapped {res.frames_mapped} frames{held} in {res.seconds_total:.1f} s "
        f"({res.seconds_per_frame:.2f} s/frame), peak RSS {res.peak_rss_mb:.0f} MiB"
    )
    print(f"{res.n_gaussians} Gaussians, {res.n_objects} objects: {labels}")
    if not res.graph_built:
        print(res.graph_note)
    if res.change_events is not None:
        ev = ", ".join(f"{k} {v}" for k, v in res.change_events.items())
        print(f"changes: {ev} (in {res.map_dir}/changes.jsonl)")
    print(f"map: {res.map_dir}")
    return served.linger()
