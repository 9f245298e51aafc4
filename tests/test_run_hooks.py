"""The run-phase hooks a viewer or a live server gets: what they carry, in which order, and
snapshots that later frames do not change."""

from __future__ import annotations

import numpy as np
import torch

from gsg_core import hookimpl
from gsg_core.config import load_run_config
from gsg_core.io.store import load_map
from gsg_core.run import run_mapping

TINY = ["source.preset=small", "source.width=64", "source.height=48", "source.frames=3",
        "mapping.iterations=1", "mapping.iterations_first=2", "mapping.final_iterations=2",
        "mapping.visible_pixels=20", "mapping.masks.min_mask_area=4"]  # fmt: skip


class Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.snapshots: list = []

    @hookimpl
    def gsg_run_started(self, command, out):
        self.calls.append(("started", command, out))

    @hookimpl
    def gsg_frame_done(self, frame_index, n_gaussians, rgb, depth, pose, camera):
        assert rgb.shape == (camera.height, camera.width, 3) and rgb.dtype == np.uint8
        assert depth.shape == (camera.height, camera.width) and pose.shape == (4, 4)
        self.calls.append(("frame", frame_index, n_gaussians))

    @hookimpl
    def gsg_map_snapshot(self, snapshot):
        self.snapshots.append(snapshot)

    @hookimpl
    def gsg_map_saved(self, path, final):
        self.calls.append(("saved", path, final))

    @hookimpl
    def gsg_run_finished(self, out, ok):
        self.calls.append(("finished", out, ok))


def test_a_listener_sees_every_phase_and_snapshots_stay_as_taken(tmp_path):
    rec = Recorder()
    out = tmp_path / "m"
    config = load_run_config(None, [*TINY, "mapping.checkpoint_every=2"])
    res = run_mapping(config, out, listeners=(rec,))
    kinds = [c[0] for c in rec.calls]
    assert kinds == ["started", "frame", "frame", "saved", "frame", "saved", "finished"]
    assert rec.calls[0] == ("started", "run", str(out))
    assert rec.calls[3] == ("saved", str(out), False)  # the checkpoint after 2 frames
    assert rec.calls[-2:] == [("saved", str(out), True), ("finished", str(out), True)]
    assert [c[1] for c in rec.calls if c[0] == "frame"] == [0, 1, 2]
    assert len(rec.snapshots) == 3 and [s.frame_index for s in rec.snapshots] == [0, 1, 2]
    first, last = rec.snapshots[0], rec.snapshots[-1]
    # each snapshot keeps the map of its frame: sizes match the frame events, and the final
    # map (after the final pass) differs from the first frame's
    assert [len(s.gaussians) for s in rec.snapshots] == [c[2] for c in rec.calls if c[0] == "frame"]
    assert len(first.gaussians) <= len(last.gaussians)
    saved = load_map(out)
    assert len(saved.gaussians) == res.n_gaussians == len(last.gaussians)
    assert not torch.equal(saved.gaussians.colors, last.gaussians.colors)  # refined after it
    # the object table is a copy: the run's later fusion did not reach the first snapshot
    assert first.objects is not last.objects
    assert all(first.objects[i].n_obs <= last.objects[i].n_obs for i in first.objects.ids()
               if i in last.objects)  # fmt: skip
    assert any(first.objects[i].n_obs < last.objects[i].n_obs for i in first.objects.ids()
               if i in last.objects)  # fmt: skip


def test_a_failed_run_still_reports_finished_not_ok(tmp_path, monkeypatch):
    import gsg_core.mapping.mapper as mapper

    rec = Recorder()

    def boom(self, *a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(mapper.Mapper, "map_frame", boom)
    config = load_run_config(None, TINY)
    try:
        run_mapping(config, tmp_path / "m", listeners=(rec,))
    except RuntimeError:
        pass
    assert rec.calls[0][0] == "started" and rec.calls[-1] == ("finished", str(tmp_path / "m"), False)
    from gsg_core.registry import default_registry

    assert not any(isinstance(p, Recorder) for p in default_registry().pm.get_plugins())
