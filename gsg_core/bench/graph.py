"""Scene-graph and retrieval benchmark on built-in synthetic scenes with an oracle map.

For each scene the "map" is the scene's ground truth observed by its trajectory: one Gaussian per
labelled surface point (``gt/semantic_points``, only what the camera saw), objects with their true
label and the configured embedder's feature of it. What is measured is this issue's part alone:
the classifier (category accuracy), the support rule ('on'-edge precision/recall, from the
points, not from the true boxes), and the retrieval modes (R@k on the scene's descriptive
queries, ``gsg_core.ground_truth.make_queries``). ``gsg eval graph`` / ``gsg eval retrieval``
measure the same on a map that ``gsg run`` built.
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import torch

from gsg_core.config import RunConfig, from_dict
from gsg_core.evaluation.graph import evaluate_graph
from gsg_core.evaluation.retrieval import QuerySpec, evaluate_retrieval
from gsg_core.gaussians import Gaussians, MapObject, ObjectTable
from gsg_core.graph.classify import classify_objects
from gsg_core.graph.retrieval import MODES, query_map_from_graph
from gsg_core.graph.scene_graph import build_scene_graph
from gsg_core.ground_truth import SceneGroundTruth, make_queries
from gsg_core.interfaces import Embedder
from gsg_core.pipeline import build_one
from gsg_core.registry import Registry, default_registry


def seen_only(gt: SceneGroundTruth) -> SceneGroundTruth:
    """The ground truth restricted to objects with at least one observed surface point (a map
    cannot hold an object its trajectory never saw)."""
    if gt.semantic is None:
        raise ValueError("the scene's ground truth has no semantic points")
    seen = set(np.unique(np.asarray(gt.semantic.object_ids)).tolist()) - {0}
    objs = [o for o in gt.objects if o.id in seen]
    sup = [r for r in gt.support if r.child in seen and r.parent in seen]
    return SceneGroundTruth(objs, sup, gt.semantic, gt.changes)


def oracle_map(gt: SceneGroundTruth, embedder: Embedder) -> tuple[ObjectTable, Gaussians]:
    """Objects (true labels, embedded; no category yet) and one Gaussian per surface point.
    ``gt`` should be :func:`seen_only`'s."""
    if gt.semantic is None:
        raise ValueError("the scene's ground truth has no semantic points")
    pts = torch.as_tensor(np.asarray(gt.semantic.points, dtype=np.float32))
    ids = torch.as_tensor(np.asarray(gt.semantic.object_ids, dtype=np.int64))
    n = len(pts)
    gauss = Gaussians(pts, torch.full((n,), -4.0), torch.zeros(n), torch.full((n, 3), 0.5),
                      torch.zeros(n, 3), ids)  # fmt: skip
    table = ObjectTable(feature_dim=int(embedder.dim))
    feats = embedder.embed_text([o.label for o in gt.objects])
    for o, f in zip(gt.objects, feats, strict=True):
        table.objects[o.id] = MapObject(o.id, f.astype(np.float32), 1, Counter({o.label: 1}))
    table.next_id = max(table.ids(), default=0) + 1
    return table, gauss


def bench_graph(
    config: RunConfig,
    scenes: int = 10,
    preset: str = "medium",
    seed: int = 0,
    frames: int = 80,
    modes: tuple[str, ...] = MODES,
    registry: Registry | None = None,
) -> dict:
    """Run the oracle-map benchmark over ``scenes`` seeds; per-scene and pooled numbers."""
    reg = registry or default_registry()
    embedder = build_one(config, "embedder", reg)
    llm = build_one(config, "llm", reg)
    spec = reg.get("source", "synthetic")
    per_scene, pooled = [], Counter()
    recall: dict = {}
    for s in range(seed, seed + scenes):
        t0 = time.perf_counter()
        src_cfg = from_dict(spec.config_cls, {"preset": preset, "seed": s, "frames": frames},
                            "bench graph: source")  # fmt: skip
        full = reg.create("source", "synthetic", src_cfg).ground_truth()
        gt = seen_only(full)
        pooled["unseen"] += len(full.objects) - len(gt.objects)
        table, gauss = oracle_map(gt, embedder)
        classify_objects(table, llm)
        g = build_scene_graph(table, gauss, config.graph)
        qm = query_map_from_graph(g, {o.id: o.feature for o in table}, f"synthetic seed {s}")
        gobj = gt.by_id()
        ev = evaluate_graph(qm, gobj, {i: i for i in gobj})
        queries = [QuerySpec(q.query, q.type, tuple(q.targets), k)
                   for k, q in enumerate(make_queries(gt), 1)]  # fmt: skip
        rr = evaluate_retrieval(qm, queries, list(modes), embedder, llm, config.graph.retrieval)
        pooled["objects"] += len(gobj)
        pooled["category_correct"] += round(ev["category_accuracy"] * len(gobj))
        pooled["tp"] += ev["on_edges"]["true_positives"]
        pooled["predicted"] += ev["on_edges"]["predicted"]
        pooled["true"] += ev["on_edges"]["ground_truth"]
        for mode, r in rr["modes"].items():
            if "unavailable" in r:
                recall[mode] = {"unavailable": r["unavailable"]}
                continue
            m = recall.setdefault(mode, {"by_type": {}, "latency_ms_max": 0.0})
            m["latency_ms_max"] = max(m["latency_ms_max"], r["latency_ms"]["max"] or 0.0)
            for t, v in r["by_type"].items():
                acc = m["by_type"].setdefault(t, Counter())
                acc["n"] += v["n"]
                for k in rr["ks"]:
                    acc[f"R@{k}"] += v[f"R@{k}"] * v["n"]
        per_scene.append({
            "seed": s, "objects": len(gobj), "unseen_objects": len(full.objects) - len(gobj), "category_accuracy": ev["category_accuracy"],
            "on_precision": ev["on_edges"]["precision"], "on_recall": ev["on_edges"]["recall"],
            "missed": ev["on_edges"]["missed"], "spurious": ev["on_edges"]["spurious"],
            "wrong_categories": {k: v for k, v in ev["category_confusion"].items()
                                 if k.split("->")[0] != k.split("->")[1]},
            "hierarchical_R@1": rr["modes"].get("hierarchical", {}).get("by_type", {})
            .get("hierarchical", {}).get("R@1"),
            "semantic_R@1_on_hierarchical_queries": rr["modes"].get("semantic", {})
            .get("by_type", {}).get("hierarchical", {}).get("R@1"),
            "seconds": time.perf_counter() - t0,
        })  # fmt: skip
    for m in recall.values():
        for t, acc in m.get("by_type", {}).items():
            n = acc["n"]
            m["by_type"][t] = {"n": n, **{k: acc[k] / n for k in acc if k != "n"}}
    return {
        "scenes": scenes,
        "preset": preset,
        "embedder": config.embedder.type,
        "llm": config.llm.type,
        "objects": pooled["objects"],
        "unseen_objects_left_out": pooled["unseen"],
        "category_accuracy": pooled["category_correct"] / max(pooled["objects"], 1),
        "on_edges": {
            "precision": pooled["tp"] / max(pooled["predicted"], 1),
            "recall": pooled["tp"] / max(pooled["true"], 1),
            "predicted": pooled["predicted"],
            "ground_truth": pooled["true"],
        },
        "retrieval": recall,
        "per_scene": per_scene,
    }
