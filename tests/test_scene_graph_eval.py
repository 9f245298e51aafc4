"""gsg eval graph (category accuracy, 'on'-edge precision/recall) and gsg bench graph."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scene_graph_scenes import (
    ROOM,
    ROOM_VOCAB,
    WordEmbedder,
    registry_with_test_plugins,
    room_gaussians,
    room_table,
    save_room_map,
)

import gsg_core.registry as registry_mod
from gsg_core.cli.main import main
from gsg_core.evaluation.graph import evaluate_graph
from gsg_core.evaluation.retrieval import match_ground_truth
from gsg_core.graph.retrieval import query_map_from_graph
from gsg_core.graph.scene_graph import GraphConfig, build_scene_graph
from gsg_core.ground_truth import SceneObject


def _gt(offset=100, relabel=None, reparent=None):
    out = {}
    for oid, (label, cat, parts, p) in ROOM.items():
        lo = np.min([a for a, _ in parts], axis=0)
        hi = np.max([b for _, b in parts], axis=0)
        cat = (relabel or {}).get(oid, cat)
        p = (reparent or {}).get(oid, p)
        out[oid + offset] = SceneObject(oid + offset, label, cat, p + offset if p else None,
                                        (lo + hi) / 2, lo, hi)  # fmt: skip
    return out


@pytest.fixture(scope="module")
def qmap():
    table = room_table(embedder=WordEmbedder(ROOM_VOCAB))
    g = build_scene_graph(table, room_gaussians(), GraphConfig())
    return query_map_from_graph(g, {o.id: o.feature for o in table})


def test_perfect_graph(qmap):
    gt = _gt()
    res = evaluate_graph(qmap, gt, match_ground_truth(gt, qmap))
    assert res["category_accuracy"] == 1.0
    e = res["on_edges"]
    assert (e["precision"], e["recall"], e["true_positives"], e["ground_truth"]) == (1.0, 1.0, 6, 6)


def test_errors_are_counted(qmap):
    # ground truth says: the stool is an Asset, the box (17) stands on the table, the cup (10)
    # stands on nothing; the map's graph (unchanged) then has 1 spurious edge and 1 miss
    gt = _gt(relabel={7: "Asset"}, reparent={17: 1, 10: 0})
    res = evaluate_graph(qmap, gt, match_ground_truth(gt, qmap))
    assert res["category_accuracy"] == pytest.approx(15 / 16)
    assert res["category_confusion"]["Asset->Standalone"] == 1
    e = res["on_edges"]
    assert e["spurious"] == [(10, 1)] and e["missed"] == [(17, 1)]
    assert e["precision"] == pytest.approx(5 / 6) and e["recall"] == pytest.approx(5 / 6)
    # an unmatched ground-truth object's relation is a miss (and the map's edge is spurious)
    gt = _gt()
    g13 = gt[113]
    gt[113] = SceneObject(
        113, "cushion", g13.category, g13.parent, g13.center, g13.bbox_min, g13.bbox_max
    )
    res = evaluate_graph(qmap, gt, match_ground_truth(gt, qmap))
    assert res["objects"]["matched"] == 15
    assert res["on_edges"]["recall"] == pytest.approx(5 / 6)
    assert res["on_edges"]["precision"] == pytest.approx(5 / 6)
    # ... while between matched objects every predicted edge is right
    assert res["on_edges"]["precision_matched"] == 1.0


def test_eval_graph_cli(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(registry_mod, "_default", registry_with_test_plugins(ROOM_VOCAB))
    m = save_room_map(tmp_path / "room")
    gt = {str(k): {"label": v.label, "category": v.category, "parent": v.parent,
                   "center": v.center.tolist(), "bbox_min": v.bbox_min.tolist(),
                   "bbox_max": v.bbox_max.tolist()} for k, v in _gt().items()}  # fmt: skip
    (tmp_path / "objects.json").write_text(json.dumps(gt))
    assert main(["eval", "graph", str(m), "--gt", str(tmp_path / "objects.json"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["category_accuracy"] == 1.0 and d["on_edges"]["precision"] == 1.0
    assert d["objects"] == {"ground_truth": 16, "matched": 16, "map": 16}


def test_bench_graph_on_a_small_synthetic_scene():
    from gsg_core.config import load_run_config
    from gsg_core.registry import default_registry

    reg = default_registry()
    if "synthetic" not in reg.names("source") or "label_text" not in reg.names("embedder"):
        pytest.skip("synthetic source or label_text embedder not installed")
    from gsg_core.bench.graph import bench_graph

    cfg = load_run_config(None, ["renderer.type=torch_reference"], registry=reg)
    res = bench_graph(cfg, scenes=1, preset="small", frames=20, modes=("hierarchical",))
    assert res["category_accuracy"] >= 0.95
    assert res["on_edges"]["precision"] >= 0.95 and res["on_edges"]["recall"] >= 0.95
    assert res["retrieval"]["hierarchical"]["by_type"]["hierarchical"]["R@1"] >= 0.9
