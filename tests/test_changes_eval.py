"""Matching detected change events to the true changes of a scene (hand-computed cases)."""

from __future__ import annotations

import numpy as np

from gsg_core.evaluation.changes import match_changes
from gsg_core.ground_truth import SceneChange


def _truth():
    return [
        SceneChange("disappear", 1, "cup", np.array([0.0, 0.0, 1.0]), None),
        SceneChange("relocate", 2, "book", np.array([1.0, 0.0, 1.0]), np.array([3.0, 0.0, 1.0])),
        SceneChange("appear", 9, "vase", None, np.array([2.0, 2.0, 1.0])),
        SceneChange("relocate", 3, "bowl", np.array([0.0, 2.0, 1.0]), np.array([0.0, 4.0, 1.0])),
    ]


def test_each_type_matches_by_label_and_position():
    events = [
        {"type": "disappeared", "label": "cup", "center": [0.1, 0.0, 1.0], "object_id": 5},
        {
            "type": "moved",
            "label": "book",
            "center": [3.0, 0.2, 1.0],
            "previous_center": [1.0, 0.1, 1.0],
            "object_id": 6,
        },
        {"type": "appeared", "label": "vase", "center": [2.0, 2.3, 1.0], "object_id": 30},
        # the bowl's move reported as two events: not a success, not false either
        {"type": "disappeared", "label": "bowl", "center": [0.0, 2.0, 1.0], "object_id": 7},
        {"type": "appeared", "label": "bowl", "center": [0.0, 4.1, 1.0], "object_id": 31},
        # wrong label at the right place, and an event far from anything: both false
        {"type": "appeared", "label": "cup", "center": [2.0, 2.0, 1.0], "object_id": 32},
        {"type": "disappeared", "label": "plant", "center": [9.0, 9.0, 1.0], "object_id": 8},
    ]
    m = match_changes(events, _truth(), max_distance=0.4)
    assert m.total == {"disappear": 1, "relocate": 2, "appear": 1}
    assert m.detected == {"disappear": 1, "relocate": 1, "appear": 1}
    assert m.relocate_split == 1
    assert m.false_events == 2
    assert {f["label"] for f in m.false} == {"cup", "plant"}
    assert m.rates() == {"disappear": 1.0, "relocate": 0.5, "appear": 1.0, "total": 0.75}
    assert m.missed == [{"type": "relocate", "label": "bowl", "object_id": 3}]


def test_too_far_is_a_miss_and_one_event_matches_once():
    truth = [
        SceneChange("disappear", 1, "cup", np.array([0.0, 0.0, 1.0]), None),
        SceneChange("disappear", 2, "cup", np.array([0.2, 0.0, 1.0]), None),
    ]
    events = [{"type": "disappeared", "label": "cup", "center": [0.15, 0.0, 1.0]}]
    m = match_changes(events, truth, max_distance=0.4)
    assert m.detected["disappear"] == 1 and m.false_events == 0 and len(m.missed) == 1
    far = [{"type": "disappeared", "label": "cup", "center": [1.0, 0.0, 1.0]}]
    m2 = match_changes(far, truth, max_distance=0.4)
    assert m2.detected["disappear"] == 0 and m2.false_events == 1
    assert match_changes([], []).rates()["total"] is None
