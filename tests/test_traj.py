"""Trajectory errors (gsg_core.geometry, gsg_core.evaluation.traj) against hand-computed values,
an independent float64 reference and evo itself (when installed); the map's trajectory files
(gsg_core.io.store) round trip; `gsg eval traj` on a saved map."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gsg_core.cli.main import main
from gsg_core.errors import MapFormatError, ShapeError
from gsg_core.evaluation.traj import associate, trajectory_errors
from gsg_core.gaussians import Gaussians, ObjectTable
from gsg_core.geometry import (
    ate_rmse,
    pose_from_quat_trans_np,
    relative_pose_errors,
    rotation_angle_np,
    umeyama_se3_np,
)
from gsg_core.io import store
from gsg_core.io.store import MappedView, extend_trajectory, read_tum_file, tum_text
from gsg_core.types import Camera

CAM = Camera(50.0, 50.0, 32.0, 24.0, 64, 48)


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return pose_from_quat_trans_np(q / np.linalg.norm(q), np.zeros(3))[:3, :3]


def _circle(n: int = 12, r: float = 2.0, h: float = 1.5) -> np.ndarray:
    """[n,4,4] cameras on a circle of radius r about the z axis at height h, turning with it."""
    return np.stack([_pose(_rz(2 * math.pi * k / n), [r * math.cos(2 * math.pi * k / n),
                                                      r * math.sin(2 * math.pi * k / n), h])
                     for k in range(n)])  # fmt: skip


def _noisy(gt: np.ndarray, seed: int = 0, sigma: float = 0.05) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for T in gt:
        axis = rng.normal(size=3)
        d = pose_from_quat_trans_np(np.r_[1.0, 0.02 * axis], rng.normal(size=3) * sigma)
        out.append(T @ d)
    return np.stack(out)


# ------------------------------------------------------------------------ hand-computed values


def test_a_rigid_transform_gives_zero_after_alignment_and_a_known_value_before() -> None:
    gt = _circle(r=2.0)
    G = _pose(_rz(math.pi / 2), [0.0, 0.0, 5.0])  # a quarter turn about z, 5 m up
    est = np.stack([G @ T for T in gt])
    # each position turns by 90 degrees on the circle (chord r * sqrt 2) and rises 5 m
    assert ate_rmse(est, gt) == pytest.approx(math.sqrt(2 * 2.0**2 + 5.0**2), abs=1e-12)
    assert ate_rmse(est, gt, align=True) < 1e-12
    trans, rot = relative_pose_errors(est, gt)
    assert len(trans) == len(gt) - 1 and trans.max() < 1e-12 and rot.max() < 1e-7
    res = trajectory_errors(np.arange(12.0), est, np.arange(12.0), gt)
    assert res["ate_m"]["aligned"]["rmse"] < 1e-12
    assert res["ate_m"]["unaligned"]["rmse"] == pytest.approx(math.sqrt(33.0), abs=1e-12)
    R = np.array(res["alignment"]["rotation"])  # the alignment undoes G
    assert np.abs(R - _rz(-math.pi / 2)).max() < 1e-12
    assert np.abs(np.array(res["alignment"]["translation"]) - [0, 0, -5.0]).max() < 1e-12


def test_rpe_of_a_known_motion_error() -> None:
    """The true camera moves 1 m along x per frame; the estimate 1.1 m and turns 2 degrees more
    about z each frame: RPE 0.1 m and 2 degrees for every pair."""
    n = 6
    gt = np.stack([_pose(np.eye(3), [k, 0.0, 0.0]) for k in range(n)])
    est = [np.eye(4)]
    step = _pose(_rz(math.radians(2.0)), [1.1, 0.0, 0.0])
    for _ in range(n - 1):
        est.append(est[-1] @ step)
    est = np.stack(est)
    # E = (Q_i^-1 Q_j)^-1 P_i^-1 P_j = translate(-1 x) @ step: translation (0.1, 0, 0)
    trans, rot = relative_pose_errors(est, gt)
    assert np.allclose(trans, 0.1, atol=1e-12) and np.allclose(np.degrees(rot), 2.0, atol=1e-10)
    trans2, _ = relative_pose_errors(est, gt, delta=2)
    assert len(trans2) == 2  # pairs (0, 2), (2, 4)


def test_rotation_angle_is_accurate_near_zero_and_pi() -> None:
    for a in (1e-9, 1e-4, 0.5, math.pi - 1e-7, math.pi):
        assert rotation_angle_np(_rz(a)) == pytest.approx(a, rel=1e-9, abs=1e-15)


def test_umeyama_matches_kabsch_from_scipy() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 3))
    R_true, t_true = _random_rotation(rng), rng.normal(size=3)
    dst = src @ R_true.T + t_true + rng.normal(size=(30, 3)) * 0.01
    R, t = umeyama_se3_np(src, dst)
    ref, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    assert np.abs(R - ref.as_matrix()).max() < 1e-10
    assert np.abs(t - (dst.mean(0) - R @ src.mean(0))).max() < 1e-12
    with pytest.raises(ShapeError, match="degenerate"):
        umeyama_se3_np(np.outer(np.arange(5.0), [1, 2, 3]), np.outer(np.arange(5.0), [1, 0, 0]))


def test_association_pairs_nearest_within_max_diff() -> None:
    gt_t = np.arange(0.0, 2.0, 0.1)  # 20 poses
    est_t = np.array([0.004, 0.2, 0.31, 0.45, 0.7051, 1.5, 3.0])
    ie, ig = associate(est_t, gt_t, max_diff=0.01)
    # 0.31 is 0.01 from 0.3 (kept, the bound is inclusive up to rounding); 0.45 is 0.05 from
    # both neighbours (dropped); 0.7051 is 0.0051 from 0.7; 3.0 is beyond the end
    assert ie.tolist() == [0, 1, 2, 4, 5] and ig.tolist() == [0, 2, 3, 7, 15]
    # the brute-force rule: for each of the shorter, the first nearest of the longer
    rng = np.random.default_rng(1)
    a, b = np.sort(rng.uniform(0, 10, 50)), np.sort(rng.uniform(0, 10, 80))
    ia, ib = associate(a, b, max_diff=0.05)
    want = [(i, int(np.argmin(np.abs(b - s)))) for i, s in enumerate(a)
            if np.abs(b - s).min() <= 0.05]  # fmt: skip
    assert list(zip(ia.tolist(), ib.tolist(), strict=True)) == want
    ib2, ia2 = associate(b, a, max_diff=0.05)  # the shorter one leads whichever is the estimate
    assert ia2.tolist() == ia.tolist() and ib2.tolist() == ib.tolist()
    ia3, ib3 = associate(a[::-1].copy(), b[::-1].copy(), max_diff=0.05)  # unsorted: same pairs
    assert sorted(zip((49 - ia3).tolist(), (79 - ib3).tolist(), strict=True)) == want


def test_errors_after_association_equal_the_float64_reference() -> None:
    """A noisy estimate at shifted timestamps with frames missing, against a reference computed
    here from the definitions (an independent re-implementation with scipy's Kabsch)."""
    from scipy.spatial.transform import Rotation

    gt = _circle(n=40)
    gt_t = np.arange(40) / 30.0
    keep = np.array([k for k in range(40) if k % 7 != 3])
    G = _pose(_random_rotation(np.random.default_rng(5)), [0.3, -1.0, 2.0])
    est = np.stack([G @ T for T in _noisy(gt[keep])])
    res = trajectory_errors(gt_t[keep] + 0.003, est, gt_t, gt)
    assert res["poses"] == {"estimated": len(keep), "true": 40, "matched": len(keep)}
    g = gt[keep]
    d = est[:, :3, 3] - g[:, :3, 3]
    assert res["ate_m"]["unaligned"]["rmse"] == pytest.approx(
        math.sqrt((d * d).sum(1).mean()), abs=1e-12)  # fmt: skip
    pe, pg = est[:, :3, 3], g[:, :3, 3]
    rot, _ = Rotation.align_vectors(pg - pg.mean(0), pe - pe.mean(0))
    moved = (pe - pe.mean(0)) @ rot.as_matrix().T + pg.mean(0)
    e = np.linalg.norm(moved - pg, axis=1)
    ate = res["ate_m"]["aligned"]
    assert ate["rmse"] == pytest.approx(math.sqrt((e * e).mean()), abs=1e-10)
    assert ate["max"] == pytest.approx(e.max(), abs=1e-10) and ate["n"] == len(keep)
    t_err, r_err = [], []
    for i in range(len(keep) - 1):
        Q = np.linalg.inv(g[i]) @ g[i + 1]
        P = np.linalg.inv(est[i]) @ est[i + 1]
        E = np.linalg.inv(Q) @ P
        t_err.append(np.linalg.norm(E[:3, 3]))
        r_err.append(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))
    rpe = res["rpe"]
    assert rpe["translation_m"]["rmse"] == pytest.approx(
        math.sqrt(np.mean(np.square(t_err))), abs=1e-10)  # fmt: skip
    assert rpe["rotation_deg"]["rmse"] == pytest.approx(
        math.sqrt(np.mean(np.square(r_err))), abs=1e-8)  # fmt: skip
    assert rpe["rotation_deg"]["median"] == pytest.approx(np.median(r_err), abs=1e-8)
    with pytest.raises(ShapeError, match="within 0.01 s"):
        trajectory_errors(gt_t + 100.0, gt, gt_t, gt)


def test_errors_equal_evo(tmp_path: Path) -> None:
    """evo's own APE (-a and not) and RPE (delta 1 frame, translation and angle in degrees) on
    the TUM files gsg writes."""
    evo_sync = pytest.importorskip("evo.core.sync")
    from evo.core import metrics
    from evo.tools import file_interface

    gt = _circle(n=50)
    gt_t = 1305031102.0 + np.arange(50) / 30.0
    keep = np.array([k for k in range(50) if k % 9 != 4])
    G = _pose(_random_rotation(np.random.default_rng(2)), [1.0, 2.0, -0.5])
    est = np.stack([G @ T for T in _noisy(gt[keep], seed=4)])
    (tmp_path / "gt.txt").write_text(tum_text(gt_t, gt))
    (tmp_path / "est.txt").write_text(tum_text(gt_t[keep] + 0.004, est))
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    ref, traj = evo_sync.associate_trajectories(ref, traj, max_diff=0.01)

    def evo_value(metric, data) -> dict:
        metric.process_data(data)
        return metric.get_all_statistics()

    rel = metrics.PoseRelation
    unaligned = evo_value(metrics.APE(rel.translation_part), (ref, traj))
    rpe_t = evo_value(metrics.RPE(rel.translation_part, 1, metrics.Unit.frames), (ref, traj))
    rpe_r = evo_value(metrics.RPE(rel.rotation_angle_deg, 1, metrics.Unit.frames), (ref, traj))
    traj.align(ref)
    aligned = evo_value(metrics.APE(rel.translation_part), (ref, traj))

    e_t, e_p = read_tum_file(tmp_path / "est.txt")
    g_t, g_p = read_tum_file(tmp_path / "gt.txt")
    res = trajectory_errors(e_t, e_p, g_t, g_p)
    assert res["poses"]["matched"] == len(keep)
    for ours, theirs in ((res["ate_m"]["aligned"], aligned),
                         (res["ate_m"]["unaligned"], unaligned),
                         (res["rpe"]["translation_m"], rpe_t),
                         (res["rpe"]["rotation_deg"], rpe_r)):  # fmt: skip
        for k in ("rmse", "mean", "median", "std", "min", "max"):
            assert ours[k] == pytest.approx(theirs[k], abs=1e-6), k


# ---------------------------------------------------------------------------- the map's files


def _views(gt: np.ndarray, frames: range, true: bool = True,
           cam: Camera = CAM) -> list[MappedView]:  # fmt: skip
    """Views of source frames ``frames`` at 30 fps, with the true poses ``gt[k]`` or none."""
    return [MappedView(k, k / 30.0, cam, gt[k] if true else None) for k in frames]


def _save_with(tmp_path: Path, traj) -> Path:
    gs = Gaussians.empty()
    return store.save_map(tmp_path / "map", gs, ObjectTable(), frames_seen=len(traj or []),
                          extra_files=store.trajectory_files(traj))  # fmt: skip


def test_trajectory_round_trips_through_a_saved_map(tmp_path: Path) -> None:
    gt = _circle(n=6)
    est = _noisy(gt, seed=1)
    run = extend_trajectory(None, _views(gt, range(4)), list(est[:4]), new_visit=False)
    resumed = extend_trajectory(run, _views(gt, range(4, 6)), list(est[4:]), new_visit=False)
    other = Camera(60.0, 60.0, 40.0, 30.0, 80, 60)
    updated = extend_trajectory(resumed, _views(gt, range(3), true=False, cam=other),
                                list(est[:3]), new_visit=True)  # fmt: skip
    m = store.load_map(_save_with(tmp_path, updated))
    t = m.trajectory
    assert len(t) == 9 and t.frames.tolist() == [0, 1, 2, 3, 4, 5, 0, 1, 2]
    assert t.visits.tolist() == [0] * 6 + [1] * 3 and t.cameras == [CAM, other]
    assert t.camera(0) == CAM and t.camera(8) == other
    assert np.array_equal(t.timestamps, [k / 30.0 for k in (0, 1, 2, 3, 4, 5, 0, 1, 2)])
    assert np.abs(t.poses - np.concatenate([est, est[:3]])).max() < 1e-8
    assert t.has_true.tolist() == [True] * 6 + [False] * 3
    assert np.abs(t.true_poses[:6] - gt).max() < 1e-8 and np.isnan(t.true_poses[6:]).all()
    assert t.row_of_frame(1) == 7 and t.row_of_frame(1, visit=0) == 1 and t.row_of_frame(5) is None
    lines = (m.path / "trajectory.txt").read_text().splitlines()
    assert lines[0].startswith("#") and len(lines) == 10
    assert all(len(line.split(" ")) == 8 for line in lines[1:])  # one space: evo's reader
    assert len((m.path / "trajectory_gt.txt").read_text().splitlines()) == 7


def test_a_map_without_a_trajectory_loads(tmp_path: Path) -> None:
    m = store.load_map(_save_with(tmp_path, None))
    assert m.trajectory is None and not (m.path / "trajectory.txt").exists()


@pytest.mark.parametrize("fault", ["no_views", "gt_short", "bad_line", "bad_frames"])
def test_trajectory_files_that_do_not_fit_are_named(tmp_path: Path, fault: str) -> None:
    gt = _circle(n=3)
    traj = extend_trajectory(None, _views(gt, range(3)), list(gt), new_visit=False)
    path = _save_with(tmp_path, traj)
    if fault == "no_views":
        (path / "views.json").unlink()
        want = "views.json is missing"
    elif fault == "gt_short":
        gt = path / "trajectory_gt.txt"
        gt.write_text("\n".join(gt.read_text().splitlines()[:-1]) + "\n")
        want = "trajectory_gt.txt: 2 poses"
    elif fault == "bad_line":
        p = path / "trajectory.txt"
        p.write_text(p.read_text() + "0.5 1 2 3\n")
        want = "trajectory.txt line 5: expected 8 numbers"
    else:
        p = path / "views.json"
        v = json.loads(p.read_text())
        v["frame"] = [0, 1]
        p.write_text(json.dumps(v))
        want = "'frame' must be a list of 3 integers"
    with pytest.raises(MapFormatError, match=want):
        store.load_map(path)


# ------------------------------------------------------------------------------ gsg eval traj


def _eval(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["-q", "eval", "traj", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_eval_traj_against_the_maps_true_poses_and_a_gt_file(tmp_path: Path, capsys) -> None:
    gt = _circle(n=10)
    G = _pose(_rz(0.3), [1.0, 0.0, 0.0])
    est = [G @ T for T in gt]
    path = _save_with(tmp_path, extend_trajectory(None, _views(gt, range(10)), est,
                                                  new_visit=False))  # fmt: skip
    rc, out, err = _eval(capsys, str(path), "--json")
    assert rc == 0, err
    res = json.loads(out)
    assert res["gt"] == str(path / "trajectory_gt.txt") and res["poses"]["matched"] == 10
    assert res["ate_m"]["aligned"]["rmse"] < 1e-7
    assert res["ate_m"]["unaligned"]["rmse"] == pytest.approx(ate_rmse(np.stack(est), gt), abs=1e-7)
    assert res["rpe"]["translation_m"]["rmse"] < 1e-7 and res["rpe"]["translation_m"]["n"] == 9
    gt_file = tmp_path / "gt.txt"
    gt_file.write_text(tum_text(np.arange(10) / 30.0 + 0.002, np.stack(est)))
    rc, out, _ = _eval(capsys, str(path), "--gt", str(gt_file), "--json")
    assert rc == 0 and json.loads(out)["ate_m"]["unaligned"]["rmse"] < 1e-7
    rc, out, _ = _eval(capsys, str(path))
    assert rc == 0 and "ATE, SE(3)-aligned: RMSE 0.0000 m" in out and "over 9 pairs" in out


def test_eval_traj_errors_name_what_is_missing(tmp_path: Path, capsys) -> None:
    gt = _circle(n=4)
    path = _save_with(tmp_path, extend_trajectory(None, _views(gt, range(4), true=False),
                                                  list(gt), new_visit=False))  # fmt: skip
    rc, out, err = _eval(capsys, str(path))
    assert rc == 2 and out == "" and "had no true poses" in err and "--gt FILE" in err
    rc, _, err = _eval(capsys, str(path), "--gt", str(tmp_path / "nope.txt"))
    assert rc == 2 and "nope.txt" in err and "Traceback" not in err
    far = tmp_path / "far.txt"
    far.write_text(tum_text(np.arange(4) + 50.0, _circle(n=4)))
    rc, _, err = _eval(capsys, str(path), "--gt", str(far))
    assert rc == 2 and "within 0.01 s" in err and "--max-diff" in err
    rc, _, err = _eval(capsys, str(path), "--visit", "3")
    assert rc == 2 and "has visits 0" in err
    empty = _save_with(tmp_path / "e", None)
    rc, _, err = _eval(capsys, str(empty))
    assert rc == 1 and "holds no trajectory.txt" in err
