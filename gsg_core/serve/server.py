"""Running the app: the bind rule, uvicorn in a background thread, waiting for Ctrl-C / SIGTERM.

The bind rule: the loopback (127.0.0.1, ::1, localhost) needs no token; any other address does,
because anyone who can reach it could read the map.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import signal
import socket
import threading
import time
from typing import Any

from gsg_core.errors import ConfigError

log = logging.getLogger(__name__)

MIN_TOKEN = 8
"""Shortest token accepted, characters."""


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind(host: str, token: str | None) -> None:
    """ConfigError when ``host`` is not the loopback and there is no token, or the token is too
    short (the message never contains the token)."""
    if token is not None and len(token) < MIN_TOKEN:
        raise ConfigError(f"--token must be at least {MIN_TOKEN} characters long")
    if token is None and not is_loopback(host):
        raise ConfigError(f"--host {host} accepts connections from other machines: give --token "
                          "T (or set GSG_SERVE_TOKEN); clients then send 'Authorization: Bearer T' "
                          "or ?token=T")  # fmt: skip


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on host:port (port 0: a free one); ConfigError naming the address
    when it cannot be had (in use, no such interface)."""
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host.strip("[]"), port,
                                                          type=socket.SOCK_STREAM)[0]  # fmt: skip
        sock = socket.socket(family, kind, proto)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(128)
    except OSError as exc:
        raise ConfigError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    return sock


class ServerThread:
    """uvicorn serving ``app`` on host:port from a daemon thread."""

    def __init__(self, app: Any, host: str = "127.0.0.1", port: int = 8765) -> None:
        import uvicorn

        self.host = host
        self.sock = bind_socket(host, port)
        self.port = int(self.sock.getsockname()[1])
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                                timeout_graceful_shutdown=2, timeout_keep_alive=5)  # fmt: skip
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self._serve, name="gsg-serve-http", daemon=True)
        self.error: BaseException | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host.strip('[]')}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def _serve(self) -> None:
        try:
            self.server.run(sockets=[self.sock])
        except BaseException as exc:  # reported by start()
            self.error = exc

    def start(self, timeout: float = 30.0) -> ServerThread:
        """Start and wait until it accepts connections."""
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise ConfigError(f"the server on {self.host}:{self.port} did not start"
                                  + (f": {self.error}" if self.error else ""))  # fmt: skip
            time.sleep(0.01)
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Ask uvicorn to stop and wait for its thread (open streams are closed first by the
        caller: :meth:`gsg_core.serve.events.EventBroadcaster.close`)."""
        self.server.should_exit = True
        if self.thread.is_alive():
            self.thread.join(timeout)
        with contextlib.suppress(OSError):
            self.sock.close()


def wait_for_stop(seconds: float | None = None) -> None:
    """Block until Ctrl-C or SIGTERM (or ``seconds`` have passed, when given)."""
    stop = threading.Event()
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set()) if in_main else None
    deadline = None if seconds is None else time.monotonic() + seconds
    try:
        while not stop.is_set():
            left = 0.5 if deadline is None else min(0.5, deadline - time.monotonic())
            if left <= 0:
                return
            stop.wait(left)
    except KeyboardInterrupt:
        return
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)


class MapServer:
    """A :class:`~gsg_core.serve.service.MapService`, its events and the HTTP server, together.
    ``listener`` is set for a live run (register it with the run: ``listeners=(listener,)``)."""

    def __init__(self, service: Any, events: Any, *, host: str, port: int,
                 token: str | None, listener: Any = None) -> None:  # fmt: skip
        from gsg_core.serve import require_serve_extra

        require_serve_extra()
        check_bind(host, token)
        from gsg_core.serve.app import create_app

        self.service, self.events, self.listener = service, events, listener
        self.http = ServerThread(create_app(service, events, token=token), host, port)

    @property
    def url(self) -> str:
        return self.http.url

    def start(self) -> MapServer:
        self.http.start()
        return self

    def stop(self) -> None:
        if self.listener is not None:
            self.listener.close()
        self.events.close()
        self.http.stop()


def saved_map_server(map_dir: str, config_path: str | None, overrides: list[str], *, host: str,
                     port: int, token: str | None) -> MapServer:  # fmt: skip
    """A server of the saved map ``map_dir``: queries as ``gsg query`` makes them (the map's
    embedder), renders and frames as ``gsg render`` (the map's config; -c/--set on top)."""
    from gsg_core.graph.retrieval import load_query_config
    from gsg_core.io.map_render import map_config
    from gsg_core.serve.events import EventBroadcaster
    from gsg_core.serve.service import MapService
    from gsg_core.serve.store import MapStore

    service = MapService(MapStore(), load_query_config(map_dir, config_path, overrides),
                         map_config(map_dir, config_path, overrides), source_frames=True)  # fmt: skip
    server = MapServer(service, EventBroadcaster(), host=host, port=port, token=token)
    return _loaded(server, map_dir)


def live_map_server(config: Any, *, host: str, port: int, token: str | None,
                    initial: str | None = None) -> MapServer:  # fmt: skip
    """A server of the map a run with ``config`` builds (``initial``: the map it starts from, a
    resumed or updated one, served until the first frame)."""
    from gsg_core.serve.events import EventBroadcaster
    from gsg_core.serve.live import LiveListener, use_threadsafe_numba
    from gsg_core.serve.service import MapService
    from gsg_core.serve.store import MapStore

    service = MapService(MapStore(), config, config, render_while_mapping=use_threadsafe_numba())
    events = EventBroadcaster()
    server = MapServer(service, events, host=host, port=port, token=token,
                       listener=LiveListener(service, events))  # fmt: skip
    return server if initial is None else _loaded(server, initial)


def _loaded(server: MapServer, map_dir: str) -> MapServer:
    """``server`` serving the saved map ``map_dir``; its socket closed if the map cannot be read."""
    try:
        server.service.load_saved(map_dir)
    except BaseException:
        server.stop()
        raise
    return server
