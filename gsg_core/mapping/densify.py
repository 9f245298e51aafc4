"""Densification: which pixels of a frame need new Gaussians, and the Gaussians seeded there.

Pure functions. New-pixel mask (SplaTAM's rule, as in DynamicGSG):

    M = valid & ((S < tau_S) | ((D_obs < D_rend) & (|D_obs - D_rend| > k * median_err)))

with S the rendered silhouette, D_rend the rendered depth (sum w_i z_i, not normalised, per the
render contract), D_obs the observed depth, valid = D_obs > 0, tau_S = 0.5, k = 50, and median_err
the median of |D_obs - D_rend| over valid pixels with S >= tau_S (where the map already explains
the view; when there are none, only the silhouette test applies). Optionally (gsg, off in the
paper) also pixels whose rendered colour is off by more than a threshold (mean absolute error).

Seeding: one Gaussian per new pixel on a grid of every s-th pixel in x and y (offset chosen per
frame so that successive frames fill different pixels): centre = the pixel centre back-projected
to its observed depth, colour = the pixel's colour, opacity 0.5, radius = radius_scale x s x
depth / f with f = (fx + fy)/2 (one pixel's footprint times the grid step), object id = the map
object of the detection covering the pixel (0 = background), instance feature = that id's
codebook colour.

The stride follows the image width (:func:`seed_stride`): s = max(subsample, W // seed_width),
so a surface gets about as many Gaussians per image at 640x480 as at 320x240 (seed_width 320),
each covering an s x s pixel block, and the map's cost no longer grows with the sensor's pixels
alone. The sample is one pixel of the block (colour and depth as observed there); the
optimisation then fits the Gaussians to the full-resolution images.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gsg_core.codebook import instance_feature
from gsg_core.errors import ShapeError
from gsg_core.gaussians import Gaussians
from gsg_core.geometry import transform_points, unproject_depth
from gsg_core.types import Camera


def median_depth_error(
    silhouette: torch.Tensor,
    depth_rend: torch.Tensor,
    depth_obs: torch.Tensor,
    sil_threshold: float,
) -> float:
    """Median |D_obs - D_rend| over valid pixels with S >= ``sil_threshold``; NaN if none."""
    sel = (depth_obs > 0) & (silhouette >= sil_threshold)
    if not bool(sel.any()):
        return float("nan")
    return float((depth_obs[sel] - depth_rend[sel]).abs().median())


def new_pixel_mask(
    silhouette: torch.Tensor,
    depth_rend: torch.Tensor,
    depth_obs: torch.Tensor,
    sil_threshold: float = 0.5,
    depth_error_factor: float = 50.0,
    color_rend: torch.Tensor | None = None,
    color_obs: torch.Tensor | None = None,
    color_error_threshold: float = 0.0,
) -> torch.Tensor:
    """[H,W] bool mask of pixels that get new Gaussians (rule in the module docstring).

    With ``color_error_threshold`` > 0 and both colour images given ([H,W,3] in [0,1]), pixels
    whose mean absolute colour error exceeds it are added too (gsg's extension: detail the map
    blurs, e.g. a surface first seen from far away and now seen close up)."""
    if not (silhouette.shape == depth_rend.shape == depth_obs.shape):
        raise ShapeError(f"new_pixel_mask: shapes differ {list(silhouette.shape)}, "
                         f"{list(depth_rend.shape)}, {list(depth_obs.shape)}")  # fmt: skip
    valid = depth_obs > 0
    mask = silhouette < sil_threshold
    med = median_depth_error(silhouette, depth_rend, depth_obs, sil_threshold)
    if math.isfinite(med):
        err = (depth_obs - depth_rend).abs()
        mask = mask | ((depth_obs < depth_rend) & (err > depth_error_factor * med))
    if color_error_threshold > 0 and color_rend is not None and color_obs is not None:
        if color_rend.shape != color_obs.shape or color_rend.shape[:2] != depth_obs.shape:
            raise ShapeError(f"new_pixel_mask: colour shapes {list(color_rend.shape)}, "
                             f"{list(color_obs.shape)} do not match depth {list(depth_obs.shape)}")  # fmt: skip
        mask = mask | ((color_rend - color_obs).abs().mean(-1) > color_error_threshold)
    return mask & valid


def coarse_detail_mask(
    radius_rend: torch.Tensor,
    depth_obs: torch.Tensor,
    footprint_scale: float,
    ratio: float,
    color_rend: torch.Tensor,
    color_obs: torch.Tensor,
    color_error: float,
) -> torch.Tensor:
    """[H,W] bool: pixels the map covers only with Gaussians too coarse for this view.

    gsg's extension (not in the paper): a surface first seen from far away is seeded with
    Gaussians of that view's pixel footprint; seen close up it stays blurred, because the
    silhouette test does not fire where the map is already opaque. A pixel is added when the
    Gaussians rendered there are on average (weights w_i) more than ``ratio`` times this view's
    seeding radius (``footprint_scale`` x D_obs, i.e. radius_scale x subsample / f) and its colour
    is off by more than ``color_error`` (mean absolute error, colour in [0, 1]). A view seen again
    from the distance it was seeded at adds nothing, so revisits stay bounded.

    radius_rend [H,W]: sum w_i r_i / sum w_i; depth_obs [H,W]; colours [H,W,3]."""
    if not (radius_rend.shape == depth_obs.shape == color_rend.shape[:2] == color_obs.shape[:2]):
        raise ShapeError(f"coarse_detail_mask: shapes differ {list(radius_rend.shape)}, "
                         f"{list(depth_obs.shape)}, {list(color_rend.shape)}, "
                         f"{list(color_obs.shape)}")  # fmt: skip
    coarse = radius_rend > ratio * footprint_scale * depth_obs
    off = (color_rend - color_obs).abs().mean(-1) > color_error
    return coarse & off & (depth_obs > 0)


def seed_stride(width: int, subsample: int = 1, seed_width: int = 0) -> int:
    """The seeding grid step for an image ``width`` pixels wide (rule in the module docstring):
    max(subsample, width // seed_width), or ``subsample`` when seed_width is 0; at least 1."""
    s = max(int(subsample), 1)
    if seed_width > 0:
        s = max(s, int(width) // int(seed_width))
    return s


def subsample_grid(
    shape: tuple[int, int], step: int, offset: tuple[int, int] = (0, 0)
) -> torch.Tensor:
    """[H,W] bool, True at rows ``offset[0] + k step`` and columns ``offset[1] + k step``."""
    h, w = shape
    grid = torch.zeros(h, w, dtype=torch.bool)
    if step <= 1:
        grid[:] = True
        return grid
    grid[offset[0] % step :: step, offset[1] % step :: step] = True
    return grid


def seed_gaussians(
    rgb: torch.Tensor,
    depth: torch.Tensor,
    mask: torch.Tensor,
    pixel_object_ids: torch.Tensor,
    camera: Camera,
    pose: torch.Tensor,
    *,
    opacity: float = 0.5,
    radius_scale: float = 1.0,
    subsample: int = 1,
) -> Gaussians:
    """One Gaussian per True pixel of ``mask`` (rule in the module docstring).

    rgb [H,W,3] float in [0,1]; depth [H,W] metres; mask [H,W] bool (already subsampled);
    pixel_object_ids [H,W] int (0 = background); pose [4,4] camera-to-world.
    """
    hw = (camera.height, camera.width)
    for name, t, shape in (("rgb", rgb, (*hw, 3)), ("depth", depth, hw), ("mask", mask, hw),
                           ("pixel_object_ids", pixel_object_ids, hw)):  # fmt: skip
        if tuple(t.shape) != shape:
            raise ShapeError(f"seed_gaussians: {name} must be {list(shape)}, got {list(t.shape)}")
    mask = mask & (depth > 0)
    pts_c = unproject_depth(depth.float(), camera.fx, camera.fy, camera.cx, camera.cy)[mask]
    means = transform_points(pose.float(), pts_c)
    z = depth[mask].float()
    f = 0.5 * (camera.fx + camera.fy)
    radius = radius_scale * max(subsample, 1) * z / f
    ids = pixel_object_ids[mask].long()
    n = means.shape[0]
    logit = math.log(opacity / (1.0 - opacity))
    return Gaussians(
        means=means.contiguous(),
        log_radii=torch.log(radius),
        opacity_logits=torch.full((n,), logit, dtype=torch.float32),
        colors=rgb[mask].float().contiguous(),
        features=instance_feature(ids).float(),
        object_ids=ids,
    )


def frame_offset(index: int, step: int, seed: int = 0) -> tuple[int, int]:
    """The subsampling grid offset of frame ``index`` (deterministic)."""
    if step <= 1:
        return (0, 0)
    rng = np.random.default_rng([seed, index])
    return int(rng.integers(step)), int(rng.integers(step))
