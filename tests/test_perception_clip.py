"""clip: a tiny open_clip model from a config dict, saved and reloaded through the checkpoint path
and a local dir, against features computed directly with open_clip."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from perception_fakes import build_tiny_clip, build_tiny_clip_local_dir, synthetic_rgb

from gsg_core.errors import ConfigError, ModelError
from gsg_core.types import Camera, Detection, Frame

open_clip = pytest.importorskip("open_clip")

from gsg_plugins.detectors.clip_embedder import (  # noqa: E402
    ClipConfig,
    ClipEmbedder,
    crop_window,
    masked_crop,
)

NAME = "gsg-tiny-clip"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clip")
    cfg_json, ckpt = build_tiny_clip(folder, NAME)
    emb = ClipEmbedder(
        ClipConfig(model_name=NAME, pretrained=str(ckpt), model_config=cfg_json, device="cpu")
    )
    return folder, cfg_json, ckpt, emb


def _frame(rgb):
    h, w = rgb.shape[:2]
    return Frame(
        0, 0.0, rgb, np.zeros((h, w), np.float32), Camera(100.0, 100.0, w / 2, h / 2, w, h)
    )


def _reference(ckpt):
    """The saved weights loaded by hand, and open_clip's eval transform."""
    model = open_clip.create_model(NAME, pretrained=None)
    model.load_state_dict(torch.load(ckpt, weights_only=True))
    model.eval()
    pre = open_clip.image_transform(32, is_train=False)
    return model, pre


def _mask(h, w, box):
    m = np.zeros((h, w), bool)
    m[box[1] : box[3], box[0] : box[2]] = True
    return m


def test_image_features_match_open_clip_on_the_masked_crop(tiny):
    from PIL import Image

    _, _, ckpt, emb = tiny
    assert emb.dim == 32
    rgb = synthetic_rgb()
    box = np.array([40.0, 30.0, 80.0, 60.0])
    mask = _mask(120, 160, (45, 32, 75, 58))
    dets = [
        Detection(box=box, label="cup", score=0.9, mask=mask),
        Detection(box=np.array([0.0, 0.0, 30.0, 20.0]), label="wall", score=0.5),
    ]
    emb.embed_detections(_frame(rgb), dets)

    model, pre = _reference(ckpt)
    # by hand: box widened by 10 % (4 px, 3 px), outside-mask pixels -> the CLIP mean colour
    crop = rgb[27:63, 36:84].copy()
    inside = mask[27:63, 36:84]
    crop[~inside] = (123, 117, 104)  # round(255 * OPENAI mean)
    plain = rgb[0:22, 0:33].copy()  # no mask: the box crop with margin
    with torch.no_grad():
        ref = model.encode_image(
            torch.stack([pre(Image.fromarray(crop)), pre(Image.fromarray(plain))])
        )
    ref = torch.nn.functional.normalize(ref, dim=-1).numpy()
    for d, r in zip(dets, ref, strict=True):
        assert d.feature.dtype == np.float32 and d.feature.shape == (32,)
        assert np.linalg.norm(d.feature) == pytest.approx(1.0, abs=1e-5)
        np.testing.assert_allclose(d.feature, r, atol=1e-5)

    # a model with other (random) weights gives other features: the checkpoint was loaded
    torch.manual_seed(123)
    other = open_clip.create_model(NAME, pretrained=None).eval()
    with torch.no_grad():
        o = torch.nn.functional.normalize(
            other.encode_image(pre(Image.fromarray(crop))[None]), dim=-1
        )
    assert np.abs(o.numpy()[0] - dets[0].feature).max() > 1e-3


def test_background_outside_mask_does_not_matter(tiny):
    *_, emb = tiny
    rgb = synthetic_rgb()
    box = np.array([40.0, 30.0, 80.0, 60.0])
    mask = _mask(120, 160, (40, 30, 80, 60))
    changed = rgb.copy()
    changed[28:30, 36:84] = 255  # outside the mask, inside the crop
    inside = rgb.copy()
    inside[40:45, 50:60] = 0  # inside the mask
    feats = []
    for img in (rgb, changed, inside):
        d = Detection(box=box, label="x", score=1.0, mask=mask)
        emb.embed_detections(_frame(img), [d])
        feats.append(d.feature)
    np.testing.assert_array_equal(feats[0], feats[1])
    assert np.abs(feats[0] - feats[2]).max() > 1e-4


def test_text_features_use_the_template(tiny):
    _, _, ckpt, emb = tiny
    model, _ = _reference(ckpt)
    tok = open_clip.get_tokenizer(NAME)
    with torch.no_grad():
        ref = torch.nn.functional.normalize(
            model.encode_text(tok(["an image of cup", "an image of sofa"])), dim=-1
        )
    got = emb.embed_text(["cup", "sofa"])
    assert got.shape == (2, 32) and got.dtype == np.float32
    np.testing.assert_allclose(got, ref.numpy(), atol=1e-5)
    assert emb.embed_text([]).shape == (0, 32)
    with pytest.raises(ConfigError):
        emb.embed_text("cup")


def test_local_dir_gives_the_same_model(tiny):
    folder, _, ckpt, emb = tiny
    local = build_tiny_clip_local_dir(folder / "hub", ckpt)
    emb2 = ClipEmbedder(ClipConfig(model_name=f"local-dir:{local}", device="cpu"))
    np.testing.assert_allclose(emb2.embed_text(["table"]), emb.embed_text(["table"]), atol=1e-6)
    d1 = Detection(box=np.array([10.0, 10.0, 50.0, 40.0]), label="a", score=1.0)
    d2 = Detection(box=np.array([10.0, 10.0, 50.0, 40.0]), label="a", score=1.0)
    emb.embed_detections(_frame(synthetic_rgb()), [d1])
    emb2.embed_detections(_frame(synthetic_rgb()), [d2])
    np.testing.assert_allclose(d1.feature, d2.feature, atol=1e-6)


def test_missing_files_and_bad_names(tiny, tmp_path):
    _, cfg_json, ckpt, _ = tiny
    with pytest.raises(ModelError) as e:
        ClipEmbedder(
            ClipConfig(model_name=NAME, pretrained=str(tmp_path / "gone.bin"), device="cpu")
        )
    assert "gone.bin" in str(e.value) and "docs/models.md" in str(e.value)
    with pytest.raises(ModelError, match="not an open_clip model folder"):
        ClipEmbedder(ClipConfig(model_name=f"local-dir:{tmp_path}", device="cpu"))
    (tmp_path / "open_clip_config.json").write_text("{}")
    with pytest.raises(ModelError, match="no weights"):
        ClipEmbedder(ClipConfig(model_name=f"local-dir:{tmp_path}", device="cpu"))
    with pytest.raises(ModelError, match="unknown open_clip architecture"):
        ClipEmbedder(ClipConfig(model_name="No-Such-Model", pretrained=str(ckpt), device="cpu"))
    with pytest.raises(ModelError, match="model_config"):
        ClipEmbedder(
            ClipConfig(model_name=NAME, pretrained=str(ckpt), model_config=tmp_path / "x.json")
        )
    with pytest.raises(ConfigError, match="random"):
        ClipEmbedder(ClipConfig(model_name=NAME, pretrained="", device="cpu"))
    with pytest.raises(ValueError):
        ClipConfig(text_template="no placeholder")


def test_crop_helpers():
    assert crop_window(np.array([10, 20, 30, 60]), 0.1, 100, 100) == (8, 16, 32, 64)
    assert crop_window(np.array([-5, -5, 200, 200]), 0.0, 100, 50) == (0, 0, 100, 50)
    assert crop_window(np.array([99, 49, 99, 49]), 0.0, 100, 50) == (99, 49, 100, 50)
    rgb = np.arange(5 * 6 * 3, dtype=np.uint8).reshape(5, 6, 3)
    m = np.zeros((5, 6), bool)
    m[1:3, 1:3] = True
    c = masked_crop(rgb, np.array([1, 1, 4, 4]), m, 0.0, "mean", (9, 9, 9))
    assert c.shape == (3, 3, 3)
    np.testing.assert_array_equal(c[:2, :2], rgb[1:3, 1:3])
    assert (c[2, :] == 9).all() and (c[:, 2] == 9).all()
    keep = masked_crop(rgb, np.array([1, 1, 4, 4]), m, 0.0, "keep", (9, 9, 9))
    np.testing.assert_array_equal(keep, rgb[1:4, 1:4])
    empty = masked_crop(rgb, np.array([1, 1, 4, 4]), np.zeros((5, 6), bool), 0.0, "mean", (9, 9, 9))
    np.testing.assert_array_equal(empty, rgb[1:4, 1:4])
