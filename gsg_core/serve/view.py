"""One consistent state of the served map: what every request reads, built once per state.

A :class:`MapView` is never changed after it is built, so a request that holds one sees one whole
frame's map (objects, graph and query index agree), however the map moves on meanwhile.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gsg_core.gaussians import Gaussians, ObjectTable
from gsg_core.graph.retrieval import QueryMap, query_map_from_graph, read_query_map
from gsg_core.graph.scene_graph import GraphConfig, build_scene_graph, graph_to_dict
from gsg_core.interfaces import LLMClassifier
from gsg_core.io.store import load_map, object_records
from gsg_core.snapshot import MapSnapshot
from gsg_core.types import Camera


@dataclass(frozen=True)
class MapView:
    """The map as served at one moment."""

    version: int
    """Increases with every view the store accepts (a newer view has a larger one)."""
    gaussians: Gaussians
    """Read-only (shared with a snapshot, or loaded)."""
    objects: ObjectTable
    records: list[dict[str, Any]]
    """``objects.json`` entries (:func:`gsg_core.io.store.object_records`)."""
    graph: dict[str, Any]
    """The scene graph, node-link (``scene_graph.json``)."""
    query_map: QueryMap
    """What retrieval ranks (the same graph)."""
    frames_seen: int
    frame_index: int | None
    """The frame the view was taken after (None for a map loaded from disk)."""
    saved: bool
    """A saved map (loaded, or reloaded after a run's final save): categories are final. False
    for a snapshot during a run (categories of new objects are None)."""
    camera: Camera | None = None
    """The camera of the view's last frame, when known."""
    pose: np.ndarray | None = None
    """[4,4] camera-to-world pose of the view's last frame, when known."""

    @property
    def n_gaussians(self) -> int:
        return len(self.gaussians)


def view_from_saved(path: str | Path, version: int, graph_cfg: GraphConfig,
                    llm: LLMClassifier | None) -> MapView:  # fmt: skip
    """The view of a saved map. The query map is read as ``gsg query`` reads it
    (:func:`gsg_core.graph.retrieval.read_query_map`); the graph served is the query map's, so a
    map saved without a graph is served with the one built (and classified) for querying."""
    saved = load_map(path)
    qmap = read_query_map(path, graph_cfg, llm)
    return MapView(
        version=version, gaussians=saved.gaussians, objects=saved.objects,
        records=object_records(saved.gaussians, saved.objects), graph=graph_to_dict(qmap.graph),
        query_map=qmap, frames_seen=saved.manifest.frames_seen, frame_index=None, saved=True,
    )  # fmt: skip


def view_from_snapshot(snap: MapSnapshot, version: int, graph_cfg: GraphConfig) -> MapView:
    """The view of a run's snapshot: the scene graph built from its objects with ``graph_cfg``
    (objects not classified yet have category None and count as Ordinary)."""
    g = build_scene_graph(snap.objects, snap.gaussians, graph_cfg)
    features = {o.id: o.feature for o in snap.objects}
    qmap = query_map_from_graph(g, features, f"the live map after frame {snap.frame_index}")
    return MapView(
        version=version, gaussians=snap.gaussians, objects=snap.objects,
        records=object_records(snap.gaussians, snap.objects), graph=graph_to_dict(g),
        query_map=qmap, frames_seen=snap.frames_seen, frame_index=snap.frame_index, saved=False,
        camera=snap.camera, pose=snap.pose,
    )  # fmt: skip
