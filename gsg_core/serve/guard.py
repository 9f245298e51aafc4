"""The checks every request passes before it reaches an endpoint (a plain ASGI middleware).

- the token, when the server has one: ``Authorization: Bearer T`` or ``?token=T`` (compared in
  constant time; never logged, never echoed);
- without a token (a loopback server), the Host header must name the loopback, so that a web page
  elsewhere cannot reach the server through DNS rebinding;
- the request body is capped (``Content-Length`` and the bytes actually sent);
- an error that escapes an endpoint becomes a JSON 500, never a traceback.
"""

from __future__ import annotations

import hmac
import json
import logging
import time
from typing import Any
from urllib.parse import parse_qsl

from starlette.exceptions import HTTPException

log = logging.getLogger(__name__)

MAX_BODY = 64 * 1024
"""Largest request body, bytes."""
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` once a body passes the cap (an HTTPException, so that the
    framework's body parsing passes it on as a 413)."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body larger than {limit} bytes")


def error_body(status: int, message: str) -> bytes:
    return json.dumps({"error": message, "status": status}).encode()


SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),
    (b"content-security-policy",
     b"default-src 'self'; img-src 'self' data: blob:; connect-src 'self'; "
     b"frame-ancestors 'none'"),  # fmt: skip
]
"""Sent with every response: nothing is loaded from elsewhere, the page cannot be framed, no URL
(with a token in it) leaks through the Referer header."""


def host_name(host_header: str) -> str:
    """The host part of a Host header (``[::1]:8765`` -> ``[::1]``, ``a:80`` -> ``a``)."""
    if host_header.startswith("["):
        return host_header[: host_header.find("]") + 1] if "]" in host_header else host_header
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


class Guard:
    """ASGI middleware: token, Host, body cap, JSON errors, security headers, the time to the
    response's headers (``Server-Timing: app;dur=MS``), a debug access log (method, path and
    status: no query string, so no token)."""

    def __init__(self, app: Any, token: str | None = None, max_body: int = MAX_BODY) -> None:
        self.app = app
        self.token = token
        self.max_body = max_body

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        started = False
        status_seen = 0

        async def send_guarded(message: dict) -> None:
            nonlocal started, status_seen
            if message["type"] == "http.response.start":
                started, status_seen = True, message["status"]
                took = f"app;dur={1000 * (time.perf_counter() - t0):.1f}".encode()
                message = {**message, "headers": [*message.get("headers", []), *SECURITY_HEADERS,
                                                  (b"server-timing", took)]}  # fmt: skip
            await send(message)

        async def refuse(status: int, msg: str, extra: list | None = None) -> None:
            await send_guarded({"type": "http.response.start", "status": status, "headers": [
                (b"content-type", b"application/json"), *(extra or [])]})  # fmt: skip
            await send_guarded({"type": "http.response.body", "body": error_body(status, msg)})

        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        problem = self.check(scope, headers)
        try:
            if problem is not None:
                status, msg = problem
                extra = [(b"www-authenticate", b"Bearer")] if status == 401 else None
                await refuse(status, msg, extra)
                return
            await self.app(scope, self._capped(receive), send_guarded)
        except BodyTooLarge:
            if not started:
                await refuse(413, f"request body larger than {self.max_body} bytes")
        except Exception as exc:  # a bug in an endpoint: one line in the log, JSON to the client
            log.error("serve: %s %s failed: %s: %s", scope.get("method"), scope.get("path"),
                      type(exc).__name__, exc)  # fmt: skip
            log.debug("traceback", exc_info=True)
            if not started:
                await refuse(500, f"internal error ({type(exc).__name__}); see the server's log")
        finally:
            log.debug("%s %s %d %.1f ms", scope.get("method"), scope.get("path"), status_seen,
                      1000 * (time.perf_counter() - t0))  # fmt: skip

    def check(self, scope: dict, headers: dict[str, str]) -> tuple[int, str] | None:
        """(status, message) of a refused request, or None."""
        if self.token is None:
            if host_name(headers.get("host", "")).lower() not in LOOPBACK_HOSTS:
                return 403, "this server answers only requests addressed to the loopback host"
        elif not self.token_ok(scope, headers):
            return 401, "missing or wrong token: send 'Authorization: Bearer TOKEN' or ?token=TOKEN"
        length = headers.get("content-length")
        if length is not None:
            if not length.isdigit():
                return 400, "Content-Length is not a number"
            if int(length) > self.max_body:
                return 413, f"request body larger than {self.max_body} bytes"
        return None

    def token_ok(self, scope: dict, headers: dict[str, str]) -> bool:
        expected = self.token.encode()  # type: ignore[union-attr]
        auth = headers.get("authorization", "")
        if auth[:7].lower() == "bearer " and hmac.compare_digest(auth[7:].strip().encode(),
                                                                 expected):  # fmt: skip
            return True
        query = scope.get("query_string", b"").decode("latin-1")
        given = [v for k, v in parse_qsl(query, keep_blank_values=True) if k == "token"]
        return any(hmac.compare_digest(v.encode(), expected) for v in given)

    def _capped(self, receive: Any) -> Any:
        seen = 0

        async def wrapped() -> dict:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_body:
                    raise BodyTooLarge(self.max_body)
            return message

        return wrapped
