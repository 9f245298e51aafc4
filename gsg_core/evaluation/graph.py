"""Scene-graph evaluation against ground truth: category accuracy and 'on'-edge precision/recall.

Ground-truth objects (``instances/objects.json``) are matched to map objects first
(:func:`gsg_core.evaluation.retrieval.match_ground_truth`: same label, centre inside the grown
ground-truth box). Category accuracy is over the matched ground-truth objects. An 'on' edge is
a true positive when both ends match a ground-truth support relation; every predicted edge
counts for ``precision`` (an edge of a duplicate or spurious object is a false positive),
``precision_matched`` counts only edges between matched objects (it separates the support rule
from the map's fragmentation), and every ground-truth relation counts for recall (an unmatched
object's relation is a miss).
"""

from __future__ import annotations

from collections import Counter

from gsg_core.graph.retrieval import QueryMap
from gsg_core.graph.scene_graph import on_edges
from gsg_core.ground_truth import SceneObject


def evaluate_graph(qm: QueryMap, gt: dict[int, SceneObject], match: dict[int, int]) -> dict:
    """Category accuracy and on-edge precision/recall (see the module docstring)."""
    cats = dict(zip((int(i) for i in qm.ids), qm.categories, strict=True))
    confusion: Counter = Counter()
    correct = 0
    for gid, mid in match.items():
        want, got = gt[gid].category, cats.get(mid)
        confusion[f"{want}->{got}"] += 1
        correct += want == got
    true = {(match[g.id], match[g.parent]) for g in gt.values()
            if g.parent is not None and g.id in match and g.parent in match}  # fmt: skip
    n_true = sum(1 for g in gt.values() if g.parent is not None)
    pred = on_edges(qm.graph)
    tp = len(pred & true)
    matched = set(match.values())
    pred_matched = {e for e in pred if e[0] in matched and e[1] in matched}
    return {
        "objects": {"ground_truth": len(gt), "matched": len(match), "map": len(qm)},
        "category_accuracy": correct / len(match) if match else None,
        "category_confusion": dict(sorted(confusion.items())),
        "on_edges": {
            "precision": tp / len(pred) if pred else None,
            "recall": tp / n_true if n_true else None,
            "precision_matched": tp / len(pred_matched) if pred_matched else None,
            "predicted_between_matched": len(pred_matched),
            "true_positives": tp,
            "predicted": len(pred),
            "ground_truth": n_true,
            "missed": sorted(true - pred),
            "spurious": sorted(pred - true),
        },
    }
