"""What the HTTP endpoints do, without HTTP: queries and renders on the store's current view.

The components (embedder, LLM, renderer and, for a saved map, its frame source) are built once,
through the registry, on first use. Bad requests raise :class:`ApiError` with the HTTP status and
a message that names the parameter.

Requests run in the server's worker threads, beside the run's own thread in ``gsg run --serve``:
the renderer plugin is called from several threads (the numba CPU renderer serialises its own
kernels; the run's other numba kernels need a thread-safe numba layer, chosen by
:func:`gsg_core.serve.live.use_threadsafe_numba`), and this service renders one picture at a time.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from gsg_core.config import RunConfig
from gsg_core.errors import GsgError, LLMError, ShapeError
from gsg_core.graph.retrieval import MODES, retrieve
from gsg_core.interfaces import source_length
from gsg_core.io.map_render import frame_at, render_picture
from gsg_core.pipeline import build_one
from gsg_core.serve.store import Lru, MapStore
from gsg_core.serve.view import MapView, view_from_saved
from gsg_core.types import Camera, check_pose

log = logging.getLogger(__name__)

MAX_K = 100
"""Largest ``k`` of ``GET /query``."""
MAX_QUERY_CHARS = 1000
"""Longest query text."""
MAX_SIDE = 2048
"""Largest rendered width or height, pixels."""
MAX_PIXELS = 1920 * 1080
"""Largest rendered image, pixels."""
RENDER_MODES = ("color", "depth", "objects")
HIGHLIGHT_RGB = np.array([255.0, 196.0, 0.0])
"""Tint of a highlighted object in a rendered view."""
FRAMES_CACHED = 4096
"""Poses of a saved map's source frames kept after a lookup."""
QUICK_QUERY_S = 0.005
"""A query mode whose last :data:`QUICK_WINDOW` answers all took less than this (embedding and
ranking; no LLM server) is answered on the server's event loop instead of a worker thread."""
QUICK_WINDOW = 20
RENDERS_CACHED = 64
"""Rendered pictures kept (by map version, pose, camera, mode and highlight)."""


class ApiError(Exception):
    """A request the service refuses: HTTP ``status`` and a one-line ``message``."""

    def __init__(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.headers = headers or {}


def not_ready() -> ApiError:
    return ApiError(503, "no map yet: the run has not mapped a frame", {"Retry-After": "1"})


@dataclass(frozen=True)
class Picture:
    """A rendered PNG, and whether it came from the cache of recent renders."""

    png: bytes
    cached: bool = False


@dataclass
class CameraRequest:
    """Optional camera fields of a render request (pixels); None = from the map's camera."""

    width: int | None = None
    height: int | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None


def png_bytes(rgb: np.ndarray) -> bytes:
    """PNG file bytes of an [H,W,3] uint8 RGB image."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ShapeError(f"cannot encode a PNG of shape {rgb.shape}")
    return buf.tobytes()


class MapService:
    """Queries and renders on ``store``'s current view.

    query_config: the embedder and LLM (for a saved map: ``load_query_config``, as ``gsg query``);
    render_config: the renderer and source (for a saved map: ``map_config``, as ``gsg render``);
    source_frames: frames not seen by a run are looked up in render_config's source (a saved
    map; a live run's frames come from the run itself);
    render_while_mapping: renders may run while a run maps in this process (False: answered 503
    until the run ends; see :func:`gsg_core.serve.live.use_threadsafe_numba`).
    """

    def __init__(self, store: MapStore, query_config: RunConfig, render_config: RunConfig,
                 *, source_frames: bool = False, render_while_mapping: bool = True) -> None:  # fmt: skip
        self.store = store
        self.render_while_mapping = render_while_mapping
        self.query_config = query_config
        self.render_config = render_config
        self.source_frames = source_frames
        self._built: dict[str, Any] = {}
        self._build_locks = {s: threading.Lock() for s in ("embedder", "llm", "renderer", "source")}
        self._render_lock = threading.Lock()
        self._source_lock = threading.Lock()
        self._source_poses = Lru(FRAMES_CACHED)
        self._renders = Lru(RENDERS_CACHED)
        self._renders_lock = threading.Lock()
        self._query_seconds: dict[str, deque[float]] = {m: deque(maxlen=QUICK_WINDOW) for m in MODES}

    # -- components ----------------------------------------------------------------------------
    def component(self, section: str) -> Any:
        """The plugin of ``section`` (embedder, llm, renderer, source), built on first use (query
        sections from query_config). The embedder and the LLM are then called from several threads
        at once (the built-in ones keep no state between calls)."""
        with self._build_locks[section]:
            if section not in self._built:
                cfg = self.query_config if section in ("embedder", "llm") else self.render_config
                self._built[section] = build_one(cfg, section)
            return self._built[section]

    # -- the map ---------------------------------------------------------------------------------
    def view(self) -> MapView:
        view = self.store.current()
        if view is None:
            raise not_ready()
        return view

    def load_saved(self, path: str | Path) -> MapView:
        """Read the saved map at ``path`` and serve it (a newer view is not replaced)."""
        version = self.store.next_version()
        view = view_from_saved(path, version, self.query_config.graph, self.component("llm"))
        self.store.publish(view)
        return view

    def health(self) -> dict[str, Any]:
        st, view = self.store.status(), self.store.current()
        return {
            "status": "ok", "phase": st.phase, "command": st.command,
            "last_frame": st.last_frame if st.last_frame is not None else (
                view.frames_seen - 1 if view is not None and view.saved and view.frames_seen
                else None),
            "map": None if view is None else {
                "version": view.version, "saved": view.saved, "frame_index": view.frame_index,
                "frames_seen": view.frames_seen, "n_objects": len(view.records),
                "n_gaussians": view.n_gaussians},
        }  # fmt: skip

    # -- queries -------------------------------------------------------------------------------
    def query(self, q: str | None, mode: str, k: int) -> tuple[MapView, dict[str, Any]]:
        """What ``gsg query MAP q --mode mode --top-k k --json`` prints, on the current view."""
        if q is None or not q.strip():
            raise ApiError(400, "query parameter q is missing or empty")
        if len(q) > MAX_QUERY_CHARS:
            raise ApiError(400, f"query parameter q is {len(q)} characters long, at most "
                                f"{MAX_QUERY_CHARS} are accepted")  # fmt: skip
        if mode not in MODES:
            raise ApiError(400, f"query parameter mode must be one of {', '.join(MODES)}, "
                                f"got {mode!r}")  # fmt: skip
        if not 1 <= k <= MAX_K:
            raise ApiError(400, f"query parameter k must be between 1 and {MAX_K}, got {k}")
        view = self.view()
        llm = self.component("llm")
        embedder = self.component("embedder") if mode != "llm" else None
        try:
            res = retrieve(view.query_map, q, mode, k, embedder, llm,
                           self.query_config.graph.retrieval)  # fmt: skip
        except LLMError as exc:  # the LLM plugin could not answer (a server, or no such ability)
            raise ApiError(502, f"llm {self.query_config.llm.type!r}: {exc}") from None
        self._query_seconds[mode].append(res.seconds)
        return view, res.to_dict()

    def query_is_quick(self, mode: str) -> bool:
        """Whether queries of ``mode`` have been quick (:data:`QUICK_QUERY_S`): mode llm never
        is (it asks a server), another only after :data:`QUICK_WINDOW` quick answers."""
        times = self._query_seconds.get(mode)
        return (mode != "llm" and times is not None and len(times) == QUICK_WINDOW
                and max(times) < QUICK_QUERY_S)  # fmt: skip

    # -- frames and cameras --------------------------------------------------------------------
    def frame(self, index: int) -> tuple[np.ndarray, Camera]:
        """(pose [4,4], camera) of frame ``index``: as the run mapped it, else (a saved map) the
        pose its source gives, as ``gsg render --frame`` uses it. ApiError 404 when unknown."""
        if index < 0:
            raise ApiError(400, f"query parameter frame must be >= 0, got {index}")
        seen = self.store.frame(index)
        if seen is not None:
            return seen
        if not self.source_frames:
            last = self.store.status().last_frame
            upto = "none yet" if last is None else f"frames up to {last}"
            raise ApiError(404, f"no frame {index}: the run has mapped {upto}")
        return self._source_frame(index)

    def _source_frame(self, index: int) -> tuple[np.ndarray, Camera]:
        with self._source_lock:
            known = self._source_poses.get(index)
            if known is not None:
                return known
            try:
                source = self.component("source")
                total = source_length(source)
                if total is not None and index >= total:
                    raise ApiError(404, f"no frame {index}: the map's source has {total} frames")
                f = frame_at(source, index)
            except GsgError as exc:
                raise ApiError(404, f"no frame {index}: {exc}") from None
            pose = f.gt_pose if f.gt_pose is not None else f.pose
            if pose is None:
                raise ApiError(404, f"frame {index} of the source has no pose; POST /render a pose")
            return self._source_poses.put(index, (np.asarray(pose, np.float64), f.camera))

    def base_camera(self, view: MapView) -> Camera | None:
        """The camera a render without intrinsics uses: the run's latest, else the source's."""
        if view.camera is not None:
            return view.camera
        if self.source_frames:
            try:
                return self.component("source").camera
            except (GsgError, AttributeError) as exc:
                log.debug("no source camera: %s", exc)
        return None

    def camera(self, base: Camera | None, req: CameraRequest) -> Camera:
        """The camera of a render request: ``base`` resized to width x height, or the request's
        own intrinsics (fx given: fy defaults to fx, cx, cy to the image centre)."""
        w, h = req.width, req.height
        if req.fx is None:
            if base is None:
                raise ApiError(400, "no camera is known for this map: give width, height and fx")
            if w is None and h is None:
                cam = base
            else:
                w = w or max(1, round(h * base.width / base.height))
                h = h or max(1, round(w * base.height / base.width))
                cam = base.resized(w, h) if (w, h) != (base.width, base.height) else base
        else:
            w, h = w or (base.width if base else None), h or (base.height if base else None)
            if w is None or h is None:
                raise ApiError(400, "with fx, give width and height too")
            try:
                cam = Camera(float(req.fx), float(req.fy if req.fy is not None else req.fx),
                             float(req.cx if req.cx is not None else w / 2),
                             float(req.cy if req.cy is not None else h / 2), int(w), int(h))  # fmt: skip
            except ShapeError as exc:
                raise ApiError(400, f"camera: {exc}") from None
        if not (1 <= cam.width <= MAX_SIDE and 1 <= cam.height <= MAX_SIDE) or (
            cam.width * cam.height > MAX_PIXELS
        ):
            raise ApiError(400, f"image size {cam.width}x{cam.height} is not allowed: each side "
                                f"1..{MAX_SIDE}, at most {MAX_PIXELS} pixels")  # fmt: skip
        return cam

    # -- renders -------------------------------------------------------------------------------
    def render_frame(self, index: int, mode: str, req: CameraRequest,
                     highlight: int | None = None) -> tuple[MapView, Picture]:  # fmt: skip
        """PNG of the current view from frame ``index``'s pose (its camera, resized on request)."""
        self._check_mode(mode)
        view = self.view()
        pose, cam = self.frame(index)
        return view, self._png(view, self.camera(cam, req), pose, mode, highlight)

    def render_pose(self, pose: Any, mode: str, req: CameraRequest,
                    highlight: int | None = None) -> tuple[MapView, Picture]:  # fmt: skip
        """PNG of the current view from a [4,4] camera-to-world ``pose``."""
        self._check_mode(mode)
        try:
            pose = check_pose(np.asarray(pose, dtype=np.float64), "pose")
        except (ValueError, TypeError) as exc:
            raise ApiError(400, f"pose: {exc}") from None
        view = self.view()
        return view, self._png(view, self.camera(self.base_camera(view), req), pose, mode,
                               highlight)  # fmt: skip

    def _check_mode(self, mode: str) -> None:
        if mode not in RENDER_MODES:
            raise ApiError(400, f"render mode must be one of {', '.join(RENDER_MODES)}, "
                                f"got {mode!r}")  # fmt: skip

    def _cached(self, key: tuple) -> bytes | None:
        with self._renders_lock:
            return self._renders.get(key)

    def _png(self, view: MapView, cam: Camera, pose: np.ndarray, mode: str,
             highlight: int | None) -> Picture:  # fmt: skip
        if highlight is not None and highlight not in view.objects:
            raise ApiError(404, f"highlight: the map has no object {highlight}")
        if not self.render_while_mapping and self.store.status().phase == "mapping":
            raise ApiError(503, "renders wait until the run has finished here (numba has no "
                                "thread-safe threading layer: install libgomp1 or tbb)",
                           {"Retry-After": "5"})  # fmt: skip
        renderer = self.component("renderer")
        if len(view.gaussians) == 0:
            return Picture(png_bytes(np.zeros((cam.height, cam.width, 3), np.uint8)))
        key = (view.version, mode, highlight, cam.fx, cam.fy, cam.cx, cam.cy, cam.width,
               cam.height, np.asarray(pose, np.float64).tobytes())  # fmt: skip
        done = self._cached(key)
        if done is not None:
            return Picture(done, True)
        with self._render_lock:  # one render at a time; the same picture is rendered once
            done = self._cached(key)
            if done is not None:
                return Picture(done, True)
            rgb = render_picture(renderer, view.gaussians, cam, pose, mode)  # type: ignore[arg-type]
            if highlight is not None:
                rgb = highlighted(rgb, object_mask(renderer, view, cam, pose, highlight))
            data = png_bytes(rgb)
            with self._renders_lock:
                return Picture(self._renders.put(key, data))


def object_mask(renderer: Any, view: MapView, cam: Camera, pose: np.ndarray,
                obj_id: int) -> np.ndarray:  # fmt: skip
    """[H,W] bool: pixels whose dominant object is ``obj_id``."""
    with torch.no_grad():
        out = renderer.render(view.gaussians, cam, torch.as_tensor(pose, dtype=torch.float32),
                              outputs=frozenset({"object_id"}))  # fmt: skip
    return out.object_id.cpu().numpy() == obj_id


def highlighted(rgb: np.ndarray, mask: np.ndarray, tint: float = 0.55) -> np.ndarray:
    """[H,W,3] uint8: ``rgb`` with ``mask`` tinted (:data:`HIGHLIGHT_RGB`) and outlined, the rest
    dimmed to half."""
    out = rgb.astype(np.float64) * 0.5
    out[mask] = (1 - tint) * rgb[mask] + tint * HIGHLIGHT_RGB
    img = np.ascontiguousarray(out.clip(0, 255).astype(np.uint8))
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, contours, -1, tuple(int(v) for v in HIGHLIGHT_RGB), 1)
    return img
