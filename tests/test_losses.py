"""Mapping loss terms against hand-computed values."""

from __future__ import annotations

import math

import torch

from gsg_core.mapping.losses import depth_l1, mapping_loss, photometric_loss
from gsg_core.metrics import ssim


def test_photometric_loss_is_08_l1_plus_02_dssim() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.rand(16, 16, 3, generator=g)
    b = torch.rand(16, 16, 3, generator=g)
    expect = 0.8 * float((a - b).abs().mean()) + 0.2 * (1 - float(ssim(a, b)))
    assert math.isclose(float(photometric_loss(a, b)), expect, rel_tol=1e-6)
    assert float(photometric_loss(a, a)) < 1e-6  # SSIM(a, a) = 1, L1 = 0


def test_constant_images_by_hand() -> None:
    # interior pixels of constant images: variances vanish, SSIM = (2ab + C1) / (a^2 + b^2 + C1)
    from gsg_core.metrics import SSIM_C1, ssim_map

    a = torch.full((40, 40, 3), 0.5)
    b = torch.full((40, 40, 3), 0.25)
    s_in = (2 * 0.5 * 0.25 + SSIM_C1) / (0.5**2 + 0.25**2 + SSIM_C1)
    assert math.isclose(float(ssim_map(a, b)[20, 20]), s_in, rel_tol=1e-5)
    loss = float(photometric_loss(a, b))
    assert math.isclose(loss, 0.8 * 0.25 + 0.2 * (1 - float(ssim_map(a, b).mean())), rel_tol=1e-6)
    assert math.isclose(float(photometric_loss(a, b, l1_weight=1.0)), 0.25, rel_tol=1e-6)


def test_depth_l1_only_on_valid_depth() -> None:
    pred = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    obs = torch.tensor([[1.5, 0.0], [2.0, 0.0]])
    assert math.isclose(float(depth_l1(pred, obs)), (0.5 + 1.0) / 2)
    assert float(depth_l1(pred, torch.zeros(2, 2))) == 0.0


def test_mapping_loss_weights() -> None:
    g = torch.Generator().manual_seed(1)
    c, rgb, f, ft = (torch.rand(11, 13, 3, generator=g) for _ in range(4))
    d = torch.rand(11, 13, generator=g) + 1
    dobs = torch.rand(11, 13, generator=g) + 1
    dobs[0] = 0
    t = mapping_loss(c, d, f, rgb, dobs, ft, w_color=0.5, w_depth=1.0, w_feature=0.5)
    lc = 0.8 * (c - rgb).abs().mean() + 0.2 * (1 - ssim(c, rgb))
    lf = 0.8 * (f - ft).abs().mean() + 0.2 * (1 - ssim(f, ft))
    ld = (d - dobs).abs()[1:].mean()
    for got, want in ((t.color, lc), (t.feature, lf), (t.depth, ld)):
        assert math.isclose(float(got), float(want), rel_tol=1e-6)
    assert math.isclose(float(t.total), float(0.5 * lc + ld + 0.5 * lf), rel_tol=1e-6)
    off = mapping_loss(c, d, f, rgb, dobs, ft, w_feature=0.0)
    assert float(off.feature) == 0.0
    assert math.isclose(float(off.total), float(0.5 * lc + ld), rel_tol=1e-6)


def test_loss_is_differentiable() -> None:
    c = torch.rand(8, 8, 3, requires_grad=True)
    d = torch.rand(8, 8, requires_grad=True)
    t = mapping_loss(c, d, None, torch.rand(8, 8, 3), torch.rand(8, 8) + 0.5, None)
    t.total.backward()
    assert c.grad is not None and d.grad is not None and float(c.grad.abs().sum()) > 0


def test_fast_ssim_equals_the_metric_and_its_gradient() -> None:
    from gsg_core.mapping.losses import fast_ssim

    g = torch.Generator().manual_seed(3)
    a = torch.rand(23, 31, 3, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.rand(23, 31, 3, generator=g, dtype=torch.float64)
    s1, s2 = ssim(a, b), fast_ssim(a, b)
    assert math.isclose(float(s1), float(s2), rel_tol=1e-10)
    (g1,), (g2,) = torch.autograd.grad(s1, a), torch.autograd.grad(s2, a)
    assert torch.allclose(g1, g2, rtol=1e-8, atol=1e-12)
    d = torch.rand(9, 7, generator=g, dtype=torch.float64)
    assert math.isclose(float(fast_ssim(d, d * 0.5)), float(ssim(d, d * 0.5)), rel_tol=1e-10)
    # the analytic backward (fixed target) by gradcheck, and the autograd path when the target
    # needs a gradient too
    x = torch.rand(12, 10, 2, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.rand(12, 10, 2, generator=g, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda t: fast_ssim(t, y), (x,))
    y.requires_grad_(True)
    gx, gy = torch.autograd.grad(fast_ssim(x, y), (x, y))
    hx, hy = torch.autograd.grad(ssim(x, y), (x, y))
    assert torch.allclose(gx, hx, atol=1e-12) and torch.allclose(gy, hy, atol=1e-12)


def test_numba_ssim_matches_the_torch_analytic_path() -> None:
    """The CPU loops (gsg_core.mapping.ssim_numba) against the torch window passes they replace, in
    float32 on an image wider than a vector and on a non-contiguous [H,W] view."""
    from gsg_core.mapping.losses import _SSIMWithTarget, _SSIMWithTargetNumba
    from gsg_core.metrics import gaussian_window

    g = torch.Generator().manual_seed(5)
    for shape in ((37, 53, 3), (16, 9)):
        a = torch.rand(*shape, generator=g, requires_grad=True)
        b = torch.rand(*shape, generator=g)
        s1 = _SSIMWithTargetNumba.apply(a, b, 11, 1.5)
        (g1,) = torch.autograd.grad(s1, a)
        x = a if a.ndim == 3 else a[..., None]
        y = b if b.ndim == 3 else b[..., None]
        w = gaussian_window(11, 1.5)
        s2 = _SSIMWithTarget.apply(
            x.permute(2, 0, 1).contiguous(), y.permute(2, 0, 1).contiguous(), w
        )
        (g2,) = torch.autograd.grad(s2, a)
        assert math.isclose(float(s1), float(s2), rel_tol=1e-5)
        assert torch.allclose(g1, g2, rtol=1e-4, atol=1e-5 * float(g2.abs().max()))
    t = torch.rand(20, 30, generator=g)
    view = t.t()  # [30, 20], not contiguous
    assert math.isclose(
        float(_SSIMWithTargetNumba.apply(view, view * 0.7, 11, 1.5)),
        float(ssim(view.contiguous(), view.contiguous() * 0.7)),
        rel_tol=1e-5,
    )
