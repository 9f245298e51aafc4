"""The offline label_text embedder: determinism, related labels, text/detection consistency."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from gsg_core.errors import ConfigError
from gsg_core.registry import default_registry
from gsg_core.types import Camera, Detection, Frame
from gsg_plugins.detectors.label_text import (
    LabelTextConfig,
    LabelTextEmbedder,
    content_words,
    singular,
    text_feature,
)


def _frame() -> Frame:
    cam = Camera(50.0, 50.0, 16.0, 12.0, 32, 24)
    return Frame(0, 0.0, np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32), np.float32), cam)


def test_registered_and_built_through_registry():
    emb = default_registry().create("embedder", "label_text", LabelTextConfig(dim=64))
    assert emb.dim == 64
    assert emb.embed_text(["cup"]).shape == (1, 64)


def test_related_labels_share_features():
    cfg = LabelTextConfig()

    def cos(a, b):
        return float(text_feature(a, cfg) @ text_feature(b, cfg))

    assert cos("coffee table", "table") > 0.7
    assert cos("floor lamp", "lamp") > 0.7
    assert cos("Cups", "cup") == pytest.approx(1.0, abs=1e-6)
    assert cos("an image of a cup", "cup") == pytest.approx(1.0, abs=1e-6)
    assert cos("bookshelf", "book shelf") > 0.02  # letters only: weakly related
    assert abs(cos("cup", "sofa")) < 0.15
    assert abs(cos("bottle", "window")) < 0.15
    labels = "table desk cabinet sofa bed shelf counter book cup bottle bowl laptop pillow".split()
    feats = np.stack([text_feature(w, cfg) for w in labels])
    sims = np.abs(feats @ feats.T)[np.triu_indices(len(labels), 1)]
    assert sims.max() < 0.35 and np.median(sims) < 0.05  # hash collisions stay small
    assert cos("coffee table", "table") > cos("coffee table", "coffee mug")


def test_features_are_normalised_float32_and_stable():
    cfg = LabelTextConfig(dim=128)
    for t in ["cup", "coffee table", "", "the of a", "x"]:
        f = text_feature(t, cfg)
        assert f.dtype == np.float32 and f.shape == (128,)
        assert np.linalg.norm(f) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_array_equal(text_feature("", cfg), text_feature("the", cfg))


def test_independent_of_python_hash_seed():
    code = (
        "from gsg_plugins.detectors.label_text import text_feature, LabelTextConfig;"
        "print(text_feature('coffee table', LabelTextConfig()).tobytes().hex())"
    )
    outs = set()
    for seed in ("1", "12345"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
        outs.add(r.stdout.strip())
    assert outs == {text_feature("coffee table", LabelTextConfig()).tobytes().hex()}


def test_text_and_detection_features_agree():
    emb = LabelTextEmbedder(LabelTextConfig())
    dets = [
        Detection(box=np.array([0, 0, 4, 4]), label=lab, score=1.0)
        for lab in ["cup", "sofa", "cup"]
    ]
    emb.embed_detections(_frame(), dets)
    q = emb.embed_text(["cup", "sofa"])
    np.testing.assert_array_equal(dets[0].feature, q[0])
    np.testing.assert_array_equal(dets[1].feature, q[1])
    dets[0].feature[:] = 0  # features are copies, not views of the cache
    np.testing.assert_array_equal(dets[2].feature, q[0])
    # a semantic query ranks the right label first
    scores = np.stack([d.feature for d in dets[1:]]) @ emb.embed_text(["the cups"])[0]
    assert np.argmax(scores) == 1
    assert emb.embed_text([]).shape == (0, 1024)
    with pytest.raises(ConfigError):
        emb.embed_text("cup")


def test_words_and_plurals():
    assert content_words("An image of a Coffee_Table") == ["coffee", "table"]
    assert [singular(w) for w in ["boxes", "batteries", "glass", "bus", "cups", "tv"]] == [
        "box",
        "battery",
        "glass",
        "bus",
        "cup",
        "tv",
    ]
    with pytest.raises(ValueError):
        LabelTextConfig(dim=4)
