"""yolo_world: letterbox, decoding, NMS and boxes back in the image, on tiny ONNX exports."""

from __future__ import annotations

import numpy as np
import pytest
from perception_fakes import (
    FIXED_BOX,
    UNUSED_SOURCE,
    build_wrong_model,
    build_yolo_world,
    synthetic_rgb,
)

from gsg_core.config import load_run_config
from gsg_core.errors import ModelError
from gsg_core.pipeline import build_one
from gsg_core.types import Camera, Frame
from gsg_plugins.detectors.yolo_world import (
    YoloWorldConfig,
    YoloWorldDetector,
    batched_nms,
    box_iou,
    letterbox,
    nms,
    parse_names,
    unletterbox,
)

pytest.importorskip("onnxruntime")

RECT = (40, 30, 80, 60)


def _frame(rgb: np.ndarray) -> Frame:
    h, w = rgb.shape[:2]
    cam = Camera(100.0, 100.0, w / 2, h / 2, w, h)
    return Frame(0, 0.0, rgb, np.zeros((h, w), np.float32), cam)


def _expected_fixed_box(w: int, h: int, size: int, box=FIXED_BOX) -> np.ndarray:
    """``box`` (input pixels) mapped back by hand: scale = S / max side, centred padding."""
    s = size / max(w, h)
    pad_x, pad_y = (size - round(w * s)) // 2, (size - round(h * s)) // 2
    x0, y0, x1, y1 = box
    return np.clip(
        [(x0 - pad_x) / s, (y0 - pad_y) / s, (x1 - pad_x) / s, (y1 - pad_y) / s], 0, [w, h, w, h]
    )


@pytest.mark.parametrize("with_nms", [False, True])
@pytest.mark.parametrize("hw", [(120, 160), (160, 120)])
def test_boxes_land_in_the_original_image(tmp_path, with_nms, hw):
    h, w = hw
    rect = RECT if w > h else (30, 40, 60, 80)
    path = build_yolo_world(tmp_path / "yw.onnx", ["cup", "table"], size=128, with_nms=with_nms)
    det = YoloWorldDetector(YoloWorldConfig(model=path, score_threshold=0.1))
    assert det.names == ["cup", "table"] and det.size == 128
    dets = det.detect(_frame(synthetic_rgb(h, w, rect)))
    assert [d.label for d in dets] == ["cup", "table"]  # shifted duplicate and 0.02 box gone
    assert [round(d.score, 3) for d in dets] == [0.9, 0.8]
    np.testing.assert_allclose(dets[0].box, rect, atol=1.5)
    np.testing.assert_allclose(dets[1].box, _expected_fixed_box(w, h, 128), atol=1e-3)
    assert dets[0].extras["class_id"] == 0.0 and dets[1].extras["class_id"] == 1.0


def test_threshold_max_detections_and_classes_from_config(tmp_path):
    path = build_yolo_world(tmp_path / "yw.onnx", ["a", "b"], names_metadata=False)
    with pytest.raises(ModelError, match="names"):
        YoloWorldDetector(YoloWorldConfig(model=path))
    with pytest.raises(ModelError, match="3 class names"):
        YoloWorldDetector(YoloWorldConfig(model=path, classes=["x", "y", "z"]))
    det = YoloWorldDetector(
        YoloWorldConfig(model=path, classes=["mug", "desk"], score_threshold=0.01)
    )
    labels = [d.label for d in det.detect(_frame(synthetic_rgb()))]
    assert labels == ["mug", "desk", "mug"]  # the 0.02 box passes a 0.01 threshold
    det = YoloWorldDetector(YoloWorldConfig(model=path, classes=["mug", "desk"], max_detections=1))
    assert [d.label for d in det.detect(_frame(synthetic_rgb()))] == ["mug"]
    # the shifted duplicate survives when NMS is effectively off
    det = YoloWorldDetector(YoloWorldConfig(model=path, classes=["mug", "desk"], nms_iou=1.0))
    assert [d.label for d in det.detect(_frame(synthetic_rgb()))] == ["mug", "desk", "mug"]


def test_built_through_config_and_registry(tmp_path):
    path = build_yolo_world(tmp_path / "yw.onnx", ["cup", "table"])
    cfg = load_run_config(
        None, [*UNUSED_SOURCE, "detector.type=yolo_world", f"detector.model={path}"]
    )
    det = build_one(cfg, "detector")
    assert isinstance(det, YoloWorldDetector)
    assert len(det.detect(_frame(synthetic_rgb()))) == 2


def test_missing_and_wrong_files_name_the_file_and_the_signature(tmp_path):
    missing = tmp_path / "nope.onnx"
    with pytest.raises(ModelError) as e:
        YoloWorldDetector(YoloWorldConfig(model=missing))
    msg = str(e.value)
    assert str(missing) in msg and "[1,3,S,S]" in msg and "docs/models.md" in msg
    wrong = build_wrong_model(tmp_path / "wrong.onnx")
    with pytest.raises(ModelError) as e:
        YoloWorldDetector(YoloWorldConfig(model=wrong))
    assert (
        str(wrong) in str(e.value)
        and "2 inputs" in str(e.value)
        and "docs/models.md" in str(e.value)
    )
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="garbage.onnx"):
        YoloWorldDetector(YoloWorldConfig(model=garbage))


def test_letterbox_layout_and_round_trip():
    rgb = np.full((30, 60, 3), 200, np.uint8)
    x, lb = letterbox(rgb, 64)
    assert x.shape == (1, 3, 64, 64) and x.dtype == np.float32
    assert (lb.pad_x, lb.pad_y, lb.scale) == (0, 16, pytest.approx(64 / 60, rel=1e-2))
    assert np.allclose(x[0, :, :16], 114 / 255) and np.allclose(x[0, :, 48:], 114 / 255)
    assert np.allclose(x[0, :, 16:48], 200 / 255)
    box = np.array([[6.0, 3.0, 54.0, 27.0]])
    inp = box * lb.scale + np.array([lb.pad_x, lb.pad_y, lb.pad_x, lb.pad_y])
    np.testing.assert_allclose(unletterbox(inp, lb, 60, 30), box, atol=1e-4)


def _brute_nms(boxes, scores, thr):
    alive = list(np.argsort(-scores, kind="stable"))
    keep = []
    while alive:
        i = alive.pop(0)
        keep.append(i)
        alive = [j for j in alive if box_iou(boxes[[i]], boxes[[j]])[0, 0] <= thr]
    return keep


def test_nms_matches_brute_force():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 50, (60, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(5, 30, (60, 2))], axis=1)
    scores = rng.random(60)
    assert list(nms(boxes, scores, 0.4)) == _brute_nms(boxes, scores, 0.4)
    cls = rng.integers(0, 3, 60)
    ref = []
    for c in range(3):
        idx = np.flatnonzero(cls == c)
        ref += [idx[k] for k in _brute_nms(boxes[idx], scores[idx], 0.4)]
    got = batched_nms(boxes, scores, cls, 0.4)
    assert sorted(got) == sorted(ref)
    assert np.all(np.diff(scores[got]) <= 0)


def test_parse_names_is_safe():
    assert parse_names("{0: 'cup', 1: 'coffee table'}") == ["cup", "coffee table"]
    assert parse_names("['a', 'b']") == ["a", "b"]
    for bad in ["__import__('os').system('true')", "{1: 'a'}", "3"]:
        with pytest.raises(ValueError):
            parse_names(bad)


def _dynamic_model(path, imgsz: int | None, box):
    """onnx.helper graph with a dynamic [1,3,h,w] input and one fixed raw candidate (class 1)."""
    import onnx
    from onnx import TensorProto, helper

    x0, y0, x1, y1 = box
    cand = np.array(
        [[(x0 + x1) / 2], [(y0 + y1) / 2], [x1 - x0], [y1 - y0], [0.05], [0.7]], np.float32
    )[None]  # [1, 4+2, 1]
    nodes = [
        helper.make_node("Constant", [], ["c"], value=onnx.numpy_helper.from_array(cand)),
        helper.make_node("ReduceSum", ["images"], ["s"], keepdims=0),
        helper.make_node("Mul", ["s", "zero"], ["z"]),
        helper.make_node("Add", ["c", "z"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "dyn",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 6, 1])],
        initializer=[onnx.numpy_helper.from_array(np.zeros((), np.float32), "zero")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    meta = {"names": "{0: 'cup', 1: 'table'}"}
    if imgsz:
        meta["imgsz"] = str([imgsz, imgsz])
    onnx.helper.set_model_props(model, meta)
    onnx.save(model, str(path))
    return path


@pytest.mark.parametrize(
    "imgsz,input_size,expected", [(96, None, 96), (96, 64, 64), (None, None, 640)]
)
def test_dynamic_input_size_from_metadata_or_config(tmp_path, imgsz, input_size, expected):
    box = (0.2 * expected, 0.3 * expected, 0.6 * expected, 0.7 * expected)
    path = _dynamic_model(tmp_path / "dyn.onnx", imgsz, box)
    det = YoloWorldDetector(YoloWorldConfig(model=path, input_size=input_size))
    assert det.size == expected
    (d,) = det.detect(_frame(synthetic_rgb()))
    assert d.label == "table"
    np.testing.assert_allclose(d.box, _expected_fixed_box(160, 120, expected, box), atol=1e-3)


def test_static_model_rejects_other_input_size(tmp_path):
    path = build_yolo_world(tmp_path / "yw.onnx", ["cup", "table"], size=128)
    with pytest.raises(ModelError, match="input_size"):
        YoloWorldDetector(YoloWorldConfig(model=path, input_size=64))
