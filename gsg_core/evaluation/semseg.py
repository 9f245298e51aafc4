"""3D semantic segmentation of a map (the DynamicGSG / ConceptGraphs protocol).

1. Every object gets a class: the class whose text embedding of "an image of {class}" is most
   similar (cosine) to the object's feature; with no features (feature_dim 0, or an embedder
   without text embeddings) the class whose name equals the object's label (case, '_' and '-'
   ignored), background when none does. Objects only take non-background classes.
2. Every Gaussian takes its object's class; background Gaussians (object id 0) take class 0.
3. Every ground-truth point takes the class of its nearest Gaussian centre (scipy cKDTree).
4. From the confusion matrix over the classes present in the ground truth: IoU_c = TP/(TP+FP+FN),
   Acc_c = TP/(TP+FN); mIoU and mAcc are their means, F-mIoU weights IoU_c by the class's share
   of ground-truth points. Reported with and without the background class.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gsg_core.errors import ShapeError
from gsg_core.gaussians import Gaussians, ObjectTable
from gsg_core.ground_truth import SemanticPoints
from gsg_core.interfaces import Embedder

PROMPT = "an image of {}"


def _norm_name(s: str) -> str:
    return " ".join(s.lower().replace("_", " ").replace("-", " ").split())


@dataclass
class ClassAssignment:
    """Object id -> class index, and how it was decided ('feature' or 'label')."""

    classes: dict[int, int]
    method: str


def assign_classes(
    objects: ObjectTable, class_names: list[str], embedder: Embedder | None = None
) -> ClassAssignment:
    """Step 1 of the protocol (module docstring)."""
    ids = objects.ids()
    if not ids:
        return ClassAssignment({}, "none")
    use_features = (
        embedder is not None and hasattr(embedder, "embed_text") and objects.feature_dim > 0
        and len(class_names) > 1
    )  # fmt: skip
    if use_features:
        text = np.asarray(embedder.embed_text([PROMPT.format(c) for c in class_names[1:]]),
                          dtype=np.float64)  # fmt: skip
        if text.shape[1] != objects.feature_dim:
            raise ShapeError(f"text embeddings have {text.shape[1]} dims but the map's object "
                             f"features {objects.feature_dim}: use the map's embedder")  # fmt: skip
        text /= np.maximum(np.linalg.norm(text, axis=1, keepdims=True), 1e-12)
        f = objects.feature_matrix(ids).astype(np.float64)
        f /= np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
        best = (f @ text.T).argmax(1) + 1
        return ClassAssignment({i: int(c) for i, c in zip(ids, best, strict=True)}, "feature")
    by_name = {_norm_name(c): k for k, c in enumerate(class_names) if k > 0}
    return ClassAssignment({i: by_name.get(_norm_name(objects[i].label), 0) for i in ids}, "label")


def gaussian_classes(gaussians: Gaussians, classes: dict[int, int]) -> np.ndarray:
    """[N] class index of every Gaussian (objects missing from ``classes`` -> 0)."""
    ids = gaussians.object_ids.cpu().numpy()
    lut_ids = np.array(sorted(classes), dtype=np.int64)
    out = np.zeros(len(ids), dtype=np.int64)
    if len(lut_ids):
        pos = np.searchsorted(lut_ids, ids)
        pos = np.clip(pos, 0, len(lut_ids) - 1)
        hit = lut_ids[pos] == ids
        vals = np.array([classes[i] for i in lut_ids], dtype=np.int64)
        out[hit] = vals[pos[hit]]
    return out


def nearest_labels(points: np.ndarray, centres: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """[M] label of the nearest of ``centres`` [N,3] for every point [M,3] (scipy's cKDTree;
    without scipy, exact brute force with torch.cdist in chunks)."""
    if len(centres) == 0:
        return np.zeros(len(points), dtype=np.int64)
    try:
        from scipy.spatial import cKDTree
    except ImportError:
        import torch

        c = torch.from_numpy(np.ascontiguousarray(centres, dtype=np.float32))
        p = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
        step = max(1, 2_000_000 // max(len(c), 1))
        idx = np.concatenate([torch.cdist(p[i : i + step], c).argmin(1).numpy()
                              for i in range(0, len(p), step)])  # fmt: skip
        return labels[idx]
    _, idx = cKDTree(centres).query(points, k=1)
    return labels[idx]


def confusion_metrics(
    gt: np.ndarray, pred: np.ndarray, n_classes: int, skip: tuple[int, ...] = ()
) -> dict[str, Any]:
    """mIoU, mAcc, F-mIoU over classes present in ``gt`` (minus ``skip``)."""
    cm = np.bincount(gt * n_classes + pred, minlength=n_classes * n_classes).reshape(
        n_classes, n_classes
    )
    present = [c for c in range(n_classes) if cm[c].sum() > 0 and c not in skip]
    if not present:
        return {"miou": None, "macc": None, "fmiou": None, "n_classes": 0}
    tp = np.diag(cm).astype(np.float64)
    gt_n = cm.sum(1).astype(np.float64)
    pred_n = cm.sum(0).astype(np.float64)
    iou = {c: tp[c] / (gt_n[c] + pred_n[c] - tp[c]) for c in present}
    acc = {c: tp[c] / gt_n[c] for c in present}
    w = np.array([gt_n[c] for c in present]) / sum(gt_n[c] for c in present)
    return {
        "miou": float(np.mean(list(iou.values()))),
        "macc": float(np.mean(list(acc.values()))),
        "fmiou": float(np.sum(w * np.array([iou[c] for c in present]))),
        "n_classes": len(present),
        "per_class_iou": {int(c): float(v) for c, v in iou.items()},
        "per_class_acc": {int(c): float(v) for c, v in acc.items()},
    }


def evaluate_semseg(
    gaussians: Gaussians,
    objects: ObjectTable,
    gt: SemanticPoints,
    embedder: Embedder | None = None,
) -> dict[str, Any]:
    """The whole protocol (module docstring) -> metrics as plain data."""
    assign = assign_classes(objects, gt.class_names, embedder)
    g_cls = gaussian_classes(gaussians, assign.classes)
    pred = nearest_labels(gt.points, gaussians.means.detach().cpu().numpy(), g_cls)
    n = len(gt.class_names)
    with_bg = confusion_metrics(gt.labels.astype(np.int64), pred, n)
    no_bg = confusion_metrics(gt.labels.astype(np.int64), pred, n, skip=(0,))
    names = {int(k): gt.class_names[k] for k in range(n)}
    for m in (with_bg, no_bg):
        for key in ("per_class_iou", "per_class_acc"):
            if key in m:
                m[key] = {names[c]: v for c, v in m[key].items()}
    return {
        "miou": with_bg["miou"], "macc": with_bg["macc"], "fmiou": with_bg["fmiou"],
        "with_background": with_bg, "without_background": no_bg,
        "class_method": assign.method, "n_points": int(len(gt.points)),
        "n_gaussians": len(gaussians), "n_objects": len(objects),
        "object_classes": {int(i): gt.class_names[c] for i, c in assign.classes.items()},
    }  # fmt: skip
