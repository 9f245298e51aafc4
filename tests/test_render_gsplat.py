"""gsplat (CUDA) renderer: parity with the brute force and gradients vs torch_reference.

Skipped without CUDA or gsplat (scripts/gpu_check.sh runs it on a GPU machine). gsplat's kernel
clamps alpha at 0.999 and does not blend the Gaussian that would end a pixel, so images are
compared with the brute force run under those two rules, and gradients on scenes where both
rule sets give the same image.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from render_reference import brute_force_render, compare, random_pose, random_scene, small_camera

from gsg_core.gaussians import PARAM_NAMES, Gaussians
from gsg_core.geometry import se3_exp
from gsg_plugins.renderers import gsplat_backend
from gsg_plugins.renderers.torch_reference import render as render_ref

FLOAT_OUTPUTS = ("color", "depth", "silhouette", "feature", "object_weight")
needs_gpu = pytest.mark.skipif(
    not gsplat_backend.available().ok, reason=f"gsplat: {gsplat_backend.available().reason}"
)


def test_unavailable_reason_is_given() -> None:
    avail = gsplat_backend.available()
    assert avail.ok or ("CUDA" in avail.reason or "gsplat" in avail.reason)


@needs_gpu
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_with_gsplat_rules(seed: int) -> None:
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(100 + seed))
    g = random_scene(seed, 150, cam, pose)
    out = gsplat_backend.render(g, cam, torch.tensor(pose))
    ref = brute_force_render(g, cam, pose, alpha_max=0.999, stop_before=True)
    errs = compare(out, ref)
    assert all(errs[k] <= 1e-4 for k in FLOAT_OUTPUTS), errs
    assert errs["object_id_mismatch"] == 0, errs
    np.testing.assert_array_equal(out.in_frustum.cpu().numpy(), ref.in_frustum)
    assert (out.visible.cpu().numpy() != ref.visible).sum() <= 1


def _rule_neutral_scene(seed: int):
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(200 + seed))
    g = random_scene(seed, 60, cam, pose)
    g.opacity_logits.clamp_(max=1.5)  # alpha never reaches 0.99
    a = brute_force_render(g, cam, pose)
    b = brute_force_render(g, cam, pose, alpha_max=0.999, stop_before=True)
    assert np.abs(a.color - b.color).max() == 0.0  # no pixel reaches T < 1e-4 either
    return cam, pose, g


@needs_gpu
@pytest.mark.parametrize("seed", [0, 3])  # seeds whose scene is rule-neutral (checked inside)
def test_gradients_match_reference(seed: int) -> None:
    cam, pose, g = _rule_neutral_scene(seed)
    gen = torch.Generator().manual_seed(seed)
    weights = [
        torch.randn(s, generator=gen, dtype=torch.float64)
        for s in ((30, 40, 3), (30, 40), (30, 40), (30, 40, 3))
    ]

    def grads(fn, dtype, device):
        params = [
            getattr(g, n).detach().to(device, dtype).clone().requires_grad_(True)
            for n in PARAM_NAMES
        ]
        xi = torch.zeros(6, dtype=torch.float64, device=device, requires_grad=True)
        gg = Gaussians(*params, g.object_ids.to(device))
        out = fn(gg, cam, torch.tensor(pose, device=device) @ se3_exp(xi))
        imgs = (out.color, out.depth, out.silhouette, out.feature)
        sum((w.to(o) * o).sum() for w, o in zip(weights, imgs, strict=True)).backward()
        return [p.grad.double().cpu() for p in params] + [xi.grad.cpu()]

    got = grads(gsplat_backend.render, torch.float32, "cuda")
    want = grads(render_ref, torch.float64, "cpu")
    for name, a, b in zip((*PARAM_NAMES, "pose xi"), got, want, strict=True):
        rel = float((a - b).abs().max() / b.abs().max())
        assert rel <= 1e-3, (name, rel)
