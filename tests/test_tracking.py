"""Pose refinement on a hand-built Gaussian scene with the torch_reference renderer."""

from __future__ import annotations

import dynscene as ds
import numpy as np
import pytest
import torch

from gsg_core.errors import ShapeError
from gsg_core.geometry import look_at_np
from gsg_core.tracking import (
    Tracker,
    TrackingConfig,
    constant_velocity_guess,
    pose_error,
    refine_pose,
    tracking_mask,
)
from gsg_core.types import Frame, PoseSource

CAM = ds.SMALL_CAMERA
MOVED_BOX1 = ds.Box(1, (-0.25, 1.6, 0.25), (0.5, 0.4, 0.5), 21)


@pytest.fixture(scope="module")
def renderer():
    return ds.renderer()


@pytest.fixture(scope="module")
def room():
    """The map: wall, floor and both boxes (coarse enough for the small camera)."""
    return ds.map_gaussians([ds.BOX1, ds.BOX2], step=0.06, box_step=0.04)


@pytest.mark.slow
def test_recovers_a_4cm_2p5deg_perturbation(renderer, room):
    gt = ds.true_pose()
    rgb, depth = ds.render_obs(renderer, room, gt, CAM)
    init = ds.perturb(gt, 0.04, 2.5, seed=0)
    t0, r0 = pose_error(init, gt)
    assert 0.039 < t0 < 0.041 and r0 == pytest.approx(np.deg2rad(2.5), rel=1e-6)
    res = refine_pose(renderer, room, CAM, rgb, depth, init, TrackingConfig())
    t, r = pose_error(res.pose, gt)
    assert res.refined and res.iterations <= 40
    assert t < 0.01, f"translation error {t * 100:.2f} cm"
    assert r < np.deg2rad(0.5)
    assert res.final_loss < 0.1 * res.initial_loss
    # the result is exactly init @ exp(xi) for some xi: a rigid transform
    R = res.pose[:3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-9


@pytest.mark.slow
def test_moved_object_does_not_drag_the_pose(renderer, room):
    """The observation has box 1 somewhere else: the map's box 1 (and the observed box at its new
    place) are outliers; the pose still comes out within 1 cm."""
    gt = ds.true_pose()
    world = ds.map_gaussians([MOVED_BOX1, ds.BOX2], step=0.06, box_step=0.04)
    rgb, depth = ds.render_obs(renderer, world, gt, CAM)
    init = ds.perturb(gt, 0.035, 2.0, seed=1)
    res = refine_pose(renderer, room, CAM, rgb, depth, init, TrackingConfig())
    t, r = pose_error(res.pose, gt)
    assert t < 0.01, f"translation error {t * 100:.2f} cm"
    assert r < np.deg2rad(0.5)
    # the changed region was left out: a sizeable share of the pixels are outliers
    assert res.inlier_fraction < 0.95


def test_outlier_mask_rule():
    """Hand-computed: errors [1, 1, 1, 1, 10] with median 1 -> k = 3 rejects only the 10."""
    cfg = TrackingConfig(outlier_factor=3.0, outlier_floor=0.0)
    err = torch.tensor([[1.0, 1.0, 1.0, 1.0, 10.0, 50.0]])
    sil = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0, 0.5]])  # the last pixel fails the silhouette
    depth = torch.ones(1, 6)
    valid, inl = tracking_mask(err, sil, depth, cfg)
    assert valid.tolist() == [[True, True, True, True, True, False]]
    assert inl.tolist() == [[True, True, True, True, False, False]]
    # the floor: a perfect fit (median 0) keeps its small errors
    cfg2 = TrackingConfig(outlier_factor=3.0, outlier_floor=0.02)
    err2 = torch.tensor([[0.0, 0.0, 0.0, 0.01, 0.5]])
    _, inl2 = tracking_mask(err2, torch.ones(1, 5), torch.ones(1, 5), cfg2)
    assert inl2.tolist() == [[True, True, True, True, False]]
    _, off = tracking_mask(
        err2, torch.ones(1, 5), torch.ones(1, 5), TrackingConfig(outlier_factor=0)
    )
    assert bool(off.all())


@pytest.mark.slow
def test_adam_reduces_a_small_error(renderer, room):
    gt = ds.true_pose()
    rgb, depth = ds.render_obs(renderer, room, gt, CAM)
    init = ds.perturb(gt, 0.008, 0.3, seed=2)
    cfg = TrackingConfig(method="adam", iterations=15, lr_translation=0.001, lr_rotation=0.0005)
    res = refine_pose(renderer, room, CAM, rgb, depth, init, cfg)
    assert res.final_loss < res.initial_loss
    assert pose_error(res.pose, gt)[0] < pose_error(init, gt)[0]


def test_constant_velocity_guess_is_exact_for_constant_motion():
    step = ds.perturb(np.eye(4), 0.05, 3.0, seed=3)
    p0 = look_at_np(np.array([0.0, 0.0, 1.4]), np.array([1.0, 2.0, 1.0]))
    p1 = p0 @ step
    p2 = p1 @ step
    guess = constant_velocity_guess([p0, p1])
    assert np.abs(guess - p2).max() < 1e-9
    assert constant_velocity_guess([]) is None
    assert np.array_equal(constant_velocity_guess([p0]), p0)


def _frame(i: int, pose, source: PoseSource) -> Frame:
    return Frame(
        index=i,
        timestamp=i * 0.1,
        rgb=np.zeros((CAM.height, CAM.width, 3), np.uint8),
        depth=np.zeros((CAM.height, CAM.width), np.float32),
        camera=CAM,
        pose=pose,
        pose_source=source,
    )


def test_tracker_initial_poses(renderer):
    """Ground-truth poses pass through; an unposed stream gets identity, then constant velocity;
    'relative' odometry applies the odometry's motion to the previous refined pose."""
    empty = ds.map_gaussians([], step=0.5).select(torch.zeros(0, dtype=torch.long))
    tr = Tracker(renderer, TrackingConfig())
    p = ds.true_pose()
    assert np.array_equal(tr.track(_frame(0, p, PoseSource.GROUND_TRUTH), empty), p)

    tr = Tracker(renderer, TrackingConfig())
    assert np.array_equal(tr.track(_frame(0, None, PoseSource.NONE), empty), np.eye(4))
    tr.refined[-1] = p  # pretend frame 0 was refined to p
    step = ds.perturb(np.eye(4), 0.02, 1.0, seed=4)
    tr.refined.append(p @ step)
    assert np.abs(tr.initial_pose(_frame(2, None, PoseSource.NONE)) - p @ step @ step).max() < 1e-9

    tr = Tracker(renderer, TrackingConfig(odometry_init="relative"))
    odo0, odo1 = p, p @ step
    tr.track(_frame(0, odo0, PoseSource.ODOMETRY), empty)  # empty map: pose kept as given
    refined0 = ds.perturb(p, 0.03, 1.0, seed=5)
    tr.refined[-1] = refined0
    init1 = tr.initial_pose(_frame(1, odo1, PoseSource.ODOMETRY))
    assert np.abs(init1 - refined0 @ step).max() < 1e-9


def test_shape_errors_name_the_problem(renderer, room):
    with pytest.raises(ShapeError, match="observation"):
        refine_pose(
            renderer,
            room,
            CAM,
            torch.zeros(4, 4, 3),
            torch.zeros(4, 4),
            np.eye(4),
            TrackingConfig(),
        )


def test_too_few_pixels_keeps_the_initial_pose(renderer, room):
    gt = ds.true_pose()
    rgb = torch.zeros(CAM.height, CAM.width, 3)
    depth = torch.zeros(CAM.height, CAM.width)  # no valid depth anywhere
    init = ds.perturb(gt, 0.02, 1.0)
    res = refine_pose(renderer, room, CAM, rgb, depth, init, TrackingConfig())
    assert not res.refined and np.array_equal(res.pose, init)


def test_an_implausibly_large_correction_is_rejected(renderer, room):
    gt = ds.true_pose()
    rgb, depth = ds.render_obs(renderer, room, gt, CAM)
    init = ds.perturb(gt, 0.04, 2.5, seed=0)
    cfg = TrackingConfig(max_correction_translation=0.01, iterations=3)
    res = refine_pose(renderer, room, CAM, rgb, depth, init, cfg)
    assert not res.refined and np.array_equal(res.pose, init)
