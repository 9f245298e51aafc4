"""Camera pose refinement by rendering with the Gaussians fixed (the solver of tracking.py).

The pose of a frame is ``pose = init_pose @ se3_exp(xi)`` (increment on the right, in the camera
frame, docs/conventions.md) and ``xi = (rho, phi)`` [6] minimises

    L(xi) = sum_p  m_p * (w_c |C_p - C^_p|_1 + w_d |D_p - D^_p / S^_p|)

over pixels p, with the map's Gaussians detached. ``|.|_1`` of the colour sums the three channels.
The rendered depth is divided by the silhouette (``normalize_depth``): ``D^ = sum w z`` is biased
low by ``(1 - S^) z``, up to 3 cm at 3 m for S^ = 0.99, which would pull the camera backwards.
The pixel mask is

    m_p = (S^_p > silhouette_threshold) and (D_p > 0) and not outlier_p

**Outlier rule** (so that changed objects do not drag the pose): with e_p the bracket above at the
current iterate, a pixel is an outlier when

    e_p > max(outlier_factor * median{ e_q : S^_q > threshold and D_q > 0 }, outlier_floor)

with outlier_factor = 3 and outlier_floor = 0.02 (the floor keeps a near-perfect fit, whose median
error is almost 0, from rejecting everything).

The median is recomputed every iteration, so the threshold shrinks as the pose converges and stays
relative to how well the view is explained. A moved or vanished object leaves a region where the
observed depth differs from the rendered one by decimetres while the rest of the view differs by
millimetres to centimetres; those pixels are far in the tail and drop out. ``outlier_factor <= 0``
switches the rule off.

**Optimisers** (``method``):

- ``gauss_newton`` (default): Levenberg-Marquardt on the same masked L1 loss by iteratively
  reweighted least squares. With r [M,4] the residuals of the inlier pixels, W their weights
  ``1 / max(|r|, eps)`` and J [M,4,6] their Jacobian, a step is

      delta = -(H + lambda diag H)^-1 J^T W r,    H = J^T W J,    pose <- pose @ se3_exp(delta).

  J is analytic, from the rendered image's gradients (``jacobian: image_gradient``,
  :func:`image_jacobian`), or from six extra forward renders at ``pose @ se3_exp(h e_k)``
  (``finite_difference``); neither needs a backward pass, so both work with every backend. A
  step is kept only if it lowers the loss truncated at the current outlier threshold (then
  lambda /= 3); otherwise lambda grows 10x and the step is retried, at most ``lm_retries``
  times. It runs in two stages: first without the outlier rule until it converges (plain L1 is
  already robust enough to get close, and it has none of the false minima where a wrong pose
  declares the informative edge pixels outliers and keeps itself), then with the rule from there
  (removes the remaining pull of changed regions). From a 3-5 cm / 2-3 degree error it takes
  8-12 iterations in all.
- ``adam``: the SplaTAM-style first-order loop, Adam on ``rho`` and ``phi`` with their own learning
  rates (decayed by ``lr_decay`` per step), gradients through the renderer. Adequate for the small
  errors of a constant-velocity guess; from centimetres away it needs hundreds of steps, because a
  small pitch and a sideways shift move a distant view almost identically and first-order steps
  zig-zag along that valley.

Both stop after ``iterations`` steps, or earlier when a step moved the pose less than
``converge_translation`` and ``converge_rotation`` (``converge_patience`` steps in a row for Adam,
one for Gauss-Newton). The returned pose is the best iterate seen. A correction larger than
``max_correction_translation`` / ``max_correction_rotation`` (15 cm / 0.1 rad, beyond any plausible
odometry error) is rejected and the initial pose kept: it means the map does not explain the view.

**Image pyramid**: :func:`refine_pose` runs this on the levels of :func:`pyramid_factors`, the
observation reduced by 2^j times the finest factor (``downsample``) for j = ``pyramid_levels``
... 0 (levels narrower than ``pyramid_min_width`` px left out), each level starting from the pose
the one before returned. A coarse level sees a motion of several fine pixels as a fraction of a
pixel, within reach of the first-order image model, so the finest level starts near its minimum.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import torch

from gsg_core.errors import ShapeError
from gsg_core.gaussians import Gaussians
from gsg_core.geometry import pose_error, se3_exp
from gsg_core.mapping.tracking_config import TrackingConfig, TrackingResult
from gsg_core.rendering import Renderer
from gsg_core.types import Camera

log = logging.getLogger(__name__)


def tracking_mask(
    err: torch.Tensor, silhouette: torch.Tensor, obs_depth: torch.Tensor, cfg: TrackingConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """(valid [H,W] bool, inlier [H,W] bool) for the tracking loss (the rule of the module docstring).

    valid = silhouette above threshold and observed depth present; inlier = valid and not an
    outlier (error above ``outlier_factor`` x the median error over valid pixels).
    """
    valid = (silhouette > cfg.silhouette_threshold) & (obs_depth > 0)
    if cfg.outlier_factor <= 0 or not bool(valid.any()):
        return valid, valid
    thr = max(cfg.outlier_factor * float(err.detach()[valid].median()), cfg.outlier_floor)
    return valid, valid & (err.detach() <= thr)


def _render_error(
    renderer: Renderer,
    g: Gaussians,
    camera: Camera,
    pose: torch.Tensor,
    rgb: torch.Tensor,
    depth: torch.Tensor,
    cfg: TrackingConfig,
):
    """Render at ``pose`` [4,4] and return (residuals [H,W,4] = (w_c (C^-C), w_d (D^-D)),
    per-pixel error e [H,W], silhouette [H,W], rendered colour [H,W,3], rendered depth [H,W])."""
    out = renderer.render(g, camera, pose, outputs=_OUTPUTS)
    d_hat = out.depth / out.silhouette.clamp_min(1e-6) if cfg.normalize_depth else out.depth
    res = torch.cat([cfg.w_color * (out.color - rgb), cfg.w_depth * (d_hat - depth)[..., None]], -1)
    return res, res.abs().sum(-1), out.silhouette, out.color, d_hat


def image_jacobian(
    color: torch.Tensor,
    depth: torch.Tensor,
    valid: torch.Tensor,
    camera: Camera,
    w_color: float,
    w_depth: float,
    edge_jump: float = 0.05,
) -> torch.Tensor:
    """Analytic residual Jacobian [H,W,4,6] of a rendered view w.r.t. the pose increment xi.

    color: [H,W,3] and depth: [H,W] rendered at the current pose, valid: [H,W] bool (pixels whose
    surface is rendered). For ``pose @ se3_exp(xi)`` the surface point p seen at a pixel moves in
    camera coordinates to p' = p - rho + p x phi; it is then seen at u' = pi(p') with depth z'.
    To first order the new render at pixel u is the old one at u - du, so
        dC/dxi = -grad C . du/dxi,    dD/dxi = -grad D . du/dxi + dz/dxi,
    with the image gradients by central differences. Pixels at an occlusion edge (the second
    difference of the depth along a row or column above ``edge_jump`` m or 2 % of the depth) or
    next to an invalid pixel get a zero row: there the render changes by occlusion, which no
    image gradient describes.
    """
    H, W = depth.shape
    dt = torch.float64
    c, z = color.to(dt), depth.to(dt)
    v = (torch.arange(H, dtype=dt) + 0.5)[:, None].expand(H, W)
    u = (torch.arange(W, dtype=dt) + 0.5)[None, :].expand(H, W)
    fx, fy = float(camera.fx), float(camera.fy)
    x = (u - float(camera.cx)) / fx * z
    y = (v - float(camera.cy)) / fy * z
    zs = z.clamp_min(1e-6)
    ok = _first_order_pixels(valid, z, torch.clamp(0.02 * zs, min=edge_jump))
    dp = _point_motion(x, y, z)
    du = (fx / zs)[..., None] * dp[..., 0, :] - (fx * x / zs**2)[..., None] * dp[..., 2, :]
    dv = (fy / zs)[..., None] * dp[..., 1, :] - (fy * y / zs**2)[..., None] * dp[..., 2, :]
    gcx = torch.stack([_central_difference(c[..., k], 1) for k in range(3)], -1)  # [H,W,3]
    gcy = torch.stack([_central_difference(c[..., k], 0) for k in range(3)], -1)
    gdx, gdy = _central_difference(z, 1), _central_difference(z, 0)
    jc = -(gcx[..., None] * du[..., None, :] + gcy[..., None] * dv[..., None, :])  # [H,W,3,6]
    jd = -(gdx[..., None] * du + gdy[..., None] * dv) + dp[..., 2, :]  # [H,W,6]
    J = torch.cat([w_color * jc, w_depth * jd[..., None, :]], -2)
    return (J * ok[..., None, None]).to(torch.float32)


def _central_difference(a: torch.Tensor, dim: int) -> torch.Tensor:
    """(a[i+1] - a[i-1]) / 2 of a [H,W] image along its columns (dim 1) or rows (dim 0); 0 on the
    first and last column (row)."""
    g = torch.zeros_like(a)
    if dim == 1:
        g[:, 1:-1] = (a[:, 2:] - a[:, :-2]) / 2
    else:
        g[1:-1] = (a[2:] - a[:-2]) / 2
    return g


def _first_order_pixels(valid: torch.Tensor, z: torch.Tensor, tol: torch.Tensor) -> torch.Tensor:
    """[H,W] bool: the pixels an image gradient describes.

    valid: [H,W] bool; z: [H,W] depth (metres); tol: [H,W] largest allowed bend (metres). A pixel
    is kept when it and its four neighbours are valid, it is off the image border, and the second
    difference z[i-1] - 2 z[i] + z[i+1] along its row and its column is at most ``tol``: an
    occlusion edge bends the depth profile, a slanted plane (a floor seen at a grazing angle,
    whose neighbours differ by decimetres at low resolution) keeps it straight.
    """
    ok = valid.clone()
    ok[:, 0] = ok[:, -1] = ok[0, :] = ok[-1, :] = False
    for dim in (0, 1):
        ok &= torch.roll(valid, 1, dim) & torch.roll(valid, -1, dim)
        bend = torch.roll(z, 1, dim) - 2 * z + torch.roll(z, -1, dim)
        ok &= bend.abs() <= tol
    return ok


def _point_motion(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """dp'/dxi [H,W,3,6] of the camera-frame points p = (x, y, z) [H,W] each, for
    p' = p - rho + p x phi: -I for rho, [p]x for phi."""
    zero, one = torch.zeros_like(z), torch.ones_like(z)
    return torch.stack([
        torch.stack([-one, zero, zero, zero, -z, y], -1),
        torch.stack([zero, -one, zero, z, zero, -x], -1),
        torch.stack([zero, zero, -one, -y, x, zero], -1),
    ], -2)  # fmt: skip


_OUTPUTS = frozenset({"color", "depth", "silhouette"})


def _check_obs(camera: Camera, rgb: torch.Tensor, depth: torch.Tensor) -> None:
    H, W = camera.height, camera.width
    if tuple(rgb.shape) != (H, W, 3) or tuple(depth.shape) != (H, W):
        raise ShapeError(
            f"refine_pose: observation must be [{H},{W},3] and [{H},{W}], "
            f"got {list(rgb.shape)} and {list(depth.shape)}"
        )


AUTO_DOWNSAMPLE_WIDTH = 160
"""``downsample: 0`` reduces the image by the largest factor that keeps it this wide."""


def downsample_observation(
    camera: Camera, rgb: torch.Tensor, depth: torch.Tensor, k: int
) -> tuple[Camera, torch.Tensor, torch.Tensor]:
    """(camera, rgb [H/k,W/k,3], depth [H/k,W/k]) of the observation reduced by blocks of k x k.

    Colour is the block mean. Depth is the block mean where every pixel of the block is valid and
    the block's depths lie within max(1 cm, 2 % of the depth) of each other, else 0 (invalid): a
    mean across an occlusion edge is a depth no surface has. The intrinsics are scaled so that a
    reduced pixel centre is its block's centre (rows and columns beyond a whole block are cut).
    """
    if k <= 1:
        return camera, rgb, depth
    H, W = camera.height // k, camera.width // k
    if H < 1 or W < 1:
        raise ShapeError(f"tracking.downsample={k} leaves no pixels of a "
                         f"{camera.width}x{camera.height} image")  # fmt: skip
    c = rgb[: H * k, : W * k].reshape(H, k, W, k, 3).mean((1, 3))
    blocks = depth[: H * k, : W * k].reshape(H, k, W, k).permute(0, 2, 1, 3).reshape(H, W, k * k)
    lo, hi = blocks.min(-1).values, blocks.max(-1).values
    mean = blocks.mean(-1)
    ok = (lo > 0) & (hi - lo <= torch.clamp(0.02 * mean, min=0.01))
    d = torch.where(ok, mean, torch.zeros_like(mean))
    cam = Camera(camera.fx / k, camera.fy / k, camera.cx / k, camera.cy / k, W, H)
    return cam, c.contiguous(), d.contiguous()


def pyramid_factors(width: int, cfg: TrackingConfig) -> list[int]:
    """Reduction factors of the refinement's levels, coarsest first: the finest is ``downsample``
    (0: the largest that keeps the image ``AUTO_DOWNSAMPLE_WIDTH`` px wide), then up to
    ``pyramid_levels`` doublings that keep it at least ``pyramid_min_width`` px wide."""
    out = [cfg.downsample or max(1, width // AUTO_DOWNSAMPLE_WIDTH)]
    for _ in range(cfg.pyramid_levels):
        if width // (2 * out[0]) < cfg.pyramid_min_width:
            break
        out.insert(0, 2 * out[0])
    return out


def refine_pose(
    renderer: Renderer,
    gaussians: Gaussians,
    camera: Camera,
    rgb: torch.Tensor,
    depth: torch.Tensor,
    init_pose: np.ndarray,
    cfg: TrackingConfig,
) -> TrackingResult:
    """Refine ``init_pose`` ([4,4] camera-to-world) against an observation with the map fixed.

    rgb: [H,W,3] float32 in [0,1]; depth: [H,W] float32 metres (0 = invalid). ``renderer`` follows
    :mod:`gsg_core.rendering`. Runs the levels of :func:`pyramid_factors`, coarsest first, each
    from the pose the one before returned (a level that cannot refine passes its start on), and
    returns the finest level's best pose; ``initial_loss`` is the finest level's error at
    ``init_pose`` and ``iterations`` the steps of all levels (see the module docstring).
    """
    _check_obs(camera, rgb, depth)
    t0 = time.perf_counter()
    init = np.asarray(init_pose, dtype=np.float64)
    g = gaussians.detach()
    refine = _refine_adam if cfg.method == "adam" else _refine_gauss_newton
    *coarse, finest = pyramid_factors(camera.width, cfg)
    start, steps = init, 0
    for k in coarse:
        res = refine(renderer, g, *downsample_observation(camera, rgb, depth, k), start, cfg)
        if res.refined:
            start, steps = res.pose, steps + res.iterations
    cam, rgb_k, depth_k = downsample_observation(camera, rgb, depth, finest)
    res = refine(renderer, g, cam, rgb_k, depth_k, start, cfg)
    if not res.refined:
        return _not_refined(init, t0)
    initial_loss = res.initial_loss
    if coarse:
        with torch.no_grad():
            problem = _PoseProblem(renderer, g, cam, rgb_k, depth_k, cfg)
            view = problem.render(init)
            _, inl, _ = problem.masks(view, cfg)
            initial_loss = float(view.error[inl].mean()) if bool(inl.any()) else float("nan")
    res = replace(res, init_pose=init, iterations=steps + res.iterations,
                  initial_loss=initial_loss, seconds=time.perf_counter() - t0)  # fmt: skip
    dt, dr = pose_error(res.pose, init)
    if dt > cfg.max_correction_translation or dr > cfg.max_correction_rotation:
        # a correction larger than any plausible initial error: the view is not explained by the
        # map (unmapped area, large change) and the optimum is not the pose; keep the guess
        log.debug("tracking: correction %.3f m / %.3f rad rejected", dt, dr)
        return replace(res, pose=init, refined=False)
    return res


def compare_poses(
    renderer: Renderer,
    gaussians: Gaussians,
    camera: Camera,
    rgb: torch.Tensor,
    depth: torch.Tensor,
    poses: list[np.ndarray],
    cfg: TrackingConfig,
    k: int = 1,
) -> list[float]:
    """How well each of ``poses`` ([4,4] camera-to-world) explains the observation: the mean over
    one common pixel set of min(e_p, thr), lower is better.

    The observation (rgb [H,W,3] in [0,1], depth [H,W] metres) is reduced by ``k`` first
    (:func:`downsample_observation`). The common set is the pixels with observed depth whose
    silhouette exceeds ``silhouette_threshold`` in every render; ``thr`` is the outlier threshold
    of the module docstring over that set, pooled over all poses (a moved object costs each pose
    the same). All inf when the set has fewer than ``min_pixels`` pixels.
    """
    cam, rgb_k, depth_k = downsample_observation(camera, rgb, depth, k)
    problem = _PoseProblem(renderer, gaussians.detach(), cam, rgb_k, depth_k, cfg)
    with torch.no_grad():
        views = [problem.render(np.asarray(p, dtype=np.float64)) for p in poses]
        common = depth_k > 0
        for v in views:
            common &= v.silhouette > cfg.silhouette_threshold
        if int(common.sum()) < max(cfg.min_pixels, 1):
            return [float("inf")] * len(poses)
        errs = torch.stack([v.error[common] for v in views])  # [P,M]
        thr = float("inf")
        if cfg.outlier_factor > 0:
            thr = max(cfg.outlier_factor * float(errs.median()), cfg.outlier_floor)
        return [float(e.clamp(max=thr).mean()) for e in errs]


def _not_refined(init: np.ndarray, t0: float) -> TrackingResult:
    nan = float("nan")
    return TrackingResult(init, init, 0, False, nan, nan, 0.0, False, time.perf_counter() - t0)


def _refine_gauss_newton(renderer: Renderer, g: Gaussians, camera: Camera, rgb: torch.Tensor,
                         depth: torch.Tensor, init: np.ndarray,
                         cfg: TrackingConfig) -> TrackingResult:  # fmt: skip
    """Levenberg-Marquardt / IRLS refinement of ``init`` [4,4] (module docstring).

    Renders at the initial pose and gives up (the initial pose, ``refined=False``) with fewer than
    ``min_pixels`` inliers; otherwise runs the stages of :func:`_stages`, each from where the one
    before stopped, and reports the mean inlier error at the initial and the final pose under the
    full outlier rule.
    """
    t0 = time.perf_counter()
    problem = _PoseProblem(renderer, g, camera, rgb, depth, cfg)
    with torch.no_grad():
        view = problem.render(init)
        _, inl, _ = problem.masks(view, cfg)
        if int(inl.sum()) < cfg.min_pixels:
            return _not_refined(init, t0)
        initial_loss = float(view.error[inl].mean())
        steps, converged = 0, False
        for stage_cfg in _stages(cfg):
            view, steps, converged = _run_stage(problem, view, stage_cfg, steps)
        valid, inl, _ = problem.masks(view, cfg)
        final_loss = float(view.error[inl].mean()) if bool(inl.any()) else float("nan")
        inlier_fraction = int(inl.sum()) / max(int(valid.sum()), 1)
    return TrackingResult(
        np.asarray(view.pose, dtype=np.float64),
        init,
        steps,
        converged,
        initial_loss,
        final_loss,
        inlier_fraction,
        True,
        time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class _View:
    """A render at one pose compared with the observation.

    pose: [4,4] float64 camera-to-world; residual: [H,W,4] float32 r = (w_c (C^ - C), w_d (D^ - D));
    error: [H,W] per-pixel error e = |r|_1; silhouette: [H,W] S^; color: [H,W,3] C^;
    depth: [H,W] D^ (D^ / S^ with ``normalize_depth``).
    """

    pose: np.ndarray
    residual: torch.Tensor
    error: torch.Tensor
    silhouette: torch.Tensor
    color: torch.Tensor
    depth: torch.Tensor


@dataclass(frozen=True)
class _PoseProblem:
    """What one Gauss-Newton refinement holds fixed: the detached map, the camera, the observation
    (rgb [H,W,3] in [0,1], depth [H,W] metres, 0 = invalid) and the config."""

    renderer: object
    gaussians: Gaussians
    camera: Camera
    rgb: torch.Tensor
    depth: torch.Tensor
    cfg: TrackingConfig

    def render(self, pose: np.ndarray) -> _View:
        """The view at ``pose`` [4,4] float64 (handed to the renderer as float32)."""
        p = torch.as_tensor(pose, dtype=torch.float32, device=self.gaussians.means.device)
        res, e, sil, color, d_hat = _render_error(
            self.renderer, self.gaussians, self.camera, p, self.rgb, self.depth, self.cfg
        )
        return _View(pose, res, e, sil, color, d_hat)

    def masks(
        self, view: _View, stage_cfg: TrackingConfig
    ) -> tuple[torch.Tensor, torch.Tensor, float]:
        """(valid [H,W] bool, inlier [H,W] bool, thr) of ``view`` under ``stage_cfg``'s outlier
        rule (:func:`tracking_mask`); thr = the largest inlier error (inf without inliers)."""
        valid, inl = tracking_mask(view.error, view.silhouette, self.depth, stage_cfg)
        thr = float(view.error[inl].max()) if bool(inl.any()) else float("inf")
        return valid, inl, thr

    def truncated_loss(self, view: _View, thr: float) -> float:
        """The loss of the acceptance test: mean of min(e_p, thr) over the pixels with S^_p above
        the threshold and D_p > 0; inf when fewer than ``min_pixels`` pixels are such."""
        valid = (view.silhouette > self.cfg.silhouette_threshold) & (self.depth > 0)
        if int(valid.sum()) < self.cfg.min_pixels:
            return float("inf")
        return float(view.error[valid].clamp(max=thr).mean())

    def jacobian(self, view: _View, kind: str) -> torch.Tensor:
        """Residual Jacobian dr/dxi [H,W,4,6] at ``view.pose``.

        ``image_gradient``: the analytic one of the colour and depth rendered there
        (:func:`image_jacobian`, no render). ``finite_difference``: forward differences
        (r(pose @ se3_exp(h e_k)) - r(pose)) / h for k = 1..6, h = ``fd_step`` (six renders).
        """
        cfg = self.cfg
        if kind == "image_gradient":
            valid = view.silhouette > cfg.silhouette_threshold
            return image_jacobian(
                view.color, view.depth, valid, self.camera, cfg.w_color, cfg.w_depth
            )
        h = cfg.fd_step
        cols = []
        for k in range(6):
            xi = torch.zeros(6, dtype=torch.float64)
            xi[k] = h
            shifted = self.render(view.pose @ se3_exp(xi).numpy())
            cols.append((shifted.residual - view.residual) / h)
        return torch.stack(cols, -1)


def _stages(cfg: TrackingConfig) -> list[TrackingConfig]:
    """The configs of the Gauss-Newton stages: first without the outlier rule (plain L1 is robust
    enough to get close and has none of the false minima where a wrong pose declares the
    informative pixels outliers and keeps itself), then with it; one stage when it is off."""
    first = [replace(cfg, outlier_factor=0.0)] if cfg.outlier_factor > 0 else []
    return [*first, cfg]


@dataclass
class _LMState:
    """Levenberg-Marquardt state carried from step to step within one stage."""

    damping: float
    """lambda, relative to the Hessian's diagonal."""
    kind: str
    """The Jacobian in use: ``image_gradient`` or ``finite_difference``."""
    polish: bool
    """Once ``kind`` has converged, go on with finite-difference Jacobians."""
    jac: torch.Tensor | None = None
    """The Jacobian [H,W,4,6] being reused; None: compute one at the next step."""
    age: int = 0
    """Steps taken since ``jac`` was computed."""


class _Step(NamedTuple):
    """Outcome of one damped step (:func:`_damped_step`)."""

    view: _View | None
    """The view at the accepted pose; None when no damping tried lowered the loss."""
    delta: torch.Tensor
    """The last increment tried, [6] float64 (rho, phi)."""
    loss: float
    """The truncated loss at the pose the step started from."""


def _run_stage(
    problem: _PoseProblem, view: _View, stage_cfg: TrackingConfig, steps: int
) -> tuple[_View, int, bool]:
    """Damped Gauss-Newton steps from ``view`` under ``stage_cfg``'s outlier rule.

    ``steps``: steps taken by the stages before. The stage ends when it has converged (for the
    Jacobian kind it polishes with too, with ``polish``), after ``iterations`` steps in all, or when
    an accepted pose keeps fewer than ``min_pixels`` inliers. A step with no acceptable increment
    counts as converged (a minimum to the damping's scale). Returns (the view at the last
    accepted pose, steps in all, converged).
    """
    cfg = problem.cfg
    lm = _LMState(cfg.lm_damping, cfg.jacobian, cfg.polish and cfg.jacobian == "image_gradient")
    _, inl, thr = problem.masks(view, stage_cfg)
    converged = False
    while steps < cfg.iterations:
        if converged:
            if not lm.polish:
                break
            # the first-order image model can stall short of the minimum: finish it with
            # finite-difference Jacobians from where it stopped
            lm = replace(
                lm, damping=cfg.lm_damping, kind="finite_difference", polish=False, jac=None
            )
            converged = False
        step = _damped_step(problem, view, inl, thr, lm)
        steps += 1
        lm.age += 1
        log.debug(
            "gn step %d: accepted=%s lam=%.1e |d_rho|=%.1e |d_phi|=%.1e loss=%.5f",
            steps,
            step.view is not None,
            lm.damping,
            float(step.delta[:3].norm()),
            float(step.delta[3:].norm()),
            step.loss,
        )
        if step.view is None:
            converged = True
            continue
        lm.damping = max(lm.damping / 3.0, 1e-9)
        view = step.view
        _, inl, thr = problem.masks(view, stage_cfg)
        if int(inl.sum()) < cfg.min_pixels:
            break
        converged = _step_converged(step.delta, cfg)
    return view, steps, converged


def _damped_step(
    problem: _PoseProblem, view: _View, inl: torch.Tensor, thr: float, lm: _LMState
) -> _Step:
    """Try increments from ``view`` until one passes the acceptance test.

    inl: [H,W] bool, the pixels whose residuals enter the normal equations; thr: the truncation of
    :meth:`_PoseProblem.truncated_loss`. An increment is accepted when the truncated loss at
    ``view.pose @ se3_exp(delta)`` is below the one at ``view.pose``. A rejected increment from a
    reused Jacobian recomputes the Jacobian at the same damping; one from a fresh Jacobian
    multiplies the damping by 10, at most ``lm_retries`` times. Updates ``lm`` (damping, Jacobian).
    """
    cfg = problem.cfg
    r = view.residual[inl]  # [M,4]
    w = _irls_weights(r, cfg)
    loss = problem.truncated_loss(view, thr)
    fresh, tries = False, 0
    while tries <= cfg.lm_retries:
        if lm.jac is None or lm.age >= cfg.jacobian_every:
            lm.jac, lm.age, fresh = problem.jacobian(view, lm.kind), 0, True
        delta = _lm_increment(lm.jac[inl].double(), w, r.double(), lm.damping)
        cand = problem.render(view.pose @ se3_exp(delta).numpy())
        if problem.truncated_loss(cand, thr) < loss:
            return _Step(cand, delta, loss)
        if fresh:
            lm.damping *= 10.0
            tries += 1
        else:
            lm.age = cfg.jacobian_every  # a reused Jacobian failed: refresh it first
    return _Step(None, delta, loss)


def _irls_weights(r: torch.Tensor, cfg: TrackingConfig) -> torch.Tensor:
    """IRLS weights [M,4] float64 of the L1 loss for residuals r [M,4]: 1 / max(|r|, eps), with
    eps = ``irls_eps_color`` for the three colour channels and ``irls_eps_depth`` for depth."""
    eps = torch.tensor(
        [cfg.irls_eps_color] * 3 + [cfg.irls_eps_depth], dtype=torch.float32, device=r.device
    )
    return 1.0 / r.abs().clamp_min(eps).double()


def _lm_increment(
    J: torch.Tensor, w: torch.Tensor, r: torch.Tensor, damping: float
) -> torch.Tensor:
    """The damped normal equations' solution delta [6] float64.

    J: [M,4,6] residual Jacobian rows, w: [M,4] IRLS weights, r: [M,4] residuals (float64):
        H = sum_mc w_mc J_mc^T J_mc,    g = sum_mc w_mc r_mc J_mc,
        delta = -(H + damping diag(max(diag H, 1e-12)))^-1 g.
    """
    H = torch.einsum("mck,mc,mcl->kl", J, w, J)
    g = torch.einsum("mck,mc,mc->k", J, w, r)
    A = H + damping * torch.diag(torch.diag(H).clamp_min(1e-12))
    return -torch.linalg.solve(A, g)


def _step_converged(delta: torch.Tensor, cfg: TrackingConfig) -> bool:
    """The convergence test: the increment delta [6] = (rho, phi) moved the camera less than
    ``converge_translation`` (metres) and turned it less than ``converge_rotation`` (radians)."""
    return (
        float(delta[:3].norm()) < cfg.converge_translation
        and float(delta[3:].norm()) < cfg.converge_rotation
    )


def _refine_adam(renderer: Renderer, g: Gaussians, camera: Camera, rgb: torch.Tensor,
                 depth: torch.Tensor, init: np.ndarray, cfg: TrackingConfig) -> TrackingResult:  # fmt: skip
    t0 = time.perf_counter()
    dev = g.means.device
    base = torch.as_tensor(init, dtype=torch.float32, device=dev)
    rho = torch.zeros(3, dtype=torch.float32, device=dev, requires_grad=True)
    phi = torch.zeros(3, dtype=torch.float32, device=dev, requires_grad=True)
    opt = torch.optim.Adam(
        [{"params": [rho], "lr": cfg.lr_translation}, {"params": [phi], "lr": cfg.lr_rotation}]
    )
    best_loss, best_xi, best_inl = float("inf"), torch.zeros(6), 0.0
    initial_loss = float("nan")
    calm, converged, steps = 0, False, 0
    for it in range(max(cfg.iterations, 0) + 1):
        xi = torch.cat([rho, phi])
        _, err, sil, _, _ = _render_error(renderer, g, camera, base @ se3_exp(xi), rgb, depth, cfg)
        valid, inl = tracking_mask(err, sil, depth, cfg)
        n_valid, n_inl = int(valid.sum()), int(inl.sum())
        if n_inl < cfg.min_pixels:
            if it == 0:
                return _not_refined(init, t0)
            break
        loss_sum = (err * inl).sum()
        loss = float(loss_sum.detach()) / n_inl
        if it == 0:
            initial_loss = loss
        if loss < best_loss:
            best_loss, best_xi, best_inl = loss, xi.detach().clone(), n_inl / max(n_valid, 1)
        if it == cfg.iterations or converged:
            break
        opt.zero_grad(set_to_none=True)
        (loss_sum / n_inl).backward()
        prev = xi.detach().clone()
        opt.step()
        for group in opt.param_groups:
            group["lr"] *= cfg.lr_decay
        steps += 1
        with torch.no_grad():
            d_rho = float((rho - prev[:3]).norm())
            d_phi = float((phi - prev[3:]).norm())
        calm = (
            calm + 1 if (d_rho < cfg.converge_translation and d_phi < cfg.converge_rotation) else 0
        )
        converged = calm >= cfg.converge_patience
    with torch.no_grad():
        inc = se3_exp(best_xi.to(torch.float64)).cpu().numpy()
    return TrackingResult(
        init @ inc,
        init,
        steps,
        converged,
        initial_loss,
        best_loss,
        best_inl,
        True,
        time.perf_counter() - t0,
    )

