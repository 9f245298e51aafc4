"""End to end: `gsg run` on a tiny synthetic scene, checkpoints, a crash, SIGKILL and --resume;
the eval and render commands on the result."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gsg_core.cli.main import main
from gsg_core.io.store import load_map

TINY = ["source.preset=small", "source.width=64", "source.height=48", "source.frames=4",
        "mapping.iterations=2", "mapping.iterations_first=4", "mapping.visible_pixels=20",
        "mapping.masks.min_mask_area=4"]  # fmt: skip


def sets(*extra: str) -> list[str]:
    out = []
    for s in (*TINY, *extra):
        out += ["--set", s]
    return out


def run_json(capsys, argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "map"
    assert main(["-q", "run", *sets("mapping.holdout_every=3"), "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_run_writes_a_complete_map(tiny_map: Path) -> None:
    m = load_map(tiny_map, keyframes=True)
    assert m.manifest.frames_seen == 4
    assert m.manifest.stats["frames_mapped"] == 3 and m.manifest.stats["frames_held_out"] == 1
    assert len(m.gaussians) > 500 and len(m.objects) >= 1
    assert m.manifest.config["source"]["type"] == "synthetic"
    assert m.manifest.config["mapping"]["holdout_every"] == 3
    assert (tiny_map / "config.yaml").is_file()
    assert m.graph is not None and any(n.get("id") == 0 or "label" in n for n in m.graph["nodes"])
    assert [k.index for k in m.keyframes] == [0]  # keyframe_every=5: only the first mapped frame


@pytest.mark.slow
def test_run_json_summary(tmp_path: Path, capsys) -> None:
    s = run_json(capsys, ["-q", "run", *sets("source.frames=2"), "--out", str(tmp_path / "m"),
                          "--json"])  # fmt: skip
    assert s["frames_mapped"] == 2 and s["map"] == str(tmp_path / "m")
    assert s["n_gaussians"] == len(load_map(tmp_path / "m").gaussians)
    assert sum(s["objects_by_label"].values()) == s["n_objects"]
    assert s["seconds_per_frame"] > 0 and s["peak_rss_mb"] > 0


@pytest.mark.slow
def test_resume_continues_where_it_stopped(tmp_path: Path, capsys) -> None:
    m = tmp_path / "m"
    first = run_json(
        capsys, ["-q", "run", *sets("mapping.max_frames=2"), "--out", str(m), "--json"]
    )
    assert first["frames_seen"] == 2
    part = load_map(m)
    ids_before = part.objects.ids()
    s = run_json(
        capsys, ["-q", "run", "--resume", str(m), "--set", "mapping.max_frames=0", "--json"]
    )
    assert s["resumed_from_frame"] == 2 and s["frames_seen"] == 4 and s["frames_mapped"] == 4
    done = load_map(m)
    assert done.manifest.frames_seen == 4
    assert set(ids_before) <= set(done.objects.ids())  # ids kept, never reused
    assert done.objects.next_id >= part.objects.next_id
    assert len(done.gaussians) >= len(part.gaussians) * 0.9


@pytest.mark.slow
def test_crash_mid_run_keeps_last_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gsg_core.mapping.mapper as mapper
    import gsg_core.run as run

    m = tmp_path / "m"
    calls = {"n": 0}
    real = mapper.Mapper.map_frame

    def crashing(self, frame, dets, pose):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("simulated crash in frame 2")
        return real(self, frame, dets, pose)

    monkeypatch.setattr(mapper.Mapper, "map_frame", crashing)
    with pytest.raises(RuntimeError, match="simulated"):
        run.run_mapping(
            run.resolve_run_config(None, [*TINY, "mapping.checkpoint_every=1"]), m
        )
    saved = load_map(m)
    assert saved.manifest.frames_seen == 2 and saved.manifest.stats["frames_mapped"] == 2
    monkeypatch.setattr(mapper.Mapper, "map_frame", real)
    res = run.run_mapping(run.resolve_run_config(None, [], resume=m), m, resume=m)
    assert res.resumed_from == 2 and res.frames_seen == 4


@pytest.mark.slow
def test_sigkill_leaves_a_loadable_map_and_resume_finishes(tmp_path: Path) -> None:
    m = tmp_path / "m"
    argv = [sys.executable, "-m", "gsg_core.cli.main", "-q", "run",
            *sets("source.frames=12"), "--checkpoint-every", "1", "--out", str(m)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            if (m / "manifest.json").is_file():
                if json.loads((m / "manifest.json").read_text())["frames_seen"] >= 2:
                    break
            time.sleep(0.05)
        assert proc.poll() is None, "the run finished before it could be killed"
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    saved = load_map(m)  # whatever moment it died at, the last complete map is there
    seen = saved.manifest.frames_seen
    assert 2 <= seen < 12
    r = subprocess.run([sys.executable, "-m", "gsg_core.cli.main", "-q", "run", "--resume", str(m),
                        "--json"], env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["resumed_from_frame"] == seen and s["frames_seen"] == 12


@pytest.mark.slow
def test_eval_and_render_commands(tiny_map: Path, tmp_path: Path, capsys) -> None:
    rec = run_json(capsys, ["-q", "eval", "recon", str(tiny_map), "--json"])
    assert rec["train"]["n_views"] == 3 and rec["held_out"]["n_views"] == 1
    assert rec["held_out"]["frames"] == [2]
    assert rec["train"]["psnr"] > 15 and rec["train"]["depth_l1_m"] < 0.2
    assert rec["lpips_available"] in (True, False) and (rec["lpips_available"] or rec["lpips_note"])
    sem = run_json(capsys, ["-q", "eval", "semseg", str(tiny_map), "--json"])
    assert 0.0 <= sem["miou"] <= 1.0 and 0.0 <= sem["macc"] <= 1.0
    assert sem["class_method"] == "feature"
    for mode in ("color", "depth", "objects"):
        out = tmp_path / f"{mode}.png"
        assert (
            main(["-q", "render", str(tiny_map), "--frame", "1", "--mode", mode, "--out", str(out)])
            == 0
        )
        import cv2

        img = cv2.imread(str(out))
        assert img.shape == (48, 64, 3) and img.max() > 0
    pose = tmp_path / "pose.txt"
    np.savetxt(pose, load_map(tiny_map, keyframes=True).keyframes[0].pose)
    assert (
        main(["-q", "render", str(tiny_map), "--pose", str(pose), "--out", str(tmp_path / "p.png")])
        == 0
    )


def test_render_graph_dispatch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import types

    called = {}
    fake = types.ModuleType("gsg_core.graph.graph_plot")
    fake.render_graph_png = lambda m, out: called.setdefault("args", (m, out))
    monkeypatch.setitem(sys.modules, "gsg_core.graph.graph_plot", fake)
    assert main(["-q", "render", "graph", "MAPDIR", "--out", str(tmp_path / "g.png")]) == 0
    assert called["args"] == ("MAPDIR", str(tmp_path / "g.png"))


def test_bad_map_is_a_clean_error(tmp_path: Path, capsys) -> None:
    assert main(["-q", "eval", "recon", str(tmp_path)]) == 1
    assert "manifest.json is missing" in capsys.readouterr().err


@pytest.mark.slow
def test_run_prints_a_summary(tmp_path: Path, capsys) -> None:
    out = tmp_path / "m"
    assert main(["-q", "run", *sets("source.frames=2"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mapped 2 frames" in text and "s/frame" in text and "Gaussians" in text
    assert f"map: {out}" in text


class _LiveStream:
    """A frame source of unknown length (``__len__`` -1, as a live camera reports)."""

    def __init__(self, frames) -> None:
        self._frames = frames

    def __len__(self) -> int:
        return -1

    def __iter__(self):
        return iter(self._frames)

    @property
    def camera(self):
        return self._frames[0].camera


def test_a_live_stream_of_unknown_length_maps(tmp_path) -> None:
    import mapping_scene as ms

    from gsg_core.interfaces import source_length
    from gsg_core.pipeline import build
    from gsg_core.run import resolve_run_config, run_mapping

    frames = ms.frames(2, 32, 24)
    live = _LiveStream(frames)
    assert source_length(live) is None and source_length(frames) == 2
    config = resolve_run_config(None, ["detector.type=none", "mapping.final_iterations=2",
                                       "mapping.iterations_first=2", "mapping.iterations=1"])  # fmt: skip
    comps = build(config, source=False)
    comps.source = live
    res = run_mapping(config, tmp_path / "m", components=comps, progress=lambda it, **kw: it)
    assert res.frames_mapped == 2
