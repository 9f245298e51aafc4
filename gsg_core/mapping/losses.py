"""Mapping losses (DynamicGSG): L = w_c L_color + w_d L_depth + w_f L_feature.

- L_color   = 0.8 L1(C_hat, C) + 0.2 (1 - SSIM(C_hat, C)) over the whole image;
- L_feature = the same between the rendered instance feature E_hat and the target instance-feature
  image E (each pixel painted with the codebook colour of the detection covering it, black for
  background);
- L_depth   = mean |D_hat - D| over pixels with valid observed depth (D > 0).

SSIM is gsg_core.metrics.ssim (11x11 Gaussian window, sigma 1.5, zero padding), computed here
by ``fast_ssim``: the same value with the window applied as two 1-D passes over the five local
statistics at once (the loss runs twice per optimisation step; the 2-D window cost ~25 % of a
step at 320x240 on the CPU). On the CPU the fixed-target case runs as numba loops
(gsg_core.mapping.ssim_numba) that return the value and its gradient together.
"""

from __future__ import annotations

import importlib.util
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


def _window_pass(t: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """The separable Gaussian window ``g`` [k] over [1,n,H,W]: a row pass then a column pass,
    zero padding, 'same' size. ``g`` is symmetric, so this is also its own adjoint."""
    n, k = t.shape[1], g.numel()
    pad = k // 2
    t = F.conv2d(t, g.view(1, 1, 1, k).expand(n, 1, 1, k), padding=(0, pad), groups=n)
    return F.conv2d(t, g.view(1, 1, k, 1).expand(n, 1, k, 1), padding=(pad, 0), groups=n)


def _ssim_terms(x: torch.Tensor, y: torch.Tensor, g: torch.Tensor):
    """Local statistics of [C,H,W] images: (mu_x, mu_y, A1, A2, B1, B2), SSIM = A1 A2 / (B1 B2)."""
    c = x.shape[0]
    t = _window_pass(torch.cat([x, y, x * x, y * y, x * y])[None], g)
    mu_x, mu_y, exx, eyy, exy = t[0].split(c)
    a1 = 2 * mu_x * mu_y + SSIM_C1
    a2 = 2 * (exy - mu_x * mu_y) + SSIM_C2
    b1 = mu_x * mu_x + mu_y * mu_y + SSIM_C1
    b2 = (exx - mu_x * mu_x) + (eyy - mu_y * mu_y) + SSIM_C2
    return mu_x, mu_y, a1, a2, b1, b2


class _SSIMWithTarget(torch.autograd.Function):
    """Mean SSIM of x [C,H,W] against a fixed target y, with the analytic gradient in x.

    With the window's statistics as the variables, S = A1 A2 / (B1 B2) has
    dS/dmu_x = S (2 mu_y / A1 - 2 mu_y / A2 - 2 mu_x / B1 + 2 mu_x / B2),
    dS/dE[x^2] = -S / B2 and dS/dE[xy] = 2 S / A2; the gradient in x is the window applied to
    those three maps (the window is its own adjoint), combined with 1, 2x and y. One window pass
    over 3C maps instead of autograd's pass over all 5C statistics and its elementwise graph.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, y: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        mu_x, mu_y, a1, a2, b1, b2 = _ssim_terms(x, y, g)
        s = (a1 * a2) / (b1 * b2)
        ctx.save_for_backward(x, y, g, mu_x, mu_y, a1, a2, b1, b2, s)
        return s.mean()

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        x, y, g, mu_x, mu_y, a1, a2, b1, b2, s = ctx.saved_tensors
        k = grad_out / s.numel()
        ks = k * s
        d_mu = ks * (2 * mu_y / a1 - 2 * mu_y / a2 - 2 * mu_x / b1 + 2 * mu_x / b2)
        d_exx = -ks / b2
        d_exy = 2 * ks / a2
        c = x.shape[0]
        t = _window_pass(torch.cat([d_mu, d_exx, d_exy])[None], g)[0]
        w_mu, w_exx, w_exy = t.split(c)
        return w_mu + 2 * x * w_exx + y * w_exy, None, None


class _SSIMWithTargetNumba(torch.autograd.Function):
    """Mean SSIM of a CPU image a [H,W,C] against a fixed target b: value and gradient from
    gsg_core.mapping.ssim_numba in the forward (the mapping loss always runs backward), so the backward
    only scales the gradient."""

    @staticmethod
    def forward(ctx, a: torch.Tensor, b: torch.Tensor, window: int, sigma: float) -> torch.Tensor:
        from gsg_core.mapping.ssim_numba import ssim_with_grad

        g = gaussian_window(window, sigma, a.dtype).numpy()
        mean, grad = ssim_with_grad(a.detach().contiguous().numpy(), b.contiguous().numpy(), g,
                                    SSIM_C1, SSIM_C2, want_grad=a.requires_grad)  # fmt: skip
        if grad is not None:
            ctx.save_for_backward(torch.from_numpy(grad))
        return torch.tensor(mean, dtype=a.dtype)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (grad,) = ctx.saved_tensors
        return grad_out * grad, None, None, None


_HAVE_NUMBA = importlib.util.find_spec("numba") is not None  # a core dependency


def _numba_ssim_ok(a: torch.Tensor, b: torch.Tensor) -> bool:
    """CPU tensors of one float dtype, and numba installed."""
    if not _HAVE_NUMBA or a.device.type != "cpu" or b.device.type != "cpu":
        return False
    return a.dtype == b.dtype and a.dtype in (torch.float32, torch.float64)


def fast_ssim(
    a: torch.Tensor, b: torch.Tensor, window: int = 11, sigma: float = 1.5
) -> torch.Tensor:
    """Mean SSIM of [H,W,C] (or [H,W]) images, equal to gsg_core.metrics.ssim: the separable
    Gaussian window as a row pass then a column pass, zero padding, 'same' size. When only ``a``
    needs a gradient (a render against an observation) the backward is analytic
    (``_SSIMWithTarget``; on the CPU ``_SSIMWithTargetNumba``)."""
    if a.shape != b.shape:
        raise ShapeError(f"ssim: shapes differ {list(a.shape)} vs {list(b.shape)}")
    if a.ndim == 2:
        a, b = a[..., None], b[..., None]
    if a.ndim != 3:
        raise ShapeError(f"ssim: expected an [H,W] or [H,W,C] image, got {list(a.shape)}")
    if not b.requires_grad and _numba_ssim_ok(a, b):
        return _SSIMWithTargetNumba.apply(a, b, window, sigma)
    x, y = a.permute(2, 0, 1), b.permute(2, 0, 1)  # [C,H,W]
    g = gaussian_window(window, sigma, x.dtype, x.device)
    if not b.requires_grad:
        return _SSIMWithTarget.apply(x.contiguous(), y.contiguous(), g)
    mu_x, mu_y, a1, a2, b1, b2 = _ssim_terms(x, y, g)
    return ((a1 * a2) / (b1 * b2)).mean()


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
