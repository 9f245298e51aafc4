"""gsg query / gsg eval retrieval / gsg export graph on a map written in format v1."""

from __future__ import annotations

import json

import networkx as nx
import pytest
from scene_graph_scenes import ROOM, ROOM_VOCAB, registry_with_test_plugins, save_room_map

import gsg_core.registry as registry_mod
from gsg_core.cli.main import main


@pytest.fixture(scope="module")
def room_map(tmp_path_factory):
    return save_room_map(tmp_path_factory.mktemp("maps") / "room")


@pytest.fixture
def gsg(monkeypatch, capsys):
    """Run the CLI with the test plugins installed; returns (exit code, stdout, stderr)."""
    monkeypatch.setattr(registry_mod, "_default", registry_with_test_plugins(ROOM_VOCAB))

    def call(*argv):
        rc = main([str(a) for a in argv])
        out = capsys.readouterr()
        return rc, out.out, out.err

    return call


def test_query_json(gsg, room_map):
    rc, out, err = gsg("query", room_map, "the pillow on the sofa", "--json", "--top-k", 2)
    assert rc == 0, err
    d = json.loads(out)
    assert [r["id"] for r in d["results"]][0] == 13 and len(d["results"]) == 2
    r = d["results"][0]
    assert (r["label"], r["category"], r["parent"]) == ("pillow", "Ordinary", 3)
    assert len(r["center"]) == 3 and len(r["bbox"]["min"]) == 3 and isinstance(r["score"], float)


def test_query_text_and_modes(gsg, room_map):
    rc, out, _ = gsg("query", room_map, "the pillow on the bed")
    assert rc == 0 and out.splitlines()[1].startswith("1. pillow #14 (Ordinary) on bed #4")
    rc, out, _ = gsg("query", room_map, "laptop", "--mode", "semantic", "--json")
    assert json.loads(out)["results"][0]["id"] == 12
    rc, _, err = gsg("query", room_map, "x", "--mode", "llm")
    assert rc == 1 and "cannot choose objects" in err


def test_query_llm_mode_with_the_mock_through_config(gsg, room_map):
    rc, out, err = gsg(
        "query", room_map, "The pillow on the sofa", "--mode", "llm", "--json",
        "--set", "llm.type=mock", "--set", 'llm.choices={"the pillow on the sofa": [13]}',
    )  # fmt: skip
    assert rc == 0, err
    assert [r["id"] for r in json.loads(out)["results"]] == [13]


def test_query_errors(gsg, room_map, tmp_path):
    rc, _, err = gsg("query", tmp_path / "nope", "cup")
    assert rc == 1 and "nope" in err
    rc, _, err = gsg("query", room_map, "cup", "--top-k", 0)
    assert rc == 2 and "--top-k" in err
    rc, _, err = gsg("query", room_map, "cup", "--set", "embedder.type=label_text")
    assert rc == 1 and "embedder the map was built with" in err


def test_eval_retrieval(gsg, room_map, tmp_path):
    q = tmp_path / "queries.jsonl"
    lines = [
        {"query": "the pillow on the sofa", "type": "on", "targets": [13]},
        {"query": "the pillow on the bed", "type": "on", "targets": [14]},
        {"query": "the cup on the table", "type": "on", "targets": [10]},
        {"query": "shelf", "type": "single", "targets": ["shelf"]},
    ]
    q.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    rc, out, err = gsg("eval", "retrieval", room_map, "--queries", q, "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["modes"]["hierarchical"]["by_type"]["on"] == {
        "n": 3,
        "R@1": 1.0,
        "R@2": 1.0,
        "R@3": 1.0,
    }
    assert d["modes"]["semantic"]["by_type"]["single"]["R@1"] == 1.0
    assert d["modes"]["semantic"]["by_type"]["on"]["R@1"] < 1.0
    assert "unavailable" in d["modes"]["llm"]
    # a file without "kind": every query is descriptive
    assert list(d["modes"]["hierarchical"]["by_kind"]) == ["descriptive"]
    assert d["modes"]["hierarchical"]["by_kind"]["descriptive"]["n"] == 4
    assert d["chance"]["by_kind"]["descriptive"]["R@1"] == pytest.approx(1 / len(ROOM))
    # ground-truth ids through --gt
    gt = {str(i + 500): {"label": lb, "category": c, "parent": None,
                         "center": [(a + b) / 2 for a, b in zip(parts[0][0], parts[0][1], strict=True)],
                         "bbox_min": list(parts[0][0]), "bbox_max": list(parts[-1][1])}
          for i, (lb, c, parts, _) in ROOM.items()}  # fmt: skip
    gtp = tmp_path / "objects.json"
    gtp.write_text(json.dumps(gt))
    q.write_text(json.dumps({"query": "a pillow on the sofa", "type": "on", "targets": [513]}))
    rc, out, err = gsg("eval", "retrieval", room_map, "--queries", q, "--gt", gtp,
                       "--modes", "hierarchical", "--json")  # fmt: skip
    assert rc == 0, err
    d = json.loads(out)
    assert d["modes"]["hierarchical"]["all"]["R@1"] == 1.0
    assert d["ground_truth_objects_matched"] == f"{len(ROOM)}/{len(ROOM)}"


def test_eval_retrieval_per_kind(gsg, room_map, tmp_path):
    q = tmp_path / "queries.jsonl"
    lines = [
        {"query": "the pillow on the sofa", "type": "hierarchical", "targets": [13]},
        {"query": "something to sit on", "type": "simple", "kind": "affordance",
         "targets": [3, 7]},
        {"query": "something to read", "type": "simple", "kind": "affordance", "targets": [11]},
        {"query": "something to sit on other than a stool", "type": "simple", "kind": "negation",
         "targets": [3]},
    ]  # fmt: skip
    q.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    rc, out, err = gsg("eval", "retrieval", room_map, "--queries", q, "--json",
                       "--modes", "semantic,hierarchical")  # fmt: skip
    assert rc == 0, err
    d = json.loads(out)
    h = d["modes"]["hierarchical"]
    assert list(h["by_kind"]) == ["descriptive", "affordance", "negation"]
    assert h["by_kind"]["affordance"] == {"n": 2, "R@1": 1.0, "R@2": 1.0, "R@3": 1.0}
    assert h["by_kind"]["negation"]["R@1"] == 1.0
    assert d["modes"]["semantic"]["by_kind"]["affordance"]["R@1"] < 1.0
    n = len(ROOM)
    assert d["chance"]["by_kind"]["affordance"]["R@1"] == pytest.approx((2 / n + 1 / n) / 2)
    assert d["chance"]["all"]["n"] == 4 and d["located_objects"] == n
    rc, out, err = gsg("eval", "retrieval", room_map, "--queries", q,
                       "--modes", "semantic,hierarchical")  # fmt: skip
    assert rc == 0, err
    head = out.splitlines()[1]
    assert "descriptive (n=1)" in head and "affordance (n=2)" in head and "negation (n=1)" in head
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines()[3:6]}
    assert set(rows) == {"semantic", "hierarchical", "chance"}
    assert rows["hierarchical"][3:6] == ["1.00", "1.00", "1.00"]  # affordance R@1..3
    assert float(rows["chance"][0]) == pytest.approx(1 / n, abs=0.005)


def test_export_graph(gsg, room_map, tmp_path):
    rc, out, err = gsg("export", "graph", room_map, "--out", tmp_path / "g.graphml", "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["on_edges"] == 6 and d["objects"] == len(ROOM)
    g = nx.read_graphml(tmp_path / "g.graphml", node_type=int)
    assert g.edges[13, 3]["relation"] == "on"
    rc, out, _ = gsg("export", "graph", room_map, "--out", tmp_path / "g.json")
    assert rc == 0 and json.loads((tmp_path / "g.json").read_text())["graph"]["version"] == 1


def test_render_graph_png(room_map, tmp_path):
    import cv2

    from gsg_core.graph.graph_plot import FILL, render_graph_png

    p = render_graph_png(room_map, tmp_path / "g.png")
    img = cv2.imread(str(p))
    assert img is not None and img.shape[0] > 400 and img.shape[1] > 1000
    # every category's fill colour appears (assets, standalone and ordinary boxes are drawn)
    for color in FILL.values():
        assert (img == color).all(axis=2).sum() > 50
    render_graph_png(room_map / "scene_graph.json", tmp_path / "g2.png")
    assert cv2.imread(str(tmp_path / "g2.png")).shape == img.shape
