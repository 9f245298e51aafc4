"""Image metrics as plain differentiable torch functions: SSIM, PSNR, masked L1.

Images are [H,W] or [H,W,C] float tensors in [0,1] (colour/feature) or metres (depth).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from gsg_core.errors import ShapeError

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def _to_nchw(img: torch.Tensor) -> torch.Tensor:
    if img.ndim == 2:
        return img[None, None]
    if img.ndim == 3:
        return img.permute(2, 0, 1)[None]
    raise ShapeError(f"expected an [H,W] or [H,W,C] image, got {list(img.shape)}")


def gaussian_window(
    size: int = 11, sigma: float = 1.5, dtype=torch.float32, device=None
) -> torch.Tensor:
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-(x * x) / (2 * sigma * sigma))
    return g / g.sum()


def ssim_map(
    a: torch.Tensor, b: torch.Tensor, window: int = 11, sigma: float = 1.5
) -> torch.Tensor:
    """Per-pixel SSIM [H,W] (mean over channels) with an 11x11 Gaussian window (sigma 1.5),
    zero padding of the local statistics and 'same'-size output (the 3DGS / SplaTAM variant)."""
    if a.shape != b.shape:
        raise ShapeError(f"ssim: shapes differ {list(a.shape)} vs {list(b.shape)}")
    x, y = _to_nchw(a), _to_nchw(b)
    C = x.shape[1]
    g = gaussian_window(window, sigma, x.dtype, x.device)
    k = (g[:, None] * g[None, :]).expand(C, 1, window, window).contiguous()
    pad = window // 2

    def blur(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(t, k, padding=pad, groups=C)

    mu_x, mu_y = blur(x), blur(y)
    sxx = blur(x * x) - mu_x * mu_x
    syy = blur(y * y) - mu_y * mu_y
    sxy = blur(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sxy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sxx + syy + SSIM_C2)
    return (num / den).mean(1)[0]


def ssim(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean SSIM, over ``mask`` ([H,W] bool) when given (NaN if the mask is empty)."""
    m = ssim_map(a, b)
    if mask is None:
        return m.mean()
    if mask.sum() == 0:
        return torch.tensor(float("nan"), dtype=m.dtype)
    return m[mask].mean()


def psnr(
    a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None, peak: float = 1.0
) -> float:
    """PSNR in dB of images in [0, peak] (over ``mask`` pixels when given)."""
    d = (a.float() - b.float()) ** 2
    if mask is not None:
        d = d[mask]
    mse = float(d.mean())
    return float("inf") if mse == 0 else 10 * math.log10(peak * peak / mse)


def masked_l1(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean absolute difference over ``mask`` pixels ([H,W] bool; all pixels when None)."""
    d = (a - b).abs()
    if mask is None:
        return d.mean()
    if d.ndim == 3:
        d = d[mask]
        return d.mean() if d.numel() else d.sum()
    d = d[mask]
    return d.mean() if d.numel() else d.sum()
