"""Mapping losses (DynamicGSG): L = w_c L_color + w_d L_depth + w_f L_feature.

- L_color   = 0.8 L1(C_hat, C) + 0.2 (1 - SSIM(C_hat, C)) over the whole image;
- L_feature = the same between the rendered instance feature E_hat and the target instance-feature
  image E (each pixel painted with the codebook colour of the detection covering it, black for
  background);
- L_depth   = mean |D_hat - D| over pixels with valid observed depth (D > 0).

SSIM is gsg_core.metrics.ssim (11x11 Gaussian window, sigma 1.5, zero padding), computed here
by ``fast_ssim``: the same value with the window applied as two 1-D passes over the five local
statistics at once (the loss runs twice per optimisation step; the 2-D window cost ~25 % of a
step at 320x240 on the CPU).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from gsg_core.errors import ShapeError
from gsg_core.metrics import SSIM_C1, SSIM_C2, gaussian_window, masked_l1


@dataclass
class LossTerms:
    """The weighted total and its unweighted terms (0-dim tensors)."""

    total: torch.Tensor
    color: torch.Tensor
    depth: torch.Tensor
    feature: torch.Tensor


def fast_ssim(
    a: torch.Tensor, b: torch.Tensor, window: int = 11, sigma: float = 1.5
) -> torch.Tensor:
    """Mean SSIM of [H,W,C] (or [H,W]) images, equal to gsg_core.metrics.ssim: the separable
    Gaussian window as a row pass then a column pass, zero padding, 'same' size."""
    if a.shape != b.shape:
        raise ShapeError(f"ssim: shapes differ {list(a.shape)} vs {list(b.shape)}")
    if a.ndim == 2:
        a, b = a[..., None], b[..., None]
    if a.ndim != 3:
        raise ShapeError(f"ssim: expected an [H,W] or [H,W,C] image, got {list(a.shape)}")
    x, y = a.permute(2, 0, 1), b.permute(2, 0, 1)  # [C,H,W]
    c = x.shape[0]
    stats = torch.cat([x, y, x * x, y * y, x * y])[None]  # [1,5C,H,W]
    g = gaussian_window(window, sigma, x.dtype, x.device)
    n, pad = 5 * c, window // 2
    t = F.conv2d(stats, g.view(1, 1, 1, window).expand(n, 1, 1, window), padding=(0, pad), groups=n)
    t = F.conv2d(t, g.view(1, 1, window, 1).expand(n, 1, window, 1), padding=(pad, 0), groups=n)
    mu_x, mu_y, exx, eyy, exy = t[0].split(c)
    sxx, syy, sxy = exx - mu_x * mu_x, eyy - mu_y * mu_y, exy - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sxy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sxx + syy + SSIM_C2)
    return (num / den).mean()


def photometric_loss(
    pred: torch.Tensor, target: torch.Tensor, l1_weight: float = 0.8
) -> torch.Tensor:
    """l1_weight L1 + (1 - l1_weight)(1 - SSIM) of [H,W,C] images."""
    l1 = (pred - target).abs().mean()
    if l1_weight >= 1.0:
        return l1
    return l1_weight * l1 + (1.0 - l1_weight) * (1.0 - fast_ssim(pred, target))


def depth_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean |pred - target| over pixels with target > 0 ([H,W]); 0 when none is valid."""
    return masked_l1(pred, target, target > 0)


def mapping_loss(
    color: torch.Tensor,
    depth: torch.Tensor,
    feature: torch.Tensor | None,
    rgb: torch.Tensor,
    depth_obs: torch.Tensor,
    feature_target: torch.Tensor | None,
    *,
    w_color: float = 0.5,
    w_depth: float = 1.0,
    w_feature: float = 0.5,
    l1_weight: float = 0.8,
) -> LossTerms:
    """The joint mapping loss of one view.

    color/rgb [H,W,3]; depth/depth_obs [H,W]; feature/feature_target [H,W,3] (the feature term is
    skipped, as 0, when ``w_feature`` is 0 or either is None).
    """
    lc = photometric_loss(color, rgb, l1_weight)
    ld = depth_l1(depth, depth_obs)
    if w_feature > 0 and feature is not None and feature_target is not None:
        lf = photometric_loss(feature, feature_target, l1_weight)
    else:
        lf = torch.zeros((), dtype=color.dtype)
    return LossTerms(w_color * lc + w_depth * ld + w_feature * lf, lc, ld, lf)
