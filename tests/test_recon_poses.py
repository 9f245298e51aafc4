"""Which pose a view is evaluated from: the map's own frame comes first."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from gsg_core.evaluation.recon import made_from_true_poses, view_pose


def frame(index, gt=None, pose=None):
    return SimpleNamespace(index=index, gt_pose=gt, pose=pose)


def test_a_map_made_from_tracked_poses_is_evaluated_in_its_own_frame():
    gt = np.eye(4)
    tracked = np.eye(4)
    tracked[:3, 3] = [1.0, 0.0, 0.0]  # the tracker's frame is shifted from the true one
    mapped = {0: tracked}
    assert made_from_true_poses(mapped, frame(0, gt)) is False
    pose, kind = view_pose(frame(0, gt), mapped, True)
    assert kind == "mapped" and pose is tracked
    # a held-out frame: its true pose is in another frame, its source pose is used if any
    assert view_pose(frame(1, gt), mapped, False) == (None, "")
    src = np.eye(4)
    assert view_pose(frame(1, gt, src), mapped, False)[1] == "source"


def test_a_map_made_from_true_poses_uses_them_exactly():
    gt = np.eye(4)
    mapped = {0: gt + 1e-9}  # as read back from trajectory.txt
    assert made_from_true_poses(mapped, frame(0, gt)) is True
    pose, kind = view_pose(frame(0, gt), mapped, True)
    assert kind == "true" and pose is gt
    assert view_pose(frame(1, gt), mapped, True) == (gt, "true")  # held out, same frame
    assert made_from_true_poses(mapped, frame(1, gt)) is None
    assert view_pose(frame(2), {}, True) == (None, "")
