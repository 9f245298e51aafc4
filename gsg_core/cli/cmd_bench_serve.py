"""gsg bench serve: the map server under load (queries and renders) while a run maps."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, add_set_arg, emit_json
from gsg_core.errors import ConfigError

HELP = "the map server under load: 8 clients querying and rendering while a run maps (serve extra)"
DESCRIPTION = """Map the built-in synthetic scene (default medium, 320x240, 20 frames) with a live
server in this process, and once the first frame is served run --clients concurrent HTTP clients
for --seconds from a second process: queries (GET /query) and, a --render-share of the time,
renders (GET /render?frame=K). Reports requests per second, p50/p99 latency and errors, for
queries and renders apart (and the renders that missed the server's cache of recent pictures).
Targets: 0 errors, query p99 <= 50 ms.

Example:
  gsg bench serve --json
  gsg bench serve --clients 16 --seconds 30 --frames 40 --json
"""


INT_OPTIONS = (
    ("--clients", 8, "concurrent clients"),
    ("--frames", 20, "frames the run maps"),
    ("--width", 320, "image width of the run and the renders, pixels"),
    ("--height", 240, "image height, pixels"),
    ("--seed", 0, "seed of the clients' request mix"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    for flag, default, what in INT_OPTIONS:
        p.add_argument(flag, type=int, default=default, help=f"{what} ({default})")
    p.add_argument("--seconds", type=float, default=10.0, help="length of the load (10 s)")
    p.add_argument("--render-share", type=float, default=0.25,
                   help="fraction of requests that are renders (0.25)")  # fmt: skip
    p.add_argument("--preset", default="medium", choices=("small", "medium", "large"))
    p.add_argument("--out", metavar="DIR", help="keep the map here (default: a temporary folder)")
    add_set_arg(p, "override a run config value, e.g. --set renderer.type=torch (repeatable)")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.serve import require_serve_extra

    require_serve_extra("gsg bench serve")
    if args.clients < 1 or args.seconds <= 0 or not 0 <= args.render_share <= 1:
        raise ConfigError("--clients must be >= 1, --seconds > 0 and --render-share in [0, 1]")
    from gsg_core.bench.serve import bench_serve

    rep = bench_serve(frames=args.frames, width=args.width, height=args.height,
                      clients=args.clients, seconds=args.seconds, render_share=args.render_share,
                      preset=args.preset, seed=args.seed, extra=args.overrides,
                      out_dir=args.out)  # fmt: skip
    if args.json:
        emit_json(rep)
        return 0
    print(f"{rep['clients']} clients for {rep['seconds']:g} s while mapping "
          f"({rep['frames_mapped_during_load']} frames mapped meanwhile)")  # fmt: skip
    for name in ("queries", "renders", "renders_not_cached", "all"):
        s = rep[name]
        if not s["requests"]:
            print(f"{name:18s} none")
            continue
        print(f"{name:18s} {s['requests']:6d} requests  {s['requests_per_s']:7.1f}/s  "
              f"p50 {s['p50_ms']:7.1f} ms  p99 {s['p99_ms']:7.1f} ms  errors {s['errors']}")  # fmt: skip
    print(f"targets (0 errors, query p99 <= 50 ms): {'met' if rep['targets']['met'] else 'NOT met'}")
    return 0
