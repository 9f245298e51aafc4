"""gsg serve: a saved map over HTTP; and the --serve options of gsg run / gsg update."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from gsg_core.cli.common import add_config_args
from gsg_core.errors import ConfigError

HELP = "serve a map over HTTP: a JSON API for robots, a web page for people ('serve' extra)"
DESCRIPTION = """Serve a saved map: GET /objects, /graph, /query?q=..., /render?frame=K (PNG),
POST /render (a pose), GET /events (Server-Sent Events), /health, /openapi.json, and a web page at
/ (floor plan, queries, a rendered view, the change log). docs/serve.md has every endpoint.

It listens on 127.0.0.1 unless --host says otherwise; any other address needs --token (or
GSG_SERVE_TOKEN), which clients then send as 'Authorization: Bearer T' or ?token=T.
Needs the 'serve' extra: pip install 'gsg[serve]'. Stops on Ctrl-C or SIGTERM.

Examples:
  gsg serve out/demo                          # then open http://127.0.0.1:8765/
  gsg serve out/demo --port 0                 # a free port (the URL is printed)
  GSG_SERVE_TOKEN=$(openssl rand -hex 16) gsg serve out/demo --host 0.0.0.0
  gsg run --serve --out out/live              # serve the map while it is built
"""

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def add_serve_options(p: argparse.ArgumentParser, *, live: bool) -> None:
    """--host/--port/--token; with ``live`` (gsg run, gsg update) also --serve and --linger."""
    g = p.add_argument_group("serving (the 'serve' extra; docs/serve.md)")
    if live:
        g.add_argument("--serve", action="store_true", help="serve the map over HTTP while it is "
                       "built, and the final map after the run (see gsg serve --help)")  # fmt: skip
        g.add_argument("--linger", type=float, metavar="S", help="with --serve: serve the final "
                       "map S seconds after the run, then exit (default: until Ctrl-C/SIGTERM)")  # fmt: skip
    g.add_argument("--host", help=f"address to listen on (default {DEFAULT_HOST}; another "
                   "address needs --token)")  # fmt: skip
    g.add_argument("--port", type=int, help=f"TCP port (default {DEFAULT_PORT}; 0 = a free one)")
    g.add_argument("--token", help="required from every client ('Authorization: Bearer T' or "
                   "?token=T); default: $GSG_SERVE_TOKEN")  # fmt: skip


def serve_address(args: argparse.Namespace) -> tuple[str, int, str | None]:
    """(host, port, token) of the options, checked (ConfigError names the option)."""
    if not getattr(args, "serve", True):
        given = [o for o in ("host", "port", "token", "linger") if getattr(args, o, None) is not None]
        if given:
            raise ConfigError(f"--{given[0]} is an option of --serve; add --serve")
    port = DEFAULT_PORT if args.port is None else args.port
    if not 0 <= port <= 65535:
        raise ConfigError(f"--port must be 0..65535, got {port}")
    if getattr(args, "linger", None) is not None and args.linger < 0:
        raise ConfigError(f"--linger must be >= 0, got {args.linger}")
    token = args.token if args.token is not None else os.environ.get("GSG_SERVE_TOKEN") or None
    return args.host or DEFAULT_HOST, port, token


def announce(url: str, what: str, token: str | None) -> None:
    """The URL on stderr (whatever the log level: it is what the user needs; never the token)."""
    auth = " (clients send the token)" if token else ""
    print(f"gsg: serving {what} at {url}{auth}; Ctrl-C to stop", file=sys.stderr, flush=True)


class LiveServing:
    """What ``gsg run --serve`` / ``gsg update --serve`` hold: the listeners for the run, and the
    wait after it (:meth:`linger`)."""

    def __init__(self, server: Any = None, linger_s: float | None = None) -> None:
        self.server = server
        self.linger_s = linger_s
        self.listeners: tuple[object, ...] = () if server is None else (server.listener,)

    def linger(self) -> int:
        """Serve the final map until Ctrl-C / SIGTERM (or --linger seconds), stop; exit code 0."""
        if self.server is None:
            return 0
        from gsg_core.serve.server import wait_for_stop

        if self.linger_s != 0:
            how = "until Ctrl-C" if self.linger_s is None else f"for {self.linger_s:g} s"
            print(f"gsg: the run is done; serving the final map at {self.server.url} {how}",
                  file=sys.stderr, flush=True)  # fmt: skip
            wait_for_stop(self.linger_s)
        self.server.stop()
        return 0


@contextmanager
def live_server(args: argparse.Namespace, config: Any,
                initial: str | None = None) -> Iterator[LiveServing]:  # fmt: skip
    """With --serve: a server of the map the run builds (``initial``: the map it starts from),
    listening before the run starts; it stops at once if the block fails, else at
    :meth:`LiveServing.linger`. Without --serve: nothing to serve (no listeners)."""
    host, port, token = serve_address(args)
    if not args.serve:
        yield LiveServing()
        return
    from gsg_core.serve.server import live_map_server

    server = live_map_server(config, host=host, port=port, token=token, initial=initial).start()
    announce(server.url, "the map as it is built", token)
    try:
        yield LiveServing(server, args.linger)
    except BaseException:
        server.stop()
        raise


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", metavar="MAP", help="the saved map to serve")
    add_config_args(p)
    add_serve_options(p, live=False)


def run(args: argparse.Namespace) -> int:
    from gsg_core.serve import require_serve_extra

    require_serve_extra("gsg serve")
    host, port, token = serve_address(args)
    from gsg_core.serve.server import saved_map_server, wait_for_stop

    server = saved_map_server(args.map, args.config, args.overrides, host=host, port=port,
                              token=token).start()  # fmt: skip
    announce(server.url, f"the map {args.map}", token)
    try:
        wait_for_stop()
    finally:
        server.stop()
    return 0
