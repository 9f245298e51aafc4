"""The multi-layer scene graph.

Layers: one room node (id 0, the background's object id), the Assets and Standalone objects in the
room, and the Ordinary objects on the Assets. It is a ``networkx.DiGraph`` whose edges point from
child to parent:

    Asset      -> room   relation "in"
    Standalone -> room   relation "in"
    Ordinary   -> Asset  relation "on"   (the asset supports it)
    Ordinary   -> room   relation "in"   (it stands on no asset: floor, or unsupported)

so every object node has exactly one out-edge (its parent) and ``graph.predecessors(a)`` are the
objects on asset ``a``.

Support rule (``support_parent``): an Ordinary object is on an Asset when its centre lies over the
asset's footprint (the xy extent of the asset's box, grown by ``footprint_margin``) and at most
``on_height_band`` above the asset's supporting surface under it (``below_tolerance`` below is
allowed, for noisy boxes). The supporting surface is the box top (bbox_max z), or, where the
asset's Gaussians are known and ``local_support`` is on, the highest asset Gaussian near the
object's centre (xy within ``support_radius``) and below it: a sofa's seat under its backrest, a
shelf's board. Of several candidate assets the one nearest below the centre wins.

Node attributes: ``kind`` ("room" | "object"), ``label``, and for objects ``name``, ``category``,
``center`` / ``bbox_min`` / ``bbox_max`` ([3] lists, metres, world z up), ``n_gaussians``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import networkx as nx
import numpy as np

from gsg_core.errors import MapFormatError
from gsg_core.io.atomic import atomic_write_text, atomic_write_with

ROOM_ID = 0
IN, ON = "in", "on"
GRAPH_FORMAT = "gsg-scene-graph"
GRAPH_VERSION = 1


@dataclass
class RetrievalConfig:
    """Retrieval parameters (config section ``graph.retrieval``; used by gsg_core.graph.retrieval)."""

    anchor_margin: float = 0.05
    """hierarchical: anchors whose similarity is within this of the best anchor's are kept."""
    min_anchor_score: float = -1.0
    """hierarchical: fall back to semantic when the best anchor's cosine is below this
    (-1 = never; useful with embedders whose unrelated texts score clearly low)."""
    parser: Literal["auto", "rules"] = "auto"
    """Query parser: 'auto' = the LLM plugin's parse_query where it has one, else the rules."""


@dataclass
class GraphConfig:
    """Scene-graph construction parameters."""

    on_height_band: float = 0.3
    """An Ordinary object is 'on' an Asset if its centre is at most this far (m) above the top."""
    below_tolerance: float = 0.05
    """The centre may also lie up to this far (m) below the top (noisy boxes, sunk into cushions)."""
    footprint_margin: float = 0.02
    """The asset's xy footprint is grown by this (m) on every side for the centre test."""
    local_support: bool = True
    """Where the asset's Gaussians are known, use the surface under the object (highest asset
    Gaussian near it and below it) instead of the box top: a sofa's seat, a shelf's board."""
    support_radius: float = 0.1
    """xy radius (m) around the object's centre in which asset Gaussians form that surface."""
    room_label: str = "room"
    """Label of the room node."""
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    """Parameters of the retrieval modes (``gsg query``, ``gsg eval retrieval``)."""

    def __post_init__(self) -> None:
        from gsg_core.errors import ConfigError

        for name in ("on_height_band", "below_tolerance", "footprint_margin"):
            if not 0.0 <= getattr(self, name) < math.inf:
                raise ConfigError(f"graph.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.support_radius < math.inf:
            raise ConfigError(f"graph.support_radius must be > 0, got {self.support_radius}")
        r = self.retrieval
        if not 0.0 <= r.anchor_margin < math.inf:
            raise ConfigError(f"graph.retrieval.anchor_margin must be >= 0, got {r.anchor_margin}")
        if not -1.0 <= r.min_anchor_score <= 1.0:
            raise ConfigError(
                f"graph.retrieval.min_anchor_score must be in [-1, 1], got {r.min_anchor_score}"
            )


def _vec(a: np.ndarray) -> list[float] | None:
    """[3] list of floats, or None when not finite (an object without Gaussians)."""
    vals = [float(v) for v in np.asarray(a, dtype=np.float64).reshape(-1)]
    return vals if len(vals) == 3 and all(math.isfinite(v) for v in vals) else None


def _arr(v) -> np.ndarray:
    return np.full(3, math.nan) if v is None else np.asarray(v, dtype=np.float64).reshape(3)


@dataclass
class ObjectNode:
    """One object as the graph stores it. Arrays are [3] float64, metres, world frame."""

    id: int
    label: str
    category: str | None
    center: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    n_gaussians: int = 0
    name: str | None = None

    def attrs(self) -> dict:
        """networkx node attributes (plain lists, JSON-friendly)."""
        return {
            "kind": "object",
            "label": self.label,
            "name": self.name or self.label,
            "category": self.category,
            "center": _vec(self.center),
            "bbox_min": _vec(self.bbox_min),
            "bbox_max": _vec(self.bbox_max),
            "n_gaussians": int(self.n_gaussians),
        }

    @classmethod
    def from_attrs(cls, node_id: int, a: Mapping) -> ObjectNode:
        return cls(
            id=int(node_id),
            label=str(a.get("label", "unknown")),
            category=a.get("category"),
            center=_arr(a.get("center")),
            bbox_min=_arr(a.get("bbox_min")),
            bbox_max=_arr(a.get("bbox_max")),
            n_gaussians=int(a.get("n_gaussians", 0)),
            name=a.get("name"),
        )


# ---------------------------------------------------------------------------------------------
# the support rule (plain functions)


def support_surface(
    asset: ObjectNode, center: np.ndarray, cfg: GraphConfig, points: np.ndarray | None = None
) -> float:
    """z of the asset's surface under ``center``: the box top, or the local surface (see module).

    points: [n,3] the asset's Gaussian means, or None.
    """
    top = float(asset.bbox_max[2])
    if points is None or not cfg.local_support or len(points) == 0:
        return top
    d2 = ((points[:, :2] - center[None, :2]) ** 2).sum(1)
    near = points[(d2 <= cfg.support_radius**2) & (points[:, 2] <= center[2] + cfg.below_tolerance)]
    if len(near) == 0:
        return top
    # 98th percentile, not the max, so that a few stray Gaussians do not lift the surface
    return float(np.percentile(near[:, 2], 98.0)) if len(near) >= 10 else float(near[:, 2].max())


def support_parent(
    obj: ObjectNode,
    assets: Sequence[ObjectNode],
    cfg: GraphConfig,
    points: Mapping[int, np.ndarray] | None = None,
) -> int | None:
    """Id of the asset that supports ``obj`` (nearest below its centre), or None."""
    c = obj.center
    if not np.all(np.isfinite(c)):
        return None
    best, best_gap = None, math.inf
    m = cfg.footprint_margin
    for a in assets:
        if a.id == obj.id or not np.all(np.isfinite(a.bbox_max)):
            continue
        if not (a.bbox_min[0] - m <= c[0] <= a.bbox_max[0] + m):
            continue
        if not (a.bbox_min[1] - m <= c[1] <= a.bbox_max[1] + m):
            continue
        top = support_surface(a, c, cfg, None if points is None else points.get(a.id))
        gap = float(c[2]) - top
        if -cfg.below_tolerance <= gap <= cfg.on_height_band and gap < best_gap:
            best, best_gap = a.id, gap
    return best


# ---------------------------------------------------------------------------------------------
# building and updating


def is_room(g: nx.DiGraph, n: int) -> bool:
    return g.nodes[n].get("kind") == "room"


def object_ids(g: nx.DiGraph) -> list[int]:
    """Ids of the object nodes, sorted."""
    return sorted(n for n in g.nodes if not is_room(g, n))


def node(g: nx.DiGraph, obj_id: int) -> ObjectNode:
    if obj_id not in g or is_room(g, obj_id):
        raise KeyError(f"scene graph has no object {obj_id}")
    return ObjectNode.from_attrs(obj_id, g.nodes[obj_id])


def parent(g: nx.DiGraph, obj_id: int) -> int | None:
    """The node ``obj_id`` hangs from (an asset or the room), None for the room."""
    succ = list(g.successors(obj_id))
    return succ[0] if succ else None


def children(g: nx.DiGraph, obj_id: int) -> list[int]:
    """Objects whose parent is ``obj_id``, sorted."""
    return sorted(g.predecessors(obj_id))


def on_edges(g: nx.DiGraph) -> set[tuple[int, int]]:
    """{(ordinary id, asset id)} of every 'on' edge."""
    return {(u, v) for u, v, r in g.edges(data="relation") if r == ON}


def empty_graph(cfg: GraphConfig) -> nx.DiGraph:
    g = nx.DiGraph(format=GRAPH_FORMAT, version=GRAPH_VERSION)
    g.add_node(ROOM_ID, kind="room", label=cfg.room_label)
    return g


def _set_parent(g: nx.DiGraph, obj_id: int, parent_id: int, relation: str) -> None:
    for old in list(g.successors(obj_id)):
        g.remove_edge(obj_id, old)
    g.add_edge(obj_id, parent_id, relation=relation)


def reevaluate_edges(
    g: nx.DiGraph,
    cfg: GraphConfig,
    ids: Iterable[int] | None = None,
    points: Mapping[int, np.ndarray] | None = None,
) -> None:
    """Recompute the parent edge of ``ids`` (default: every object) from the nodes' geometry.

    points: object id -> [n,3] Gaussian means (for the local support surface), optional.
    """
    nodes = {i: node(g, i) for i in object_ids(g)}
    assets = [n for n in nodes.values() if n.category == "Asset"]
    for i in sorted(nodes if ids is None else ids):
        n = nodes[i]
        if n.category in ("Asset", "Standalone"):
            _set_parent(g, i, ROOM_ID, IN)
            continue
        p = support_parent(n, assets, cfg, points)  # category Ordinary (or not yet classified)
        _set_parent(g, i, ROOM_ID if p is None else p, IN if p is None else ON)


def build_graph(
    nodes: Iterable[ObjectNode],
    cfg: GraphConfig,
    points: Mapping[int, np.ndarray] | None = None,
) -> nx.DiGraph:
    """The scene graph of ``nodes`` (ids must be unique and non-zero)."""
    g = empty_graph(cfg)
    for n in nodes:
        if n.id == ROOM_ID or n.id in g:
            raise MapFormatError(f"scene graph: object id {n.id} is reserved or duplicated")
        g.add_node(n.id, **n.attrs())
    reevaluate_edges(g, cfg, points=points)
    return g


def nodes_from_table(table, gaussians) -> tuple[list[ObjectNode], dict[int, np.ndarray]]:
    """ObjectNodes of an ObjectTable with their extents from the Gaussians, and each object's
    Gaussian means ([n,3] float64) for the local support surface."""
    from gsg_core.gaussians import object_extents

    ids = gaussians.object_ids.detach().cpu().numpy()
    means = gaussians.means.detach().cpu().double().numpy()
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    nodes, points = [], {}
    for obj in table:
        lo_i, hi_i = np.searchsorted(sorted_ids, [obj.id, obj.id + 1])
        points[obj.id] = means[order[lo_i:hi_i]]
        center, lo, hi, n = object_extents(gaussians, obj.id)
        nodes.append(
            ObjectNode(obj.id, obj.label, obj.category, center, lo, hi, n, obj.name or obj.label)
        )
    return nodes, points


def object_node(obj, gaussians) -> tuple[ObjectNode, np.ndarray]:
    """The ObjectNode of one MapObject and its Gaussian means ([n,3] float64), for
    add_object / update_object after a change (pass ``points={obj.id: pts, ...}`` with the
    assets' points too, or None to use box tops)."""
    from gsg_core.gaussians import object_extents

    center, lo, hi, n = object_extents(gaussians, obj.id)
    sel = gaussians.object_ids == obj.id
    pts = gaussians.means[sel].detach().cpu().double().numpy()
    return ObjectNode(
        obj.id, obj.label, obj.category, center, lo, hi, n, obj.name or obj.label
    ), pts


def build_scene_graph(table, gaussians, cfg: GraphConfig) -> nx.DiGraph:
    """The scene graph of a map: ObjectTable (categories set by the classifier) + Gaussians."""
    nodes, points = nodes_from_table(table, gaussians)
    return build_graph(nodes, cfg, points)


def add_object(
    g: nx.DiGraph,
    n: ObjectNode,
    cfg: GraphConfig,
    points: Mapping[int, np.ndarray] | None = None,
) -> None:
    """Add a new object and its edge. A new Asset can become the support of Ordinary objects
    already in the graph, so their edges are re-evaluated too."""
    if n.id == ROOM_ID or n.id in g:
        raise KeyError(f"scene graph: object id {n.id} is reserved or already present")
    g.add_node(n.id, **n.attrs())
    reevaluate_edges(g, cfg, None if n.category == "Asset" else [n.id], points)


def update_object(
    g: nx.DiGraph,
    n: ObjectNode,
    cfg: GraphConfig,
    points: Mapping[int, np.ndarray] | None = None,
) -> None:
    """Replace an object's attributes (moved, re-labelled) and re-evaluate the affected edges."""
    was_asset = node(g, n.id).category == "Asset"
    g.nodes[n.id].update(n.attrs())
    everything = was_asset or n.category == "Asset"
    reevaluate_edges(g, cfg, None if everything else [n.id], points)


def remove_object(
    g: nx.DiGraph,
    obj_id: int,
    cfg: GraphConfig,
    keep_children: Iterable[int] = (),
    points: Mapping[int, np.ndarray] | None = None,
) -> list[int]:
    """Remove an object; returns the ids removed (``obj_id`` first).

    Removing an Ordinary or Standalone removes its node and its edge. Removing an Asset also
    removes the objects on it, except those in ``keep_children`` (the caller's evidence that they
    are still observed where they were): those are re-parented by the support rule, usually to
    the room. The caller deletes the removed objects' Gaussians and table entries.
    """
    node(g, obj_id)  # KeyError for an unknown id
    keep = set(keep_children)
    kids = children(g, obj_id)
    removed = [obj_id] + [k for k in kids if k not in keep]
    g.remove_nodes_from(removed)
    survivors = [k for k in kids if k in keep]
    if survivors:
        reevaluate_edges(g, cfg, survivors, points)
    return removed


# ---------------------------------------------------------------------------------------------
# files


def graph_to_dict(g: nx.DiGraph) -> dict:
    """Node-link form (``networkx.node_link_graph(d, edges="links")`` reads it)."""
    nodes = []
    for n in sorted(g.nodes):
        nodes.append({"id": int(n), **g.nodes[n]})
    links = [
        {"source": int(u), "target": int(v), "relation": r}
        for u, v, r in sorted(g.edges(data="relation"))
    ]
    graph = {k: v for k, v in g.graph.items()}
    graph.update(format=GRAPH_FORMAT, version=GRAPH_VERSION)
    return {"directed": True, "multigraph": False, "graph": graph, "nodes": nodes, "links": links}


def graph_from_dict(data: dict, where: str = "scene graph") -> nx.DiGraph:
    """Inverse of :func:`graph_to_dict`, with checks that name what is wrong."""
    if not isinstance(data, dict) or "nodes" not in data or "links" not in data:
        raise MapFormatError(f"{where}: not a node-link scene graph (needs 'nodes' and 'links')")
    meta = data.get("graph") or {}
    if meta.get("format") != GRAPH_FORMAT:
        raise MapFormatError(
            f"{where}: format is {meta.get('format')!r}, expected {GRAPH_FORMAT!r}"
        )
    if meta.get("version") != GRAPH_VERSION:
        raise MapFormatError(
            f"{where}: version {meta.get('version')!r} is not supported (this gsg reads {GRAPH_VERSION})"
        )
    g = nx.DiGraph(**meta)
    for i, nd in enumerate(data["nodes"]):
        if not isinstance(nd, dict) or not isinstance(nd.get("id"), int):
            raise MapFormatError(f"{where}: nodes[{i}] has no integer 'id'")
        attrs = {k: v for k, v in nd.items() if k != "id"}
        if attrs.get("kind") not in ("room", "object"):
            raise MapFormatError(f"{where}: node {nd['id']}: kind must be 'room' or 'object'")
        g.add_node(nd["id"], **attrs)
    if ROOM_ID not in g or not is_room(g, ROOM_ID):
        raise MapFormatError(f"{where}: no room node with id {ROOM_ID}")
    for i, e in enumerate(data["links"]):
        u, v = e.get("source"), e.get("target")
        if u not in g or v not in g:
            raise MapFormatError(f"{where}: links[{i}] joins unknown nodes {u} -> {v}")
        if e.get("relation") not in (IN, ON):
            raise MapFormatError(f"{where}: links[{i}] relation {e.get('relation')!r} is not in/on")
        g.add_edge(u, v, relation=e["relation"])
    for n in object_ids(g):
        if g.out_degree(n) != 1:
            raise MapFormatError(f"{where}: object {n} has {g.out_degree(n)} parents, expected 1")
    return g


def save_graph(g: nx.DiGraph, path: str | Path) -> Path:
    """Write the node-link JSON atomically (``MAP/scene_graph.json``)."""
    return atomic_write_text(path, json.dumps(graph_to_dict(g), indent=1) + "\n")


def load_graph(path: str | Path) -> nx.DiGraph:
    p = Path(path)
    if not p.is_file():
        raise MapFormatError(f"scene graph not found: {p}")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapFormatError(f"{p}: not valid JSON: {exc}") from None
    return graph_from_dict(data, str(p))


def graphml_graph(g: nx.DiGraph) -> nx.DiGraph:
    """A copy that GraphML can hold: [3] lists become ``center_x`` ..., None values are dropped."""
    out = nx.DiGraph()
    out.graph.update({k: v for k, v in g.graph.items() if isinstance(v, (str, int, float, bool))})
    for n, a in g.nodes(data=True):
        flat = {}
        for k, v in a.items():
            if isinstance(v, (list, tuple)) and len(v) == 3:
                flat.update({f"{k}_{ax}": float(x) for ax, x in zip("xyz", v, strict=True)})
            elif isinstance(v, (str, int, float, bool)):
                flat[k] = v
        out.add_node(int(n), **flat)
    for u, v, r in g.edges(data="relation"):
        out.add_edge(int(u), int(v), relation=r)
    return out


def export_graphml(g: nx.DiGraph, path: str | Path) -> Path:
    """Write GraphML atomically (``networkx.read_graphml(path, node_type=int)`` reads it)."""
    flat = graphml_graph(g)
    return atomic_write_with(path, lambda tmp: nx.write_graphml(flat, str(tmp)))
