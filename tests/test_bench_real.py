"""gsg bench real: the live replay and loop timing wrappers on a fake clock, the poses given to
held-out views of a tracked map, the Open3D-absent path, and the bench on a few real frames."""

from __future__ import annotations

import builtins
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from gsg_core.bench import odometry_baseline as ob
from gsg_core.bench.real import TimedPerception, held_out_poses, stage_times
from gsg_core.errors import SourceError
from gsg_core.io.replay import LiveReplay, TimedSource
from gsg_core.types import Camera, Frame


class FakeClock:
    """Time moves only when someone sleeps or works."""

    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.t += max(0.0, seconds)


def _frames(n: int, dt: float) -> list[Frame]:
    cam = Camera(10.0, 10.0, 4.0, 3.0, 8, 6)
    return [Frame(index=i, timestamp=5.0 + i * dt, rgb=np.zeros((6, 8, 3), np.uint8),
                  depth=np.ones((6, 8), np.float32), camera=cam) for i in range(n)]  # fmt: skip


def _consume(frames, clock: FakeClock, work: float) -> list[int]:
    got = []
    for f in frames:
        got.append(f.index)
        clock.t += work
    return got


def test_live_replay_drops_the_frames_a_busy_loop_misses() -> None:
    clock = FakeClock()
    replay = LiveReplay(_frames(10, 0.1), clock=clock)
    # busy 0.25 s per frame: at 0.25 frames 1, 2 have arrived (2 replaces 1), at 0.5 3, 4, 5 ...
    assert _consume(replay, clock, 0.25) == [0, 2, 5, 7, 9]
    assert replay.dropped == [1, 3, 4, 6, 8]
    waits = [t.taken - t.arrived for t in replay.timings]
    assert waits == pytest.approx([0.0, 0.05, 0.0, 0.05, 0.1])
    assert [t.arrived - 100.0 for t in replay.timings] == pytest.approx([0, 0.2, 0.5, 0.7, 0.9])
    assert [t.released - t.taken for t in replay.timings] == pytest.approx([0.25] * 5)


def test_live_replay_waits_for_frames_when_the_loop_is_fast() -> None:
    clock = FakeClock()
    replay = LiveReplay(_frames(4, 1 / 30), speed=0.5, clock=clock)  # twice as slow: 1/15 s
    assert _consume(replay, clock, 0.01) == [0, 1, 2, 3] and replay.dropped == []
    assert [t.taken - 100.0 for t in replay.timings] == pytest.approx([0, 1 / 15, 2 / 15, 3 / 15])
    assert clock.slept == pytest.approx([1 / 15 - 0.01] * 3)


def test_live_replay_refuses_bad_input() -> None:
    with pytest.raises(SourceError, match="no frames"):
        LiveReplay([])
    fs = _frames(3, 0.1)
    with pytest.raises(SourceError, match="backwards"):
        LiveReplay([fs[0], fs[2], fs[1]])
    with pytest.raises(SourceError, match="speed"):
        LiveReplay(fs, speed=0)


def test_stage_times_split_the_loop_between_its_wrappers() -> None:
    clock = FakeClock()

    class Source:
        camera = _frames(1, 0.1)[0].camera

        def __iter__(self):
            for f in _frames(4, 0.1):
                clock.t += 0.5  # decoding: before the frame is taken, in no stage
                yield f

        def __len__(self) -> int:
            return 4

    def detector(frame: Frame) -> list:
        clock.t += 0.2
        return []

    timed, perc = TimedSource(Source(), clock), TimedPerception(detector, clock)
    assert len(timed) == 4 and timed.camera.width == 8
    for f in timed:  # the loop: frame 2 is held out (no tracking, no perception)
        if f.index == 2:
            continue
        clock.t += 0.03 * (f.index + 1)  # tracking
        perc(f)
        clock.t += 1.0 + f.index  # mapping
    st = stage_times(timed.timings, perc.calls)
    assert st["frames"] == 3
    assert st["tracking_ms"]["mean"] == pytest.approx(1000 * (0.03 + 0.06 + 0.12) / 3)
    assert st["tracking_ms"]["max"] == pytest.approx(120.0)
    assert st["perception_s_per_frame"] == pytest.approx(0.2)
    assert st["mapping_s"]["mean"] == pytest.approx((1 + 2 + 4) / 3)
    assert st["mapping_s_total"] == pytest.approx(7.0)


def _pose(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = q * np.sign(np.linalg.det(q))
    T[:3, 3] = rng.normal(size=3)
    return T


def test_held_out_views_of_a_tracked_map_get_the_true_motion_in_its_frame() -> None:
    rng = np.random.default_rng(3)
    gt = {i: _pose(rng) for i in range(8)}
    A = _pose(rng)  # the map frame of a perfect tracker differs from the true one by A
    mapped = {i: A @ g for i, g in gt.items() if i not in (3, 7)}
    out = held_out_poses(mapped, {i: gt[i] for i in mapped}, {3: gt[3], 7: gt[7]})
    assert set(out) == {3, 7}
    for k in (3, 7):
        np.testing.assert_allclose(out[k], A @ gt[k], atol=1e-9)
    # with a drifted mapped pose the nearest mapped frame (the earlier on a tie) carries the drift
    drift = _pose(rng)
    mapped[2] = mapped[2] @ drift
    np.testing.assert_allclose(held_out_poses(mapped, gt, {3: gt[3]})[3],
                               A @ gt[2] @ drift @ np.linalg.inv(gt[2]) @ gt[3], atol=1e-9)  # fmt: skip
    assert held_out_poses({}, {}, {3: gt[3]}) == {}


def _no_open3d(monkeypatch, message: str) -> None:
    real_import = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "open3d" or name.startswith("open3d."):
            raise ImportError(message)
        if name == "libusb_package":
            raise ImportError("No module named 'libusb_package'")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "open3d", raising=False)
    monkeypatch.setattr(builtins, "__import__", fake)


def test_baseline_without_open3d_says_why(monkeypatch) -> None:
    from gsg_core.bench.real import baseline

    _no_open3d(monkeypatch, "No module named 'open3d'")
    o3d, why = ob.load_open3d()
    assert o3d is None and "open3d is not installed" in why and "gsg[odometry]" in why
    rep = baseline(_frames(3, 0.1), None, None)
    assert rep == {"available": False, "reason": why}
    _no_open3d(monkeypatch, "libusb-1.0.so.0: cannot open shared object file")
    o3d, why = ob.load_open3d()
    assert o3d is None and "libusb-1.0" in why and "libusb-package fallback failed" in why


def test_bench_skips_without_the_data(tmp_path: Path, capsys) -> None:
    from gsg_core.cli.main import main

    assert main(["bench", "real", "--data", str(tmp_path / "absent"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert "absent" in rep["skipped"] and "resolutions" not in rep
    assert main(["bench", "real", "--resolutions", "640by480", "--json"]) == 2
    assert "--resolutions" in capsys.readouterr().err


def _kabsch_ate(est: np.ndarray, gt: np.ndarray) -> float:
    """Independent aligned ATE: rigid fit of the positions by SVD, then the RMSE."""
    p, q = est[:, :3, 3], gt[:, :3, 3]
    mp, mq = p.mean(0), q.mean(0)
    U, _, Vt = np.linalg.svd((q - mq).T @ (p - mp))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    e = (p - mp) @ R.T + mq - q
    return float(np.sqrt((e * e).sum(1).mean()))


@pytest.mark.slow
def test_bench_on_four_real_frames(redkitchen: Path, tmp_path: Path, capsys) -> None:
    """gsg's part always; the Open3D baseline's where the odometry extra is installed (else the
    report must say why it is missing)."""
    from gsg_core.cli.main import main

    argv = ["bench", "real", "--data", str(redkitchen), "--frames", "4", "--resolutions",
            "80x60", "--holdout-every", "3", "--out", str(tmp_path), "--set",
            "mapping.final_iterations=0", "--set", "mapping.iterations_first=10", "--json"]  # fmt: skip
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["skipped"] is None and [r["resolution"] for r in rep["summary"]] == ["80x60"]
    r = rep["resolutions"]["80x60"]
    gt = np.stack([np.loadtxt(redkitchen / f"frame-{n:06d}.pose.txt") for n in range(150, 154)])
    for run in ("true_poses", "tracked"):
        rec = r[run]["reconstruction"]
        assert rec["train"]["n_views"] == 3 and rec["held_out"]["n_views"] == 1  # frame 2
        assert rec["train"]["psnr"] > 15 and rec["held_out"]["psnr"] > 15
        assert r[run]["frames_mapped"] == 3 and r[run]["mapping_s_per_frame"] > 0
        assert r[run]["peak_rss_mb"] > 100
    assert r["tracked"]["tracking_ms_per_frame"] > 0
    # gsg's ATE against the true poses of the frames it mapped (0, 1, 3), recomputed
    from gsg_core.io.store import read_trajectory

    traj = read_trajectory(tmp_path / "80x60-tracked")
    assert traj.frames.tolist() == [0, 1, 3]
    ate = r["tracked"]["ate"]
    assert ate["aligned_cm"] == pytest.approx(100 * _kabsch_ate(traj.poses, gt[[0, 1, 3]]),
                                              rel=1e-4, abs=1e-6)  # fmt: skip
    moved = gt[0] @ np.linalg.inv(traj.poses[0]) @ traj.poses
    unaligned = np.linalg.norm(moved[:, :3, 3] - gt[[0, 1, 3], :3, 3], axis=1)
    assert ate["unaligned_cm"] == pytest.approx(100 * np.sqrt((unaligned**2).mean()), rel=1e-4)
    base = r["baseline"]
    if ob.load_open3d()[0] is None:
        assert not base["available"] and base["reason"], base
        return
    assert base["available"] and set(base["methods"]) == set(ob.METHODS)
    for m, v in base["methods"].items():
        poses = np.asarray(v["poses"])
        # chained from the first true pose (as the source gives it: re-orthonormalised)
        np.testing.assert_allclose(poses[0], traj.true_poses[0], atol=1e-12)
        assert v["ate_all_frames"]["aligned_cm"] == pytest.approx(100 * _kabsch_ate(poses, gt),
                                                                  rel=1e-4, abs=1e-6), m  # fmt: skip
        assert v["ate_gsg_frames"]["aligned_cm"] == pytest.approx(
            100 * _kabsch_ate(poses[[0, 1, 3]], gt[[0, 1, 3]]), rel=1e-4, abs=1e-6)  # fmt: skip
        assert v["s_per_pair"] > 0 and len(v["timestamps"]) == 4
    best = min(base["methods"], key=lambda m: base["methods"][m]["ate_gsg_frames"]["aligned_cm"])
    assert base["best"] == best
    assert base["gsg_over_best_ate"] == pytest.approx(
        ate["aligned_cm"] / base["methods"][best]["ate_gsg_frames"]["aligned_cm"])


def test_bench_refuses_an_out_folder_it_did_not_write(tmp_path: Path, capsys) -> None:
    """A folder in --out where a map would go that is not a gsg map is refused before any work,
    and left as it was."""
    from gsg_core.cli.main import main

    data = tmp_path / "data"
    data.mkdir()
    out = tmp_path / "out"
    (out / "80x60-tracked").mkdir(parents=True)
    (out / "80x60-tracked" / "notes.txt").write_text("mine")
    code = main(["bench", "real", "--data", str(data), "--frames", "3", "--resolutions", "80x60",
                 "--out", str(out), "--json"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err
    assert "80x60-tracked: refusing to write there" in err
    assert (out / "80x60-tracked" / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["80x60-tracked"]
