"""Pose refinement on a hand-built Gaussian scene with the torch_reference renderer."""

from __future__ import annotations

import dynscene as ds
import numpy as np
import pytest
import torch

from gsg_core.errors import ShapeError
from gsg_core.geometry import look_at_np
from gsg_core.mapping.pose_solver import tracking_mask
from gsg_core.mapping.tracking import (
    Tracker,
    TrackingConfig,
    constant_velocity_guess,
    pose_error,
    refine_pose,
)
from gsg_core.mapping.tracking_config import TrackingResult
from gsg_core.types import Camera, Frame, PoseSource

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
@pytest.mark.parametrize(
    "kw",
    [
        {"jacobian": "finite_difference"},
        # the image Jacobian alone stalls 2.6 cm short on this coarse, untextured map (a first-order
        # image model of 6 cm Gaussians seen 4 px wide); the finite-difference polish finishes it
        {"jacobian": "image_gradient", "polish": True},
    ],
)
def test_recovers_a_4cm_2p5deg_perturbation(renderer, room, kw):
    gt = ds.true_pose()
    rgb, depth = ds.render_obs(renderer, room, gt, CAM)
    init = ds.perturb(gt, 0.04, 2.5, seed=0)
    t0, r0 = pose_error(init, gt)
    assert 0.039 < t0 < 0.041 and r0 == pytest.approx(np.deg2rad(2.5), rel=1e-6)
    res = refine_pose(renderer, room, CAM, rgb, depth, init, TrackingConfig(**kw))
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


def _textured_view(renderer, boxes=(ds.BOX1, ds.BOX2), smooth=False):
    """A fine, textured map (checkered, or with smooth=True sinusoidal, wall and floor colours)
    seen by the small camera."""
    g = ds.map_gaussians(list(boxes), step=0.03, box_step=0.02)
    m = g.means
    if smooth:  # a 0.6 m wavelength: about 15 px at 2 m, well resolved by the image gradient
        wave = torch.sin(2 * np.pi * m / 0.6).sum(1) / 3
        g.colors[:] = (0.5 + 0.35 * wave)[:, None] * torch.tensor([1.0, 0.8, 0.6])
        return g
    checker = ((torch.floor(m[:, 0] / 0.12) + torch.floor(m[:, 1] / 0.12)
                + torch.floor(m[:, 2] / 0.12)) % 2)  # fmt: skip
    g.colors[:] = g.colors * (0.55 + 0.45 * checker[:, None])
    return g


def test_image_jacobian_matches_finite_differences(renderer):
    from gsg_core.geometry import se3_exp
    from gsg_core.mapping.pose_solver import _render_error, image_jacobian

    g = _textured_view(renderer, boxes=(), smooth=True)  # wall, floor: smooth in the pose
    pose = ds.true_pose()
    P = torch.as_tensor(pose, dtype=torch.float32)
    rgb, depth = ds.render_obs(renderer, g, pose, CAM)
    cfg = TrackingConfig()
    with torch.no_grad():
        _, _, sil, color, d_hat = _render_error(renderer, g, CAM, P, rgb, depth, cfg)
        J = image_jacobian(color, d_hat, sil > 0.99, CAM, cfg.w_color, cfg.w_depth)
        assert J.shape == (CAM.height, CAM.width, 4, 6)
        used = J.abs().sum((-1, -2)) > 0
        assert float(used.float().mean()) > 0.3
        fds = []
        for k in range(6):
            h = 4e-3  # (at 1 mrad the reference renderer's own finite differences are noisy)
            xi = torch.zeros(6, dtype=torch.float64)
            xi[k] = h
            rp = _render_error(renderer, g, CAM, P @ se3_exp(xi).float(), rgb, depth, cfg)[0]
            xi[k] = -h
            rm = _render_error(renderer, g, CAM, P @ se3_exp(xi).float(), rgb, depth, cfg)[0]
            fds.append(((rp - rm) / (2 * h))[used])  # [M,4]
        depth_scale = float(torch.stack([f[:, 3] for f in fds]).norm())
        for k, fd in enumerate(fds):
            an = J[used][..., k]
            fc, ac = fd[:, :3].flatten(), an[:, :3].flatten()
            corr = float(torch.corrcoef(torch.stack([fc, ac]))[0, 1])
            assert corr > 0.9, f"colour, column {k}: correlation {corr:.2f}"
            # magnitudes within 20 %, except the yaw (column 4): turning the camera reorders the
            # nearly equal depths of the wall's Gaussians, and that popping of the blending order
            # (which finite differences see, the image model does not) halves the difference
            lo = 0.4 if k == 4 else 0.8
            assert lo < float((fc * ac).sum() / (ac * ac).sum()) < 1.25
            # depth: a sideways shift along the wall barely changes it, so compare errors with the
            # size of the depth derivatives over all six columns
            err = float((fd[:, 3] - an[:, 3]).norm()) / depth_scale
            assert err < 0.1, f"depth, column {k}: relative error {err:.2f}"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_image_jacobian_recovers_a_perturbation_on_a_textured_map(renderer, seed):
    g = _textured_view(renderer)
    gt = ds.true_pose()
    rgb, depth = ds.render_obs(renderer, g, gt, CAM)
    init = ds.perturb(gt, 0.03, 1.5, seed=seed)
    res = refine_pose(renderer, g, CAM, rgb, depth, init, TrackingConfig())
    t, r = pose_error(res.pose, gt)
    # the default (image Jacobian, no polish) from 3 cm: seed 2 ends at 0.01 cm, seed 1 stalls at
    # 1.18 cm (0.87 cm with w_color 0.5) where the first-order image model's step vanishes; the
    # polish finishes both
    assert t < 0.015 and r < np.deg2rad(0.2), f"{t * 100:.2f} cm, {np.rad2deg(r):.2f} deg"
    res = refine_pose(renderer, g, CAM, rgb, depth, init, TrackingConfig(polish=True))
    t, r = pose_error(res.pose, gt)
    assert t < 5e-4 and r < np.deg2rad(0.02), f"{t * 100:.2f} cm, {np.rad2deg(r):.2f} deg"


def test_lm_increment_solves_the_damped_weighted_least_squares_problem():
    """delta minimises sum w (r + J delta)^2 + damping delta^T diag(H) delta: numpy's least
    squares on the stacked system sqrt(w) J, sqrt(damping diag H) gives the same delta."""
    from gsg_core.mapping.pose_solver import _lm_increment

    rng = np.random.default_rng(0)
    J = rng.normal(size=(50, 4, 6)) * rng.uniform(0.1, 10.0, size=6)  # unevenly scaled columns
    w = rng.uniform(0.5, 100.0, size=(50, 4))
    r = rng.normal(size=(50, 4))
    A = np.sqrt(w).reshape(-1, 1) * J.reshape(-1, 6)
    b = -np.sqrt(w).reshape(-1) * r.reshape(-1)
    for damping in (0.0, 1e-3, 10.0):
        delta = _lm_increment(*map(torch.from_numpy, (J, w, r)), damping)
        D = np.diag(np.sqrt(damping * (A**2).sum(0)))
        ref = np.linalg.lstsq(np.vstack([A, D]), np.concatenate([b, np.zeros(6)]), rcond=None)[0]
        assert delta.dtype == torch.float64
        assert np.allclose(delta.numpy(), ref, rtol=1e-9, atol=1e-12), damping


class _StubProblem:
    """Stands in for the renderer-backed problem of one Gauss-Newton step: every render is a view
    of the requested pose, and the truncated loss of a pose is given by ``loss(pose)``."""

    def __init__(self, loss, cfg):
        from gsg_core.mapping.pose_solver import _View

        self.cfg, self.loss, self.jacobians = cfg, loss, 0
        gen = torch.Generator().manual_seed(0)
        self.J = torch.randn(1, 10, 4, 6, generator=gen)
        res = torch.randn(1, 10, 4, generator=gen)
        one = torch.ones(1, 10)
        self.view = lambda pose: _View(pose, res, res.abs().sum(-1), one, one[..., None], one)

    def render(self, pose):
        return self.view(pose)

    def truncated_loss(self, view, thr):
        return self.loss(view.pose)

    def jacobian(self, view, kind):
        self.jacobians += 1
        return self.J


def test_damped_step_accepts_only_a_lower_loss():
    from gsg_core.mapping.pose_solver import _damped_step, _LMState

    cfg = TrackingConfig(lm_retries=2, jacobian_every=3)
    inl = torch.ones(1, 10, dtype=torch.bool)
    start = np.eye(4)
    # a candidate lowers the loss: taken at once, with the reused Jacobian and the same damping
    down = _StubProblem(lambda pose: 1.0 if pose is start else 0.5, cfg)
    lm = _LMState(1e-3, "finite_difference", False, jac=down.J, age=1)
    step = _damped_step(down, down.view(start), inl, float("inf"), lm)
    assert step.view is not None and step.loss == 1.0
    assert not np.array_equal(step.view.pose, start)
    assert down.jacobians == 0 and lm.damping == 1e-3
    # every candidate raises it: the reused Jacobian is recomputed first (same damping), then
    # the damping grows 10x per try, lm_retries + 1 tries in all
    up = _StubProblem(lambda pose: 1.0 if pose is start else 2.0, cfg)
    lm = _LMState(1e-3, "finite_difference", False, jac=up.J, age=1)
    step = _damped_step(up, up.view(start), inl, float("inf"), lm)
    assert step.view is None and up.jacobians == 1 and lm.age == 0
    assert lm.damping == pytest.approx(1e-3 * 10**3, rel=1e-12)
    # equal is not lower
    flat = _StubProblem(lambda pose: 1.0, cfg)
    assert _damped_step(flat, flat.view(start), inl, 1.0, _LMState(1e-3, "x", False)).view is None


def test_downsample_observation_blocks_and_edges():
    from gsg_core.mapping.pose_solver import downsample_observation

    cam = Camera(fx=100.0, fy=90.0, cx=41.0, cy=30.0, width=81, height=60)
    rgb = torch.rand(60, 81, 3)
    depth = torch.full((60, 81), 2.0)
    depth[:, 41:] = 3.0  # an occlusion edge inside the block of columns 40-41
    depth[10, 10] = 0.0  # one invalid pixel
    c2, rgb2, d2 = downsample_observation(cam, rgb, depth, 2)
    assert (c2.width, c2.height) == (40, 30)
    assert (c2.fx, c2.fy, c2.cx, c2.cy) == (50.0, 45.0, 20.5, 15.0)
    assert torch.allclose(rgb2[3, 7], rgb[6:8, 14:16].mean((0, 1)))
    assert float(d2[5, 5]) == 0.0  # block with the invalid pixel
    assert float(d2[0, 20]) == 0.0  # columns 40 (2 m) and 41 (3 m): an edge, no depth
    assert float(d2[0, 19]) == pytest.approx(2.0) and float(d2[0, 25]) == pytest.approx(3.0)
    # a low-res pixel centre is its block's centre: the unprojection agrees with full res
    assert (20 + 0.5 - c2.cx) / c2.fx == pytest.approx((41 + 0.0 - cam.cx) / cam.fx)
    same = downsample_observation(cam, rgb, depth, 1)
    assert same[0] is cam and same[1] is rgb
    with pytest.raises(ShapeError, match="downsample=100"):
        downsample_observation(cam, rgb, depth, 100)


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


def test_bad_tracking_settings_name_the_key():
    from gsg_core.errors import ConfigError

    with pytest.raises(ConfigError, match="tracking.downsample"):
        TrackingConfig(downsample=-1)
    with pytest.raises(ConfigError, match="tracking.jacobian_every"):
        TrackingConfig(jacobian_every=0)
    with pytest.raises(ConfigError, match="tracking.pyramid_levels must be >= 0"):
        TrackingConfig(pyramid_levels=-1)
    with pytest.raises(ConfigError, match="tracking.odometry_min_fitness"):
        TrackingConfig(odometry_min_fitness=2.0)


def _raycast_frame(i: int, pose: np.ndarray, source_pose=None, source=PoseSource.NONE) -> Frame:
    """An exact ray-cast RGB-D frame of the small scene (96x72) seen from ``pose``."""
    rgb, depth, _ = ds.raycast([ds.BOX1, ds.BOX2], pose)
    return Frame(index=i, timestamp=i * 0.1, rgb=(rgb * 255).round().astype(np.uint8),
                 depth=depth, camera=ds.CAMERA, pose=source_pose,
                 pose_source=source)  # fmt: skip


def _stub_refinement(monkeypatch, losses: dict[int, float], refined_pose):
    """Replace the rendering parts of the Tracker: refine_pose returns ``refined_pose(k, init)``
    with final loss ``losses[k]`` for frame k, and compare_poses prefers the first candidate."""
    from gsg_core.mapping import tracking
    from gsg_core.mapping.tracking_config import TrackingResult

    calls = {"k": 0}

    def refine(renderer, g, camera, rgb, depth, init, cfg):
        k = calls["k"]
        calls["k"] += 1
        pose = refined_pose(k, init)
        return TrackingResult(pose, init, 5, True, 0.1, losses[k], 1.0, True, 0.0)

    monkeypatch.setattr(tracking, "refine_pose", refine)
    monkeypatch.setattr(tracking, "compare_poses", lambda *a, **k: list(range(len(a[5]))))


def test_a_lost_frame_is_named_and_takes_the_frame_odometry_pose(monkeypatch, caplog):
    """Frame 5's error is 10x the median of the frames before: it is lost, logged by number, and
    its pose is the frame-to-frame odometry chained from frame 4 (within 2 mm of the truth),
    not the refinement's (10 cm off)."""
    step = ds.perturb(np.eye(4), 0.02, 1.0, seed=6)
    truth = [ds.true_pose()]
    for _ in range(6):
        truth.append(truth[-1] @ step)
    losses = {k: 0.01 + 0.001 * (k % 2) for k in range(6)}
    losses[4] = 0.1  # frame 5 is the 5th refined frame (frame 0 starts the map)
    wrong = ds.perturb(truth[5], 0.10, 0.0, seed=7)
    _stub_refinement(monkeypatch, losses, lambda k, init: wrong if k == 4 else truth[k + 1])
    tr = Tracker(None, TrackingConfig())
    room = ds.map_gaussians([], step=0.5)
    tr.track(_raycast_frame(0, truth[0]), room.select(torch.zeros(0, dtype=torch.long)))
    tr.refined[-1] = truth[0]  # the map frame is the true one
    with caplog.at_level("WARNING", logger="gsg_core.mapping.tracking"):
        poses = [tr.track(_raycast_frame(i, truth[i]), room) for i in range(1, 7)]
    lost = [r.lost for r in tr.results]
    assert lost == [False, False, False, False, True, False]
    assert "frame 5: tracking lost (error 0.1000 > 3 x the recent median" in caplog.text
    assert "frame-to-frame odometry" in caplog.text
    assert tr.results[4].start == "odometry" and not tr.results[4].refined
    assert pose_error(poses[4], truth[5])[0] < 2e-3
    # the lost frame's loss does not enter the median: frame 6 at the old level is not lost
    assert not tr.results[5].lost


def test_a_frame_without_explained_pixels_is_lost(renderer, room, caplog):
    tr = Tracker(renderer, TrackingConfig(frame_odometry="off"))
    f = _frame(3, None, PoseSource.NONE)  # all-zero depth: nothing to refine against
    with caplog.at_level("WARNING", logger="gsg_core.mapping.tracking"):
        pose = tr.track(f, room)
    assert "frame 3: tracking lost (fewer than 200 pixels" in caplog.text
    assert tr.results[-1].lost and np.array_equal(pose, np.eye(4))


@pytest.mark.slow
def test_the_source_pose_is_kept_when_it_explains_the_frame_better(renderer, room, monkeypatch):
    """Odometry source: a refinement that ends 3 cm off the truth is replaced by the exact source
    pose; a refinement that ends at the truth replaces a source pose 3 cm off."""
    gt = ds.true_pose()
    rgb, depth = ds.render_obs(renderer, room, gt, CAM)
    off = ds.perturb(gt, 0.03, 1.0, seed=8)
    for source, refined, kept in ((gt, off, True), (off, gt, False)):
        from gsg_core.mapping import tracking

        monkeypatch.setattr(
            tracking, "refine_pose",
            lambda *a, refined=refined, **k: TrackingResult(refined, a[5], 5, True, 0.1, 0.05,
                                                            1.0, True, 0.0),
        )  # fmt: skip
        tr = Tracker(renderer, TrackingConfig(frame_odometry="off"))
        frame = Frame(index=0, timestamp=0.0, rgb=np.zeros((CAM.height, CAM.width, 3), np.uint8),
                      depth=np.zeros((CAM.height, CAM.width), np.float32), camera=CAM,
                      pose=source, pose_source=PoseSource.ODOMETRY)  # fmt: skip
        pose = tr.track(frame, room, rgb, depth)
        assert tr.results[-1].kept_input is kept
        assert np.array_equal(pose, gt)


@pytest.mark.slow
def test_the_pyramid_converges_from_an_error_the_single_level_cannot(renderer, room):
    """From 25 cm / 8 degrees off, the 64x48 level alone finds no acceptable correction; the
    16x12 and 32x24 levels bring it within the finest level's reach."""
    gt = ds.true_pose()
    rgb, depth = ds.render_obs(renderer, room, gt, CAM)
    init = ds.perturb(gt, 0.25, 8.0, seed=1)
    kw = dict(downsample=1, pyramid_min_width=16, max_correction_translation=0.5,
              max_correction_rotation=0.5, w_color=0.5)  # fmt: skip
    single = refine_pose(renderer, room, CAM, rgb, depth, init, TrackingConfig(pyramid_levels=0, **kw))
    pyramid = refine_pose(renderer, room, CAM, rgb, depth, init, TrackingConfig(pyramid_levels=2, **kw))
    assert pose_error(single.pose, gt)[0] > 0.2
    t, r = pose_error(pyramid.pose, gt)
    # (2.3 cm: the image-gradient stall of this coarse, untextured map, see the polish test)
    assert pyramid.refined and t < 0.03 and r < np.deg2rad(0.2), f"{t * 100:.2f} cm"


def test_pyramid_factors():
    from gsg_core.mapping.pose_solver import pyramid_factors

    assert pyramid_factors(320, TrackingConfig(pyramid_levels=2)) == [8, 4, 2]  # 40, 80, 160 px
    assert pyramid_factors(640, TrackingConfig(pyramid_levels=1)) == [8, 4]
    cfg = TrackingConfig(downsample=1, pyramid_min_width=16, pyramid_levels=2)
    assert pyramid_factors(64, cfg) == [4, 2, 1]
    assert pyramid_factors(64, TrackingConfig(downsample=1, pyramid_levels=2)) == [1]  # 32 < 40 px
    assert pyramid_factors(320, TrackingConfig(pyramid_levels=0)) == [2]
