"""Matching detected change events to the true changes of a scene (hand-computed cases)."""

from __future__ import annotations

import json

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


def _write_scene(tmp_path):
    """A map folder with changes.jsonl and a scene folder with gt/changes.json (Replica layout)."""
    from gsg_core.dynamic.changes import CHANGES_FILE
    from gsg_core.io.replica import CHANGES, write_changes_json

    events = [
        {"type": "disappeared", "object_id": 5, "label": "cup", "center": [0.1, 0.0, 1.0],
         "frame": 3, "timestamp": 0.3},
        {"type": "disappeared", "object_id": 7, "label": "bowl", "center": [0.0, 2.0, 1.0],
         "frame": 4, "timestamp": 0.4},
        {"type": "appeared", "object_id": 31, "label": "bowl", "center": [0.0, 4.1, 1.0],
         "frame": 5, "timestamp": 0.5},
        {"type": "moved", "object_id": 6, "label": "book", "center": [3.0, 0.2, 1.0],
         "previous_center": [1.0, 0.1, 1.0], "frame": 6, "timestamp": 0.6},
        {"type": "appeared", "object_id": 32, "label": "cup", "center": [2.0, 2.0, 1.0],
         "frame": 7, "timestamp": 0.7},
    ]  # fmt: skip
    m = tmp_path / "map"
    m.mkdir()
    (m / CHANGES_FILE).write_text("".join(json.dumps(e) + "\n" for e in events))
    scene = tmp_path / "scene"
    (scene / CHANGES).parent.mkdir(parents=True)
    write_changes_json(scene / CHANGES, _truth())
    return m, scene


def test_eval_changes_cli_scores_a_map_against_the_scene(tmp_path, capsys):
    from gsg_core.cli.main import main

    m, scene = _write_scene(tmp_path)
    # by hand: the cup and the book are detected, the vase is missed, the bowl's move is split
    # into two events (not false), the cup 'appeared' far from any change is false
    assert main(["eval", "changes", str(m), str(scene), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["changes"] == {"disappear": 1, "relocate": 2, "appear": 1}
    assert out["detected"] == {"disappear": 1, "relocate": 1, "appear": 0}
    assert out["success_rate"] == {"disappear": 1.0, "relocate": 0.5, "appear": 0.0,
                                   "total": 0.5}  # fmt: skip
    assert out["false_events"] == 1 and out["relocations_split"] == 1 and out["events"] == 5
    assert [f["label"] for f in out["false"]] == ["cup"]
    assert sorted(x["label"] for x in out["missed"]) == ["bowl", "vase"]
    # the file itself works as GT too; a tighter distance loses the book (0.2 m off)
    assert main(["eval", "changes", str(m), str(scene / "gt" / "changes.json"),
                 "--max-distance", "0.15", "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["detected"]["relocate"] == 0
    # the text report
    assert main(["eval", "changes", str(m), str(scene)]) == 0
    text = capsys.readouterr().out
    assert "relocate: 1/2 detected (0.500)" in text and "1 false events" in text


def test_eval_changes_cli_names_bad_inputs(tmp_path, capsys):
    from gsg_core.cli.main import main

    m, scene = _write_scene(tmp_path)
    assert main(["eval", "changes", str(scene), str(scene)]) == 1  # no changes.jsonl there
    assert "changes.jsonl: file not found" in capsys.readouterr().err
    assert main(["eval", "changes", str(m), str(tmp_path / "nothing")]) == 1
    assert "nothing: file not found" in capsys.readouterr().err
    (m / "changes.jsonl").write_text('{"type": "vanished", "label": "cup", "center": [0, 0, 0]}\n')
    assert main(["eval", "changes", str(m), str(scene)]) == 1
    err = capsys.readouterr().err
    assert "changes.jsonl: event 1" in err and "'type'" in err
    (m / "changes.jsonl").write_text('{"type": "moved", "label": "cup", "center": [0, 0, 0]}\n')
    assert main(["eval", "changes", str(m), str(scene)]) == 1
    assert "previous_center" in capsys.readouterr().err
    assert main(["eval", "changes", str(m), str(scene), "--max-distance", "0"]) == 2
