"""Scene graph: support edges on a hand-built room, update functions, node-link and GraphML files."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest
from scene_graph_scenes import ROOM, room_gaussians, room_table, true_on_edges

from gsg_core.errors import MapFormatError
from gsg_core.graph.scene_graph import (
    IN,
    ON,
    ROOM_ID,
    GraphConfig,
    ObjectNode,
    add_object,
    build_graph,
    build_scene_graph,
    children,
    export_graphml,
    graph_to_dict,
    load_graph,
    node,
    on_edges,
    parent,
    reevaluate_edges,
    remove_object,
    save_graph,
    support_parent,
    update_object,
)


@pytest.fixture(scope="module")
def graph() -> nx.DiGraph:
    return build_scene_graph(room_table(), room_gaussians(), GraphConfig())


def _precision_recall(pred: set, true: set) -> tuple[float, float]:
    tp = len(pred & true)
    return tp / max(len(pred), 1), tp / max(len(true), 1)


def test_on_edges_match_the_true_support_relations(graph):
    pred, true = on_edges(graph), true_on_edges()
    assert _precision_recall(pred, true) == (1.0, 1.0), (sorted(pred), sorted(true))
    # every object has exactly one parent; Assets and Standalones hang from the room ("in")
    for oid, (_, cat, _, p) in ROOM.items():
        assert graph.out_degree(oid) == 1
        assert parent(graph, oid) == p
        rel = graph.edges[oid, parent(graph, oid)]["relation"]
        assert rel == (ON if p else IN)
        if cat != "Ordinary":
            assert p == ROOM_ID
    assert children(graph, 1) == [10, 11]
    assert parent(graph, ROOM_ID) is None


def test_node_attributes_come_from_the_gaussians(graph):
    n = node(graph, 1)
    assert (n.label, n.category, n.n_gaussians) == ("table", "Asset", 300)
    # 2..98 percentile box of uniform points inside [0,1]x[0,1]x[0,0.75]
    assert np.all(n.bbox_min >= 0.0) and np.all(n.bbox_min < 0.05)
    assert np.all(n.bbox_max <= [1.0, 1.0, 0.75]) and np.all(n.bbox_max > [0.95, 0.95, 0.7])
    g = room_gaussians()
    pts = g.means[g.object_ids == 1].double().numpy()
    # the centre is the box's middle
    box = np.percentile(pts, [2.0, 98.0], axis=0)
    assert np.allclose(n.center, box.mean(0)) and np.allclose(
        n.center, [0.5, 0.5, 0.375], atol=0.06
    )
    assert np.allclose(n.bbox_max, np.percentile(pts, 98.0, axis=0))
    assert graph.nodes[ROOM_ID]["kind"] == "room"


def test_box_top_only_misses_the_pillow_on_the_sofa_seat():
    """Without the local support surface the sofa's backrest hides its seat: the pillow on the
    seat lies 0.3 m below the sofa's box top, so it hangs from the room."""
    g = build_scene_graph(room_table(), room_gaussians(), GraphConfig(local_support=False))
    assert parent(g, 13) == ROOM_ID
    assert on_edges(g) == true_on_edges() - {(13, 3)}


def _box(oid, label, cat, lo, hi) -> ObjectNode:
    lo, hi = np.array(lo, float), np.array(hi, float)
    return ObjectNode(oid, label, cat, (lo + hi) / 2, lo, hi, 10)


def test_nearest_asset_below_wins_and_the_band_limits():
    cfg = GraphConfig(on_height_band=0.3)
    low = _box(1, "table", "Asset", (0, 0, 0), (1, 1, 0.5))
    high = _box(2, "counter", "Asset", (0, 0, 0), (1, 1, 0.9))
    cup = _box(3, "cup", "Ordinary", (0.4, 0.4, 0.9), (0.5, 0.5, 1.0))  # centre z 0.95
    assert support_parent(cup, [low, high], cfg) == 2
    assert support_parent(cup, [low], cfg) is None  # 0.45 above the table: outside the band
    assert support_parent(cup, [low], GraphConfig(on_height_band=0.5)) == 1
    # outside the footprint (beyond the margin) -> no support
    off = _box(4, "cup", "Ordinary", (1.05, 0.4, 0.5), (1.1, 0.5, 0.6))
    assert support_parent(off, [low], cfg) is None
    assert support_parent(off, [low], GraphConfig(footprint_margin=0.1)) == 1
    # a centre slightly below the top (noisy box) counts; far below does not
    sunk = _box(5, "book", "Ordinary", (0.4, 0.4, 0.44), (0.5, 0.5, 0.52))  # centre 0.48
    assert support_parent(sunk, [low], cfg) == 1
    inside = _box(6, "book", "Ordinary", (0.4, 0.4, 0.2), (0.5, 0.5, 0.3))
    assert support_parent(inside, [low], cfg) is None


def test_add_update_remove():
    cfg = GraphConfig()
    g = build_graph(
        [
            _box(1, "table", "Asset", (0, 0, 0), (1, 1, 0.7)),
            _box(2, "cup", "Ordinary", (0.4, 0.4, 0.7), (0.5, 0.5, 0.8)),
            _box(3, "book", "Ordinary", (2.4, 0.4, 0.5), (2.6, 0.6, 0.55)),
        ],
        cfg,
    )
    assert on_edges(g) == {(2, 1)} and parent(g, 3) == ROOM_ID
    # a new asset under the book picks it up
    add_object(g, _box(4, "desk", "Asset", (2, 0, 0), (3, 1, 0.5)), cfg)
    assert on_edges(g) == {(2, 1), (3, 4)}
    with pytest.raises(KeyError):
        add_object(g, _box(4, "desk", "Asset", (2, 0, 0), (3, 1, 0.5)), cfg)
    # the cup moves to the desk
    update_object(g, _box(2, "cup", "Ordinary", (2.1, 0.1, 0.5), (2.2, 0.2, 0.6)), cfg)
    assert on_edges(g) == {(2, 4), (3, 4)}
    # the desk moves away from under both: they hang from the room
    update_object(g, _box(4, "desk", "Asset", (5, 5, 0), (6, 6, 0.5)), cfg)
    assert on_edges(g) == set() and parent(g, 2) == parent(g, 3) == ROOM_ID
    update_object(g, _box(4, "desk", "Asset", (2, 0, 0), (3, 1, 0.5)), cfg)
    # removing an Ordinary removes its node and edge only
    assert remove_object(g, 3, cfg) == [3]
    assert 3 not in g and set(g.nodes) == {0, 1, 2, 4}
    # removing an Asset removes what is on it, except children still observed
    add_object(g, _box(5, "laptop", "Ordinary", (2.5, 0.5, 0.5), (2.7, 0.7, 0.52)), cfg)
    assert children(g, 4) == [2, 5]
    assert remove_object(g, 4, cfg, keep_children=[5]) == [4, 2]
    assert set(g.nodes) == {0, 1, 5} and parent(g, 5) == ROOM_ID
    assert g.edges[5, ROOM_ID]["relation"] == IN
    with pytest.raises(KeyError):
        remove_object(g, 99, cfg)


def test_reevaluate_is_idempotent(graph):
    g = graph.copy()
    reevaluate_edges(g, GraphConfig(local_support=False), ids=[10, 11, 12])
    assert on_edges(g) == on_edges(graph)


def test_node_link_round_trip(graph, tmp_path):
    p = save_graph(graph, tmp_path / "scene_graph.json")
    g2 = load_graph(p)
    assert set(g2.nodes) == set(graph.nodes)
    assert sorted(g2.edges(data="relation")) == sorted(graph.edges(data="relation"))
    for n in graph.nodes:
        assert g2.nodes[n] == graph.nodes[n]
    # networkx reads the same file as an ordinary node-link graph
    data = json.loads(p.read_text())
    g3 = nx.node_link_graph(data, edges="links")
    assert set(g3.edges) == set(graph.edges) and g3.is_directed()
    assert graph_to_dict(g2) == data


def test_load_rejects_broken_graphs(graph, tmp_path):
    good = graph_to_dict(graph)
    cases = {
        "version": lambda d: d["graph"].update(version=99),
        "room": lambda d: d.update(
            nodes=[n for n in d["nodes"] if n["id"] != 0],
            links=[e for e in d["links"] if e["target"] != 0],
        ),
        "parents": lambda d: d["links"].append({"source": 10, "target": 2, "relation": "on"}),
        "unknown": lambda d: d["links"].append({"source": 10, "target": 77, "relation": "on"}),
    }
    for what, breaker in cases.items():
        d = json.loads(json.dumps(good))
        breaker(d)
        p = tmp_path / f"{what}.json"
        p.write_text(json.dumps(d))
        with pytest.raises(MapFormatError):
            load_graph(p)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(MapFormatError, match="bad.json"):
        load_graph(tmp_path / "bad.json")


def test_graphml_export_is_readable_by_networkx(graph, tmp_path):
    p = export_graphml(graph, tmp_path / "g.graphml")
    g = nx.read_graphml(p, node_type=int)
    assert set(g.nodes) == set(graph.nodes)
    assert {(u, v, r) for u, v, r in g.edges(data="relation")} == set(graph.edges(data="relation"))
    assert g.nodes[13]["label"] == "pillow" and g.nodes[13]["category"] == "Ordinary"
    assert g.nodes[1]["center_z"] == pytest.approx(graph.nodes[1]["center"][2])
    assert g.nodes[0]["kind"] == "room"


def test_object_without_gaussians_hangs_from_the_room(tmp_path):
    table = room_table()
    gauss = room_gaussians()
    keep = gauss.object_ids != 10
    g = build_scene_graph(table, gauss.select(keep), GraphConfig())
    assert parent(g, 10) == ROOM_ID and g.nodes[10]["center"] is None
    g2 = load_graph(save_graph(g, tmp_path / "g.json"))
    assert np.all(np.isnan(node(g2, 10).center))


def test_object_node_and_add_after_a_change():
    """The dynamic-update path: a new object appears on the bed and gets its edge."""
    from collections import Counter

    import torch

    from gsg_core.gaussians import MapObject
    from gsg_core.graph.scene_graph import nodes_from_table, object_node

    table, gauss = room_table(), room_gaussians()
    _, points = nodes_from_table(table, gauss)
    g = build_scene_graph(table, gauss, GraphConfig())
    rng = np.random.default_rng(1)
    pts = rng.uniform((4.5, 3.0, 0.55), (4.7, 3.2, 0.65), size=(50, 3))
    new = gauss.cat(type(gauss)(
        torch.tensor(pts, dtype=torch.float32), torch.full((50,), -4.0), torch.zeros(50),
        torch.full((50, 3), 0.5), torch.zeros(50, 3), torch.full((50,), 30, dtype=torch.int64)))  # fmt: skip
    obj = MapObject(
        30, np.zeros(table.feature_dim, np.float32), 1, Counter({"book": 1}), "Ordinary"
    )
    n, p = object_node(obj, new)
    mid = np.percentile(pts, [2.0, 98.0], axis=0).mean(0)
    assert n.n_gaussians == 50 and np.allclose(n.center, mid) and p.shape == (50, 3)
    add_object(g, n, GraphConfig(), {**points, 30: p})
    assert parent(g, 30) == 4 and g.edges[30, 4]["relation"] == ON
