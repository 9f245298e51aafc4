"""The run loop never loses finished work: a failing classifier still leaves the map saved, and a
resume from another or a shorter source is refused before any work."""

from __future__ import annotations

from pathlib import Path

import pytest

from gsg_core.cli.main import main
from gsg_core.io.store import load_map

TINY = ["source.preset=small", "source.width=64", "source.height=48", "source.frames=3",
        "mapping.iterations=1", "mapping.iterations_first=2", "mapping.final_iterations=2",
        "mapping.visible_pixels=20", "mapping.masks.min_mask_area=4"]  # fmt: skip


def sets(*extra: str) -> list[str]:
    return [a for s in (*TINY, *extra) for a in ("--set", s)]


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("loop") / "map"
    assert main(["-q", "run", *sets(), "--out", str(out)]) == 0
    return out


def test_a_failing_classifier_leaves_the_map_saved_and_exits_non_zero(tmp_path, capsys):
    out = tmp_path / "m"
    # the mock LLM with no category table and no default raises LLMError for every object
    code = main(["-q", "run", *sets("llm.type=mock", "llm.default_category=null"),
                 "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 1
    assert "saved to" in err and str(out) in err and "categories unknown" in err
    saved = load_map(out)
    assert len(saved.objects) > 0 and len(saved.gaussians) > 0
    assert all(o.category is None for o in saved.objects)
    assert saved.graph is not None  # the graph is there, without 'on' edges of unknown objects


def test_resume_from_another_source_is_refused(tiny_map: Path, capsys, monkeypatch):
    import gsg_core.run as run

    def no_work(*a, **k):
        raise AssertionError("the run loop started")

    monkeypatch.setattr(run, "run_loop", no_work)
    assert main(["-q", "run", "--resume", str(tiny_map), "--set", "source.seed=7"]) == 2
    err = capsys.readouterr().err
    assert "source.seed" in err and str(tiny_map) in err


def test_resume_from_a_shorter_source_is_refused(tiny_map: Path, capsys, monkeypatch):
    import gsg_core.run as run

    monkeypatch.setattr(run, "run_loop", lambda *a, **k: pytest.fail("the run loop started"))
    assert main(["-q", "run", "--resume", str(tiny_map), "--set", "source.frames=2"]) == 2
    err = capsys.readouterr().err
    assert "2 frames" in err and "3" in err
