"""Mapping losses (DynamicGSG): L = w_c L_color + w_d L_depth + w_f L_feature.

- L_color   = 0.8 L1(C_hat, C) + 0.2 (1 - SSIM(C_hat, C)) over the whole image;
- L_feature = the same between the rendered instance feature E_hat and the target instance-feature
  image E (each pixel painted with the codebook colour of the detection covering it, black for
  background);
- L_depth   = mean |D_hat - D| over pixels with valid observed depth (D > 0).

SSIM is gsg_core.metrics.ssim (11x11 Gaussian window, sigma 1.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gsg_core.metrics import masked_l1, ssim


@dataclass
class LossTerms:
    """The weighted total and its unweighted terms (0-dim tensors)."""

    total: torch.Tensor
    color: torch.Tensor
    depth: torch.Tensor
    feature: torch.Tensor


def photometric_loss(
    pred: torch.Tensor, target: torch.Tensor, l1_weight: float = 0.8
) -> torch.Tensor:
    """l1_weight L1 + (1 - l1_weight)(1 - SSIM) of [H,W,C] images."""
    l1 = (pred - target).abs().mean()
    if l1_weight >= 1.0:
        return l1
    return l1_weight * l1 + (1.0 - l1_weight) * (1.0 - ssim(pred, target))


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
