"""The full chain yolo_world -> sam -> mask cleaning -> clip (and label_text) on one hand-built
frame, with the tiny models."""

from __future__ import annotations

import numpy as np
import pytest
from perception_fakes import build_sam, build_tiny_clip, build_yolo_world, synthetic_rgb

from gsg_core.bench.perception import bench_perception, detection_rows, run_chain
from gsg_core.mapping.masks import MaskCleanConfig
from gsg_core.pipeline import Perception
from gsg_core.types import Camera, Frame, PoseSource

pytest.importorskip("onnxruntime")
pytest.importorskip("open_clip")

from gsg_plugins.detectors.clip_embedder import ClipConfig, ClipEmbedder, masked_crop  # noqa: E402
from gsg_plugins.detectors.label_text import LabelTextConfig, LabelTextEmbedder  # noqa: E402
from gsg_plugins.detectors.sam import SamConfig, SamSegmenter  # noqa: E402
from gsg_plugins.detectors.yolo_world import YoloWorldConfig, YoloWorldDetector  # noqa: E402

RECT = (30, 10, 80, 60)  # the bright object; the fake's fixed "table" box overlaps its top-left


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("chain")
    yw = build_yolo_world(d / "yw.onnx", ["cup", "table"])
    enc, dec = build_sam(d / "sam", "sam")
    cfg_json, ckpt = build_tiny_clip(d / "clip")
    det = YoloWorldDetector(YoloWorldConfig(model=yw))
    seg = SamSegmenter(SamConfig(encoder=enc, decoder=dec))
    emb = ClipEmbedder(
        ClipConfig(
            model_name=cfg_json.stem, pretrained=str(ckpt), model_config=cfg_json, device="cpu"
        )
    )
    return det, seg, emb


def _frame() -> Frame:
    rgb = synthetic_rgb(120, 160, RECT)
    depth = np.full((120, 160), 2.0, np.float32)
    cam = Camera(120.0, 120.0, 80.0, 60.0, 160, 120)
    return Frame(3, 0.1, rgb, depth, cam, pose=np.eye(4), pose_source=PoseSource.GROUND_TRUTH)


def _rect_mask():
    m = np.zeros((120, 160), bool)
    m[RECT[1] : RECT[3], RECT[0] : RECT[2]] = True
    return m


def test_chain_detector_segmenter_clean_embedder(models):
    det, seg, emb = models
    frame = _frame()
    res = run_chain(Perception(det, seg, emb), frame, MaskCleanConfig())
    dets = res.detections
    assert sorted(d.label for d in dets) == ["cup", "table"]
    cup = next(d for d in dets if d.label == "cup")
    table = next(d for d in dets if d.label == "table")
    # the table box covers the object's top-left corner: SAM gives it that part; the smaller mask
    # wins the shared pixels, so the cup keeps the rest and the two never overlap
    assert not (cup.mask & table.mask).any()
    union = cup.mask | table.mask
    rect = _rect_mask()
    assert np.count_nonzero(union & rect) / np.count_nonzero(union | rect) > 0.9
    assert np.count_nonzero(table.mask) < np.count_nonzero(cup.mask)
    # boxes were refit to the cleaned masks
    ys, xs = np.nonzero(cup.mask)
    np.testing.assert_array_equal(cup.box, [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
    # features: normalised, and exactly the embedder's feature of the cleaned masked crop
    for d in dets:
        assert d.feature.shape == (emb.dim,)
        assert np.linalg.norm(d.feature) == pytest.approx(1.0, abs=1e-5)
        crop = masked_crop(frame.rgb, d.box, d.mask, 0.1, "mean", emb.fill)
        np.testing.assert_allclose(d.feature, emb.embed_crops([crop])[0], atol=1e-6)
    assert set(res.times_ms) == {"detector", "segmenter", "masks", "embedder", "total"}
    assert res.times_ms["total"] >= res.times_ms["segmenter"] > 0
    rows = detection_rows(dets)
    assert all(
        r["mask_area"] > 0 and r["feature_norm"] == pytest.approx(1.0, abs=1e-5) for r in rows
    )


def test_chain_with_label_text_and_bench(models):
    det, seg, _ = models
    lt = LabelTextEmbedder(LabelTextConfig())
    frames = [_frame() for _ in range(3)]
    res = run_chain(Perception(det, seg, lt), frames[0], MaskCleanConfig())
    q = lt.embed_text(["a cup"])[0]
    best = max(res.detections, key=lambda d: float(d.feature @ q))
    assert best.label == "cup"
    bench = bench_perception(Perception(det, seg, lt), frames, warmup=1)
    d = bench.to_dict()
    assert d["frames"] == 2 and d["image_size"] == [160, 120]
    assert d["detections_per_frame"] == 2.0
    for st in d["stages"].values():
        assert st["max_ms"] >= st["p90_ms"] >= st["median_ms"] - 1e-9 >= 0
