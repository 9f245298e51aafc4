"""``rerun``: log a run to the rerun viewer (rerun-sdk): a ``.rrd`` recording, a viewer it starts,
or a viewer already running.

Everything is logged on two timelines: ``frame`` (sequence, the source's frame index) and ``time``
(duration, the frame's timestamp in seconds). Entities (world frame: metres, right-handed, z up):

    world                  view coordinates (z up), static
    world/camera           Transform3D (the camera-to-world pose) and Pinhole (intrinsics, OpenCV
                           axes: x right, y down, z forward), every frame
    world/camera/rgb       Image, the frame's colour
    world/camera/depth     DepthImage in metres (meter = 1)
    world/trajectory       LineStrips3D, the camera centres up to this frame
    world/gaussians        Points3D: Gaussian centres, colours and radii (at most ``max_points``),
                           every ``every`` frames and the last frame
    world/objects          Boxes3D: the objects' boxes (gsg_core.gaussians.object_extents) with
                           their labels, on the same frames
    world/graph/objects    Boxes3D of the final scene graph, labelled "name (category)"
    world/graph/on         LineStrips3D: each 'on' edge, object centre to the centre of its asset
    world/changes/<k>      Points3D: a marker at the centre of the k-th change event
    changes                TextLog: one entry per change event, at the event's frame
    stats/gaussians        Scalars: the map's size after each frame
    stats/objects          Scalars: the number of objects after each frame
    log                    TextLog: the run's start, saves and end

The scene graph comes from the final map's ``scene_graph.json`` (categories, and so 'on' edges,
exist only once a run has classified its objects).
"""

from __future__ import annotations

import json
import logging
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gsg_core import hookimpl
from gsg_core.codebook import instance_feature
from gsg_core.errors import ConfigError, MapFormatError, PluginUnavailableError
from gsg_core.gaussians import Gaussians, ObjectTable, object_extents
from gsg_core.graph import scene_graph as sg
from gsg_core.io.store import GRAPH
from gsg_core.registry import PluginSpec, requires_modules

log = logging.getLogger(__name__)

URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
"""Schemes of a rerun viewer's gRPC address."""

FLUSH_TIMEOUT_S = 30.0
"""How long closing waits for the logged data to reach the file or the viewer."""

EVENT_COLOURS = {"disappeared": (230, 60, 60), "appeared": (60, 200, 90), "moved": (240, 170, 40)}
"""Marker colour (RGB) of a change event by type."""

EVENT_MARKER_RADIUS = 0.05
"""Radius of a change event's marker point, metres."""


@dataclass
class RerunViewerConfig:
    """Where the recording goes (exactly one of ``path``, ``spawn``, ``connect``) and what is
    logged."""

    path: str | None = None
    """Write the recording to this ``.rrd`` file (open it with ``rerun FILE``); its folder is
    created."""
    spawn: bool = False
    """Start a rerun viewer process on this machine (port 9876) and stream to it."""
    connect: str | None = None
    """Stream to a running rerun viewer at this gRPC address, e.g.
    ``rerun+http://127.0.0.1:9876/proxy`` (the address ``rerun`` prints when it starts)."""
    every: int = 5
    """Log the Gaussians and the object boxes on the first of every this many frames and on the
    last frame (1 = every frame); the camera, the images and the trajectory are logged every
    frame."""
    max_points: int = 100_000
    """At most this many Gaussian centres per logged map (evenly spaced over the map's order)."""
    application_id: str = "gsg"
    """The rerun application id (the viewer keeps one layout per application id)."""

    def __post_init__(self) -> None:
        given = {"viewer.path": self.path is not None, "viewer.spawn": self.spawn,
                 "viewer.connect": self.connect is not None}  # fmt: skip
        chosen = [key for key, on in given.items() if on]
        if len(chosen) != 1:
            raise ValueError(
                "the rerun viewer needs exactly one of viewer.path (a .rrd file), viewer.spawn "
                f"(true) or viewer.connect (an address); got {' and '.join(chosen) or 'none'}"
            )
        if self.path is not None and not self.path.strip():
            raise ValueError("viewer.path is empty")
        if self.connect is not None and not self.connect.startswith(URL_SCHEMES):
            raise ValueError(
                f"viewer.connect: {self.connect!r} is not a rerun gRPC address (it starts with "
                f"{', '.join(URL_SCHEMES)}, e.g. rerun+http://127.0.0.1:9876/proxy)"
            )
        if self.every < 1:
            raise ValueError(f"viewer.every must be >= 1, got {self.every}")
        if self.max_points < 1:
            raise ValueError(f"viewer.max_points must be >= 1, got {self.max_points}")
        if not self.application_id.strip():
            raise ValueError("viewer.application_id is empty")


# ---------------------------------------------------------------------------------------------
# what is logged (plain functions)


def gaussian_points(gaussians: Gaussians, max_points: int) -> tuple[np.ndarray, ...]:
    """(positions [M,3] float32 metres, colours [M,3] uint8, radii [M] float32 metres) of at most
    ``max_points`` Gaussians: all of them, or ``max_points`` evenly spaced over the map's order."""
    n = len(gaussians)
    keep = slice(None) if n <= max_points else np.linspace(0, n - 1, max_points).astype(np.int64)
    pos = gaussians.means.detach().cpu().numpy()[keep].astype(np.float32)
    rgb = gaussians.colors.detach().cpu().numpy()[keep]
    colours = (np.clip(rgb, 0.0, 1.0) * 255.0).round().astype(np.uint8)
    radii = gaussians.radii.detach().cpu().numpy()[keep].astype(np.float32)
    return pos, colours, radii


def object_boxes(gaussians: Gaussians, objects: ObjectTable) -> tuple[np.ndarray, ...]:
    """(ids [K] int64, bbox_min [K,3], bbox_max [K,3] float32 metres, labels [K] str) of the
    objects that have Gaussians, in id order."""
    ids, lows, highs, labels = [], [], [], []
    for obj_id in objects.ids():
        _, lo, hi, n = object_extents(gaussians, obj_id)
        if n == 0:
            continue
        obj = objects[obj_id]
        ids.append(obj_id)
        lows.append(lo)
        highs.append(hi)
        labels.append(obj.name or obj.label)
    return _box_arrays(ids, lows, highs, labels)


def _box_arrays(ids: list, lows: list, highs: list, labels: list) -> tuple[np.ndarray, ...]:
    shape = (len(ids), 3)
    return (np.array(ids, dtype=np.int64), np.array(lows, np.float32).reshape(shape),
            np.array(highs, np.float32).reshape(shape), np.array(labels, dtype=str))  # fmt: skip


def id_colours(ids: np.ndarray) -> np.ndarray:
    """[K] object ids -> [K,3] uint8: each object's codebook colour (as in ``gsg render
    --mode objects``)."""
    return (
        (np.asarray(instance_feature(np.asarray(ids, np.int64))) * 255.0).round().astype(np.uint8)
    )


def read_graph(map_dir: str | Path) -> Any:
    """The scene graph of a saved map (a networkx DiGraph), or None when the map has none."""
    p = Path(map_dir) / GRAPH
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapFormatError(f"{p}: cannot read the scene graph: {exc}") from None
    return None if data is None else sg.graph_from_dict(data, str(p))


def graph_boxes(graph: Any) -> tuple[np.ndarray, ...]:
    """(ids [K], bbox_min [K,3], bbox_max [K,3], labels [K] "name (category)") of the graph's
    objects that have a box."""
    ids, lows, highs, labels = [], [], [], []
    for obj_id in sg.object_ids(graph):
        nd = sg.node(graph, obj_id)
        if not (np.isfinite(nd.bbox_min).all() and np.isfinite(nd.bbox_max).all()):
            continue
        ids.append(obj_id)
        lows.append(nd.bbox_min)
        highs.append(nd.bbox_max)
        name = nd.name or nd.label
        labels.append(f"{name} ({nd.category})" if nd.category else name)
    return _box_arrays(ids, lows, highs, labels)


def on_strips(graph: Any) -> tuple[list[np.ndarray], list[str]]:
    """One [2,3] segment (object centre, asset centre) and a label "object on asset" per 'on'
    edge of the graph whose two centres are known, sorted by (object id, asset id)."""
    strips, labels = [], []
    for child, asset in sorted(sg.on_edges(graph)):
        a, b = sg.node(graph, child), sg.node(graph, asset)
        if np.isfinite(a.center).all() and np.isfinite(b.center).all():
            strips.append(np.stack([a.center, b.center]).astype(np.float32))
            labels.append(f"{a.name or a.label} on {b.name or b.label}")
    return strips, labels


def event_text(event: dict) -> str:
    """One line for a change event (a dict as written to changes.jsonl)."""
    text = f"{event.get('type')}: {event.get('label')} (object {event.get('object_id')})"
    where = event.get("center")
    if event.get("previous_center") is not None:
        text += f" from {_xyz(event['previous_center'])}"
    return text + (f" at {_xyz(where)}" if where is not None else "")


def _xyz(v: Any) -> str:
    return "(" + ", ".join(f"{float(x):.2f}" for x in v) + ")"


# ---------------------------------------------------------------------------------------------
# the viewer


class RerunViewer:
    """Logs the run-phase hooks to one rerun recording stream (see the module docstring)."""

    def __init__(self, cfg: RerunViewerConfig, rr: Any) -> None:
        self.cfg = cfg
        self.rr = rr
        """The rerun module."""
        self.rec = rr.RecordingStream(cfg.application_id, recording_id=uuid.uuid4())
        self._open_sink()
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._centres: list[np.ndarray] = []
        self._time_of: tuple[int, float | None] | None = None
        """(frame index, timestamp) of the last frame."""
        self._snapshots = 0
        self._pending: tuple[Any, float | None] | None = None
        """The latest snapshot not logged yet (``every`` > 1) and its frame's timestamp."""
        self._events = 0
        self._closed = False

    def _open_sink(self) -> None:
        cfg = self.cfg
        try:
            if cfg.path is not None:
                path = Path(cfg.path)
                path.parent.mkdir(parents=True, exist_ok=True)
                self.rec.save(path)
            elif cfg.connect is not None:
                self.rec.connect_grpc(cfg.connect)
            else:
                self.rec.spawn()
        except OSError as exc:
            raise ConfigError(f"viewer.path: cannot write {cfg.path}: {exc}") from None
        except RuntimeError as exc:
            if cfg.path is not None:
                raise ConfigError(f"viewer.path: cannot write {cfg.path}: {exc}") from None
            if cfg.connect is not None:
                raise ConfigError(f"viewer.connect: {cfg.connect}: {exc}") from None
            raise PluginUnavailableError(
                f"viewer.spawn: cannot start a rerun viewer: {exc}"
            ) from None

    def _at(self, frame_index: int, timestamp: float | None) -> None:
        self.rec.set_time("frame", sequence=int(frame_index))
        if timestamp is not None:
            self.rec.set_time("time", duration=float(timestamp))

    def _text(self, entity: str, text: str, level: str) -> None:
        self.rec.log(entity, self.rr.TextLog(text, level=level))

    # -- run-phase hooks ----------------------------------------------------------------------
    @hookimpl
    def gsg_run_started(self, command: str, out: str) -> None:
        self._text("log", f"gsg {command}: writing the map to {out}", "INFO")

    @hookimpl
    def gsg_frame_done(self, frame_index: int, n_gaussians: int, n_objects: int, timestamp: float,
                       pose: Any, rgb: Any, depth: Any, camera: Any) -> None:  # fmt: skip
        rr, rec = self.rr, self.rec
        self._time_of = (int(frame_index), float(timestamp))
        self._at(frame_index, timestamp)
        pose = np.asarray(pose, dtype=np.float64)
        rec.log("world/camera", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        rec.log("world/camera", rr.Pinhole(image_from_camera=camera.K,
                                           resolution=[camera.width, camera.height],
                                           camera_xyz=rr.ViewCoordinates.RDF))  # fmt: skip
        rec.log("world/camera/rgb", rr.Image(np.asarray(rgb)))
        rec.log("world/camera/depth", rr.DepthImage(np.asarray(depth, np.float32), meter=1.0))
        self._centres.append(pose[:3, 3].copy())
        rec.log("world/trajectory", rr.LineStrips3D([np.stack(self._centres)]))
        rec.log("stats/gaussians", rr.Scalars(float(n_gaussians)))
        rec.log("stats/objects", rr.Scalars(float(n_objects)))

    @hookimpl
    def gsg_map_snapshot(self, snapshot: Any) -> None:
        due = self._snapshots % self.cfg.every == 0
        self._snapshots += 1
        last = self._time_of
        stamp = last[1] if last is not None and last[0] == snapshot.frame_index else None
        if due:
            self._log_map(snapshot, stamp)
            self._pending = None
        else:
            self._pending = (snapshot, stamp)

    def _log_map(self, snapshot: Any, timestamp: float | None) -> None:
        rr = self.rr
        self._at(snapshot.frame_index, timestamp)
        pos, colours, radii = gaussian_points(snapshot.gaussians, self.cfg.max_points)
        self.rec.log("world/gaussians", rr.Points3D(pos, colors=colours, radii=radii))
        ids, lo, hi, labels = object_boxes(snapshot.gaussians, snapshot.objects)
        self.rec.log("world/objects", rr.Boxes3D(mins=lo, sizes=hi - lo, labels=labels.tolist(),
                                                 colors=id_colours(ids)))  # fmt: skip

    @hookimpl
    def gsg_map_saved(self, path: str, final: bool) -> None:
        if self._time_of is not None:
            self._at(*self._time_of)
        self._text("log", f"map saved to {path}" + ("" if final else " (checkpoint)"), "INFO")
        if not final:
            return
        graph = read_graph(path)
        if graph is None:
            return
        rr = self.rr
        ids, lo, hi, labels = graph_boxes(graph)
        self.rec.log("world/graph/objects", rr.Boxes3D(mins=lo, sizes=hi - lo,
                                                       labels=labels.tolist(),
                                                       colors=id_colours(ids)))  # fmt: skip
        strips, names = on_strips(graph)
        self.rec.log("world/graph/on", rr.LineStrips3D(strips, labels=names))

    @hookimpl
    def gsg_change_event(self, event: dict) -> None:
        rr = self.rr
        frame = event.get("frame")
        if frame is not None:
            self._at(frame, event.get("timestamp"))
        self._text("changes", event_text(event), "INFO")
        center = event.get("center")
        if center is not None:
            colour = EVENT_COLOURS.get(str(event.get("type")), (255, 255, 255))
            label = f"{event.get('type')} {event.get('label')}"
            self.rec.log(f"world/changes/{self._events}",
                         rr.Points3D([center], colors=[colour], radii=[EVENT_MARKER_RADIUS],
                                     labels=[label]))  # fmt: skip
        self._events += 1

    @hookimpl
    def gsg_run_finished(self, out: str, ok: bool) -> None:
        if self._pending is not None:
            self._log_map(*self._pending)
            self._pending = None
        if self._time_of is not None:
            self._at(*self._time_of)
        if ok:
            self._text("log", f"gsg finished: the map is in {out}", "INFO")
        else:
            self._text("log", f"gsg failed: no complete map was written to {out}", "ERROR")

    def close(self) -> None:
        """Flush what was logged, then close the file or the connection (once)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:
            where = self.cfg.path or self.cfg.connect or "the spawned viewer"
            log.warning("rerun viewer: not all data reached %s: %s", where, exc)
        self.rec.disconnect()


def make_rerun_viewer(cfg: RerunViewerConfig) -> RerunViewer:
    """The factory: imports rerun-sdk and opens the configured sink."""
    import rerun as rr

    return RerunViewer(cfg, rr)


PLUGIN_SPECS = [
    PluginSpec(
        "rerun",
        "viewer",
        RerunViewerConfig,
        make_rerun_viewer,
        "log the run to rerun (rerun-sdk): a .rrd recording, a spawned or a running viewer",
        requires_modules("rerun", "rerun_bindings", extra="rerun"),
    )
]
