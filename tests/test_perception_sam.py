"""sam: preprocessing, box prompts and the low-res -> image mask path, on tiny ONNX pairs."""

from __future__ import annotations

import numpy as np
import pytest
from perception_fakes import build_sam, build_wrong_model, export_sam_decoder, synthetic_rgb

from gsg_core.errors import ModelError
from gsg_core.types import Camera, Detection, Frame
from gsg_plugins.detectors.sam import (
    PIXEL_MEAN,
    PIXEL_STD,
    SamConfig,
    SamSegmenter,
    box_prompt,
    preprocess_nchw,
    resize_shape,
    upscale_logits,
)

pytest.importorskip("onnxruntime")


def _frame(rgb: np.ndarray) -> Frame:
    h, w = rgb.shape[:2]
    return Frame(
        0, 0.0, rgb, np.zeros((h, w), np.float32), Camera(100.0, 100.0, w / 2, h / 2, w, h)
    )


def _box_mask(h, w, box):
    x0, y0, x1, y1 = box
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


@pytest.fixture(scope="module", params=["sam", "mobile_sam_hwc"])
def segmenter(request, tmp_path_factory):
    enc, dec = build_sam(tmp_path_factory.mktemp(request.param), request.param)
    return SamSegmenter(SamConfig(encoder=enc, decoder=dec))


@pytest.mark.parametrize("portrait", [False, True])
def test_mask_is_bright_region_inside_box(segmenter, portrait):
    rect, inner, outer = (40, 30, 80, 60), (45, 35, 70, 55), (50, 20, 100, 70)
    h, w = 120, 160
    if portrait:  # the same scene transposed
        rect, inner, outer = [(b[1], b[0], b[3], b[2]) for b in (rect, inner, outer)]
        h, w = w, h
    frame = _frame(synthetic_rgb(h, w, rect))
    dets = [
        Detection(box=np.array(inner), label="a", score=0.9),
        Detection(box=np.array(outer), label="b", score=0.8),
    ]
    out = segmenter.segment(frame, dets)
    assert out is dets and all(d.mask.shape == (h, w) and d.mask.dtype == bool for d in out)
    # box inside the bright rectangle: the mask is the box (edges within one pixel)
    want = _box_mask(h, w, inner)
    assert np.count_nonzero(out[0].mask ^ want) <= 2 * (
        (inner[2] - inner[0]) + (inner[3] - inner[1])
    )
    assert out[0].mask[inner[1] + 1 : inner[3] - 1, inner[0] + 1 : inner[2] - 1].all()
    # box over the rectangle's corner: the mask is rectangle AND box
    want = _box_mask(h, w, rect) & _box_mask(h, w, outer)
    iou = np.count_nonzero(out[1].mask & want) / np.count_nonzero(out[1].mask | want)
    assert iou > 0.85, iou
    assert not out[1].mask[:, : min(rect[0], outer[0]) - 3].any()
    assert out[1].extras["sam_iou"] == pytest.approx(1.0)
    assert segmenter.segment(frame, []) == []


def test_encoder_layout_is_read_from_the_session(tmp_path):
    for variant, name, layout in [
        ("sam", "image", "nchw"),
        ("mobile_sam_hwc", "input_image", "hwc"),
    ]:
        enc, dec = build_sam(tmp_path / variant, variant)
        seg = SamSegmenter(SamConfig(encoder=enc, decoder=dec))
        assert (seg.enc_input, seg.enc_layout) == (name, layout)


def test_preprocess_by_hand():
    assert resize_shape(120, 160) == (768, 1024)
    assert resize_shape(480, 640) == (768, 1024)
    assert resize_shape(1, 3) == (341, 1024)  # 341.33 + 0.5 -> 341
    img = np.zeros((3, 4, 3), np.uint8)
    img[0, 0] = (255, 0, 10)
    x = preprocess_nchw(img, 8)
    assert x.shape == (1, 3, 8, 8)
    np.testing.assert_allclose(x[0, :, 0, 0], (np.array([255, 0, 10]) - PIXEL_MEAN) / PIXEL_STD)
    np.testing.assert_allclose(x[0, :, 1, 1], -PIXEL_MEAN / PIXEL_STD)
    assert not x[0, :, 3:, :].any() and not x[0, :, :, 4:].any()


def test_box_prompt_is_sams_box_prompt():
    """The tensors segment-anything's ONNX example builds for a box prompt, written out from its
    rule: point_coords = the two corners [1,2,2], point_labels = [[2, 3]], no padding point (SAM
    pads only prompts without a box), coordinates through ResizeLongestSide.apply_coords:
    x * new_w / w, y * new_h / h with new = int(old * 1024 / max(h, w) + 0.5)."""
    # 120 x 160 -> 768 x 1024: both axes scale by 6.4
    coords, labels = box_prompt(np.array([10.0, 20.0, 50.0, 60.0]), (120, 160))
    assert coords.shape == (1, 2, 2) and labels.shape == (1, 2)
    assert coords.dtype == np.float32 and labels.dtype == np.float32
    np.testing.assert_allclose(coords, [[[64.0, 128.0], [320.0, 384.0]]], rtol=1e-6)
    np.testing.assert_array_equal(labels, [[2.0, 3.0]])
    # 100 x 300 -> int(341.33 + 0.5) = 341 x 1024: the axes scale differently (3.41 and 3.4133)
    coords, _ = box_prompt(np.array([30.0, 10.0, 150.0, 90.0]), (100, 300))
    np.testing.assert_allclose(coords, [[[102.4, 34.1], [512.0, 306.9]]], rtol=1e-5)
    # a portrait image: the long side is the height (480 x 360 -> 1024 x 768)
    coords, _ = box_prompt(np.array([36.0, 48.0, 360.0, 480.0]), (480, 360))
    np.testing.assert_allclose(coords, [[[76.8, 102.4], [768.0, 1024.0]]], rtol=1e-6)


def test_upscale_crops_the_padding():
    # 160x120 image -> 1024x768 content in a 1024 square: the bottom quarter is padding
    low = np.full((256, 256), -5.0, np.float32)
    low[:192] = 5.0  # positive exactly over the content rows (768 / 4 = 192)
    up = upscale_logits(low, (120, 160))
    assert up.shape == (120, 160)
    assert (up > 0).all(), "the padding rows must be cropped before resizing"
    low2 = np.full((256, 256), -5.0, np.float32)
    low2[:96] = 5.0  # the top half of the content
    m = upscale_logits(low2, (120, 160)) > 0
    assert m[:59].all() and not m[61:].any()


def test_missing_and_wrong_files(tmp_path):
    enc, dec = build_sam(tmp_path, "sam")
    with pytest.raises(ModelError) as e:
        SamSegmenter(SamConfig(encoder=tmp_path / "none.onnx", decoder=dec))
    assert "none.onnx" in str(e.value) and "docs/models.md" in str(e.value)
    assert "[1,3,1024,1024]" in str(e.value)
    wrong = build_wrong_model(tmp_path / "wrong.onnx")
    with pytest.raises(ModelError) as e:
        SamSegmenter(SamConfig(encoder=enc, decoder=wrong))
    msg = str(e.value)
    assert "wrong.onnx" in msg and "point_coords" in msg and "low_res_masks" in msg
    with pytest.raises(ModelError, match="encoder"):
        SamSegmenter(SamConfig(encoder=wrong, decoder=dec))


def test_mask_choice_with_several_masks(tmp_path):
    import torch

    class ThreeMasks(torch.nn.Module):
        """M = 3 low-res masks: left third, middle third, right third; IoUs 0.2, 0.9, 0.5."""

        def forward(
            self,
            image_embeddings,
            point_coords,
            point_labels,
            mask_input,
            has_mask_input,
            orig_im_size,
        ):
            unused = 0.0 * (
                image_embeddings.sum()
                + point_coords.sum()
                + point_labels.sum()
                + mask_input.sum()
                + has_mask_input.sum()
                + orig_im_size.sum()
            )
            cols = torch.arange(256, dtype=torch.float32)[None, :].expand(256, 256)
            masks = (
                torch.stack(
                    [
                        (cols < 85).float(),
                        ((cols >= 85) & (cols < 170)).float(),
                        (cols >= 170).float(),
                    ]
                )
                * 20.0
                - 10.0
                + unused
            )
            iou = torch.tensor([[0.2, 0.9, 0.5]]) + unused
            return masks[None], iou, masks[None]

    enc, _ = build_sam(tmp_path, "sam")
    dec = export_sam_decoder(ThreeMasks(), tmp_path / "three.onnx", orig_size=(100.0, 100.0),
                             dynamic_axes={"point_coords": {1: "num_points"},
                                           "point_labels": {1: "num_points"}})  # fmt: skip
    frame = _frame(synthetic_rgb(100, 100, (10, 10, 20, 20)))  # square: no padding
    for choice, cols, iou in [("first", slice(0, 33), 0.2), ("best_iou", slice(34, 66), 0.9)]:
        seg = SamSegmenter(SamConfig(encoder=enc, decoder=dec, mask_choice=choice))
        (d,) = seg.segment(frame, [Detection(box=np.array([0, 0, 50, 50]), label="a", score=1.0)])
        assert d.mask[:, cols].all() and np.count_nonzero(d.mask) < 40 * 100
        assert d.extras["sam_iou"] == pytest.approx(iou)
