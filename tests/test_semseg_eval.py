"""3D semantic segmentation protocol on a hand-built map and point cloud."""

from __future__ import annotations

import builtins
import math

import numpy as np
import torch

from gsg_core.evaluation import semseg
from gsg_core.gaussians import Gaussians, ObjectTable
from gsg_core.ground_truth import SemanticPoints


class TextEmbedder:
    """Embeds 'an image of X' as the one-hot of X among three names."""

    names = ("cup", "table", "chair")

    def embed_text(self, texts):
        out = np.zeros((len(texts), 3), np.float32)
        for i, t in enumerate(texts):
            out[i, self.names.index(t.removeprefix("an image of "))] = 1
        return out


def scene():
    # Gaussians: background at x=0, object 1 at x=1, object 2 at x=2
    means = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    g = Gaussians(means, torch.zeros(3), torch.zeros(3), torch.zeros(3, 3), torch.zeros(3, 3),
                  torch.tensor([0, 1, 2]))  # fmt: skip
    t = ObjectTable()
    t.new_object(np.array([0.9, 0.1, 0.0], np.float32), "mug")  # feature says cup
    t.new_object(np.array([0.0, 0.2, 0.9], np.float32), "table")  # feature says chair
    classes = ["background", "cup", "table", "chair"]
    # gt: 4 background points near x=0, 3 cup points near x=1, 3 table points near x=2
    pts = np.array([[0, 0, 0.1]] * 4 + [[1, 0, 0.1]] * 3 + [[2, 0, 0.1]] * 3, np.float32)
    labels = np.array([0] * 4 + [1] * 3 + [2] * 3)
    return g, t, SemanticPoints(pts, labels, labels, classes)


def test_classes_by_feature_and_metrics_by_hand() -> None:
    g, t, gt = scene()
    r = semseg.evaluate_semseg(g, t, gt, TextEmbedder())
    assert r["class_method"] == "feature" and r["object_classes"] == {1: "cup", 2: "chair"}
    # background: IoU 1, acc 1; cup: 1, 1; table: 0 TP, 3 FN -> IoU 0, acc 0; chair absent in gt
    assert math.isclose(r["miou"], 2 / 3) and math.isclose(r["macc"], 2 / 3)
    assert math.isclose(r["fmiou"], 0.4 * 1 + 0.3 * 1 + 0.3 * 0)
    nb = r["without_background"]
    assert math.isclose(nb["miou"], 0.5) and nb["n_classes"] == 2


def test_classes_by_label_without_features() -> None:
    g, t, gt = scene()
    t.feature_dim = 0
    r = semseg.evaluate_semseg(g, t, gt, None)
    assert r["class_method"] == "label"
    assert r["object_classes"] == {1: "background", 2: "table"}  # "mug" is no class name
    # cup points -> background: background IoU 4/7, acc 1; cup 0; table 1
    assert math.isclose(r["miou"], (4 / 7 + 0 + 1) / 3)


def test_nearest_without_scipy(monkeypatch) -> None:
    rng = np.random.default_rng(0)
    c = rng.normal(size=(50, 3))
    p = rng.normal(size=(200, 3))
    lab = np.arange(50)
    want = semseg.nearest_labels(p, c, lab)
    real_import = builtins.__import__

    def no_scipy(name, *a, **k):
        if name.startswith("scipy"):
            raise ImportError("no scipy")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_scipy)
    got = semseg.nearest_labels(p, c, lab)
    brute = np.linalg.norm(p[:, None] - c[None], axis=-1).argmin(1)
    np.testing.assert_array_equal(got, brute)
    np.testing.assert_array_equal(want, brute)
