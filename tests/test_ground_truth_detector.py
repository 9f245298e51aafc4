"""The ground_truth oracle detector: masks, boxes and labels from instance ids, never the id; the
realism knobs."""

from __future__ import annotations

import numpy as np
import pytest

from gsg_core.config import from_dict
from gsg_core.errors import ConfigError
from gsg_core.registry import default_registry
from gsg_core.types import Camera, Frame
from gsg_plugins.detectors.ground_truth import (
    SIMILAR_LABELS,
    GroundTruthDetector,
    GroundTruthDetectorConfig,
    split_mask,
)

H, W = 40, 60


def _frame(index: int = 0, with_ids: bool = True) -> Frame:
    ids = np.zeros((H, W), np.int32)
    ids[5:15, 10:30] = 17  # 10 x 20 = 200 px
    ids[20:24, 40:43] = 4  # 4 x 3 = 12 px
    ids[30:38, 2:10] = 250  # 8 x 8 = 64 px
    return Frame(
        index,
        0.0,
        np.zeros((H, W, 3), np.uint8),
        np.ones((H, W), np.float32),
        Camera(50.0, 50.0, W / 2, H / 2, W, H),
        instance_ids=ids if with_ids else None,
        instance_labels={17: "table", 4: "cup", 250: "book", 99: "sofa"},
    )


def _det(**kw) -> GroundTruthDetector:
    return GroundTruthDetector(GroundTruthDetectorConfig(**kw))


def test_masks_boxes_labels_and_order_without_ids():
    f = _frame()
    dets = _det().detect(f)
    assert [d.label for d in dets] == ["table", "book", "cup"]  # by decreasing area
    np.testing.assert_array_equal(dets[0].box, [10, 5, 30, 15])  # x1, y1 exclusive
    np.testing.assert_array_equal(dets[2].box, [40, 20, 43, 24])
    for d in dets:
        assert d.score == 1.0 and d.mask.dtype == bool and d.feature is None
        assert d.extras == {}
    np.testing.assert_array_equal(dets[0].mask, f.instance_ids == 17)
    # the ids 17, 4, 250 appear nowhere in what the detector returns
    for d in dets:
        assert not any(v in (17.0, 4.0, 250.0) for v in d.extras.values())
        assert not hasattr(d, "object_id") and not hasattr(d, "instance_id")


def test_registry_builds_it_by_name():
    reg = default_registry()
    spec = reg.get("detector", "ground_truth")
    det = reg.create(
        "detector", "ground_truth", from_dict(spec.config_cls, {"min_area": 50}, "detector")
    )
    assert [d.label for d in det.detect(_frame())] == ["table", "book"]


def test_min_area_and_drop():
    assert [d.label for d in _det(min_area=13).detect(_frame())] == ["table", "book"]
    assert _det(drop_prob=1.0).detect(_frame()) == []
    kept = [
        len(_det(drop_prob=0.5, seed=s).detect(_frame(i))) for s in range(10) for i in range(10)
    ]
    assert 0.8 < np.mean(kept) < 2.2


def test_label_confusion_stays_in_group():
    dets = _det(confusion_prob=1.0).detect(_frame())
    groups = {lab: g for g in SIMILAR_LABELS for lab in g}
    by_area = {200: "table", 64: "book", 12: "cup"}
    for d in dets:
        orig = by_area[int(d.mask.sum())]
        assert d.label != orig and d.label in groups[orig]


def test_mask_dilation_and_erosion():
    grown = _det(mask_morph=1).detect(_frame())
    assert int(grown[0].mask.sum()) == 12 * 22
    np.testing.assert_array_equal(grown[0].box, [9, 4, 31, 16])
    shrunk = _det(mask_morph=-1).detect(_frame())
    assert sorted(int(d.mask.sum()) for d in shrunk) == [2, 36, 144]  # 1x2, 6x6, 8x18


def test_split_masks_in_two_halves():
    f = _frame()
    dets = _det(split_prob=1.0).detect(f)
    assert len(dets) == 6
    for oid, label in ((17, "table"), (250, "book")):
        parts = [d for d in dets if d.label == label]
        assert len(parts) == 2
        a, b = parts[0].mask, parts[1].mask
        assert not np.any(a & b)
        np.testing.assert_array_equal(a | b, f.instance_ids == oid)
    a, b = split_mask(f.instance_ids == 17)
    assert a.sum() == b.sum() == 100


def _neighbours_frame(index: int = 0, gap: int = 0) -> Frame:
    """A table (150 px) with a cup (50 px) beside it, ``gap`` px apart, and a book far away."""
    ids = np.zeros((H, W), np.int32)
    ids[5:15, 5:20] = 1
    ids[5:15, 20 + gap : 25 + gap] = 2
    ids[30:35, 40:45] = 3
    f = _frame(index)
    f.instance_ids = ids
    f.instance_labels = {1: "table", 2: "cup", 3: "book"}
    return f


def test_merged_neighbours_are_one_detection_with_the_larger_label():
    f = _neighbours_frame()
    dets = _det(merge_prob=1.0).detect(f)
    assert [d.label for d in dets] == ["table", "book"]
    np.testing.assert_array_equal(dets[0].mask, (f.instance_ids == 1) | (f.instance_ids == 2))
    np.testing.assert_array_equal(dets[0].box, [5, 5, 25, 15])
    np.testing.assert_array_equal(dets[1].mask, f.instance_ids == 3)  # no neighbour: alone
    assert [d.label for d in _det(merge_prob=0.0).detect(f)] == ["table", "cup", "book"]


def test_merge_gap_decides_who_is_a_neighbour():
    f = _neighbours_frame(gap=2)  # two empty columns between table and cup
    assert len(_det(merge_prob=1.0, merge_gap=2).detect(f)) == 3
    assert [d.label for d in _det(merge_prob=1.0, merge_gap=3).detect(f)] == ["table", "book"]
    with pytest.raises(ConfigError, match="merge_gap"):
        GroundTruthDetectorConfig(merge_gap=0)


def test_merge_prob_is_a_per_object_probability():
    merged = [len(_det(merge_prob=0.3, seed=s).detect(_neighbours_frame(i))) == 2
              for s in range(10) for i in range(10)]  # fmt: skip
    # either of the two neighbours may start the merge: 1 - 0.7^2 = 0.51
    assert 0.35 < np.mean(merged) < 0.67


def test_morph_jitter_varies_the_dilation_per_detection_within_its_range():
    areas = {int(d.mask.sum()) for s in range(6) for i in range(6)
             for d in _det(morph_jitter=1, seed=s).detect(_frame(i)) if d.label == "table"}  # fmt: skip
    assert areas == {8 * 18, 10 * 20, 12 * 22}  # eroded by 1, as is, dilated by 1
    around = {int(d.mask.sum()) for s in range(6) for i in range(6)
              for d in _det(mask_morph=1, morph_jitter=1, seed=s).detect(_frame(i))
              if d.label == "table"}  # fmt: skip
    assert around == {10 * 20, 12 * 22, 14 * 24}
    with pytest.raises(ConfigError, match="morph_jitter"):
        GroundTruthDetectorConfig(morph_jitter=-1)


def test_the_merge_and_jitter_knobs_leave_the_other_knobs_draws_unchanged():
    base = _det(drop_prob=0.5, confusion_prob=0.5, seed=3)
    more = _det(drop_prob=0.5, confusion_prob=0.5, seed=3, morph_jitter=1, merge_prob=0.5)
    for i in range(8):
        assert sorted(d.label for d in base.detect(_frame(i))) == sorted(
            d.label for d in more.detect(_frame(i)))  # fmt: skip


def test_knobs_are_seeded_per_frame():
    kw = {"drop_prob": 0.5, "confusion_prob": 0.5, "morph_jitter": 2, "merge_prob": 0.5,
          "split_prob": 0.5, "seed": 3}  # fmt: skip
    d1 = _det(**kw).detect(_frame(7))
    d2 = _det(**kw).detect(_frame(7))
    assert [(d.label, d.box.tolist()) for d in d1] == [(d.label, d.box.tolist()) for d in d2]
    d3 = [_det(**kw).detect(_frame(i)) for i in range(8)]
    assert len({tuple((d.label, d.box.tolist().__repr__()) for d in ds) for ds in d3}) > 1


def test_errors():
    with pytest.raises(ConfigError, match="instance ids"):
        _det().detect(_frame(with_ids=False))
    with pytest.raises(ConfigError):
        GroundTruthDetectorConfig(drop_prob=1.5)
    f = _frame()
    f.instance_labels = {17: "table"}
    with pytest.raises(ConfigError, match="no label"):
        _det().detect(f)


def test_on_a_synthetic_frame_every_visible_object_is_detected():
    from gsg_plugins.sources.synthetic import SyntheticConfig, SyntheticSource

    src = SyntheticSource(SyntheticConfig(preset="small", frames=4, width=80, height=60))
    f = src.frame(1)
    dets = _det().detect(f)
    ids = set(np.unique(f.instance_ids).tolist()) - {0}
    assert len(dets) == len(ids)
    assert sorted(d.label for d in dets) == sorted(f.instance_labels[i] for i in ids)
    assert sum(int(d.mask.sum()) for d in dets) == int((f.instance_ids > 0).sum())
