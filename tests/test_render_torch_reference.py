"""torch_reference renderer: against the float64 brute force, gradcheck, subsets, visibility."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from render_reference import (
    brute_force_render,
    compare,
    random_pose,
    random_scene,
    small_camera,
)

from gsg_core.gaussians import Gaussians
from gsg_core.geometry import se3_exp
from gsg_core.registry import default_registry
from gsg_core.rendering import ALL_OUTPUTS
from gsg_plugins.renderers.torch_reference import render


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_matches_brute_force(seed: int, dtype: torch.dtype) -> None:
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(100 + seed))
    g = random_scene(seed, 150, cam, pose, dtype=dtype)
    out = render(g, cam, torch.tensor(pose, dtype=dtype), tile_size=16)
    ref = brute_force_render(g, cam, pose)
    errs = compare(out, ref)
    for k in ("color", "depth", "silhouette", "feature", "object_weight"):
        assert errs[k] <= 1e-4, (k, errs)
    assert errs["object_id_mismatch"] == 0 and errs["empty_mismatch"] == 0, errs
    assert ref.silhouette.max() > 0.9999 and ref.silhouette.min() < 0.6  # non-trivial scene
    np.testing.assert_array_equal(out.in_frustum.numpy(), ref.in_frustum)
    if dtype == torch.float64:
        np.testing.assert_array_equal(out.visible.numpy(), ref.visible)
    else:
        assert (out.visible.numpy() != ref.visible).sum() <= 1


def test_tile_size_does_not_change_result() -> None:
    cam = small_camera(37, 23)
    pose = random_pose(np.random.default_rng(5))
    g = random_scene(5, 200, cam, pose, dtype=torch.float64)
    a = render(g, cam, torch.tensor(pose), tile_size=16)
    b = render(g, cam, torch.tensor(pose), tile_size=5)
    torch.testing.assert_close(a.color, b.color)
    torch.testing.assert_close(a.depth, b.depth)
    assert torch.equal(a.object_id, b.object_id)


def test_subset_renders_only_selected() -> None:
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(7))
    g = random_scene(7, 300, cam, pose, dtype=torch.float64)
    subset = g.object_ids == 2
    out = render(g, cam, torch.tensor(pose), subset=subset)
    ref = brute_force_render(g, cam, pose, subset=subset.numpy())
    errs = compare(out, ref)
    assert max(errs[k] for k in ("color", "depth", "silhouette", "feature")) <= 1e-4, errs
    assert set(np.unique(out.object_id.numpy())) <= {-1, 2}
    assert not out.visible[~subset].any() and not out.in_frustum[~subset].any()
    assert out.visible[subset].any()


def test_outputs_selection_and_empty_map() -> None:
    cam = small_camera(20, 10)
    out = render(Gaussians.empty(), cam, torch.eye(4), outputs=frozenset({"depth"}))
    assert out.color is None and out.object_id is None
    assert out.depth.shape == (10, 20) and float(out.depth.abs().max()) == 0.0
    out = render(Gaussians.empty(), cam, torch.eye(4))
    assert (out.object_id == -1).all() and out.visible.shape == (0,)


def test_gradcheck_all_parameters_and_pose() -> None:
    cam = small_camera(12, 9)
    pose = random_pose(np.random.default_rng(3))
    g = random_scene(3, 10, cam, pose, dtype=torch.float64)
    # keep away from the non-smooth alpha clamp so finite differences are meaningful
    g.opacity_logits.clamp_(max=1.5)
    base = torch.tensor(pose)
    params = [g.means, g.log_radii, g.opacity_logits, g.colors, g.features]
    xi = torch.zeros(6, dtype=torch.float64)

    def f(means, log_radii, opacity_logits, colors, features, xi):
        gg = Gaussians(means, log_radii, opacity_logits, colors, features, g.object_ids)
        out = render(gg, cam, base @ se3_exp(xi), outputs=ALL_OUTPUTS - {"object_id"})
        return out.color, out.depth, out.silhouette, out.feature

    inputs = [p.clone().requires_grad_(True) for p in params] + [xi.requires_grad_(True)]
    assert f(*inputs)[2].max() > 0.5
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_registered_through_the_registry() -> None:
    reg = default_registry()
    spec = reg.get("renderer", "torch_reference")
    r = reg.create("renderer", "torch_reference", spec.config_cls())
    assert r.name == "torch_reference"
    cam = small_camera(16, 16)
    g = random_scene(0, 20, cam, np.eye(4))
    out = r.render(g, cam, torch.eye(4))
    assert out.color.shape == (16, 16, 3) and out.color.dtype == torch.float32
