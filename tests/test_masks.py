"""Mask post-processing against brute-force references (per-pixel owner, scipy labelling)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy import ndimage

from gsg_core.errors import ShapeError
from gsg_core.mapping.masks import (
    MaskCleanConfig,
    clean_detections,
    mask_bbox,
    remove_fragments,
    resolve_overlaps,
)
from gsg_core.types import Detection


def _random_masks(rng: np.random.Generator, n: int, h: int, w: int) -> list[np.ndarray]:
    masks = []
    yy, xx = np.mgrid[:h, :w]
    for _ in range(n):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        rx, ry = rng.uniform(2, w / 3), rng.uniform(2, h / 3)
        m = ((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2 < 1.0
        m &= rng.random((h, w)) > 0.1  # speckle, so fragments exist
        masks.append(m)
    masks.append(np.zeros((h, w), bool))  # an empty one
    return masks


def _brute_owner(masks, scores, rule):
    h, w = masks[0].shape
    areas = [int(m.sum()) for m in masks]
    owner = np.full((h, w), -1)
    for y in range(h):
        for x in range(w):
            claim = [i for i, m in enumerate(masks) if m[y, x]]
            if not claim:
                continue
            if rule == "smaller":
                key = lambda i: (areas[i], -scores[i], i)  # noqa: E731
            else:
                key = lambda i: (-scores[i], areas[i], i)  # noqa: E731
            owner[y, x] = min(claim, key=key)
    return owner


@pytest.mark.parametrize("rule", ["smaller", "score"])
def test_resolve_overlaps_matches_per_pixel_reference(rule):
    rng = np.random.default_rng(3)
    masks = _random_masks(rng, 6, 24, 31)
    scores = [0.9, 0.5, 0.5, 0.7, 0.2, 0.9, 0.1]
    out = resolve_overlaps(masks, scores, rule)
    ref = _brute_owner(masks, scores, rule)
    for i, m in enumerate(out):
        np.testing.assert_array_equal(m, ref == i)
    total = np.sum([m.astype(int) for m in out], axis=0)
    assert total.max() <= 1
    np.testing.assert_array_equal(total > 0, np.any(masks, axis=0))


def test_smaller_mask_wins_cup_on_table():
    table = np.zeros((40, 60), bool)
    table[10:40, 0:60] = True
    cup = np.zeros((40, 60), bool)
    cup[5:20, 20:30] = True
    t, c = resolve_overlaps([table, cup], [0.99, 0.3], "smaller")
    np.testing.assert_array_equal(c, cup)
    np.testing.assert_array_equal(t, table & ~cup)
    t2, c2 = resolve_overlaps([table, cup], [0.99, 0.3], "score")
    np.testing.assert_array_equal(t2, table)
    np.testing.assert_array_equal(c2, cup & ~table)


@pytest.mark.parametrize("min_area,min_fraction", [(25, 0.05), (1, 0.3), (0, 0.0), (200, 0.0)])
def test_remove_fragments_matches_scipy(min_area, min_fraction):
    rng = np.random.default_rng(7)
    mask = rng.random((50, 70)) > 0.7
    mask[10:30, 10:40] = True
    labels, n = ndimage.label(mask, structure=np.ones((3, 3)))
    sizes = ndimage.sum(mask, labels, index=np.arange(1, n + 1))
    thr = max(min_area, min_fraction * sizes.max())
    ref = np.isin(labels, 1 + np.flatnonzero(sizes >= thr))
    np.testing.assert_array_equal(remove_fragments(mask, min_area, min_fraction), ref)


def test_remove_fragments_empty_and_bbox():
    assert not remove_fragments(np.zeros((5, 5), bool)).any()
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True
    assert mask_bbox(m) == (3, 2, 9, 5)
    assert mask_bbox(np.zeros((3, 3), bool)) is None


def _det(label, mask, score=0.5):
    return Detection(box=np.array([0, 0, 1, 1]), label=label, score=score, mask=mask)


def test_clean_detections_drops_small_and_refits_boxes():
    h, w = 60, 80
    big = np.zeros((h, w), bool)
    big[10:50, 10:70] = True
    big[0:2, 0:2] = True  # 4-pixel fragment
    inner = np.zeros((h, w), bool)
    inner[20:30, 20:30] = True
    tiny = np.zeros((h, w), bool)
    tiny[55:58, 75:78] = True  # 9 pixels: below min_mask_area
    dets = [_det("table", big, 0.9), _det("cup", inner), _det("speck", tiny)]
    out = clean_detections(dets, MaskCleanConfig(min_fragment_area=10, min_mask_area=20))
    assert [d.label for d in out] == ["table", "cup"]
    assert not out[0].mask[0:2, 0:2].any()
    assert not (out[0].mask & out[1].mask).any()
    np.testing.assert_array_equal(out[0].box, [10, 10, 70, 50])
    np.testing.assert_array_equal(out[1].box, [20, 20, 30, 30])
    assert dets[0].mask[0, 0], "inputs must not be modified"
    kept = clean_detections(dets, MaskCleanConfig(min_mask_area=20, refit_boxes=False))
    np.testing.assert_array_equal(kept[0].box, [0, 0, 1, 1])


def test_clean_detections_errors():
    with pytest.raises(ShapeError, match="cup"):
        clean_detections([Detection(box=np.zeros(4), label="cup", score=1.0)])
    with pytest.raises(ShapeError, match="shape"):
        resolve_overlaps([np.zeros((3, 3), bool), np.zeros((4, 3), bool)], [1, 1])
    with pytest.raises(ValueError):
        MaskCleanConfig(overlap_rule="biggest")
    assert clean_detections([]) == []


def test_clean_detections_is_fast_on_a_vga_frame():
    rng = np.random.default_rng(0)
    masks = _random_masks(rng, 20, 480, 640)
    dets = [_det(f"o{i}", m, float(rng.random())) for i, m in enumerate(masks)]
    clean_detections(dets)
    t0 = time.perf_counter()
    for _ in range(5):
        clean_detections(dets)
    per_frame = (time.perf_counter() - t0) / 5
    assert per_frame < 0.25, f"{per_frame * 1e3:.1f} ms per frame"
