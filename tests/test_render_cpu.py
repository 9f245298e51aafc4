"""cpu (numba) renderer: against the float64 brute force, gradients against torch_reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from render_reference import brute_force_render, compare, random_pose, random_scene, small_camera

from gsg_core import rendering
from gsg_core.bench.render import standard_scene
from gsg_core.gaussians import PARAM_NAMES, Gaussians
from gsg_core.geometry import se3_exp
from gsg_core.registry import default_registry
from gsg_plugins.renderers import cpu
from gsg_plugins.renderers.torch_reference import render as render_ref

if not cpu.available().ok:
    pytest.skip(f"cpu renderer unavailable: {cpu.available().reason}", allow_module_level=True)

FLOAT_OUTPUTS = ("color", "depth", "silhouette", "feature", "object_weight")


def test_kernel_constants_are_the_contract() -> None:
    from gsg_plugins.renderers import _cpu_kernels as K

    assert (K.NEAR, K.ALPHA_MAX, K.ALPHA_MIN, K.T_MIN) == (
        rendering.NEAR,
        rendering.ALPHA_MAX,
        rendering.ALPHA_MIN,
        rendering.T_MIN,
    )


@pytest.mark.parametrize(
    ("seed", "tile", "threads"), [(0, 16, 1), (1, 16, 1), (2, 8, 2), (3, 5, 1)]
)
def test_matches_brute_force(seed: int, tile: int, threads: int) -> None:
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(100 + seed))
    g = random_scene(seed, 150, cam, pose)
    out = cpu.render(g, cam, torch.tensor(pose), tile_size=tile, threads=threads)
    ref = brute_force_render(g, cam, pose)
    errs = compare(out, ref)
    assert all(errs[k] <= 1e-4 for k in FLOAT_OUTPUTS), errs
    assert errs["object_id_mismatch"] == 0 and errs["empty_mismatch"] == 0, errs
    assert ref.silhouette.max() > 0.9999 and ref.silhouette.min() < 0.6
    np.testing.assert_array_equal(out.in_frustum.numpy(), ref.in_frustum)
    assert (out.visible.numpy() != ref.visible).sum() <= 1
    assert abs(out.blended_pairs - ref.blended_pairs) <= 2
    assert out.color.dtype == torch.float32 and out.object_id.dtype == torch.int64


def test_benchmark_scene_matches_brute_force() -> None:
    g, cam = standard_scene(1500, 96, 72, seed=3)
    out = cpu.render(g, cam, torch.eye(4))
    ref = brute_force_render(g, cam, np.eye(4))
    errs = compare(out, ref)
    assert all(errs[k] <= 1e-4 for k in FLOAT_OUTPUTS), errs
    assert errs["object_id_mismatch"] == 0, errs


def test_large_object_ids_and_subset() -> None:
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(9))
    g = random_scene(9, 200, cam, pose)
    g.object_ids.mul_(100_003).add_(7)  # beyond the direct id table: the compaction path
    out = cpu.render(g, cam, torch.tensor(pose))
    ref = brute_force_render(g, cam, pose)
    errs = compare(out, ref)
    assert errs["object_id_mismatch"] == 0 and errs["object_weight"] <= 1e-4, errs
    subset = g.object_ids == g.object_ids[0]
    out = cpu.render(g, cam, torch.tensor(pose), subset=subset)
    ref = brute_force_render(g, cam, pose, subset=subset.numpy())
    errs = compare(out, ref)
    assert all(errs[k] <= 1e-4 for k in FLOAT_OUTPUTS), errs
    assert not out.visible[~subset].any() and not out.in_frustum[~subset].any()
    assert set(np.unique(out.object_id.numpy())) <= {-1, int(g.object_ids[0])}


def _grads(fn, g: Gaussians, pose: np.ndarray, dtype: torch.dtype, subset=None, seed: int = 0):
    """Gradients of a random weighted sum of every output w.r.t. all parameters and xi."""
    cam = small_camera(40, 30)
    gen = torch.Generator().manual_seed(seed)
    weights = [
        torch.randn(s, generator=gen, dtype=torch.float64)
        for s in ((30, 40, 3), (30, 40), (30, 40), (30, 40, 3))
    ]
    params = [getattr(g, n).detach().to(dtype).clone().requires_grad_(True) for n in PARAM_NAMES]
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    out = fn(Gaussians(*params, g.object_ids), cam, torch.tensor(pose) @ se3_exp(xi), subset=subset)
    imgs = (out.color, out.depth, out.silhouette, out.feature)
    sum((w.to(o.dtype) * o).sum() for w, o in zip(weights, imgs, strict=True)).backward()
    return [p.grad.double() for p in params] + [xi.grad]


@pytest.mark.parametrize("seed", [0, 4])
def test_gradients_match_reference(seed: int) -> None:
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(100 + seed))
    g = random_scene(seed, 150, cam, pose)  # float32; the reference gets the same values in float64
    got = _grads(cpu.render, g, pose, torch.float32, seed=seed)
    want = _grads(render_ref, g, pose, torch.float64, seed=seed)
    for name, a, b in zip((*PARAM_NAMES, "pose xi"), got, want, strict=True):
        assert b.abs().max() > 0, name
        rel = float((a - b).abs().max() / b.abs().max())
        assert rel <= 1e-3, (name, rel)


def test_subset_gradients_only_reach_the_subset() -> None:
    cam = small_camera(40, 30)
    pose = random_pose(np.random.default_rng(11))
    g = random_scene(11, 150, cam, pose)
    subset = g.object_ids == 1
    got = _grads(cpu.render, g, pose, torch.float32, subset=subset)
    want = _grads(render_ref, g, pose, torch.float64, subset=subset)
    for a, b in zip(got, want, strict=True):
        assert float((a - b).abs().max() / b.abs().max()) <= 1e-3
    assert float(got[0][~subset].abs().max()) == 0.0


def test_empty_and_culled_maps() -> None:
    cam = small_camera(20, 10)
    out = cpu.render(Gaussians.empty(), cam, torch.eye(4))
    assert float(out.silhouette.abs().max()) == 0.0 and (out.object_id == -1).all()
    g = random_scene(0, 30, cam, np.eye(4))
    g.means[:, 2] = -1.0  # all behind the camera
    out = cpu.render(g, cam, torch.eye(4), outputs=frozenset({"depth"}))
    assert out.color is None and out.object_id is None and float(out.depth.abs().max()) == 0.0
    assert not out.visible.any() and not out.in_frustum.any()


def test_registry_and_auto_choice() -> None:
    from gsg_core.config import pick_renderer

    reg = default_registry()
    r = reg.create("renderer", "cpu", cpu.CpuRendererConfig(threads=1))
    assert r.name == "cpu" and r.threads == 1
    assert pick_renderer(reg) in ("gsplat", "cpu")
