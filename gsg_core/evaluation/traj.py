"""Trajectory error of a map: ATE and RPE of the poses its frames were mapped with, computed as
the evo tool computes them (float64 throughout).

- **Association** (evo's ``nearest_time`` sync, default ``max_diff`` 0.01 s): every timestamp of
  the trajectory with fewer poses (the estimate when both have as many) is paired with the nearest
  timestamp of the other, the earlier one on a tie, when they differ by at most ``max_diff``;
  others are dropped.
- **ATE** (``evo_ape tum GT EST`` and, aligned, ``evo_ape tum GT EST -a``): the distance between
  estimated and true camera positions of each pair, metres; aligned, the estimate is first moved
  by the rigid transform that best fits its positions onto the true ones (Umeyama, no scale).
- **RPE per frame** (``evo_rpe tum GT EST --delta 1 --delta_unit f``, and ``-r angle_deg`` for the
  rotation): for consecutive pairs i, j the error of the estimated motion against the true one,
  E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j); translation |t(E)| in metres and rotation angle(R(E)) in
  degrees. No alignment: RPE does not change under a rigid transform of either trajectory.

Each error list is summarised as evo summarises it: rmse, mean, median, std (population), min,
max.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from gsg_core.errors import ConfigError, MapFormatError, ShapeError
from gsg_core.geometry import ate_errors, relative_pose_errors, umeyama_se3_np
from gsg_core.io.store import (
    TRAJECTORY,
    TRAJECTORY_GT,
    read_manifest,
    read_trajectory,
    read_tum_file,
)

MAX_DIFF = 0.01
"""Default largest timestamp difference of an associated pair, seconds (evo's default)."""


def associate(stamps_est: np.ndarray, stamps_gt: np.ndarray,
              max_diff: float = MAX_DIFF) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Indices (into the estimate, into the ground truth) of associated poses, in the order of
    the shorter trajectory (the estimate when both are as long): each of its timestamps goes to
    the nearest of the other's (the earlier on a tie) if they differ by at most ``max_diff``
    seconds. A pose of the longer trajectory may be used twice."""
    est, gt = np.asarray(stamps_est, np.float64), np.asarray(stamps_gt, np.float64)
    if est.ndim != 1 or gt.ndim != 1:
        raise ShapeError(f"associate: timestamps must be 1-D, got {est.shape} and {gt.shape}")
    gt_longer = len(gt) > len(est)
    short, long_ = (est, gt) if gt_longer else (gt, est)
    if len(short) == 0 or len(long_) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if np.all(np.diff(long_) >= 0):
        hi = np.searchsorted(long_, short, side="left").clip(0, len(long_) - 1)
        lo = (hi - 1).clip(0)
        pick = np.where(np.abs(long_[lo] - short) <= np.abs(long_[hi] - short), lo, hi)
    else:  # unsorted: the first nearest, one timestamp at a time
        pick = np.array([int(np.argmin(np.abs(long_ - s))) for s in short])
    ok = np.abs(long_[pick] - short) <= max_diff
    i_short, i_long = np.flatnonzero(ok), pick[ok].astype(np.int64)
    return (i_short, i_long) if gt_longer else (i_long, i_short)


def error_stats(errors: np.ndarray) -> dict[str, Any] | None:
    """rmse, mean, median, std, min, max and the count of an error list (None when empty)."""
    e = np.asarray(errors, np.float64)
    if len(e) == 0:
        return None
    return {"rmse": math.sqrt(float(np.mean(e * e))), "mean": float(np.mean(e)),
            "median": float(np.median(e)), "std": float(np.std(e)), "min": float(e.min()),
            "max": float(e.max()), "n": int(len(e))}  # fmt: skip


def trajectory_errors(stamps_est: np.ndarray, poses_est: np.ndarray, stamps_gt: np.ndarray,
                      poses_gt: np.ndarray, *, max_diff: float = MAX_DIFF,
                      delta: int = 1) -> dict[str, Any]:  # fmt: skip
    """ATE (aligned and not) and RPE over ``delta`` frames of an estimated trajectory ([N]
    timestamps, [N,4,4] camera-to-world poses) against a true one ([M], [M,4,4]), as in the
    module docstring. ShapeError when no timestamps associate; ``ate_m.aligned`` is None (with
    ``alignment_note``) when the positions are too few or on one line to align."""
    poses_est = np.asarray(poses_est, np.float64).reshape(-1, 4, 4)
    poses_gt = np.asarray(poses_gt, np.float64).reshape(-1, 4, 4)
    ie, ig = associate(stamps_est, stamps_gt, max_diff)
    if len(ie) == 0:
        raise ShapeError(f"no timestamps of the {len(poses_est)} estimated and {len(poses_gt)} "
                         f"true poses are within {max_diff} s of each other")  # fmt: skip
    est, gt = poses_est[ie], poses_gt[ig]
    out: dict[str, Any] = {
        "poses": {"estimated": len(poses_est), "true": len(poses_gt), "matched": len(ie)},
        "max_diff_s": max_diff,
        "ate_m": {"aligned": None, "unaligned": error_stats(ate_errors(est, gt))},
        "alignment": None, "alignment_note": "",
    }  # fmt: skip
    try:
        R, t = umeyama_se3_np(est[:, :3, 3], gt[:, :3, 3])
    except ShapeError as exc:
        out["alignment_note"] = str(exc)
    else:
        out["ate_m"]["aligned"] = error_stats(ate_errors(est, gt, align=True))
        out["alignment"] = {"rotation": R.tolist(), "translation": t.tolist()}
    trans, rot = relative_pose_errors(est, gt, delta)
    out["rpe"] = {"delta_frames": delta, "translation_m": error_stats(trans),
                  "rotation_deg": error_stats(np.degrees(rot))}  # fmt: skip
    return out


def evaluate_map_trajectory(map_dir: str | Path, gt_file: str | Path | None = None, *,
                            visit: int | None = None, max_diff: float = MAX_DIFF,
                            delta: int = 1) -> dict[str, Any]:  # fmt: skip
    """:func:`trajectory_errors` of the poses map ``map_dir`` mapped the frames of ``visit``
    (default: its last) with, against the TUM file ``gt_file``, or without one against the true
    poses the map stores (trajectory_gt.txt: those its source had)."""
    map_dir = Path(map_dir)
    read_manifest(map_dir)
    traj = read_trajectory(map_dir)
    if traj is None or len(traj) == 0:
        raise MapFormatError(f"{map_dir}: the map holds no {TRAJECTORY} (map the source again "
                             "to record the poses its frames are mapped with)")  # fmt: skip
    visits = sorted(set(traj.visits.tolist()))
    v = traj.last_visit if visit is None else visit
    if v not in visits:
        raise ConfigError(f"--visit {visit}: {map_dir}/{TRAJECTORY} has visits "
                          f"{', '.join(map(str, visits))}")  # fmt: skip
    rows = traj.rows(v)
    stamps, poses = traj.timestamps[rows], traj.poses[rows]
    if gt_file is not None:
        gt_stamps, gt_poses = read_tum_file(gt_file, ConfigError)
        gt_name = str(gt_file)
        if len(gt_stamps) == 0:
            raise ConfigError(f"--gt {gt_file}: the file holds no poses")
    else:
        has = traj.has_true[rows]
        if not has.any():
            raise ConfigError(f"{map_dir}: the source of visit {v} had no true poses, so the "
                              f"map holds none ({TRAJECTORY_GT}); give them with --gt FILE "
                              "(TUM format)")  # fmt: skip
        gt_stamps, gt_poses = stamps[has], traj.true_poses[rows][has]
        gt_name = str(map_dir / TRAJECTORY_GT)
    try:
        res = trajectory_errors(stamps, poses, gt_stamps, gt_poses, max_diff=max_diff,
                                delta=delta)  # fmt: skip
    except ShapeError as exc:
        raise ConfigError(f"{map_dir}/{TRAJECTORY} (visit {v}) against {gt_name}: {exc}; "
                          "raise --max-diff if the clocks differ") from None  # fmt: skip
    return {"map": str(map_dir), "gt": gt_name, "visit": v, **res}
