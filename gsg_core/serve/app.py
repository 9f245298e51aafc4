"""The HTTP API and the web page (FastAPI): endpoints are thin wrappers of
:class:`~gsg_core.serve.service.MapService`; docs/serve.md lists them with examples.

OpenAPI: ``/openapi.json`` is served; the interactive ``/docs`` and ``/redoc`` pages are off,
because they load their scripts from a CDN and this server fetches nothing from the internet.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import typing
from pathlib import Path
from typing import Any
from urllib.parse import quote

from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, create_model
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException

from gsg_core import __version__
from gsg_core.errors import ConfigError, GsgError, ShapeError
from gsg_core.serve.events import EventBroadcaster, plain
from gsg_core.serve.guard import MAX_BODY, Guard
from gsg_core.serve.service import MAX_K, ApiError, CameraRequest, MapService, Picture
from gsg_core.serve.view import MapView

STATIC = Path(__file__).resolve().parent / "static"
"""The page's files (package data)."""
ASSETS = {"app.js": "text/javascript", "style.css": "text/css"}
"""Files under /static/ (nothing else is served from disk)."""
KEEPALIVE_S = 10.0
"""An SSE comment is sent after this many seconds without an event."""


def _render_body() -> type[BaseModel]:
    """``POST /render``'s body: ``pose`` ([4,4] camera-to-world, metres; docs/conventions.md),
    ``mode`` (color | depth | objects), ``highlight`` (an object id to tint) and the optional
    camera fields of :class:`~gsg_core.serve.service.CameraRequest`; no other field."""
    camera = {f.name: (typing.get_type_hints(CameraRequest)[f.name], None)
              for f in dataclasses.fields(CameraRequest)}  # fmt: skip
    return create_model("RenderBody", __config__=ConfigDict(extra="forbid"),
                        __doc__=_render_body.__doc__, pose=(list[list[float]], ...),
                        mode=(str, "color"), highlight=(int | None, None), **camera)  # fmt: skip


RenderBody = _render_body()


def error_response(status: int, message: str, headers: dict[str, str] | None = None,
                   **extra: Any) -> JSONResponse:  # fmt: skip
    return JSONResponse({"error": message, "status": status, **extra}, status_code=status,
                        headers=headers)  # fmt: skip


def view_headers(view: MapView) -> dict[str, str]:
    """Which map state answered: ``X-Map-Version``, ``X-Map-Frame`` (``saved`` for a saved map)."""
    frame = "saved" if view.saved else str(view.frame_index)
    return {"X-Map-Version": str(view.version), "X-Map-Frame": frame, "Cache-Control": "no-store"}


def picture_response(view: MapView, pic: Picture) -> Response:
    """The PNG, with the map state headers and ``X-Render-Cache: hit|miss``."""
    headers = {**view_headers(view), "X-Render-Cache": "hit" if pic.cached else "miss"}
    return Response(pic.png, media_type="image/png", headers=headers)


def _where(loc: tuple) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] == "query":
        return f"query parameter {'.'.join(parts[1:])}"
    if parts and parts[0] == "body":
        return f"body field {'.'.join(parts[1:])}" if len(parts) > 1 else "body"
    return ".".join(parts)


def create_app(service: MapService, events: EventBroadcaster, *, token: str | None = None,
               max_body: int = MAX_BODY, keepalive_s: float = KEEPALIVE_S) -> FastAPI:  # fmt: skip
    """The app serving ``service`` (and ``events`` at /events); every request is checked by
    :class:`~gsg_core.serve.guard.Guard` (``token``: required on every request when given)."""
    app = FastAPI(title="gsg map server", version=__version__, docs_url=None, redoc_url=None,
                  openapi_url="/openapi.json",
                  description="A gsg map (saved, or being built) for robots and people.")  # fmt: skip
    app.add_middleware(Guard, token=token, max_body=max_body)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return error_response(exc.status, exc.message, exc.headers)

    @app.exception_handler(HTTPException)
    async def _http_error(request: Request, exc: HTTPException) -> JSONResponse:
        msg = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and msg == "Not Found":
            msg = f"no endpoint {request.url.path} (see /openapi.json)"
        return error_response(exc.status_code, msg, dict(exc.headers or {}))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        errs = exc.errors()
        msg = "; ".join(f"{_where(e.get('loc', ()))}: {e.get('msg', 'invalid')}" for e in errs)
        detail = [{"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg", ""))}
                  for e in errs]  # fmt: skip
        return error_response(422, msg or "invalid request", detail=detail)

    @app.exception_handler(GsgError)
    async def _gsg_error(request: Request, exc: GsgError) -> JSONResponse:
        status = 400 if isinstance(exc, (ConfigError, ShapeError)) else 500
        return error_response(status, str(exc))

    # -- the map -------------------------------------------------------------------------------
    @app.get("/health", summary="server and map status")
    async def health() -> JSONResponse:  # no waiting: on the event loop
        return JSONResponse(plain(service.health()), headers={"Cache-Control": "no-store"})

    @app.get("/objects", summary="the objects, as objects.json")
    async def objects() -> JSONResponse:  # no waiting: on the event loop
        view = service.view()
        return JSONResponse(plain(view.records), headers=view_headers(view))

    @app.get("/graph", summary="the scene graph, node-link (scene_graph.json)")
    async def graph() -> JSONResponse:  # no waiting: on the event loop
        view = service.view()
        return JSONResponse(plain(view.graph), headers=view_headers(view))

    @app.get("/query", summary="language-guided retrieval, as `gsg query --json` prints it")
    async def query(q: str | None = Query(None, description="the query text"),
                    mode: str = Query("hierarchical", description="semantic | llm | hierarchical"),
                    k: int = Query(3, description=f"objects to return, 1..{MAX_K}")
                    ) -> JSONResponse:  # fmt: skip
        # a quick query is answered right here: the hop to a worker thread and back costs more
        # than the query when other threads keep the CPU busy
        if service.query_is_quick(mode):
            view, res = service.query(q, mode, k)
        else:
            view, res = await run_in_threadpool(service.query, q, mode, k)
        return JSONResponse(plain(res), headers=view_headers(view))

    @app.get("/render", summary="PNG of the map from frame K's pose",
             response_class=Response, responses={200: {"content": {"image/png": {}}}})  # fmt: skip
    def render_frame(frame: int = Query(..., description="frame index"),
                     mode: str = Query("color", description="color | depth | objects"),
                     width: int | None = None, height: int | None = None,
                     highlight: int | None = Query(None, description="object id to tint")
                     ) -> Response:  # fmt: skip
        view, pic = service.render_frame(frame, mode, CameraRequest(width, height), highlight)
        return picture_response(view, pic)

    @app.post("/render", summary="PNG of the map from a camera pose",
              response_class=Response, responses={200: {"content": {"image/png": {}}}})  # fmt: skip
    def render_pose(body: RenderBody) -> Response:  # type: ignore[valid-type]
        req = CameraRequest(**{f.name: getattr(body, f.name)
                               for f in dataclasses.fields(CameraRequest)})  # fmt: skip
        view, pic = service.render_pose(body.pose, body.mode, req, body.highlight)
        return picture_response(view, pic)

    @app.get("/events", summary="Server-Sent Events: frame, change, map_saved, run_started, "
             "run_finished", response_class=StreamingResponse)  # fmt: skip
    async def event_stream(request: Request, after: int | None = Query(
            None, description="send kept events with a larger id first (default: all kept)")
            ) -> StreamingResponse:  # fmt: skip
        last = request.headers.get("last-event-id", "")
        start = after if after is not None else (int(last) if last.isdigit() else 0)
        return StreamingResponse(_stream(events, start, keepalive_s),
                                 media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store"})  # fmt: skip

    # -- the page ------------------------------------------------------------------------------
    page = (STATIC / "index.html").read_text(encoding="utf-8")
    token_query = f"?token={quote(token, safe='')}" if token else ""

    @app.get("/", include_in_schema=False)
    def index() -> HTMLResponse:
        return HTMLResponse(page.replace("{{token_query}}", token_query),
                            headers={"Cache-Control": "no-store"})  # fmt: skip

    @app.get("/static/{name}", include_in_schema=False)
    def asset(name: str) -> Response:
        if name not in ASSETS:
            raise ApiError(404, f"no file {name!r} under /static/")
        return Response((STATIC / name).read_bytes(), media_type=ASSETS[name])

    return app


async def _stream(events: EventBroadcaster, after: int, keepalive_s: float):
    """The SSE body: kept events after ``after``, then live ones, a comment every
    ``keepalive_s`` s of quiet; ends when the broadcaster closes or the client leaves."""
    sub, backlog = events.subscribe(after)
    try:
        yield "retry: 2000\n\n"
        for ev in backlog:
            yield ev.sse()
        while True:
            try:
                ev = await asyncio.wait_for(sub.queue.get(), timeout=keepalive_s)
            except asyncio.TimeoutError:
                yield ": keepalive\n\n"
                continue
            if ev is None:
                return
            yield ev.sse()
    finally:
        with contextlib.suppress(Exception):
            events.unsubscribe(sub)
