"""gsg update end to end on a tiny built-in scene, and its error paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gsg_core import hookimpl
from gsg_core.cli.main import main
from gsg_core.dynamic.changes import read_events
from gsg_core.io.store import load_map
from gsg_core.registry import default_registry

SCENE = ["--set", "source.preset=small", "--set", "source.frames=6", "--set", "source.width=96",
         "--set", "source.height=72", "--set", "mapping.visible_pixels=20",
         "--set", "mapping.iterations=4"]  # fmt: skip


class _EventRecorder:
    """A plugin implementing the run-phase hook gsg_change_event."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    @hookimpl
    def gsg_change_event(self, event: dict) -> None:
        self.events.append(event)


@pytest.mark.slow
def test_update_writes_map2_and_changes(tmp_path, capsys):
    m1, m2 = tmp_path / "m1", tmp_path / "m2"
    assert main(["-q", "run", *SCENE, "--out", str(m1)]) == 0
    capsys.readouterr()
    after = [*SCENE, "--set", "source.visit=after", "--set", "source.disappear=2",
             "--set", "source.relocate=1", "--set", "source.pose_noise=true"]  # fmt: skip
    recorder = _EventRecorder()
    pm = default_registry().pm
    pm.register(recorder)
    try:
        assert main(["-q", "update", str(m1), *after, "--out", str(m2), "--json"]) == 0
    finally:
        pm.unregister(recorder)
    out = json.loads(capsys.readouterr().out)  # exactly one JSON object on stdout
    assert out["frames"] == 6 and out["map"] == str(m2)
    assert set(out["events"]) == {"disappeared", "appeared", "moved"}
    # the loaded map's objects that were not deleted keep their Gaussians exactly
    assert out["unaffected_objects_changed"] == 0
    assert out["ate_before_m"] is not None and out["ate_after_m"] is not None
    saved = load_map(m2)
    assert len(saved.gaussians) == out["n_gaussians"]
    events = read_events(m2 / "changes.jsonl")
    assert events == out["changes"]
    assert recorder.events == events  # plugins saw exactly what was written
    for e in events:
        assert e["type"] in ("disappeared", "appeared", "moved")
        assert ("previous_center" in e) == (e["type"] == "moved")
        assert len(e["center"]) == 3 and isinstance(e["frame"], int)
        # a disappeared object is gone from the map; moved/appeared ones are in it
        ids = saved.objects.ids()
        assert (e["object_id"] in ids) == (e["type"] != "disappeared")
    # the graph of MAP2 holds exactly the map's objects (plus the room)
    nodes = {n["id"] for n in saved.graph["nodes"]} - {0}
    assert nodes == set(saved.objects.ids())


def test_update_needs_out(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["update", str(tmp_path / "nomap")])
    assert exc.value.code == 2
    assert "--out" in capsys.readouterr().err


def test_update_of_a_missing_map_names_it(tmp_path, capsys):
    code = main(["update", str(tmp_path / "nomap"), "--out", str(tmp_path / "m2")])
    assert code == 1
    assert "nomap" in capsys.readouterr().err


WITHIN = [*SCENE, "--set", "source.frames=8", "--set", "source.visit=both",
          "--set", "source.disappear=2", "--set", "source.relocate=1",
          "--set", "mapping.final_iterations=10"]  # fmt: skip


@pytest.mark.slow
def test_run_detects_changes_within_one_sequence(tmp_path, capsys):
    from gsg_core.pipeline import build_one
    from gsg_core.run import resolve_run_config

    m = tmp_path / "m"
    args = ["-q", "run", *WITHIN, "--set", "update.detect_changes=true", "--out", str(m), "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    events = read_events(m / "changes.jsonl")
    assert sum(out["change_events"].values()) == len(events) >= 1
    truth = build_one(resolve_run_config(None, WITHIN[1::2]), "source").ground_truth().changes
    changed_labels = {c.label for c in truth if c.type in ("disappear", "relocate")}
    saved = load_map(m)
    for e in events:
        assert (e["object_id"] in saved.objects.ids()) == (e["type"] != "disappeared")
        if e["type"] in ("disappeared", "moved"):
            assert e["label"] in changed_labels  # only objects the edits touched
    assert any(e["type"] in ("disappeared", "moved") for e in events)
    # the switch is off by default: no change file
    m2 = tmp_path / "m2"
    assert main(["-q", "run", *WITHIN, "--set", "source.visit=before", "--out", str(m2)]) == 0
    assert not (m2 / "changes.jsonl").exists()


@pytest.mark.slow
def test_bench_dynamic_reports_its_numbers(tmp_path, capsys):
    args = ["-q", "bench", "dynamic", "--scenes", "1", "--frames", "6", "--width", "96",
            "--height", "72", "--set", "mapping.iterations=4", "--set", "mapping.final_iterations=20",
            "--out", str(tmp_path / "d"), "--json"]  # fmt: skip
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["setup"]["width"] == 96 and out["setup"]["scenes"] == 1
    # scene 0 gets the default edits: 3 disappear, 3 relocate, 2 appear, plus an asset moved
    # with its contents (each moved object a relocation)
    assert out["changes"]["disappear"] == 3 and out["changes"]["appear"] == 2
    assert out["changes"]["relocate"] >= 4
    assert out["changes_total"] == sum(out["changes"].values())
    for k, v in out["success_rate"].items():
        assert v is None or 0.0 <= v <= 1.0, k
    assert out["false_events"] == sum(s["false_events"] for s in out["per_scene"])
    assert out["ate_before_m"] > 0.01  # the second visit's poses drift
    assert out["unaffected_objects_changed"] == 0
    assert set(out["targets"]) >= {"total_success", "false_events_per_scene", "ate_after_m"}
    assert (tmp_path / "d" / "scene00" / "map2" / "changes.jsonl").is_file()
    # gsg eval changes scores the same map against the same scene, written by gsg synth, alike
    scene = ["--preset", "small", "--seed", "0", "--frames", "6", "--width", "96", "--height",
             "72", "--disappear", "3", "--relocate", "3", "--appear", "2", "--move-assets", "1"]  # fmt: skip
    assert main(["-q", "synth", *scene, "--out", str(tmp_path / "s1"),
                 "--changed-out", str(tmp_path / "s2")]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["eval", "changes", str(tmp_path / "d" / "scene00" / "map2"),
                 str(tmp_path / "s2"), "--json"]) == 0  # fmt: skip
    ev = json.loads(capsys.readouterr().out)
    scene0 = out["per_scene"][0]
    assert ev["changes"] == out["changes"] and ev["detected"] == out["detected"]
    assert ev["success_rate"] == scene0["success"] == out["success_rate"]
    assert ev["false_events"] == scene0["false_events"] == out["false_events"]
    assert ev["relocations_split"] == out["relocations_split"]
    assert ev["missed"] == scene0["missed"] and ev["false"] == scene0["false"]


TWO_VISITS = ["--set", "source.preset=small", "--set", "source.seed=0", "--set", "source.frames=12",
              "--set", "source.width=128", "--set", "source.height=96",
              "--set", "mapping.visible_pixels=32"]  # fmt: skip
EDITS = ["--set", "source.disappear=1", "--set", "source.relocate=1", "--set", "source.appear=1"]


@pytest.mark.slow
def test_within_run_matches_run_then_update(tmp_path, capsys):
    """The two visits of one scene as one stream (``source.visit=both``,
    ``update.detect_changes``) and as ``gsg run`` (visit before) + ``gsg update`` (visit after)
    report the same events: a removed bowl, a relocated laptop (one 'moved' event, old id kept),
    a new plant."""
    from gsg_core.config import load_run_config
    from gsg_core.evaluation.changes import match_changes
    from gsg_core.pipeline import build_one

    both, m1, m2 = tmp_path / "both", tmp_path / "m1", tmp_path / "m2"
    assert main(["-q", "run", *TWO_VISITS, *EDITS, "--set", "source.visit=both",
                 "--set", "update.detect_changes=true", "--out", str(both)]) == 0  # fmt: skip
    assert main(["-q", "run", *TWO_VISITS, "--out", str(m1)]) == 0
    assert main(["-q", "update", str(m1), *TWO_VISITS, *EDITS, "--set", "source.visit=after",
                 "--out", str(m2)]) == 0  # fmt: skip
    capsys.readouterr()
    within, update = read_events(both / "changes.jsonl"), read_events(m2 / "changes.jsonl")
    assert sorted((e["type"], e["label"]) for e in within) == sorted(
        (e["type"], e["label"]) for e in update)
    for a in within:  # the same places
        b = next(e for e in update if (e["type"], e["label"]) == (a["type"], a["label"]))
        assert np.linalg.norm(np.subtract(a["center"], b["center"])) < 0.1, (a, b)
    cfg = load_run_config(None, [*TWO_VISITS[1::2], *EDITS[1::2], "source.visit=after"])
    truth = build_one(cfg, "source").ground_truth().changes
    scores = [match_changes(ev, truth).report() for ev in (within, update)]
    assert scores[0]["detected"] == scores[1]["detected"]
    assert scores[0]["false_events"] == scores[1]["false_events"]
    assert scores[0]["detected"] == {"disappear": 1, "relocate": 1, "appear": 1}
